"""rosbag2 recordings of the TDCR topics, written and read with `rosbags` (no ROS install needed).

A recording is one rosbag2 directory (rosbag2 format version 9, as ROS 2 Jazzy writes it): mcap
by default, sqlite3 on request. Each connection stores its full message definition, its RIHS01
type hash (the same hash rosidl generates for tdcr_msgs) and the QoS profiles its publishers
offered, so `ros2 bag info` and `ros2 bag play` on a ROS 2 Jazzy install read the bag as if
`ros2 bag record` had written it. The typestore is pinned to ROS 2 Jazzy and extended with the
tdcr_msgs types parsed from their .msg files.

Tags describe an episode (trajectory, speed, controller and gains, noise, payload, day, seed,
split hint). They are stored in the bag's metadata.yaml under `custom_data[tdcr_tags]` (a JSON
string, because rosbag2 custom_data values are strings). Bags that `ros2 bag record` made have
no tags; for those, and to annotate or correct any bag without rewriting it, a `tags.yaml`
placed in the bag directory is read too: its keys override the stored ones. Keys set nowhere
take the values of DEFAULT_TAGS. `Recording.tags_source` says where the tags came from.

Stamps: a message's header stamp is its control tick (docs/architecture.md, "Tick and stamps").
The bag's log time is the time the recorder received the message; in-process recordings receive
each message at its tick, so there log time equals header stamp. The dataset aligns streams by header stamp only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tdcr_core.observation import BASE_FRAME, DT, rotvec_to_quat
from tdcr_core.topics import (
    CONTROLLER_STATUS,
    DRIVER_STATUS,
    MOTOR_COMMAND,
    MOTOR_STATE,
    NAMESPACE,
    REFERENCE,
    TIP_POSE,
)

BAG_VERSION = 9  # rosbag2 metadata version of ROS 2 Jazzy
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
TAGS_KEY = "tdcr_tags"
TAGS_FILE = "tags.yaml"
TICK_NS = round(DT * 1e9)  # control period in stamp units


@dataclass(frozen=True)
class TopicSpec:
    """A topic of the bag format: its key, its message type and whether the dataset needs it."""

    key: str  # topic name relative to the namespace
    msgtype: str
    required: bool  # needed to build dataset rows


TOPICS = {
    spec.key: spec
    for spec in (
        TopicSpec(MOTOR_STATE, "tdcr_msgs/msg/MotorState", True),
        TopicSpec(TIP_POSE, "geometry_msgs/msg/PoseStamped", True),
        TopicSpec(MOTOR_COMMAND, "tdcr_msgs/msg/MotorCommand", True),
        TopicSpec(REFERENCE, "tdcr_msgs/msg/ReferenceWindow", True),
        TopicSpec(CONTROLLER_STATUS, "tdcr_msgs/msg/ControllerStatus", False),
        TopicSpec(DRIVER_STATUS, "tdcr_msgs/msg/DriverStatus", False),
    )
}
REQUIRED_TOPICS = tuple(key for key, spec in TOPICS.items() if spec.required)

# Tags of a bag that carries none. "unknown" values are kept apart by the dataset's split rules.
DEFAULT_TAGS = {
    "trajectory": "unknown",
    "speed": None,
    "controller": "unknown",
    "gains": {},
    "noise": {"kind": "unknown"},
    "payload": None,
    "day": None,
    "seed": None,
    "split": None,
}

_INFINITE = QosTime(9223372036, 854775807)  # RMW_DURATION_INFINITE, as Jazzy records it
# What Fast DDS reports for a publisher with rclpy's default profile (reliable, volatile):
# discovery does not carry history and depth, so rosbag2 records them as unknown / 0.
DEFAULT_OFFERED_QOS = Qos(
    QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, QosDurability.VOLATILE,
    _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False,
)


class BagError(Exception):
    """A bag that cannot be read or written; the message names the file."""


class MissingTopicError(BagError):
    """A bag without a topic the caller needs; the message names the topic."""


def topic_name(key: str, namespace: str = NAMESPACE) -> str:
    """Fully qualified topic name of `key` (e.g. "motor_state") in `namespace`."""
    return f"{namespace.rstrip('/')}/{key}"


def message_definitions_dir() -> Path:
    """Directory with the tdcr_msgs .msg files: installed share directory, else the source tree."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            installed = Path(get_package_share_directory("tdcr_msgs")) / "msg"
            if installed.is_dir():
                return installed
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    source = Path(__file__).resolve().parents[2] / "tdcr_msgs" / "msg"
    if source.is_dir():
        return source
    raise FileNotFoundError("tdcr_msgs message definitions (.msg files) not found")


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy typestore with the tdcr_msgs types registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(message_definitions_dir().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"tdcr_msgs/msg/{path.stem}"))
    store.register(types)
    return store


