"""A recording through the real ROS graph and an in-process recording of the same scenario agree.

The record_sim graph (driver in sim mode, mocap bridge, reference node, Jacobian hybrid
controller, recorder) records a few seconds of the "line" trajectory into a bag; the in-process
rollout records the same scenario (plant seed, day, trajectory, gains) through the recorder core.
Both bags must have the same format (topics, types, message definitions, one message per topic per
tick) and the tip must follow the same path once both are aligned on the trajectory's time.
"""

import numpy as np
import pytest
import yaml

from tdcr_core import bags
from tdcr_core.topics import ENABLE_SERVICE, NAMESPACE
from tdcr_testing.graph_helpers import launch_graph
from tdcr_testing.ros_fixtures import spin_until

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(240)]

TRAJECTORY, SPEED = "line", 1.0
RECORD = 6.0  # [s] recorded after the controller is enabled
IDLE_TICKS = 25  # messages of every topic seen before the controller is enabled
SETTLED = 10  # ticks in a row answered by every node: the graph has started
LOADED_TIMEOUT = 0.2  # [s] decision_timeout of the bridge here; the default is 0.035
GAINS = {"mode": "hybrid", "k_p": 2.0, "k_ff": 1.0}
TAGS = {"trajectory": TRAJECTORY, "speed": SPEED, "controller": "jacobian_hybrid", "day": 0}


def _record_through_graph(tmp_path, ros_context, launch_node):
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import qos_profile_sensor_data
    from std_srvs.srv import SetBool

    from tdcr_msgs.msg import MotorCommand, MotorState, ReferenceWindow

    MESSAGE_CLASSES = {"motor_state": MotorState, "tip_pose": PoseStamped, "motor_command": MotorCommand,
                       "reference": ReferenceWindow}
    assert set(MESSAGE_CLASSES) == set(bags.REQUIRED_TOPICS)

    tags_file = tmp_path / "tags.yaml"
    tags_file.write_text(yaml.safe_dump(TAGS))
    overrides = {
        "driver_sim": {"autostart": True, "seed": 0, "day": 0, "payload": 0.0},
        "reference": {"trajectory": TRAJECTORY, "speed": SPEED, "start_on": "controller",
                      "approach_from_tip": False},
        # Wide decision and pose timeouts: this test compares formats and paths, and on a loaded
        # machine the defaults (tuned for a robot PC) would drop ticks that the in-process run keeps.
        "mocap_bridge": {"decision_timeout": LOADED_TIMEOUT},
        "jacobian_controller": {**GAINS, "pose_timeout": LOADED_TIMEOUT + 0.05},
        "recorder": {"output_dir": str(tmp_path), "bag_name": "graph", "tags": str(tags_file)},
    }
    nodes = launch_graph(launch_node, "record_sim", overrides, skip=("visualizer",))
    recorder = nodes["recorder"]
    node = rclpy.create_node("record_tester", context=ros_context)
    client = node.create_client(SetBool, f"{NAMESPACE}/jacobian_controller/{ENABLE_SERVICE}")
    subscribed = lambda: all(f"subscribed to {NAMESPACE}/{k}" in recorder.output()  # noqa: E731
                             for k in bags.REQUIRED_TOPICS)
    # Ready: the recorder subscribes to every topic and every topic has been flowing for a while
    # (some idle ticks before the start, whatever the machine's load).
    received = {key: 0 for key in MESSAGE_CLASSES}
    for key, message_class in MESSAGE_CLASSES.items():
        node.create_subscription(message_class, bags.topic_name(key),
                                 lambda _, key=key: received.__setitem__(key, received[key] + 1),
                                 qos_profile_sensor_data)  # best effort: matches every publisher
    flowing = lambda: min(received.values()) >= IDLE_TICKS  # noqa: E731
    ready = spin_until(ros_context, node, lambda: client.service_is_ready() and subscribed() and flowing(),
                       timeout=90.0)
    logs = "\n".join(f"--- {key}\n{n.output()[-2000:]}" for key, n in nodes.items())
    assert ready, f"graph did not come up ({received} messages seen):\n{logs}"
    future = client.call_async(SetBool.Request(data=True))
    spin_until(ros_context, node, future.done, timeout=10.0)
    assert future.done() and future.result().success, "controller refused to enable"
    spin_until(ros_context, node, lambda: False, timeout=RECORD)
    code = recorder.stop()
    assert code == 0, recorder.log_path.read_text()
    node.destroy_node()
    return tmp_path / "graph"


def _record_in_process(tmp_path):
    from tdcr_controller.jacobian import JacobianController
    from tdcr_core.recorder import Recorder, TickSink
    from tdcr_core.trajectories import make_trajectory
    from tdcr_training.rollout import run_episode

    with Recorder(tmp_path / "in_process", tags=TAGS) as recorder:
        run_episode(JacobianController(**GAINS), make_trajectory(TRAJECTORY, speed=SPEED), duration=RECORD,
                    seed=0, day=0, sink=TickSink(recorder, 1_767_254_400_000_000_000))
    return tmp_path / "in_process"


def _per_tick_counts(recording):
    ticks = recording.streams["motor_state"].stamps
    counts = {}
    for key in ("tip_pose", "reference", "motor_command"):
        stamps = recording.streams[key].stamps
        counts[key] = np.array([np.count_nonzero(stamps == t) for t in ticks])
    return counts


