"""The recorder node on a real graph: raw recording, tags from a YAML string, SIGTERM closes the bag."""

import signal

import numpy as np
import pytest

from tdcr_bringup.recorder_node import parse_tags
from tdcr_core import bags
from tdcr_core.topics import NAMESPACE
from tdcr_testing.ros_fixtures import spin_until

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]


def test_sigterm_closes_a_bag_with_every_message_and_the_tags(tmp_path, ros_context, launch_node):
    import rclpy

    from tdcr_msgs.msg import MotorState

    recorder = launch_node("tdcr_bringup.recorder_node", namespace=NAMESPACE, params={
        "output_dir": str(tmp_path), "bag_name": "ep", "storage": "sqlite3", "topics": "[motor_state]",
        "tags": '"{trajectory: O, day: 2, gains: {k_p: 1.5}}"'})
    node = rclpy.create_node("publisher", namespace=NAMESPACE, context=ros_context)
    publisher = node.create_publisher(MotorState, "motor_state", 10)
    subscribed = spin_until(ros_context, node, lambda: publisher.get_subscription_count() > 0, timeout=30.0)
    assert subscribed, recorder.output()
    sent = []
    for k in range(40):
        msg = MotorState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1_767_254_400, k * 20_000_000
        msg.position = np.full(9, 1e-4 * k)
        publisher.publish(msg)
        sent.append(msg)
        spin_until(ros_context, node, lambda: False, timeout=0.01)
    spin_until(ros_context, node, lambda: False, timeout=0.5)
    code = recorder.stop(signal.SIGTERM)
    log = recorder.log_path.read_text()
    assert code == 0, log
    node.destroy_node()
    rec = bags.read_bag(tmp_path / "ep", topics=("motor_state",))
    assert rec.storage == "sqlite3"
    assert rec.tags["trajectory"] == "O" and rec.tags["day"] == 2 and rec.tags["gains"] == {"k_p": 1.5}
    stream = rec.streams["motor_state"]
    assert list(stream.stamps) == [1_767_254_400_000_000_000 + k * 20_000_000 for k in range(40)]
    assert np.allclose(stream.fields["position"][:, 0], 1e-4 * np.arange(40))
    assert "closed (motor_state: 40)" in log


def test_tags_come_from_yaml_text_or_a_file(tmp_path):
    assert parse_tags("") == {}
    assert parse_tags("{trajectory: B, speed: 1.7}") == {"trajectory": "B", "speed": 1.7}
    path = tmp_path / "tags.yaml"
    path.write_text("trajectory: T\nday: 5\n")
    assert parse_tags(str(path)) == {"trajectory": "T", "day": 5}
    with pytest.raises(ValueError, match="mapping"):
        parse_tags("[1, 2]")
    with pytest.raises(ValueError, match="missing.yaml"):
        parse_tags(str(tmp_path / "missing.yaml"))