def stamp_to_ns(stamp) -> int:
    """A header stamp (sec, nanosec) as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _header(stamp_ns, frame_id=""):
    types = typestore().types
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id)


def _pose(position, quat_xyzw):
    types = typestore().types
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quat_xyzw)
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))


def motor_state_cdr(stamp_ns: int, position: np.ndarray, velocity: np.ndarray) -> bytes:
    """Serialized MotorState of one tick: motor lengths l [m] and velocities v [m/s] (9 each)."""
    msg = typestore().types["tdcr_msgs/msg/MotorState"](
        header=_header(stamp_ns), position=_float9(position, "position"), velocity=_float9(velocity, "velocity"))
    return _serialize(msg)


def motor_command_cdr(stamp_ns: int, velocity: np.ndarray) -> bytes:
    """Serialized MotorCommand answering the tick `stamp_ns`: constrained u [m/s]."""
    msg = typestore().types["tdcr_msgs/msg/MotorCommand"](
        header=_header(stamp_ns), velocity=_float9(velocity, "velocity"))
    return _serialize(msg)


def tip_pose_cdr(stamp_ns: int, position: np.ndarray, quat_xyzw: np.ndarray, frame_id: str = BASE_FRAME) -> bytes:
    """Serialized PoseStamped of the tip at tick `stamp_ns` in `frame_id`: p (3,) [m], quaternion (4,) xyzw."""
    msg = typestore().types["geometry_msgs/msg/PoseStamped"](
        header=_header(stamp_ns, frame_id), pose=_pose(position, quat_xyzw))
    return _serialize(msg)


def _serialize(msg):
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


# ReferenceWindow carries N_F poses per tick and dominates the cost of writing and reading a
# bag; building and parsing N_F Pose objects takes ~100x longer than this direct layout. The
# layout is plain little-endian CDR (the encapsulation every ROS 2 Jazzy RMW uses), offsets
# relative to the byte after the 4-byte encapsulation header:
#   int32 sec, uint32 nanosec, uint32 len(frame_id) + 1, frame_id, NUL, pad to 8,
#   float64 dt, uint32 len(poses), pad to 8, len(poses) x 7 float64 (x y z qx qy qz qw).
# Other encodings are handed to rosbags.
_CDR_LE = b"\x00\x01\x00\x00"


def _align8(offset):
    return (offset + 7) & ~7


def reference_cdr(stamp_ns: int, window: np.ndarray, dt: float = DT, frame_id: str = BASE_FRAME) -> bytes:
    """Serialized ReferenceWindow published at tick `stamp_ns`; window (N, 6) rows [p (m), rotvec (rad)]."""
    window = np.asarray(window, float)
    if window.ndim != 2 or window.shape[1] != 6:
        raise ValueError(f"reference window must be (N, 6) rows of [p, rotvec], got shape {window.shape}")
    if not np.all(np.isfinite(window)):
        raise ValueError("reference window contains NaN or infinite values")
    poses = np.empty((len(window), 7))
    poses[:, :3] = window[:, :3]
    poses[:, 3:] = rotvec_to_quat(window[:, 3:]).reshape(-1, 4)
    return encode_reference(stamp_ns, poses, dt, frame_id)


def encode_reference(stamp_ns: int, poses: np.ndarray, dt: float, frame_id: str) -> bytes:
    """CDR bytes of a ReferenceWindow from poses (N, 7) = [x, y, z (m), qx, qy, qz, qw], dt [s]."""
    name = frame_id.encode() + b"\x00"
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    dt_at = _align8(12 + len(name))
    # An empty sequence has no elements to align, hence no padding after its length.
    poses_at = _align8(dt_at + 12) if len(poses) else dt_at + 12
    body = bytearray(poses_at + 56 * len(poses))
    body[0:12] = np.array([sec], "<i4").tobytes() + np.array([nanosec, len(name)], "<u4").tobytes()
    body[12:12 + len(name)] = name
    body[dt_at:dt_at + 8] = np.array([dt], "<f8").tobytes()
    body[dt_at + 8:dt_at + 12] = np.array([len(poses)], "<u4").tobytes()
    body[poses_at:] = np.ascontiguousarray(poses, "<f8").tobytes()
    return _CDR_LE + bytes(body)


def decode_reference(raw: bytes) -> tuple[int, str, float, np.ndarray]:
    """(stamp_ns, frame_id, dt [s], poses (N, 7) [x, y, z (m), qx, qy, qz, qw]) of a serialized ReferenceWindow."""
    raw = memoryview(raw)
    if bytes(raw[:2]) != _CDR_LE[:2]:
        try:
            msg = typestore().deserialize_cdr(raw, "tdcr_msgs/msg/ReferenceWindow")
        except Exception as error:  # any encoding rosbags cannot read is a bad message here
            raise ValueError(f"ReferenceWindow message unreadable: {error}") from None
        poses = np.array([(p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                           p.orientation.z, p.orientation.w) for p in msg.poses], float).reshape(-1, 7)
        return stamp_to_ns(msg.header.stamp), msg.header.frame_id, float(msg.dt), poses
    body = raw[4:]
    sec = int(np.frombuffer(body, "<i4", 1, 0)[0])
    nanosec, name_len = (int(v) for v in np.frombuffer(body, "<u4", 2, 4))
    frame_id = bytes(body[12:12 + name_len - 1]).decode()
    dt_at = _align8(12 + name_len)
    dt = float(np.frombuffer(body, "<f8", 1, dt_at)[0])
    count = int(np.frombuffer(body, "<u4", 1, dt_at + 8)[0])
    poses_at = _align8(dt_at + 12) if count else dt_at + 12
    if len(body) < poses_at + 56 * count:
        raise ValueError(f"ReferenceWindow message too short for {count} poses")
    poses = np.frombuffer(body, "<f8", 7 * count, poses_at).reshape(count, 7)
    return sec * 1_000_000_000 + nanosec, frame_id, dt, poses


def _float9(values, name):
    array = np.asarray(values, dtype=np.float64).reshape(-1)
    if array.shape != (9,):
        raise ValueError(f"{name} must have 9 elements, got {array.size}")
    return array


class FinishOnExit:
    """A context manager for writers: close() after a clean block, abort() after an exception."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


