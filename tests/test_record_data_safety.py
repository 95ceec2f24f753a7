"""Data safety of the recorder: a bag stopped by SIGTERM or SIGINT reads back completely up to the
stop; an output path that cannot be written is refused before anything is recorded; a disk that
fills up during a recording stops it cleanly, with what was written kept and readable.

The full-disk test mounts a small tmpfs (needs root and CAP_SYS_ADMIN, as CI has); the read-only
case uses a read-only bind mount, and a regular file where the output directory should be.
"""

import shutil
import signal
import subprocess
import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest

from tdcr_core import bags
from tdcr_core.topics import NAMESPACE
from tdcr_testing.graph_helpers import graph_spec, launch_graph, launch_spec, logs_of, stamp_ns
from tdcr_testing.ros_fixtures import spin_until

pytestmark = [pytest.mark.ros]


class StampLog:
    """Header stamps of every message on the recorded topics, received reliably with a deep queue."""

    def __init__(self, node):
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from tdcr_msgs.msg import MotorCommand, MotorState, ReferenceWindow

        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
        self.stamps = {key: [] for key in bags.REQUIRED_TOPICS}
        for key, msg_type in (("motor_state", MotorState), ("tip_pose", PoseStamped),
                              ("motor_command", MotorCommand), ("reference", ReferenceWindow)):
            node.create_subscription(msg_type, key, lambda m, k=key: self.stamps[k].append(stamp_ns(m.header)), qos)


def assert_complete_up_to(bag_path, published, stopped_ns, margin_ns=300_000_000):
    """Every message published between the bag's first one of a topic and `margin` before the stop
    is in the bag (motor_command: publisher depth 1, so a loaded machine may replace one in flight)."""
    recording = bags.read_bag(bag_path)  # raises for a truncated or unreadable bag
    counts = {}
    for key, stamps in published.items():
        stored = recording.streams[key].stamps
        assert len(stored), f"{bag_path}: no {key}"
        expected = [s for s in stamps if stored[0] <= s <= stopped_ns - margin_ns]
        missing = sorted(set(expected) - set(stored.tolist()))
        allowed = 0.02 * len(expected) if key == "motor_command" else 0
        assert len(missing) <= allowed, f"{bag_path}: {len(missing)} of {len(expected)} {key} messages missing"
        early = (stopped_ns - stored[-1]) * 1e-9
        assert stored[-1] >= stopped_ns - margin_ns, f"{bag_path}: {key} ends {early:.2f} s before the stop"
        counts[key] = (len(stored), len(expected))
    return counts


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_sigterm_and_sigint_leave_bags_that_read_back_up_to_the_stop(tmp_path, ros_context, launch_node):
    import rclpy

    overrides = {"driver_sim": {"autostart": True},
                 "reference": {"trajectory": "O", "speed": 1.0},
                 "recorder": {"output_dir": str(tmp_path), "bag_name": "sigterm"}}
    nodes = launch_graph(launch_node, "record_sim", overrides, skip=("visualizer",))
    second = replace(graph_spec("record_sim", "recorder"), name="recorder_sigint")
    nodes["recorder_sigint"] = launch_spec(launch_node, second, {"output_dir": str(tmp_path), "bag_name": "sigint"})
    node = rclpy.create_node("record_safety_tester", namespace=NAMESPACE, context=ros_context)
    published = StampLog(node)
    from std_srvs.srv import SetBool

    client = node.create_client(SetBool, "jacobian_controller/enable")
    recorders = (nodes["recorder"], nodes["recorder_sigint"])

    def subscribed():
        return all(f"subscribed to {NAMESPACE}/{key}" in r.output() for r in recorders for key in bags.REQUIRED_TOPICS)

    def flowing():  # this node hears every topic too, so the whole recording can be compared
        return all(published.stamps[key] for key in ("motor_state", "tip_pose", "reference"))

    ready = spin_until(ros_context, node, lambda: client.service_is_ready() and subscribed() and flowing(), 90.0)
    assert ready, logs_of(nodes.values())
    future = client.call_async(SetBool.Request(data=True))
    spin_until(ros_context, node, future.done, 10.0)
    assert future.result().success
    spin_until(ros_context, node, lambda: False, 3.0)
    stopped = time.time_ns()
    nodes["recorder"].proc.send_signal(signal.SIGTERM)
    nodes["recorder_sigint"].proc.send_signal(signal.SIGINT)
    spin_until(ros_context, node, lambda: not any(r.alive() for r in recorders), 15.0)
    for recorder in recorders:
        assert recorder.stop() == 0, recorder.output()
    node.destroy_node()
    for name in ("sigterm", "sigint"):
        counts = assert_complete_up_to(tmp_path / name, published.stamps, stopped)
        print(f"\n{name}: " + ", ".join(f"{k} {n} in the bag ({m} published before the stop margin)"
                                         for k, (n, m) in counts.items()))


