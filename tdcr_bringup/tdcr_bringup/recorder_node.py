"""Recorder node: writes the TDCR topics of its namespace into one rosbag2 bag (ros2 run tdcr_bringup recorder).

What `ros2 bag record` would write for these topics, plus the episode's tags in the bag
metadata. Each topic is subscribed once a publisher appears, with a QoS that matches all of
its publishers (reliable only if every publisher is reliable, as rosbag2 adapts it), and the
publishers' offered QoS profiles are stored with the connection so `ros2 bag play` offers the
same. Messages are written as received (raw CDR), stamped with their reception time.
Publishers of another type, or of the same type built from other definitions (another type
hash), are not recorded: the error log names them.

Parameters:
  output_dir (string, "bags"): directory the bag is created in
  bag_name (string, ""): name of the bag directory; empty: tdcr_<local date>_<time>
  storage (string, "mcap"): mcap or sqlite3
  compress (bool, true): zstd chunk compression (mcap) or per-message compression (sqlite3)
  tags (string, ""): the episode's tags, as YAML text or the path of a YAML file
  topics (string[]): topic names relative to the node's namespace (default: all topics of docs/architecture.md)
  min_free_space (int, 64 MiB): bytes that must stay free on the output's file system: below it
    the node refuses to start, and a recording stops (bag closed, exit status 1) so the bag can
    still be finished; 0 turns the check off
SIGINT and SIGTERM close the bag cleanly. A failed write stops the recording with exit status 1;
so does a bag that cannot be finished.
"""

import importlib
import sys
import time
from pathlib import Path

import rclpy
import yaml
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from tdcr_bringup.node_schemas import RECORDER
from tdcr_core import bags
from tdcr_core.node_main import START_ERRORS, run_node, take_waiting_messages
from tdcr_core.parameters import load
from tdcr_core.recorder import Recorder, free_space

DISCOVERY_PERIOD = 0.2  # [s] how often topics without a subscription look for publishers
DISK_CHECK_PERIOD = 1.0  # [s] how often the free space is checked
QUEUE_DEPTH = 100  # deep enough to ride out a slow disk write at 50 Hz
UNKNOWN_HASH = "RIHS01_" + "0" * 64


class RecordingStopped(Exception):
    """The recording cannot go on (disk almost full, a failed write) or its bag cannot be finished;
    the message says why."""


def parse_tags(text):
    """Tags from YAML text or from the YAML file it names; {} when empty."""
    text = (text or "").strip()
    if not text:
        return {}
    candidate = Path(text).expanduser()
    if "\n" not in text and candidate.suffix in (".yaml", ".yml") or candidate.is_file():
        try:
            text = candidate.read_text()
        except OSError as error:
            raise ValueError(f"tags file {candidate}: {error}") from None
    try:
        tags = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ValueError(f"tags are not valid YAML: {error}") from None
    if not isinstance(tags, dict):
        raise ValueError(f"tags must be a YAML mapping, got {type(tags).__name__}")
    return tags