class BagWriter(FinishOnExit):
    """Write one recording: add_topic() (with the offered QoS), then write() serialized CDR
    bytes (as a raw rclpy subscription delivers them, or as the *_cdr builders above make them)."""

    def __init__(self, path, storage="mcap", tags=None, compress=False):
        if storage not in STORAGES:
            raise ValueError(f"unknown storage {storage!r}; expected one of {sorted(STORAGES)}")
        self.path = Path(path)
        self.storage = storage
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        if compress:
            # mcap: zstd chunks (rosbag2's mcap plugin reads them); sqlite3: per-message zstd.
            mode = CompressionMode.STORAGE if storage == "mcap" else CompressionMode.MESSAGE
            self._writer.set_compression(mode, CompressionFormat.ZSTD)
        if tags:
            self.set_tags(tags)
        try:
            self._writer.open()
        except Exception as exc:
            raise BagError(f"{self.path}: cannot create bag: {exc}") from exc
        self._connections = {}
        self.counts = {}

    def set_tags(self, tags: dict) -> None:
        """Store the episode's tags in the bag metadata (possible until close())."""
        self._writer.set_custom_data(TAGS_KEY, json.dumps(_plain(tags), sort_keys=True))

    def add_topic(self, topic: str, msgtype: str, offered_qos: tuple[Qos, ...] = (DEFAULT_OFFERED_QOS,)):
        """Add a connection for `topic` with the QoS its publishers offered; returns it. BagError if added twice."""
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic} added twice")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(), offered_qos_profiles=list(offered_qos))
        self.counts[topic] = 0
        return self._connections[topic]

    def has_topic(self, topic: str) -> bool:
        """Whether `topic` was added."""
        return topic in self._connections

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Write serialized CDR bytes on a topic added before."""
        try:
            connection = self._connections[topic]
        except KeyError:
            raise BagError(f"{self.path}: topic {topic} was not added") from None
        self._writer.write(connection, int(log_time_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the bag: write its metadata.yaml and close the storage files."""
        self._writer.close()

    def abort(self) -> None:
        """Stop without finishing the files (after an error)."""
        self._writer.abort()


