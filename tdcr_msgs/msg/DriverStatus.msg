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

# Deadline misses since configure: ticks at which the command answering the previous tick had not
# arrived (tdcr_controller.timing), so the motors kept the older command, or zero, one tick more.
uint64 deadline_misses

# Stamp of the latest tick that was a deadline miss [ns since the epoch of the stamps] (0 before
# the first). driver_status goes out on every miss, so a recording names each tick whose applied
# command was not its predecessor's answer.
int64 last_miss_stamp_ns

# Arrival at the driver of the latest accepted command after the tick it answers [s] (NaN: none
# yet), and the largest such delay since configure [s] (NaN: none yet).
float64 command_delay
float64 command_delay_max
