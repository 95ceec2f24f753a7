"""Bags: round trip, tags, what ROS 2 Jazzy needs to read them, and clear errors for bad bags."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.rosbag2 import Reader, Writer

from tdcr_core import bags
from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import (
    LENGTHS,
    TIP_POSE,
    TIP_POSITION,
    TIP_ROTVEC,
    VELOCITIES,
    quat_to_rotvec,
    rotvec_to_quat,
)
from tdcr_core.recorder import Recorder
from tdcr_training import dataset

START = 1_767_254_400_000_000_000  # 2026-01-01 08:00 UTC [ns]
TAGS = {"trajectory": "circle", "family": "circle", "speed": 1.7, "controller": "jacobian_hybrid",
        "gains": {"k_p": np.float64(2.5), "k_ff": 1.0}, "noise": {"kind": "control", "frequency": "5Hz"},
        "payload": 0.0, "day": np.int64(3), "seed": 11, "split": None}


def sample_ticks(steps, seed=0):
    """Per tick: observation (24,), command (9,) within the constraint (the dataset's plausibility
    checks refuse any other), reference window (50, 6)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(steps):
        o = rng.normal(0.0, 0.01, 24)
        o[20] += 0.76
        o[TIP_ROTVEC] = rng.normal(0.0, 0.2, 3)
        window = np.tile(o[TIP_POSE], (50, 1)) + rng.normal(0.0, 1e-3, (50, 6))
        out.append((START + k * bags.TICK_NS, o, apply_constraint(rng.normal(0.0, 0.005, 9)), window))
    return out


def write_bag(path, ticks, storage="mcap", tags=TAGS, skip=()):
    with Recorder(path, storage=storage, tags=tags) as recorder:
        for stamp, o, u, window in ticks:
            recorder.motor_state(stamp, o[LENGTHS], o[VELOCITIES])
            recorder.tip_pose(stamp, o[TIP_POSITION], rotvec_to_quat(o[TIP_ROTVEC]))
            if "reference" not in skip:
                recorder.reference(stamp, window)
            recorder.motor_command(stamp, u)
    return path


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_keeps_values_stamps_and_tags(tmp_path, storage):
    ticks = sample_ticks(30)
    path = write_bag(tmp_path / "ep", ticks, storage)
    rec = bags.read_bag(path)
    assert rec.storage == storage
    assert rec.tags_source == "bag metadata"
    assert rec.tags["gains"] == {"k_p": 2.5, "k_ff": 1.0} and rec.tags["day"] == 3
    assert rec.tags["noise"] == {"kind": "control", "frequency": "5Hz"}
    stamps = np.array([t[0] for t in ticks])
    for key in bags.REQUIRED_TOPICS:
        assert np.array_equal(rec.streams[key].stamps, stamps), key
        assert np.array_equal(rec.streams[key].log_times, stamps), key
    obs = np.array([t[1] for t in ticks])
    state, tip = rec.streams["motor_state"].fields, rec.streams["tip_pose"].fields
    assert np.array_equal(state["position"], obs[:, LENGTHS]) and np.array_equal(state["velocity"], obs[:, VELOCITIES])
    assert np.array_equal(tip["position"], obs[:, TIP_POSITION])
    assert np.allclose(quat_to_rotvec(tip["quaternion"]), obs[:, TIP_ROTVEC], atol=1e-12)
    assert np.array_equal(rec.streams["motor_command"].fields["velocity"], np.array([t[2] for t in ticks]))
    poses = rec.streams["reference"].fields["poses"]
    assert poses.shape == (30, 50, 7)
    assert np.allclose(quat_to_rotvec(poses[3, :, 3:]), ticks[3][3][:, 3:], atol=1e-12)
    assert np.array_equal(poses[3, :, :3], ticks[3][3][:, :3])
    assert rec.streams["tip_pose"].frame_ids == ("tdcr_base",)


