"""Every tdcr_msgs type crosses a real Fast DDS graph between two processes unchanged."""

import math

import pytest

from tdcr_testing.ros_fixtures import spin_until
from tests.msg_echo import TYPES

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def _samples():
    from geometry_msgs.msg import Pose

    from tdcr_msgs.msg import ControllerStatus, DriverStatus, MotorCommand, MotorState, ReferenceWindow

    state = MotorState()
    state.header.stamp.sec, state.header.stamp.nanosec = 1700000000, 20_000_000
    state.header.frame_id = ""
    state.position = [0.001 * i - 0.004 for i in range(9)]
    state.velocity = [1e-4 * (i - 4) for i in range(9)]
    command = MotorCommand()
    command.header.stamp.sec = 42
    command.velocity = [0.0125, -0.00625, -0.00625, 0.0, 0.001, -0.001, 1e-9, -2e-9, 1e-9]
    window = ReferenceWindow()
    window.header.frame_id = "tdcr_base"
    window.dt = 0.02
    for k in range(50):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = 0.01 * math.cos(k), 0.01 * math.sin(k), 0.74
        pose.orientation.x, pose.orientation.w = math.sin(0.01 * k), math.cos(0.01 * k)
        window.poses.append(pose)
    status = ControllerStatus()
    status.controller, status.active, status.state = "neural", True, ControllerStatus.STATE_HOLD
    status.reason, status.position_error, status.rotation_error = "tip_pose stale (0.150 s)", 0.0031, 0.02
    driver = DriverStatus()
    driver.backend, driver.enabled, driver.stopped, driver.stop_reason = "sim", True, True, "watchdog"
    driver.command_publishers = ["/tdcr/neural_controller", "/tdcr/jacobian_controller"]
    driver.command_age = 0.125
    return {
        "motor_state": state, "motor_command": command, "reference_window": window,
        "controller_status": status, "driver_status": driver,
    }


def test_every_message_type_round_trips(ros_context, launch_node):
    import rclpy

    echo = launch_node("tests.msg_echo")
    node = rclpy.create_node("roundtrip_tester", context=ros_context)
    sent = _samples()
    received = {}
    pubs = {name: node.create_publisher(TYPES[name], f"{name}_in", 10) for name in TYPES}
    for name in TYPES:
        node.create_subscription(TYPES[name], f"{name}_out", lambda m, n=name: received.setdefault(n, m), 10)

    def all_received():
        for name, pub in pubs.items():
            if name not in received:
                pub.publish(sent[name])
        return len(received) == len(TYPES)

    ok = spin_until(ros_context, node, all_received, timeout=30.0)
    assert ok, f"missing echoes for {set(TYPES) - set(received)}; peer output:\n{echo.output()}"
    for name in TYPES:
        assert received[name] == sent[name], f"{name} changed on the way"
    node.destroy_node()