def test_graph_and_in_process_recordings_agree(tmp_path, ros_context, launch_node):
    graph_bag = _record_through_graph(tmp_path, ros_context, launch_node)
    local_bag = _record_in_process(tmp_path)
    graph = bags.read_bag(graph_bag, optional=("controller_status", "driver_status"))
    local = bags.read_bag(local_bag)

    # Format: topics, types, definitions and frames are the same; tags came through the parameter.
    assert graph.tags["trajectory"] == TRAJECTORY and graph.tags_source == "bag metadata"
    from rosbags.rosbag2 import Reader

    definitions = []
    for path in (graph_bag, local_bag):
        with Reader(path) as reader:
            definitions.append({c.topic: (c.msgtype, c.msgdef.data, c.digest) for c in reader.connections
                                if c.topic in {bags.topic_name(k) for k in bags.REQUIRED_TOPICS}})
    assert definitions[0] == definitions[1]
    for key in bags.REQUIRED_TOPICS:
        if key != "motor_command":  # its frame_id is the sender's claim (tdcr_core.topics)
            assert graph.streams[key].frame_ids == local.streams[key].frame_ids, key
        offered = {(q.reliability, q.durability) for q in graph.streams[key].offered_qos}
        assert offered == {(bags.DEFAULT_OFFERED_QOS.reliability, bags.DEFAULT_OFFERED_QOS.durability)}, key
    assert len(graph.streams["controller_status"]) > 0

    # One driver stamps the ticks: they strictly increase (a second graph on the same ROS domain
    # would interleave its ticks with these, and its nodes would answer these ticks too).
    ticks = graph.streams["motor_state"].stamps
    assert np.all(np.diff(ticks) > 0), \
        f"motor_state ticks not strictly increasing ({np.sum(np.diff(ticks) <= 0)} steps back): more than one driver?"
    # At most one message per topic per tick, and nearly always one; a tick has no tip pose where
    # the mocap had a gap (and, on a loaded machine, where the bridge decided a tick stale).
    for recording in (graph, local):
        counts = _per_tick_counts(recording)
        for key, count in counts.items():
            assert count.max() == 1, f"{recording.path.name}: {np.sum(count > 1)} ticks with several {key} messages"
        # From the first of SETTLED ticks in a row that every node answered (the recorder may start
        # before the other nodes publish, and their first answers may still come unevenly) to the
        # end, less a few ticks still in flight when the recording stopped.
        answered = (counts["reference"] == 1) & (counts["motor_command"] == 1) & (counts["tip_pose"] == 1)
        settled = np.convolve(answered, np.ones(SETTLED), "valid") == SETTLED
        assert settled.any(), f"{recording.path.name}: never {SETTLED} ticks in a row answered by every node"
        interior = slice(int(np.argmax(settled)), -5)
        # Not a latency test: on a 2-core machine a node that is not scheduled in time misses a
        # tick now and then (benchmarks/soak.py measures how often); a recorder that loses
        # messages would fall far below these bounds.
        shares = {key: float(np.mean(counts[key][interior] == 1)) for key in ("reference", "motor_command", "tip_pose")}
        print(f"\n{recording.path.name}: share of ticks with one message {shares}")
        assert shares["reference"] > 0.9 and shares["motor_command"] > 0.9 and shares["tip_pose"] > 0.75, shares
    assert np.all(np.diff(local.streams["motor_state"].stamps) == bags.TICK_NS)

    # Same path. The graph runs in real time: on a loaded machine its driver skips late ticks and
    # its controller holds on stale poses, so the two runs drift apart in time, not in space:
    # every tip position of the graph after the trajectory's start must lie on the in-process path.
    graph_tip = _tip_after_start(graph)
    local_tip = _tip_after_start(local)
    travelled = np.linalg.norm(graph_tip[-1] - graph_tip[0])
    assert travelled > 0.02, f"the graph's tip moved {travelled * 1e3:.1f} mm only"
    distance = np.min(np.linalg.norm(graph_tip[:, None, :] - local_tip[None, :, :], axis=2), axis=1)
    print(f"graph tip off the in-process path: mean {distance.mean() * 1e3:.2f} mm, max {distance.max() * 1e3:.2f} mm "
          f"({len(graph_tip)} ticks, {travelled * 1e3:.0f} mm travelled)")
    assert distance.mean() < 2e-3 and distance.max() < 6e-3, \
        f"tip paths differ: mean {distance.mean() * 1e3:.2f} mm, max {distance.max() * 1e3:.2f} mm"


def _tip_after_start(recording):
    """Tip positions from the tick the trajectory starts: the first reference window that is not
    a constant hold (before a controller is enabled the reference node holds one pose)."""
    reference = recording.streams["reference"]
    poses = reference.fields["poses"]
    moving = np.linalg.norm(poses[:, -1, :3] - poses[:, 0, :3], axis=1) > 1e-5
    assert moving.any(), "the trajectory never started"
    start = reference.stamps[np.argmax(moving)]
    tip = recording.streams["tip_pose"]
    return tip.fields["position"][tip.stamps >= start]