def test_metadata_is_what_ros2_jazzy_reads(tmp_path):
    """Format version 9, Jazzy QoS lists, definitions and the hashes rosidl gives tdcr_msgs."""
    path = write_bag(tmp_path / "ep", sample_ticks(3))
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert json.loads(info["custom_data"][bags.TAGS_KEY])["trajectory"] == "circle"
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(topics) == {f"/tdcr/{k}" for k in bags.REQUIRED_TOPICS}
    qos = topics["/tdcr/motor_state"]["topic_metadata"]["offered_qos_profiles"]
    assert qos[0]["reliability"] == "reliable" and qos[0]["durability"] == "volatile"
    with Reader(path) as reader:
        for connection in reader.connections:
            assert "MSG: std_msgs/Header" in connection.msgdef.data, connection.topic
    installed = Path(__file__).resolve().parents[2] / "install" / "tdcr_msgs" / "share" / "tdcr_msgs" / "msg"
    if not installed.is_dir():
        pytest.skip("tdcr_msgs is not built: no rosidl type hashes to compare with")
    for spec in bags.TOPICS.values():
        if spec.msgtype.startswith("tdcr_msgs/"):
            generated = json.loads((installed / f"{spec.msgtype.rsplit('/', 1)[1]}.json").read_text())
            assert bags.typestore().hash_rihs01(spec.msgtype) == generated["type_hashes"][0]["hash_string"]


@settings(max_examples=40, deadline=None)
@given(frame_id=st.text(st.characters(codec="ascii", min_codepoint=33, max_codepoint=126), max_size=12),
       count=st.integers(0, 5), stamp=st.integers(0, 2**31 * 10**9 - 1), dt=st.floats(1e-4, 1.0))
def test_reference_codec_matches_rosbags(frame_id, count, stamp, dt):
    store = bags.typestore()
    types = store.types
    poses = np.random.default_rng(count).normal(size=(count, 7))
    msg = types["tdcr_msgs/msg/ReferenceWindow"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame_id),
        dt=dt, poses=[types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=pose[0], y=pose[1], z=pose[2]),
            orientation=types["geometry_msgs/msg/Quaternion"](x=pose[3], y=pose[4], z=pose[5], w=pose[6]))
            for pose in poses])
    expected = bytes(store.serialize_cdr(msg, "tdcr_msgs/msg/ReferenceWindow"))
    assert bags.encode_reference(stamp, poses, dt, frame_id) == expected
    got_stamp, got_frame, got_dt, got_poses = bags.decode_reference(expected)
    assert (got_stamp, got_frame, got_dt) == (stamp, frame_id, dt)
    assert np.array_equal(got_poses, poses.reshape(-1, 7))


def test_reference_window_round_trips_through_rotation_vectors():
    window = np.zeros((50, 6))
    window[:, 3] = np.linspace(0.0, 1.0, 50)
    _, _, _, poses = bags.decode_reference(bags.reference_cdr(START, window))
    assert np.allclose(poses[:, 3:], rotvec_to_quat(window[:, 3:]))


def test_missing_topic_is_named(tmp_path):
    path = write_bag(tmp_path / "ep", sample_ticks(5), skip=("reference",))
    with pytest.raises(bags.MissingTopicError, match="/tdcr/reference"):
        bags.read_bag(path)
    assert set(bags.read_bag(path, topics=("motor_state", "tip_pose")).streams) == {"motor_state", "tip_pose"}


@pytest.mark.parametrize("storage,damage", [
    ("mcap", "truncate"), ("mcap", "garbage"), ("sqlite3", "truncate"), ("sqlite3", "garbage")])