def _plain(value):
    """Tags as JSON-compatible values (numpy scalars and arrays, tuples, paths included)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def is_bag(path: str | Path) -> bool:
    """Whether `path` is a bag directory (holds a metadata.yaml)."""
    return (Path(path) / "metadata.yaml").is_file()


def find_bags(root: str | Path) -> list[Path]:
    """All bag directories (holding a metadata.yaml) at or below `root`, sorted; hidden
    directories (such as a campaign's bags in progress) are skipped."""
    root = Path(root)
    if is_bag(root):
        return [root]
    found = (p.parent for p in root.rglob("metadata.yaml"))
    return sorted(p for p in found if not any(part.startswith(".") for part in p.relative_to(root).parts))


def bag_files(path: str | Path) -> list[Path]:
    """Files that make up a bag: metadata.yaml, its storage files and a tags.yaml if present."""
    path = Path(path)
    meta = _load_metadata(path)
    names = ["metadata.yaml", *(Path(p).name for p in meta.get("relative_file_paths") or [])]
    if (path / TAGS_FILE).is_file():
        names.append(TAGS_FILE)
    return [path / name for name in names]


def _load_metadata(path):
    meta_path = Path(path) / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta_path.read_text())
        return doc["rosbag2_bagfile_information"]
    except FileNotFoundError:
        raise BagError(
            f"{meta_path}: missing; not a rosbag2 directory, or the recording was not closed "
            "cleanly (`ros2 bag reindex` can rebuild it)") from None
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{meta_path}: unreadable bag metadata: {exc}") from exc


def read_tags(path: str | Path) -> tuple[dict, str]:
    """(tags, source) of a bag: DEFAULT_TAGS <- metadata custom_data <- tags.yaml, key by key."""
    path = Path(path)
    tags = dict(DEFAULT_TAGS)
    sources = []
    custom = _load_metadata(path).get("custom_data") or {}
    if TAGS_KEY in custom:
        try:
            tags.update(json.loads(custom[TAGS_KEY]))
        except (json.JSONDecodeError, TypeError) as exc:
            raise BagError(f"{path / 'metadata.yaml'}: custom_data {TAGS_KEY} is not valid JSON: {exc}") from exc
        sources.append("bag metadata")
    sidecar = path / TAGS_FILE
    if sidecar.is_file():
        try:
            extra = yaml.safe_load(sidecar.read_text()) or {}
        except yaml.YAMLError as exc:
            raise BagError(f"{sidecar}: invalid YAML: {exc}") from exc
        if not isinstance(extra, dict):
            raise BagError(f"{sidecar}: expected a mapping of tag names to values")
        tags.update(extra)
        sources.append(TAGS_FILE)
    return tags, " + ".join(sources) if sources else "defaults"


@dataclass
class Stream:
    """One topic of a recording as arrays, in bag order."""

    topic: str
    msgtype: str
    stamps: np.ndarray  # header stamps [ns], int64
    log_times: np.ndarray  # bag log times [ns], int64
    fields: dict = field(default_factory=dict)  # field name -> array with one row per message
    frame_ids: tuple = ()  # distinct header frame ids
    offered_qos: tuple = ()

    def __len__(self):
        return len(self.stamps)


@dataclass
class Recording:
    """A bag read into arrays: its tags, where they came from and one Stream per topic key."""

    path: Path
    storage: str
    tags: dict
    tags_source: str
    streams: dict  # topic key -> Stream
    ros_distro: str = ""


