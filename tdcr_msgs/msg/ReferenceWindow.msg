# The next N_f desired tip poses, published by the reference node once per tick.
# header.stamp: the tick the window starts after; header.frame_id: tdcr_base.
std_msgs/Header header

# Time between consecutive poses [s] (0.02 at 50 Hz).
float64 dt

# poses[k] is the desired tip pose at header.stamp + (k + 1) * dt, in header.frame_id:
# position [m], orientation as a unit quaternion.
geometry_msgs/Pose[] poses