def test_corrupt_or_truncated_bag_names_the_file(tmp_path, storage, damage):
    path = write_bag(tmp_path / "ep", sample_ticks(400), storage)
    data_file = next(file for file in path.iterdir() if file.suffix in (".mcap", ".db3"))
    raw = data_file.read_bytes()
    if damage == "truncate":
        data_file.write_bytes(raw[: len(raw) // 2])
    else:
        middle = len(raw) // 2
        data_file.write_bytes(raw[:16] + np.random.default_rng(0).bytes(len(raw) - 16)[:middle] + raw[16 + middle:])
    with pytest.raises(bags.BagError, match=data_file.name):
        bags.read_bag(path)


def test_unreadable_metadata_names_the_file(tmp_path):
    path = write_bag(tmp_path / "ep", sample_ticks(3))
    (path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    with pytest.raises(bags.BagError, match="metadata.yaml"):
        bags.read_bag(path)
    (path / "metadata.yaml").unlink()
    with pytest.raises(bags.BagError, match="reindex"):
        bags.read_bag(path)


def record_like_ros2_bag(path, ticks, latency_ns=3_000_000):
    """A bag as `ros2 bag record` writes it: rclpy's CDR bytes, reception log times, no tags."""
    from geometry_msgs.msg import Pose, PoseStamped
    from rclpy.serialization import serialize_message

    from tdcr_msgs.msg import MotorCommand, MotorState, ReferenceWindow

    def header(msg, stamp, frame=""):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
        msg.header.frame_id = frame
        return msg

    writer = Writer(path, version=9, storage_plugin=bags.STORAGES["mcap"])
    writer.open()
    connections = {key: writer.add_connection(bags.topic_name(key), bags.TOPICS[key].msgtype,
                                              typestore=bags.typestore(),
                                              offered_qos_profiles=[bags.DEFAULT_OFFERED_QOS])
                   for key in bags.REQUIRED_TOPICS}
    for stamp, o, u, window in ticks:
        state = header(MotorState(), stamp)
        state.position, state.velocity = o[LENGTHS].tolist(), o[VELOCITIES].tolist()
        tip = header(PoseStamped(), stamp, "tdcr_base")
        tip.pose.position.x, tip.pose.position.y, tip.pose.position.z = o[TIP_POSITION].tolist()
        q = rotvec_to_quat(o[TIP_ROTVEC])
        tip.pose.orientation.x, tip.pose.orientation.y, tip.pose.orientation.z, tip.pose.orientation.w = q.tolist()
        ref = header(ReferenceWindow(), stamp, "tdcr_base")
        ref.dt = 0.02
        for row in window:
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = row[:3].tolist()
            qx, qy, qz, qw = rotvec_to_quat(row[3:]).tolist()
            pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = qx, qy, qz, qw
            ref.poses.append(pose)
        command = header(MotorCommand(), stamp)
        command.velocity = u.tolist()
        for k, (key, msg) in enumerate((("motor_state", state), ("tip_pose", tip), ("reference", ref),
                                        ("motor_command", command))):
            writer.write(connections[key], stamp + latency_ns * (k + 1), serialize_message(msg))
    writer.close()
    # rosbag2 names the storage file <bag>_0.mcap and records its own distribution.
    meta_path = path / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    (path / f"{path.name}.mcap").rename(path / f"{path.name}_0.mcap")
    info["relative_file_paths"] = [f"{path.name}_0.mcap"]
    info["files"][0]["path"] = f"{path.name}_0.mcap"
    info["ros_distro"] = "jazzy"
    info["custom_data"] = None
    meta_path.write_text(yaml.safe_dump(meta))
    return path


@pytest.mark.ros
def test_bag_recorded_by_ros2_bag_record_is_accepted(tmp_path):
    ticks = sample_ticks(20)
    path = record_like_ros2_bag(tmp_path / "rosbag2_2026_01_01-08_00_00", ticks)
    rec = bags.read_bag(path)
    assert rec.tags_source == "defaults" and rec.tags == bags.DEFAULT_TAGS
    assert rec.ros_distro == "jazzy"
    assert np.array_equal(rec.streams["reference"].stamps, [t[0] for t in ticks])
    assert np.all(rec.streams["reference"].log_times > rec.streams["reference"].stamps)
    assert np.allclose(rec.streams["reference"].fields["poses"][5, :, :3], ticks[5][3][:, :3])
    assert np.array_equal(rec.streams["motor_command"].fields["velocity"][7], ticks[7][2])
    episodes, report = dataset.align(rec)
    assert [len(e) for e in episodes] == [20] and not report.problems()
    assert episodes[0].tags["tags_source"] == "defaults" and episodes[0].tags["day"] is None
    (path / bags.TAGS_FILE).write_text("trajectory: O\nday: 2\nnoise: {kind: none}\n")
    tags, source = bags.read_tags(path)
    assert source == bags.TAGS_FILE and tags["trajectory"] == "O" and tags["day"] == 2
    assert tags["controller"] == bags.DEFAULT_TAGS["controller"]


def test_sidecar_tags_override_stored_tags_key_by_key(tmp_path):
    path = write_bag(tmp_path / "ep", sample_ticks(2))
    (path / bags.TAGS_FILE).write_text("day: 4\n")
    tags, source = bags.read_tags(path)
    assert source == f"bag metadata + {bags.TAGS_FILE}"
    assert tags["day"] == 4 and tags["trajectory"] == "circle"
    (path / bags.TAGS_FILE).write_text("- not a mapping\n")
    with pytest.raises(bags.BagError, match=bags.TAGS_FILE):
        bags.read_tags(path)


def test_find_bags_lists_bag_directories_only(tmp_path):
    for name in ("a", "day1/b"):
        write_bag(tmp_path / name, sample_ticks(2))
    (tmp_path / "notes").mkdir()
    write_bag(tmp_path / ".partial" / "c", sample_ticks(2))
    shutil.copy(tmp_path / "a" / "metadata.yaml", tmp_path / "notes" / "copy.yaml")
    assert bags.find_bags(tmp_path) == [tmp_path / "a", tmp_path / "day1" / "b"]
