# Status of the driver node, published at 10 Hz and on every state change.
std_msgs/Header header

# Backend in use: "sim" or "plc".
string backend

# True while the motors are enabled (lifecycle state active).
bool enabled

# True when the last applied command was forced to zero velocity by a safety rule.
bool stopped

# Why the motors are stopped: "", "not_enabled", "watchdog", "bad_command",
# "multiple_publishers", "backend_error", "shutdown".
string stop_reason

# Nodes currently publishing on motor_command (fully qualified names).
string[] command_publishers

# Age of the last accepted command at the time of this message [s] (inf if none yet).
float64 command_age

# The publisher whose commands the driver applies (fully qualified name), "" when none.
string followed_publisher

# The last sender whose motor_command was refused because the driver follows another publisher,
# "" when none since the motors were last enabled.
string intruder

# Publishers of motor_command that are live (liveliness lease of 1 s), counted by the driver.
int32 live_publishers
