"""A peer process for the message round-trip test: echoes every tdcr_msgs type back.

Subscribes `<type>_in` and republishes each message unchanged on `<type>_out`.
"""

import rclpy
from rclpy.node import Node

from tdcr_msgs.msg import ControllerStatus, DriverStatus, MotorCommand, MotorState, ReferenceWindow

TYPES = {
    "motor_state": MotorState,
    "motor_command": MotorCommand,
    "reference_window": ReferenceWindow,
    "controller_status": ControllerStatus,
    "driver_status": DriverStatus,
}


class Echo(Node):
    def __init__(self):
        super().__init__("msg_echo")
        self._keep = []
        for name, msg_type in TYPES.items():
            pub = self.create_publisher(msg_type, f"{name}_out", 10)
            self._keep.append(self.create_subscription(msg_type, f"{name}_in", pub.publish, 10))


def main():
    rclpy.init()
    node = Echo()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
