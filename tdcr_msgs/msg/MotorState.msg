# Measured state of the 9 tendon motors, published by the driver once per 50 Hz control tick.
# The header stamp defines the tick; frame_id is unused (motor space has no frame).
# Motor i in 0..8 belongs to section i // 3 (0 = proximal).
std_msgs/Header header

# Motor rotation length l: tendon length wound in by motor i since the session was zeroed [m].
float64[9] position

# Motor velocity v: time derivative of position [m/s].
float64[9] velocity
