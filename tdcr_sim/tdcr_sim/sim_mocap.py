"""Simulated motion capture: the plant's true tip poses as a 120 Hz mocap stream would see them.

Cameras expose at a fixed rate with a phase of their own (not aligned with the 50 Hz control
clock). Each frame measures the tip pose at its exposure time with position and rotation
noise, expressed in the mocap world frame (a static transform of tdcr_base), and arrives,
stamped with its arrival time as vrpn_mocap stamps it, a few milliseconds later. Single frames
drop out (marker occlusion) and short gaps happen (tracking lost). Plain numpy: the driver
node publishes these samples on mocap/pose; in-process loops feed them to the bridge's
resampler core.

Timing as on the real robot: at a tick the driver takes the frames already measured that arrive
in the coming control period (`take_in_flight`), steps the plant over the period and gets the
rest; `ReleaseClock` says when (on the tick thread's clock) and with which stamp each one goes
out, so frames leave the driver one by one as they arrive, those due while the plant is stepped
too, not in a burst at the next tick.
"""

from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr_core import quaternions as quaternion_ops

# A stream delivers frames in order: a frame arrives at least this long after its predecessor,
# which stamps read as float seconds since the epoch (the bridge; resolution 0.24 us) still tell apart.
IN_ORDER_SPACING = 1e-6  # [s]


class MocapSample(NamedTuple):
    """One mocap frame: arrival stamp [s], position (3,) [m] and quaternion (4,) xyzw, world frame."""

    stamp: float
    position: np.ndarray
    quaternion: np.ndarray


def _slerp(times, quaternions, at):
    """Unit quaternions (n, 4) xyzw at times `at` (n,) [s] within `times` (m,): geodesic between the
    two bracketing quaternions of (m, 4), as scipy's Slerp(times, rotations)(at)."""
    if len(times) == 1:
        return np.repeat([quaternion_ops.normalized(quaternions[0])], len(at), axis=0)
    before = np.searchsorted(times, at) - 1
    before[at == times[0]] = 0  # Slerp's choice of bracket at a knot, with the same arithmetic
    alpha = (at - times[before]) / (times[before + 1] - times[before])
    return np.array([quaternion_ops.slerp(quaternion_ops.normalized(quaternions[i]),
                                          quaternion_ops.normalized(quaternions[i + 1]), weight)
                     for i, weight in zip(before.tolist(), alpha.tolist())])


class ReleaseClock:
    """When (on the tick thread's monotonic clock) and with which stamp [ns] each frame goes out.

    At a tick (`start_tick`) the plant is at `plant_time` [s], and the tick started at
    `tick_start` [s] with stamp `tick_ns`. A frame that arrives at plant time a goes out at
    tick_start + (a - plant_time), stamped anchor + (a - plant_time). The anchor, the stamp of
    plant_time, is the tick's stamp, but never earlier than the last frame's stamp: every frame
    scheduled before arrived by plant_time. After a tick that ran late, the next one, on time,
    is stamped less than DT later while the plant advanced DT, so its own stamp would place its
    first frames before the late tick's last ones. The frames of a tick keep their spacing, and
    each follows the previous one by at least IN_ORDER_SPACING (a frame pushed later by that
    rule moves the rest of its tick with it).
    """

    def __init__(self):
        self.last_stamp_ns = 0
        self._plant_time = 0.0
        self._tick_start = 0.0
        self._anchor_ns = 0

    def start_tick(self, plant_time: float, tick_start: float, tick_ns: int) -> None:
        self._plant_time, self._tick_start = float(plant_time), float(tick_start)
        self._anchor_ns = max(int(tick_ns), self.last_stamp_ns)

    def schedule(self, frames: list[MocapSample]) -> list[tuple[float, int, MocapSample]]:
        """[(release, stamp_ns, frame)] for frames of the current tick in arrival order, all after
        those scheduled before."""
        spacing_ns = round(IN_ORDER_SPACING * 1e9)
        scheduled = []
        for frame in frames:
            offset = frame.stamp - self._plant_time
            stamp_ns = self._anchor_ns + round(offset * 1e9)
            if stamp_ns < self.last_stamp_ns + spacing_ns:
                self._anchor_ns += self.last_stamp_ns + spacing_ns - stamp_ns
                stamp_ns = self.last_stamp_ns + spacing_ns
            self.last_stamp_ns = stamp_ns
            scheduled.append((self._tick_start + offset, stamp_ns, frame))
        return scheduled