@contextmanager
def mounted(*args):
    """mount(8) with `args` for the block; skips the test where this process may not mount."""
    target = args[-1]
    result = subprocess.run(["mount", *args], capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount here ({result.stderr.strip()})")
    try:
        yield target
    finally:
        subprocess.run(["umount", "-l", str(target)], check=False)


def start_recorder(launch_node, output_dir, **params):
    spec = graph_spec("record_sim", "recorder")
    return launch_spec(launch_node, spec, {"output_dir": str(output_dir), "bag_name": "bag", **params})


@pytest.mark.timeout(90)
def test_unwritable_output_is_refused_before_recording(tmp_path, launch_node):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("a file where the output directory should be")
    source, read_only = tmp_path / "source", tmp_path / "read_only"
    source.mkdir()
    read_only.mkdir()
    with mounted("--bind", str(source), str(read_only)):
        subprocess.run(["mount", "-o", "remount,bind,ro", str(read_only)], check=True)
        recorders = {"not a directory": start_recorder(launch_node, not_a_dir),
                     "read-only file system": start_recorder(launch_node, read_only)}
        for reason, recorder in recorders.items():
            assert recorder.proc.wait(60.0) == 1, recorder.output()
            output = recorder.output()
            assert "cannot create bag" in output and reason in output.lower(), output
            assert "subscribed to" not in output
        assert not any(read_only.iterdir())


def publish_ticks(node, seconds, published, publishers, recorder=None):
    """Publish motor_state and reference at 50 Hz, as the graph would, for `seconds` (or until the
    recorder exits); returns the stamps sent per topic."""
    from tdcr_core.conversions import make_motor_state, make_reference
    from tdcr_core.trajectories import straight_pose

    window = np.repeat(straight_pose()[None], 50, axis=0)
    end = time.monotonic() + seconds
    while time.monotonic() < end and (recorder is None or recorder.alive()):
        stamp = node.get_clock().now().to_msg()
        publishers["motor_state"].publish(make_motor_state(np.random.rand(9), np.zeros(9), stamp))
        publishers["reference"].publish(make_reference(window + np.random.rand(1, 6) * 1e-3, stamp))
        for key in publishers:
            published[key].append(stamp.sec * 1_000_000_000 + stamp.nanosec)
        time.sleep(0.02)


@pytest.mark.timeout(120)
def test_full_disk_stops_the_recording_cleanly_and_keeps_the_bag(tmp_path, ros_context, launch_node):
    import rclpy

    from tdcr_msgs.msg import MotorState, ReferenceWindow

    disk = tmp_path / "disk"
    disk.mkdir()
    with mounted("-t", "tmpfs", "-o", "size=4m", "tmpfs", str(disk)):
        # Below the reserve from the start: refused before recording.
        refused = start_recorder(launch_node, disk, min_free_space=8 * 2**20)
        assert refused.proc.wait(60.0) == 1, refused.output()
        assert "free" in refused.output() and "subscribed to" not in refused.output()

        recorder = start_recorder(launch_node, disk, min_free_space=2 * 2**20, topics="[motor_state, reference]")
        node = rclpy.create_node("disk_filler", namespace=NAMESPACE, context=ros_context)
        publishers = {"motor_state": node.create_publisher(MotorState, "motor_state", 10),
                      "reference": node.create_publisher(ReferenceWindow, "reference", 10)}
        ready = spin_until(ros_context, node, lambda: all(p.get_subscription_count() for p in publishers.values()),
                           30.0)
        assert ready, recorder.output()
        published = {key: [] for key in publishers}
        publish_ticks(node, 1.5, published, publishers)
        # Something else fills the disk: the recorder stops before the reserve is used up.
        filler = disk / "filler"
        free = shutil.disk_usage(disk).free
        filler.write_bytes(b"\0" * (free - int(1.2 * 2**20)))
        filled = time.time_ns()
        publish_ticks(node, 5.0, published, publishers, recorder)
        code = recorder.proc.wait(10.0)
        output = recorder.output()
        node.destroy_node()
        assert code == 1, output
        assert "disk" in output and "recording stopped" in output, output
        recording = bags.read_bag(disk / "bag", topics=tuple(publishers))
        for key, stamps in published.items():
            stored = set(recording.streams[key].stamps.tolist())
            before_full = [s for s in stamps if s < filled]
            assert set(before_full) <= stored, f"{key}: {len(set(before_full) - stored)} messages lost"
            print(f"\nfull disk: {key} {len(stored)} in the bag, {len(before_full)} published before the disk filled")
