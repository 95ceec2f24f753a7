"""The graph's namespace and topic names (their QoS profiles: tdcr_core.qos): one definition for
every node, launch file, bag, test and benchmark; no rclpy here, so ROS-free tools share them.
The graphs run in NAMESPACE; nodes use the topic names relative to their own namespace, so a
graph started in another one works the same.

motor_command: how each command names its sender, one definition for the controllers that
publish it and the driver that subscribes it.

rclpy 7.1.6 hands a subscription callback no publisher GID (its MessageInfo holds timestamps and
sequence numbers only), so every command carries an explicit claim instead: header.frame_id is
the hex GID of the publisher endpoint that sent it. The driver checks the claim against the
endpoints in the ROS graph and applies commands of one publisher only. The claim guards against
accidents (a `ros2 topic pub` while debugging, a second controller); against a hostile sender
that copies a claim, use SROS2.
"""

NAMESPACE = "/tdcr"

# Topics, relative to the namespace (docs/architecture.md lists who publishes each).
MOTOR_STATE = "motor_state"  # tdcr_msgs/MotorState from the driver: one message per tick
TIP_POSE = "tip_pose"  # geometry_msgs/PoseStamped in tdcr_base from the bridge, stamped with its tick
TIP_POSE_STALE = "tip_pose_stale"  # std_msgs/Header from the bridge, stamped with a tick it has no tip pose for
MOTOR_COMMAND = "motor_command"  # tdcr_msgs/MotorCommand from the controller, stamped with the tick it answers
REFERENCE = "reference"  # tdcr_msgs/ReferenceWindow from the reference node, stamped with its tick
CONTROLLER_STATUS = "controller_status"  # tdcr_msgs/ControllerStatus
DRIVER_STATUS = "driver_status"  # tdcr_msgs/DriverStatus
MOCAP_POSE = "mocap/pose"  # the mocap driver's message (the simulated mocap: geometry_msgs/PoseStamped)
BACKBONE = "backbone"  # geometry_msgs/PoseArray, the simulated plant's true body chain
# The visualizer's output (tdcr_bringup's config/tdcr.rviz and config/foxglove_layout.json show them).
VISUALIZATION_BACKBONE = "visualization/backbone"  # visualization_msgs/MarkerArray
VISUALIZATION_PATHS = {"tip_path": "visualization/tip_path", "reference_path": "visualization/reference_path",
                       "reference_window": "visualization/reference_window"}  # nav_msgs/Path each
ENABLE_SERVICE = "enable"  # std_srvs/SetBool of each controller, under its node name: <controller>/enable

COMMAND_LIVELINESS_LEASE = 1.0  # [s] of motor_command and reference publishers (tdcr_core.qos)


_GID_HEX = 32  # an rmw GID is 16 bytes


def endpoint_id(gid) -> str:
    """The sender id of an endpoint GID (rclpy TopicEndpointInfo.endpoint_gid): lowercase hex."""
    return bytes(gid).hex()


def sender_of(header) -> str | None:
    """The sender id claimed by a motor_command header, None when it claims none."""
    claim = header.frame_id
    if len(claim) != _GID_HEX or any(c not in "0123456789abcdef" for c in claim):
        return None
    return claim