def _decoder(msgtype):
    """(field names, decode(raw) -> (stamp_ns, frame_id, field values)) for a message type."""
    if msgtype == "tdcr_msgs/msg/ReferenceWindow":
        def reference(raw):
            stamp, frame_id, dt, poses = decode_reference(raw)
            return stamp, frame_id, (dt, poses)
        return ("dt", "poses"), reference
    fields = {
        "tdcr_msgs/msg/MotorState": (("position", "velocity"), lambda m: (m.position, m.velocity)),
        "tdcr_msgs/msg/MotorCommand": (("velocity",), lambda m: (m.velocity,)),
        "geometry_msgs/msg/PoseStamped": (("position", "quaternion"), lambda m: (
            (m.pose.position.x, m.pose.position.y, m.pose.position.z),
            (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w))),
        "tdcr_msgs/msg/ControllerStatus": (("state", "active"), lambda m: (m.state, m.active)),
        "tdcr_msgs/msg/DriverStatus": (("enabled", "stopped"), lambda m: (m.enabled, m.stopped)),
    }
    names, values = fields[msgtype]
    deserialize = typestore().deserialize_cdr

    def decode(raw):
        msg = deserialize(raw, msgtype)
        return stamp_to_ns(msg.header.stamp), msg.header.frame_id, values(msg)
    return names, decode


def read_bag(path: str | Path, topics: tuple[str, ...] = REQUIRED_TOPICS, namespace: str = NAMESPACE,
             optional: tuple[str, ...] = ()) -> Recording:
    """Read the streams `topics` (required) and `optional` (if present) of a bag into arrays.

    Raises BagError naming the file for unreadable, corrupt or truncated bags, and
    MissingTopicError naming the topic when a required topic is absent or has another type.
    """
    path = Path(path)
    meta = _load_metadata(path)
    tags, tags_source = read_tags(path)
    storage_files = [path / Path(p).name for p in meta.get("relative_file_paths") or []]
    where = ", ".join(str(p) for p in storage_files) or str(path)
    wanted = {key: topic_name(key, namespace) for key in (*topics, *optional)}
    streams = {}
    try:
        with Reader(path) as reader:
            available = {c.topic: c for c in reader.connections}
            for key in topics:
                _check_topic(path, key, wanted[key], available)
            selected = {}
            for key, name in wanted.items():
                if name in available and available[name].msgtype == TOPICS[key].msgtype:
                    selected[name] = key
            connections = [c for c in reader.connections if c.topic in selected]
            buffers = {key: ([], [], [], set()) for key in selected.values()}
            decoders = {key: _decoder(TOPICS[key].msgtype)[1] for key in buffers}
            for connection, log_time, raw in reader.messages(connections=connections):
                key = selected[connection.topic]
                stamp, frame_id, values = decoders[key](raw)
                stamps, logs, rows, frames = buffers[key]
                stamps.append(stamp)
                logs.append(log_time)
                rows.append(values)
                frames.add(frame_id)
            counts = {c.topic: c.msgcount for c in reader.connections}
            qos = {c.topic: tuple(c.ext.offered_qos_profiles) for c in reader.connections}
            distro = reader.ros_distro or ""
    except BagError:
        raise
    except Exception as exc:  # rosbags and the storage libraries raise many kinds (MemoryError for absurd sizes)
        raise BagError(f"{where}: corrupt or truncated bag ({type(exc).__name__}: {exc})") from exc
    for key, (stamps, logs, rows, frames) in buffers.items():
        name = wanted[key]
        if counts.get(name, len(stamps)) != len(stamps):
            raise BagError(
                f"{where}: truncated bag: metadata lists {counts[name]} messages on {name}, "
                f"the storage holds {len(stamps)}")
        names, _ = _decoder(TOPICS[key].msgtype)
        columns = list(zip(*rows)) if rows else [()] * len(names)
        fields = {}
        for field_name, column in zip(names, columns):
            try:
                fields[field_name] = np.asarray(column, dtype=np.float64)
            except ValueError:
                raise BagError(f"{where}: {name}: field {field_name} changes size between messages") from None
        streams[key] = Stream(
            topic=name, msgtype=TOPICS[key].msgtype, stamps=np.asarray(stamps, np.int64),
            log_times=np.asarray(logs, np.int64), fields=fields, frame_ids=tuple(sorted(frames)),
            offered_qos=qos.get(name, ()))
    return Recording(path=path, storage=meta.get("storage_identifier", ""), tags=tags,
                     tags_source=tags_source, streams=streams, ros_distro=distro)


def _check_topic(path, key, name, available):
    if name not in available:
        have = ", ".join(sorted(available)) or "none"
        raise MissingTopicError(f"{path}: topic {name} missing (topics in the bag: {have})")
    if available[name].msgtype != TOPICS[key].msgtype:
        raise MissingTopicError(
            f"{path}: topic {name} has type {available[name].msgtype}, expected {TOPICS[key].msgtype}")
