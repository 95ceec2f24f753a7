# Status of a controller node, published once per tick (and on every state change).
std_msgs/Header header

# Controller kind, e.g. "neural", "jacobian_hybrid".
string controller

# True while the controller is enabled and publishing non-zero commands.
bool active

# One of the STATE_* values below.
uint8 state
uint8 STATE_IDLE = 0         # not enabled: commands are zero
uint8 STATE_RUNNING = 1      # enabled, inputs fresh, tracking
uint8 STATE_HOLD = 2         # enabled, but an input is stale or missing: commands are zero
uint8 STATE_FAULT = 3        # non-finite output or tip outside the workspace: commands are zero until re-enabled

# Human-readable reason for the current state (empty when running).
string reason

# Tip position tracking error at this tick [m] (NaN when unknown).
float64 position_error

# Tip rotation tracking error at this tick [rad] (NaN when unknown).
float64 rotation_error
