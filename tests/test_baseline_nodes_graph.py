"""Reference node and Jacobian controller node over a real ROS graph (the test plays driver and bridge)."""

import numpy as np
import pytest

from tdcr_controller.controller_loop import STATE_HOLD, STATE_IDLE, STATE_RUNNING
from tdcr_core import pcc
from tdcr_core.observation import N_F, SECTIONS, U_MAX
from tdcr_core.resources import config_path
from tdcr_core.topics import (
    CONTROLLER_STATUS,
    ENABLE_SERVICE,
    MOTOR_COMMAND,
    MOTOR_STATE,
    NAMESPACE,
    REFERENCE,
    TIP_POSE,
)
from tdcr_core.trajectories import straight_pose
from tdcr_testing.ros_fixtures import spin_until

pytestmark = [pytest.mark.ros, pytest.mark.timeout(120)]


def _key(stamp):
    return stamp.sec, stamp.nanosec


def test_reference_and_jacobian_nodes_answer_every_tick(ros_context, launch_node):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from std_srvs.srv import SetBool

    from tdcr_core.conversions import command_to_array, make_motor_state, make_pose_stamped, read_reference
    from tdcr_msgs.msg import ControllerStatus, MotorCommand, MotorState, ReferenceWindow

    reference = launch_node("tdcr_controller.reference_node", namespace=NAMESPACE,
                            params_file=config_path("tdcr_controller", "reference.yaml"),
                            params={"trajectory": "line", "speed": 2.5})
    controller = launch_node("tdcr_controller.jacobian_node", namespace=NAMESPACE,
                             params_file=config_path("tdcr_controller", "jacobian_controller.yaml"))
    node = rclpy.create_node("baseline_tester", namespace=NAMESPACE, context=ros_context)
    state_pub = node.create_publisher(MotorState, MOTOR_STATE, 10)
    tip_pub = node.create_publisher(PoseStamped, TIP_POSE, 10)
    windows, commands, statuses = {}, {}, []
    node.create_subscription(ReferenceWindow, REFERENCE, lambda m: windows.setdefault(_key(m.header.stamp), m), 10)
    node.create_subscription(MotorCommand, MOTOR_COMMAND, lambda m: commands.setdefault(_key(m.header.stamp), m),
                             10)
    node.create_subscription(ControllerStatus, CONTROLLER_STATUS, statuses.append, 10)
    enable = node.create_client(SetBool, f"jacobian_controller/{ENABLE_SERVICE}")
    ready = spin_until(ros_context, node, lambda: state_pub.get_subscription_count() >= 2
                       and tip_pub.get_subscription_count() >= 2 and enable.service_is_ready(), timeout=40.0)
    assert ready, f"nodes not on the graph:\n{reference.output()}\n{controller.output()}"

    # A kinematic PCC robot plays the driver and the bridge: the tip pose follows the commands.
    robot = {"l": np.zeros(9), "u": np.zeros(9), "send_pose": True}
    ticks = []

    def tick():
        robot["l"] = robot["l"] + robot["u"] * 0.02
        stamp = node.get_clock().now().to_msg()
        state_pub.publish(make_motor_state(robot["l"], robot["u"], stamp))
        if robot["send_pose"]:
            p, phi = pcc.forward_kinematics(robot["l"])
            tip_pub.publish(make_pose_stamped(p, phi, stamp))
        ticks.append(stamp)

    def on_command(msg):
        robot["u"] = command_to_array(msg)

    node.create_subscription(MotorCommand, MOTOR_COMMAND, on_command, 10)
    node.create_timer(0.02, tick)
    # Both answers flowing (discovery completes in both directions), then 20 more ticks.
    flowing = spin_until(ros_context, node, lambda: bool(set(windows) & set(commands)), timeout=20.0)
    assert flowing, f"no answers:\n{reference.output()}\n{controller.output()}"
    start = len(ticks)
    spin_until(ros_context, node, lambda: len(ticks) >= start + 25, timeout=10.0)
    idle = [_key(t) for t in ticks[start:start + 20]]
    # motor_command keeps only the newest message (the driver wants no backlog): on a loaded
    # machine a burst can replace one before it is delivered, so a few may be missing here.
    assert all(k in windows for k in idle)
    assert sum(k in commands for k in idle) >= 0.8 * len(idle)
    for k in (k for k in idle if k in commands):  # not enabled: zero velocity; the reference holds the pose
        np.testing.assert_array_equal(command_to_array(commands[k]), 0.0)
        window = read_reference(serialize_message(windows[k]))[2]
        assert window.shape == (N_F, 6)
        np.testing.assert_allclose(window, np.repeat(straight_pose()[None], N_F, 0), atol=1e-9)
    assert statuses[-1].state == STATE_IDLE and statuses[-1].controller == "jacobian_hybrid"

    future = enable.call_async(SetBool.Request(data=True))
    spin_until(ros_context, node, future.done, timeout=10.0)
    assert future.result().success
    enabled_at = len(ticks)

    def moving_ticks():
        return [_key(t) for t in ticks[enabled_at:] if _key(t) in commands
                and np.any(command_to_array(commands[_key(t)]) != 0)]

    # On a loaded machine late messages make the controller hold now and then; wait for motion.
    spin_until(ros_context, node, lambda: len(moving_ticks()) >= 50, timeout=40.0)
    moving_keys = moving_ticks()
    assert len(moving_keys) >= 50, controller.output()
    moving = np.array([command_to_array(commands[k]) for k in moving_keys])
    assert np.abs(moving).max() <= U_MAX * (1 + 1e-12)
    for section in SECTIONS:
        np.testing.assert_allclose(moving[:, list(section)].sum(1), 0.0, atol=1e-12)
    with_window = [k for k in moving_keys if k in windows]
    first, later = (read_reference(serialize_message(windows[k]))[2] for k in (with_window[0], with_window[-1]))
    assert np.linalg.norm(later[0, :3] - first[0, :3]) > 2e-3  # the trajectory started
    assert any(s.state == STATE_RUNNING and s.active for s in statuses)
    p_now, _ = pcc.forward_kinematics(robot["l"])
    assert np.linalg.norm(p_now - straight_pose()[:3]) > 2e-3  # the robot follows it

    # The bridge falls silent: the controller holds with zero velocity.
    robot["send_pose"] = False
    silent_at = len(ticks)
    spin_until(ros_context, node, lambda: len(ticks) >= silent_at + 25, timeout=10.0)
    held = [_key(t) for t in ticks[silent_at + 5:silent_at + 20] if _key(t) in commands]
    assert len(held) >= 10
    for k in held:
        np.testing.assert_array_equal(command_to_array(commands[k]), 0.0)
    assert statuses[-1].state == STATE_HOLD and "stale" in statuses[-1].reason
    node.destroy_node()
