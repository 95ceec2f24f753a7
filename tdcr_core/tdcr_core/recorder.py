"""The recorder core (no ROS): one bag per recording, fed message by message or tick by tick.

The recorder node feeds it the serialized messages its raw subscriptions receive (log time =
reception time, as `ros2 bag record`); in-process runs feed it arrays per tick (log time = the
tick's stamp). Both produce the same bag: the topics of docs/architecture.md under one namespace, the same
types and definitions, header stamps = the tick's stamp, tip pose and reference in tdcr_base.

    with Recorder("bags/ep_0001", tags={...}) as recorder:
        run_episode(controller, trajectory, sink=TickSink(recorder, start_ns))   # tdcr_training.rollout
    # or by hand, per tick k: recorder.tick(start_ns + k * bags.TICK_NS, l, v, tip_pose, window, u)
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from tdcr_core import bags, quaternions
from tdcr_core.observation import BASE_FRAME, DT
from tdcr_core.topics import NAMESPACE


class Recorder(bags.FinishOnExit):
    """Writes one bag. Topic keys are the names of docs/architecture.md; in the bag they live under `namespace`
    unless `topic_names` maps a key to another name (a remapped topic)."""

    def __init__(self, path, storage="mcap", tags=None, namespace=NAMESPACE, compress=True,
                 topic_names=None):
        self.path = Path(path)
        self._names = {key: bags.topic_name(key, namespace) for key in bags.TOPICS}
        self._names.update(topic_names or {})
        self._writer = bags.BagWriter(self.path, storage=storage, tags=tags, compress=compress)
        self._closed = False

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic key."""
        return {key: self._writer.counts[name] for key, name in self._names.items() if name in self._writer.counts}

    def add_topic(self, key: str, offered_qos: tuple = (bags.DEFAULT_OFFERED_QOS,)) -> None:
        """Declare a topic with the QoS its publishers offered (the node knows them from discovery)."""
        if key not in bags.TOPICS:
            raise ValueError(f"unknown topic {key!r}; known: {', '.join(bags.TOPICS)}")
        self._writer.add_topic(self._names[key], bags.TOPICS[key].msgtype, offered_qos)

    def write_serialized(self, key: str, log_time_ns: int, data: bytes) -> None:
        """One serialized (CDR) message on topic `key`, received at `log_time_ns`."""
        topic = self._names[key]
        if not self._writer.has_topic(topic):
            self.add_topic(key)
        self._writer.write(topic, log_time_ns, data)

    # Messages from arrays, logged at their stamp (an in-process run receives them at the tick).
    def motor_state(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray) -> None:
        """motor_state of the tick `stamp_ns`: l (9,) [m], v (9,) [m/s]."""
        self.write_serialized("motor_state", stamp_ns, bags.motor_state_cdr(stamp_ns, position, velocity))

    def tip_pose(self, stamp_ns: int, position: np.ndarray, quat_xyzw: np.ndarray) -> None:
        """tip_pose of the tick `stamp_ns` in tdcr_base: p (3,) [m], quaternion (4,) xyzw."""
        self.write_serialized("tip_pose", stamp_ns, bags.tip_pose_cdr(stamp_ns, position, quat_xyzw, BASE_FRAME))

    def motor_command(self, stamp_ns: int, velocity: np.ndarray) -> None:
        """motor_command answering the tick `stamp_ns`: u (9,) [m/s]."""
        self.write_serialized("motor_command", stamp_ns, bags.motor_command_cdr(stamp_ns, velocity))

    def reference(self, stamp_ns: int, window: np.ndarray, dt: float = DT) -> None:
        """window (N, 6): the next N desired tip poses [p (m), rotvec (rad)] after this tick."""
        self.write_serialized("reference", stamp_ns, bags.reference_cdr(stamp_ns, window, dt, BASE_FRAME))

    def tick(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, tip_pose: np.ndarray | None,
             reference: np.ndarray, command: np.ndarray | None) -> None:
        """Everything the graph publishes at one tick, from arrays: motor_state (l, v); tip_pose
        (6,) [p, rotvec] or None when the bridge had no pose for the tick; the reference window
        (N_F, 6); the command (9,) answering the tick (None: none was sent)."""
        self.motor_state(stamp_ns, position, velocity)
        if tip_pose is not None:
            tip_pose = np.asarray(tip_pose, float)
            self.tip_pose(stamp_ns, tip_pose[:3], quaternions.from_rotvec(tip_pose[3:].tolist()))
        self.reference(stamp_ns, reference)
        if command is not None:
            self.motor_command(stamp_ns, command)

    def close(self) -> dict[str, int]:
        """Finish the bag; returns the message counts per topic key."""
        if not self._closed:
            self._closed = True
            self._writer.close()
        return self.counts

    def abort(self) -> None:
        """Stop without finishing the bag (after an error); a closed recorder is left as it is."""
        if not self._closed:
            self._closed = True
            self._writer.abort()


def free_space(path: str | Path) -> int:
    """Bytes this process may still write on the file system that holds `path` (or would hold it:
    the nearest existing parent is asked)."""
    path = Path(path).absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return shutil.disk_usage(path).free


class TickSink:
    """The sink of tdcr_training.rollout.run_episode: records each TickRecord at its tick stamp.

    Tick k of the episode is stamped start_ns + k * DT, so an in-process episode lands on the
    same 50 Hz grid a graph recording has (its own epoch instead of the host clock).
    """

    def __init__(self, recorder, start_ns):
        self.recorder = recorder
        self.start_ns = int(start_ns)

    def __call__(self, record):
        self.recorder.tick(self.start_ns + record.index * bags.TICK_NS, record.position, record.velocity,
                           record.tip_pose, record.reference, record.command)
