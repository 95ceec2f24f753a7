# Velocity command for the 9 tendon motors, published by a controller once per tick.
# The values are already constrained (zero net extension per section, |u_i| <= u_max);
# the driver applies the constraint again and refuses non-finite values.
# header.stamp: the motor_state tick this command answers (the driver's watchdog uses the
# receive time, so a stamp far from now cannot keep the motors alive).
std_msgs/Header header

# Commanded motor velocity u [m/s].
float64[9] velocity