class SimulatedMocap:
    """Turns TDCRPlant.tip_samples() batches into noisy, late, gappy 120 Hz frames."""

    def __init__(self, config, seed=0):
        params = config["mocap"]
        self.rate = float(params["rate"])
        if not self.rate > 0:
            raise ValueError(f"mocap rate must be positive, got {self.rate}")
        self.position_noise = float(params["position_noise_std"])
        self.rotation_noise = np.deg2rad(float(params["rotation_noise_std_deg"]))
        self.latency = float(params["latency"])
        self.latency_jitter = float(params["latency_jitter"])
        self.dropout_probability = float(params["dropout_probability"])
        self.gap_probability = float(params["gap_probability"])
        self.gap_duration = tuple(float(v) for v in params["gap_duration"])
        if self.latency < 0 or self.latency_jitter < 0:
            raise ValueError("mocap latency and its jitter must be non-negative")
        for name in ("dropout_probability", "gap_probability"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"mocap {name} must lie in [0, 1)")
        if not 0.0 <= self.gap_duration[0] <= self.gap_duration[1]:
            raise ValueError("mocap gap_duration must be [min, max] with 0 <= min <= max")
        self.world_translation = np.asarray(params["world_from_base_translation"], float)
        self.world_rotation = Rotation.from_quat(np.asarray(params["world_from_base_quaternion"], float))
        self._world_matrix = self.world_rotation.as_matrix()
        self._world_quaternion = tuple(self.world_rotation.as_quat().tolist())
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        """Back to the state after construction (same random stream as a fresh object)."""
        self._rng = np.random.default_rng(self._seed)
        self._start_session()

    def _start_session(self):
        """Plant time restarts at 0: the camera phase is drawn anew, frames in flight are lost."""
        self._next_frame = self._rng.uniform(0.0, 1.0 / self.rate)
        self._gap_until = -np.inf
        self._last_arrival = -np.inf
        self._previous = None  # last true sample of the previous batch, for interpolation
        self._pending = []  # frames measured but not yet arrived

    def base_to_world(self, positions: np.ndarray, quaternions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Express tdcr_base poses (n, 3) [m], (n, 4) xyzw in the mocap world frame (same shapes)."""
        return (positions @ self._world_matrix.T + self.world_translation,
                (self.world_rotation * Rotation.from_quat(quaternions)).as_quat())

    def update(self, times: np.ndarray, positions: np.ndarray, quaternions: np.ndarray) -> list[MocapSample]:
        """Feed the true tip poses of one plant step; return the frames that arrived by its end.

        times (n,) [s] increasing, positions (n,3) [m], quaternions (n,4) xyzw, all in tdcr_base
        (exactly what TDCRPlant.tip_samples() returns). Returned frames are in arrival order.
        Times that jump back (the plant was reset) start a new session.
        """
        times = np.asarray(times, float)
        positions = np.asarray(positions, float).reshape(-1, 3)
        quaternions = np.asarray(quaternions, float).reshape(-1, 4)
        if not (len(times) == len(positions) == len(quaternions)) or len(times) == 0:
            raise ValueError("times, positions and quaternions must be non-empty and of equal length")
        if self._previous is not None and times[-1] < self._previous[0]:
            self._start_session()  # the plant was reset
        if self._previous is not None and times[0] > self._previous[0]:
            times = np.concatenate([[self._previous[0]], times])
            positions = np.vstack([self._previous[1], positions])
            quaternions = np.vstack([self._previous[2], quaternions])
        keep = np.concatenate([np.diff(times) > 0, [True]])  # drop repeated stamps (e.g. after reset)
        times, positions, quaternions = times[keep], positions[keep], quaternions[keep]
        self._previous = (times[-1], positions[-1], quaternions[-1])

        exposures = []
        while self._next_frame <= times[-1]:
            if self._next_frame >= times[0]:
                exposures.append(self._next_frame)
            self._next_frame += 1.0 / self.rate
        if exposures:
            self._measure(np.array(exposures), times, positions, quaternions)
        arrived = [s for s in self._pending if s.stamp <= times[-1]]
        self._pending = [s for s in self._pending if s.stamp > times[-1]]
        return arrived

    def take_in_flight(self, until: float) -> list[MocapSample]:
        """Frames measured by the updates so far that arrive by plant time `until` [s], oldest first;
        no later update returns them."""
        arriving = [s for s in self._pending if s.stamp <= until]
        self._pending = self._pending[len(arriving):]
        return arriving

    def _measure(self, exposures, times, positions, quaternions):
        visible = np.ones(len(exposures), bool)
        for i, exposure in enumerate(exposures):
            if exposure < self._gap_until:
                visible[i] = False
            elif self._rng.random() < self.gap_probability:
                self._gap_until = exposure + self._rng.uniform(*self.gap_duration)
                visible[i] = False
            elif self._rng.random() < self.dropout_probability:
                visible[i] = False
        exposures = exposures[visible]
        if len(exposures) == 0:
            return
        true_p = np.column_stack([np.interp(exposures, times, positions[:, k]) for k in range(3)])
        true_q = _slerp(times, quaternions, exposures)
        n = len(exposures)
        noisy_p = true_p + self._rng.normal(0.0, self.position_noise, (n, 3))
        rotation_noise = self._rng.normal(0.0, self.rotation_noise, (n, 3))
        world_p = noisy_p @ self._world_matrix.T + self.world_translation
        # A frame or two per tick: plain-float quaternions cost a fraction of scipy Rotation's per-call overhead.
        world_q = [quaternion_ops.multiply(self._world_quaternion,
                                           quaternion_ops.multiply(quaternion_ops.from_rotvec(noise), q))
                   for noise, q in zip(rotation_noise.tolist(), true_q.tolist())]
        delays = self.latency + self.latency_jitter * self._rng.standard_normal(n)
        for exposure, delay, p, q in zip(exposures, np.maximum(delays, 0.0), world_p, world_q):
            # A stream delivers frames in order, so a frame never arrives before its predecessor.
            arrival = max(exposure + delay, self._last_arrival + IN_ORDER_SPACING)
            self._last_arrival = arrival
            self._pending.append(MocapSample(float(arrival), p, np.array(q)))