def _message_class(msgtype):
    package, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def _bag_qos(profile):
    """rclpy QoSProfile (as discovery reports it) -> rosbags Qos."""
    def duration(d):
        sec, nsec = divmod(int(d.nanoseconds), 1_000_000_000)
        return QosTime(sec, nsec)
    return Qos(
        QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)), duration(profile.deadline), duration(profile.lifespan),
        QosLiveliness(int(profile.liveliness)), duration(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def request_qos(offers):
    """The subscription QoS that connects to every offer (rosbag2's adaptation rule)."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offers)
    latched = all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=QUEUE_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """Records the TDCR topics of its namespace into one bag (module docstring)."""

    def __init__(self):
        super().__init__("recorder")
        values = load(self, RECORDER)
        topics = values["topics"]
        tags = parse_tags(values["tags"])
        name = values["bag_name"] or time.strftime("tdcr_%Y%m%d_%H%M%S")
        path = Path(values["output_dir"]).expanduser() / name
        self._min_free_space = values["min_free_space"]
        low = self._low_disk(path.parent)
        if low:
            raise bags.BagError(f"{low}: not recording")
        # Resolved names (namespace and remappings applied) are the names the bag records.
        self._pending = {key: self.resolve_topic_name(key) for key in topics}
        self.recorder = Recorder(path, storage=values["storage"], tags=tags, compress=values["compress"],
                                 topic_names=self._pending)
        self._raw_subscriptions = []
        self._warned = set()
        self.get_logger().info(f"recording {', '.join(self._pending.values())} into {path}")
        self._discover()
        self._timer = self.create_timer(DISCOVERY_PERIOD, self._discover)
        self._disk_timer = self.create_timer(DISK_CHECK_PERIOD, self._check_disk)

    def _low_disk(self, directory):
        """A message when less than min_free_space is free where `directory` is, else None."""
        if self._min_free_space <= 0:
            return None
        free = free_space(directory)
        if free >= self._min_free_space:
            return None
        return (f"only {free / 2**20:.1f} MiB free on the file system of {directory} "
                f"(min_free_space {self._min_free_space / 2**20:.1f} MiB)")

    def _check_disk(self):
        low = self._low_disk(self.recorder.path)
        if low:
            raise RecordingStopped(f"disk almost full: {low}; recording stopped, closing the bag with what was written")

    def _discover(self):
        for key, name in list(self._pending.items()):
            msgtype = bags.TOPICS[key].msgtype
            expected = bags.typestore().hash_rihs01(msgtype)
            publishers = self.get_publishers_info_by_topic(name)
            # A publisher built from other definitions than ours would be stored under a wrong
            # definition; publishers that report no hash (all zeros) are taken on trust.
            matching = [p for p in publishers if p.topic_type == msgtype
                        and str(p.topic_type_hash) in (expected, UNKNOWN_HASH)]
            if len(matching) != len(publishers) and name not in self._warned:
                self._warned.add(name)
                others = sorted({f"{p.topic_type} ({p.topic_type_hash})" for p in publishers} -
                                {f"{p.topic_type} ({p.topic_type_hash})" for p in matching})
                self.get_logger().error(f"{name}: publishers of {others} ignored, expected {msgtype} ({expected})")
            if not matching:
                continue
            offers = [p.qos_profile for p in matching]
            self.recorder.add_topic(key, offered_qos=[_bag_qos(q) for q in offers])
            subscription = self.create_subscription(
                _message_class(msgtype), name, lambda data, k=key: self._on_message(k, data),
                request_qos(offers), raw=True)
            take_waiting_messages(subscription)  # as run_node does for the subscriptions a node starts with
            self._raw_subscriptions.append(subscription)
            del self._pending[key]
            self.get_logger().info(f"subscribed to {name} ({len(matching)} publisher(s))")

    def _on_message(self, key, data):
        try:
            self.recorder.write_serialized(key, self.get_clock().now().nanoseconds, data)
        except Exception as error:  # OSError from mcap, sqlite3.Error from sqlite3: either way the recording ends
            raise RecordingStopped(f"writing {self.recorder.path} failed ({error}); recording stopped") from error

    def close(self):
        """Finish the bag; RecordingStopped when it cannot be finished (it is then incomplete)."""
        try:
            counts = self.recorder.close()
        except Exception as error:  # the storage's own error types (OSError, sqlite3.Error)
            raise RecordingStopped(
                f"bag {self.recorder.path} could not be finished ({error}): it is incomplete and may not read "
                "back (keep min_free_space above the storage's open chunk)") from error
        summary = ", ".join(f"{k}: {n}" for k, n in counts.items()) or "no messages"
        # After an external shutdown the context is gone, and the node logger's rosout publisher with it.
        logger = self.get_logger() if self.context.ok() else rclpy.logging.get_logger("recorder_shutdown")
        logger.info(f"bag {self.recorder.path} closed ({summary})")


def main(args=None):
    """Record until SIGINT or SIGTERM, then close the bag; returns the exit status (1: the bag was
    not started, the recording stopped early, or the bag could not be finished)."""
    return run_node("recorder", RecorderNode, args, final_action=RecorderNode.close,
                    start_errors=(*START_ERRORS, bags.BagError), stop_errors=(RecordingStopped,))


if __name__ == "__main__":
    sys.exit(main())
