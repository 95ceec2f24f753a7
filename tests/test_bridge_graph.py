"""The mocap bridge node over a real ROS graph: 120 Hz PoseStamped + 50 Hz motor_state in, tip_pose out."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr_core.diagnostics import DIAGNOSTICS_TOPIC
from tdcr_core.topics import MOCAP_POSE, MOTOR_STATE, NAMESPACE, TIP_POSE
from tdcr_mocap_bridge.adapters import stamp_seconds
from tdcr_mocap_bridge.resampler import ResamplerConfig
from tdcr_testing.mocap_streams import tip_pose, to_mocap
from tdcr_testing.ros_fixtures import spin_until

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]

CONFIG = ResamplerConfig(
    mocap_to_base_translation=(0.3, -0.2, 0.05),
    mocap_to_base_rotation=Rotation.from_euler("xyz", [90, 0, 30], degrees=True).as_quat(),
)
TRACKING = 2.0  # [s] mocap and ticks
BLACKOUT = 0.6  # [s] ticks only


def _key(stamp):
    return stamp.sec, stamp.nanosec


def test_bridge_answers_each_tick_with_its_stamp_and_stops_without_mocap(ros_context, launch_node):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import qos_profile_sensor_data

    from tdcr_msgs.msg import MotorState

    params = {name: CONFIG.parameters()[name] for name in ("mocap_to_base.translation", "mocap_to_base.rotation")}
    bridge = launch_node("tdcr_mocap_bridge.bridge_node", namespace=NAMESPACE,
                         params={**params, "diagnostics_period": 0.2})
    node = rclpy.create_node("bridge_tester", namespace=NAMESPACE, context=ros_context)
    mocap_pub = node.create_publisher(PoseStamped, MOCAP_POSE, qos_profile_sensor_data)
    tick_pub = node.create_publisher(MotorState, MOTOR_STATE, 10)
    tips, reports = {}, []
    node.create_subscription(PoseStamped, TIP_POSE, lambda m: tips.setdefault(_key(m.header.stamp), m), 10)
    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, reports.append, 10)
    connected = spin_until(ros_context, node, lambda: mocap_pub.get_subscription_count() > 0
                           and tick_pub.get_subscription_count() > 0 and bool(reports), timeout=30.0)
    assert connected, f"bridge not on the graph; its output:\n{bridge.output()}"

    t0 = stamp_seconds(node.get_clock().now().to_msg())
    ticks, mocap_stamps = [], []

    def publish_mocap():
        stamp = node.get_clock().now().to_msg()
        positions, rotations = tip_pose([stamp_seconds(stamp) - t0])
        body_p, body_q = to_mocap(CONFIG, positions, rotations)
        message = PoseStamped()
        message.header.stamp, message.header.frame_id = stamp, "world"
        message.pose.position.x, message.pose.position.y, message.pose.position.z = body_p[0]
        (message.pose.orientation.x, message.pose.orientation.y,
         message.pose.orientation.z, message.pose.orientation.w) = body_q[0]
        mocap_pub.publish(message)
        mocap_stamps.append(stamp_seconds(stamp))

    def publish_tick():
        message = MotorState()
        message.header.stamp = node.get_clock().now().to_msg()
        tick_pub.publish(message)
        ticks.append(message.header.stamp)

    mocap_timer = node.create_timer(1.0 / 120.0, publish_mocap)
    tick_timer = node.create_timer(1.0 / 50.0, publish_tick)
    # Each phase lasts its time and its ticks: a loaded machine fires the timers late, not fewer.
    spin_until(ros_context, node, lambda: stamp_seconds(node.get_clock().now().to_msg()) > t0 + TRACKING
               and len(ticks) > TRACKING * 50, 30.0)
    mocap_timer.cancel()
    last_sample = mocap_stamps[-1]
    spin_until(ros_context, node, lambda: stamp_seconds(node.get_clock().now().to_msg()) > last_sample + BLACKOUT
               and sum(stamp_seconds(t) > last_sample for t in ticks) > BLACKOUT * 50, 30.0)
    tick_timer.cancel()
    last_tick = stamp_seconds(ticks[-1])
    # Wait for a report issued after the last tick was decided.
    spin_until(ros_context, node, lambda: stamp_seconds(reports[-1].header.stamp) > last_tick + 0.1, 5.0)

    tracked = [t for t in ticks if mocap_stamps[0] + 0.05 < stamp_seconds(t) < last_sample - 0.05]
    answered = [t for t in tracked if _key(t) in tips]
    assert len(tracked) > 0.8 * TRACKING * 50
    assert len(answered) >= 0.9 * len(tracked), f"{len(answered)}/{len(tracked)} ticks answered"
    sent = {_key(t) for t in ticks}
    for key, message in tips.items():
        assert key in sent, "tip_pose must carry the stamp of a motor_state tick"
        assert message.header.frame_id == "tdcr_base"
        positions, rotations = tip_pose([stamp_seconds(message.header.stamp) - t0])
        p = message.pose.position
        assert np.linalg.norm([p.x - positions[0][0], p.y - positions[0][1], p.z - positions[0][2]]) < 0.01e-3
        q = message.pose.orientation
        assert (rotations[0].inv() * Rotation.from_quat([q.x, q.y, q.z, q.w])).magnitude() < np.radians(0.01)

    blacked_out = [t for t in ticks if stamp_seconds(t) > last_sample]
    assert len(blacked_out) > 0.8 * BLACKOUT * 50
    assert not [t for t in blacked_out if _key(t) in tips], "no tip_pose may be published without mocap data"
    [final] = reports[-1].status
    values = {value.key: value.value for value in final.values}
    assert final.level == DiagnosticStatus.WARN, final.message
    assert int(values["stale_ticks"]) >= len(blacked_out)
    assert int(values["ticks_answered"]) == len(tips)
    assert values["last_reason"].startswith("stale")
    assert any(report.status[0].level == DiagnosticStatus.OK for report in reports)
    node.destroy_node()
