"""Mocap resampler: 120 Hz rigid-body poses in, one tip pose per 50 Hz control tick out (no ROS).

Use
---
    resampler = Resampler(ResamplerConfig.load())      # or ResamplerConfig(max_gap=..., ...)
    resampler.add_sample(stamp, p, quat)               # one mocap pose, mocap world frame; -> accepted?
    if resampler.decidable(tick):                      # optional: is the answer for `tick` final yet?
        pose = resampler.pose_at(tick)                 # TickPose in tdcr_base, or None
        if pose is None:
            print(resampler.last_reason)               # "stale: ..." (or "pending: ..." if asked too early)
    resampler.counters                                 # accepted, rejected_*, out_of_order, stale_ticks, ...

or let the resampler queue the ticks and answer each once it is decidable (what the bridge node does):

    resampler.add_tick(tick, payload)                  # payload: anything the caller needs back
    for answer in resampler.resolve(now):              # after each sample, tick, or timer
        answer.tick, answer.payload, answer.pose, answer.reason   # pose None: no valid pose

`stamp` and `tick` are seconds on one clock (in the graph: the host's ROS time, see README);
`p` is (3,) [m], `quat` (4,) unit quaternion (x, y, z, w). `pose_at` returns
TickPose(stamp, p (3,), rotvec (3,), quat (4,), span) in tdcr_base. Call it once per tick when the
tick is decidable: each final answer counts in `counters`; a pending answer counts nothing.

Method
------
Every sample is checked (finite, unit quaternion, newer than the previous one, no implausible jump
from the last accepted sample), mapped into tdcr_base (static transform) and buffered. The pose of a
tick is interpolated between the two accepted samples that bracket the tick time: linear in
position, slerp (geodesic) in rotation. Nothing is extrapolated: a tick newer than the newest sample
waits for the next sample (about 8 ms at 120 Hz), because extrapolating from two noisy samples a few
milliseconds apart amplifies the noise and, after a dropout, reports a pose nobody measured.

A tick is final (decidable) when
- an accepted sample at or after it exists (interpolated, or stale if the bracketing samples are
  more than `max_gap` apart, which also means there is no sample within `max_gap` on one side), or
- the newest accepted sample is more than `max_gap` older than it (no later sample can close the
  gap: stale), or
- `now` (the current time on the stamps' clock) is `decision_timeout` past the tick (stale).
A single dropped frame gives a bracket of about 17 ms, which `max_gap` = 25 ms still accepts.

Jumps: a sample is rejected when |dp| > max_speed * dt + jump_position_tolerance or its rotation
angle from the last accepted sample exceeds max_angular_speed * dt + jump_angle_tolerance. A lone
glitch is thus dropped; if `reacquire_samples` rejected samples in a row are consistent with each
other, the tracker trusts them instead (the earlier track was the wrong one, or the rigid body was
moved) and restarts its buffer from them, so no tick is interpolated across the switch. Counters
only grow: the earlier samples of such a run stay counted in rejected_jump.

Latency: the answer for tick t needs an accepted sample stamped at or after t (minus
`mocap_latency`), so a caller that steps a simulation must feed the samples up to that time before
it asks; in the graph the tip pose follows the tick by up to one mocap period plus the mocap latency
(about 12 ms at 120 Hz with 4 ms latency).
`decision_timeout` should exceed max_gap + mocap_latency + the transport delay of the samples.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from tdcr_core import quaternions
from tdcr_core.resources import config_path, node_parameters

QUAT_NORM_TOLERANCE = 1e-3  # a mocap quaternion whose norm is further from 1 is corrupt
MAX_PENDING_TICKS = 50  # queued ticks beyond this are answered stale, oldest first
NODE_NAME = "mocap_bridge"  # top-level key of the parameter file

# ROS parameter name -> ResamplerConfig field (the bridge node declares exactly these).
PARAMETER_FIELDS = {
    "mocap_to_base.translation": "mocap_to_base_translation",
    "mocap_to_base.rotation": "mocap_to_base_rotation",
    "body_to_tip.translation": "body_to_tip_translation",
    "body_to_tip.rotation": "body_to_tip_rotation",
    "mocap_latency": "mocap_latency",
    "max_gap": "max_gap",
    "decision_timeout": "decision_timeout",
    "max_speed": "max_speed",
    "max_angular_speed": "max_angular_speed",
    "jump_position_tolerance": "jump_position_tolerance",
    "jump_angle_tolerance": "jump_angle_tolerance",
    "reacquire_samples": "reacquire_samples",
    "buffer_duration": "buffer_duration",
}


def _vector(name, value, size):
    array = np.asarray(value, dtype=float)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be {size} finite numbers, got {value!r}")
    return array


def _unit_quaternion(name, value):
    quat = _vector(name, value, 4)
    if abs(np.linalg.norm(quat) - 1.0) > QUAT_NORM_TOLERANCE:
        raise ValueError(f"{name} must be a unit quaternion [x, y, z, w], got {value!r}")
    return quat / np.linalg.norm(quat)


@dataclass
class ResamplerConfig:
    """Resampler parameters (SI). The transforms are static:

    p_base = R_mb p_mocap + t_mb maps mocap world coordinates into tdcr_base (mocap_to_base, i.e. the
    pose of the mocap world frame in tdcr_base); body_to_tip is the pose of the tip frame in the
    tracked rigid body's frame (identity when the rigid body was defined at the tip).
    """

    mocap_to_base_translation: tuple = (0.0, 0.0, 0.0)  # [m]
    mocap_to_base_rotation: tuple = (0.0, 0.0, 0.0, 1.0)  # [x, y, z, w]
    body_to_tip_translation: tuple = (0.0, 0.0, 0.0)  # [m]
    body_to_tip_rotation: tuple = (0.0, 0.0, 0.0, 1.0)  # [x, y, z, w]
    mocap_latency: float = 0.0  # [s] subtracted from each sample stamp (known capture-to-stamp delay)
    max_gap: float = 0.025  # [s] longest bracket a tick may be interpolated across
    decision_timeout: float = 0.035  # [s] after the tick, give up waiting for a later sample
    max_speed: float = 1.0  # [m/s] tip speed above which a sample is a jump
    max_angular_speed: float = 10.0  # [rad/s] tip angular speed above which a sample is a jump
    jump_position_tolerance: float = 0.002  # [m] added to max_speed * dt (noise, bunched stamps)
    jump_angle_tolerance: float = 0.02  # [rad] added to max_angular_speed * dt
    reacquire_samples: int = 5  # consistent rejected samples in a row that replace the track
    buffer_duration: float = 1.0  # [s] accepted samples kept, counted back from the newest

    def __post_init__(self):
        self.mocap_to_base_translation = _vector("mocap_to_base.translation", self.mocap_to_base_translation, 3)
        self.mocap_to_base_rotation = _unit_quaternion("mocap_to_base.rotation", self.mocap_to_base_rotation)
        self.body_to_tip_translation = _vector("body_to_tip.translation", self.body_to_tip_translation, 3)
        self.body_to_tip_rotation = _unit_quaternion("body_to_tip.rotation", self.body_to_tip_rotation)
        for name in ("max_gap", "decision_timeout", "max_speed", "max_angular_speed", "buffer_duration"):
            value = float(getattr(self, name))
            if not value > 0 or not math.isfinite(value):
                raise ValueError(f"{name} must be a positive number, got {getattr(self, name)!r}")
            setattr(self, name, value)
        for name in ("mocap_latency", "jump_position_tolerance", "jump_angle_tolerance"):
            value = float(getattr(self, name))
            if not value >= 0 or not math.isfinite(value):
                raise ValueError(f"{name} must be a non-negative number, got {getattr(self, name)!r}")
            setattr(self, name, value)
        if int(self.reacquire_samples) != self.reacquire_samples or self.reacquire_samples < 1:
            raise ValueError(f"reacquire_samples must be an integer >= 1, got {self.reacquire_samples!r}")
        self.reacquire_samples = int(self.reacquire_samples)
        if self.buffer_duration < self.max_gap:
            raise ValueError("buffer_duration must be at least max_gap")

    @classmethod
    def from_parameters(cls, parameters: dict) -> ResamplerConfig:
        """Build from ROS parameter names (PARAMETER_FIELDS keys); other keys are ignored."""
        return cls(**{PARAMETER_FIELDS[name]: value for name, value in parameters.items()
                      if name in PARAMETER_FIELDS})

    @classmethod
    def load(cls, path: str | Path | None = None) -> ResamplerConfig:
        """Read a `/**/mocap_bridge: ros__parameters:` YAML file (default: the package's config)."""
        return cls.from_parameters(load_parameters(path))

    def parameters(self) -> dict:
        """ROS parameter name -> value (plain floats, lists and ints, as the node declares them)."""
        values = {}
        for name, attribute in PARAMETER_FIELDS.items():
            value = getattr(self, attribute)
            values[name] = [float(v) for v in value] if isinstance(value, np.ndarray) else value
        return values


def load_parameters(path: str | Path | None = None) -> dict:
    """Flattened `ros__parameters` of the bridge's YAML file ("group.name" keys, as ROS names them)."""
    path = Path(path) if path is not None else config_path("tdcr_mocap_bridge", "mocap_bridge.yaml")
    with open(path) as f:
        document = yaml.safe_load(f) or {}
    try:
        parameters = node_parameters(document, NODE_NAME)
    except KeyError as error:
        raise ValueError(f"{path}: expected '/**/{NODE_NAME}: ros__parameters:' at the top") from error

    def flatten(mapping, prefix=""):
        for key, value in mapping.items():
            if isinstance(value, dict):
                yield from flatten(value, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}", value

    return dict(flatten(parameters))


@dataclass(frozen=True)
class TickPose:
    """Tip pose at a tick, in tdcr_base."""

    stamp: float  # tick time [s]
    p: np.ndarray  # (3,) position [m]
    rotvec: np.ndarray  # (3,) rotation vector [rad]
    quat: np.ndarray  # (4,) the same rotation as a unit quaternion (x, y, z, w)
    span: float  # [s] distance between the two samples it was interpolated from (0: a sample at the tick)


@dataclass(frozen=True)
class TickAnswer:
    """The answer to one queued tick: its pose, or None with the reason it is stale."""

    tick: float  # [s]
    payload: object  # what add_tick was given
    pose: TickPose | None  # None: no valid pose for this tick (reason says why)
    reason: str


@dataclass
class Counters:
    """What the resampler did with the samples and ticks it was given, since it was made."""

    accepted: int = 0  # samples taken into the buffer
    rejected_nan: int = 0  # non-finite stamp, position or quaternion
    rejected_invalid: int = 0  # quaternion norm not 1
    rejected_jump: int = 0  # implausible speed or angular speed
    out_of_order: int = 0  # stamp not newer than the previous sample's
    reacquired: int = 0  # times a consistent run of jump-rejected samples became the track
    ticks_answered: int = 0
    stale_ticks: int = 0
    consecutive_stale: int = 0  # stale ticks since the last answered one

    def as_dict(self) -> dict[str, int]:
        """Counter name -> count."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class _Track:
    """Accepted samples in tdcr_base, oldest first."""

    stamps: list = field(default_factory=list)
    positions: list = field(default_factory=list)
    quats: list = field(default_factory=list)  # unit quaternions (x, y, z, w), tuples

    def append(self, stamp: float, p: np.ndarray, quat: tuple) -> None:
        """Add the newest sample: stamp [s], p (3,) [m], its rotation as a unit quaternion."""
        self.stamps.append(stamp)
        self.positions.append(p)
        self.quats.append(quat)

    def drop_before(self, stamp: float) -> None:
        """Forget the samples older than `stamp` [s]."""
        keep = bisect.bisect_left(self.stamps, stamp)
        del self.stamps[:keep], self.positions[:keep], self.quats[:keep]


class Resampler:
    """Turns a stream of mocap samples into tip poses at arbitrary tick times (see module doc)."""

    def __init__(self, config=None):
        self.config = config if config is not None else ResamplerConfig()
        self.counters = Counters()
        self.last_reason = "no tick asked yet"
        self.last_rejection = ""
        # The static transforms' rotations as scipy stores them; quaternions.py composes them per sample.
        mocap_to_base = Rotation.from_quat(self.config.mocap_to_base_rotation)
        self._mocap_to_base = tuple(mocap_to_base.as_quat().tolist())
        self._mocap_to_base_matrix = mocap_to_base.as_matrix()
        self._body_to_tip = tuple(Rotation.from_quat(self.config.body_to_tip_rotation).as_quat().tolist())
        self._track = _Track()
        self._candidate = _Track()  # consecutive rejected samples that agree with each other
        self._last_stamp = -math.inf  # newest sample stamp seen (accepted or not)
        self._pending = deque()  # (tick, payload) queued by add_tick, oldest first
        self._last_tick = -math.inf

    # -- input ---------------------------------------------------------------------------------
    def add_sample(self, stamp: float, p: np.ndarray, quat: np.ndarray) -> bool:
        """Offer one mocap sample (mocap world frame): stamp [s], p (3,) [m], quat (4,) xyzw. Returns True if
        it was accepted."""
        p = np.asarray(p, dtype=float)
        quat = np.asarray(quat, dtype=float)
        if p.shape != (3,) or quat.shape != (4,):
            raise ValueError(f"a sample needs p of shape (3,) and quat of shape (4,), got {p.shape}, {quat.shape}")
        stamp = float(stamp)
        if not (math.isfinite(stamp) and np.all(np.isfinite(p)) and np.all(np.isfinite(quat))):
            return self._reject("rejected_nan", f"non-finite sample at {stamp:.6f} s")
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > QUAT_NORM_TOLERANCE:
            return self._reject("rejected_invalid", f"quaternion norm {norm:.4f} at {stamp:.6f} s")
        if stamp <= self._last_stamp:
            return self._reject("out_of_order",
                                f"sample at {stamp:.6f} s not newer than {self._last_stamp:.6f} s")
        self._last_stamp = stamp
        stamp -= self.config.mocap_latency
        body_in_base = quaternions.multiply(self._mocap_to_base, (quat / norm).tolist())
        rotation = quaternions.multiply(body_in_base, self._body_to_tip)
        position = (self._mocap_to_base_matrix @ p + self.config.mocap_to_base_translation
                    + quaternions.rotate(body_in_base, self.config.body_to_tip_translation))

        if self._track.stamps and self._is_jump(self._track, stamp, position, rotation):
            if self._candidate.stamps and not self._is_jump(self._candidate, stamp, position, rotation):
                self._candidate.append(stamp, position, rotation)
            else:
                self._candidate = _Track()
                self._candidate.append(stamp, position, rotation)
            if len(self._candidate.stamps) < self.config.reacquire_samples:
                return self._reject("rejected_jump", self._jump_text(stamp, position, rotation))
            self._track, self._candidate = self._candidate, _Track()
            self.counters.reacquired += 1
            self.counters.accepted += 1
            self.last_rejection = f"track reacquired at {stamp:.6f} s"
            return True

        self._candidate = _Track()
        self._track.append(stamp, position, rotation)
        self._track.drop_before(stamp - self.config.buffer_duration)
        self.counters.accepted += 1
        return True

    def _reject(self, counter, text):
        setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        self.last_rejection = f"{counter.replace('_', ' ')}: {text}"
        return False

    def _step(self, track, stamp, position, rotation):
        """Time [s], distance [m] and rotation angle [rad] from the newest sample of `track`."""
        dot = abs(sum(a * b for a, b in zip(track.quats[-1], rotation)))
        return (stamp - track.stamps[-1], float(np.linalg.norm(position - track.positions[-1])),
                2.0 * math.acos(min(dot, 1.0)))

    def _is_jump(self, track, stamp, position, rotation):
        dt, distance, angle = self._step(track, stamp, position, rotation)
        return (distance > self.config.max_speed * dt + self.config.jump_position_tolerance
                or angle > self.config.max_angular_speed * dt + self.config.jump_angle_tolerance)

    def _jump_text(self, stamp, position, rotation):
        dt, distance, angle = self._step(self._track, stamp, position, rotation)
        return (f"{distance * 1e3:.1f} mm / {math.degrees(angle):.1f} deg in {dt * 1e3:.1f} ms "
                f"at {stamp:.6f} s")

    # -- output --------------------------------------------------------------------------------
    def decidable(self, tick: float, now: float | None = None) -> bool:
        """True when pose_at(tick, now) is final (a pose, or stale), False while it would be pending."""
        return self._decide(float(tick), now)[2]

    def pose_at(self, tick: float, now: float | None = None) -> TickPose | None:
        """Tip pose at `tick` [s] in tdcr_base, or None (then `last_reason` says why).

        `now`: current time on the stamps' clock, if known; lets a tick without any later sample
        be declared stale `decision_timeout` after it. Without it such a tick stays pending.
        """
        pose, reason, final = self._decide(float(tick), now)
        if final:
            self._count(pose)
        self.last_reason = reason
        return pose

    def _count(self, pose):
        if pose is not None:
            self.counters.ticks_answered += 1
            self.counters.consecutive_stale = 0
        else:
            self.counters.stale_ticks += 1
            self.counters.consecutive_stale += 1

    def _decide(self, tick, now):
        stamps = self._track.stamps
        after = bisect.bisect_left(stamps, tick)
        if after < len(stamps):
            if stamps[after] == tick:
                return self._tick_pose(tick, after, after, 0.0), "ok", True
            if after == 0:
                return None, f"stale: no accepted sample before the tick {tick:.6f} s", True
            span = stamps[after] - stamps[after - 1]
            if span > self.config.max_gap:
                return None, (f"stale: tick {tick:.6f} s lies in a {span * 1e3:.1f} ms gap of the mocap "
                              f"data (max_gap {self.config.max_gap * 1e3:.1f} ms)"), True
            return self._tick_pose(tick, after - 1, after, span), "ok", True
        if stamps and tick - stamps[-1] > self.config.max_gap:
            return None, (f"stale: newest accepted sample is {(tick - stamps[-1]) * 1e3:.1f} ms older "
                          f"than the tick {tick:.6f} s"), True
        if now is not None and now >= tick + self.config.decision_timeout:
            return None, (f"stale: no accepted sample after the tick {tick:.6f} s within "
                          f"{self.config.decision_timeout * 1e3:.1f} ms"), True
        return None, f"pending: waiting for a sample after the tick {tick:.6f} s", False

    def _tick_pose(self, tick, before, after, span):
        track = self._track
        weight = 0.0 if span == 0.0 else (tick - track.stamps[before]) / span
        position = (1.0 - weight) * track.positions[before] + weight * track.positions[after]
        rotation = quaternions.slerp(track.quats[before], track.quats[after], weight)
        return TickPose(stamp=tick, p=position, rotvec=np.array(quaternions.to_rotvec(rotation)),
                        quat=np.array(rotation), span=span)

    def add_tick(self, tick: float, payload: object = None) -> None:
        """Queue a tick for `resolve`; ticks must be queued in increasing order."""
        tick = float(tick)
        if not tick > self._last_tick:
            raise ValueError(f"tick {tick:.6f} s is not newer than the previous tick {self._last_tick:.6f} s")
        self._last_tick = tick
        self._pending.append((tick, payload))

    def resolve(self, now: float | None = None) -> list[TickAnswer]:
        """Answers (TickAnswer) for the queued ticks that are decidable, oldest first."""
        answers = []
        while len(self._pending) > MAX_PENDING_TICKS:
            tick, payload = self._pending.popleft()
            self._count(None)
            self.last_reason = f"stale: more than {MAX_PENDING_TICKS} ticks waiting for mocap samples"
            answers.append(TickAnswer(tick, payload, None, self.last_reason))
        while self._pending:
            pose, reason, final = self._decide(self._pending[0][0], now)
            if not final:
                break
            tick, payload = self._pending.popleft()
            self._count(pose)
            self.last_reason = reason
            answers.append(TickAnswer(tick, payload, pose, reason))
        return answers

    @property
    def pending_ticks(self) -> int:
        """Ticks queued by add_tick and not answered yet."""
        return len(self._pending)

    def diagnostics(self) -> dict:
        """Counters plus the last tick reason and the last rejection, for status reports."""
        return {**self.counters.as_dict(), "last_reason": self.last_reason,
                "last_rejection": self.last_rejection}
