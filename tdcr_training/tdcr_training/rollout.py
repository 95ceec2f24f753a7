"""In-process episodes: plant + simulated mocap + resampler + controller + reference, no ROS.

The loop reproduces the timing of the ROS graph with the simulated driver, tick by tick:

    tick k      driver: motor_state (l_k, v_k) is the robot at t_k; the newest command that is
                due (see below) is applied and the plant runs with it over [t_k, t_{k+1}]
    (mocap)     frames of that period reach the resampler at their arrival times
    (bridge)    the tip pose of tick k is decided by the first frame after t_k (at 120 Hz with
                4 ms latency, well before t_{k+1}), or stale: no pose (tip_pose_stale, not tip_pose)
    (reference) the window r_k = trajectory.window(t_k) is published at tick k
    (controller) answers tick k as soon as its pose is known: u_k = controller.step(o_k, r_k),
                or zero velocity for a stale tick

The rule of tdcr_core.timing decides when u_k acts: from tick applied_from(k) = k + 1 on,
provided it was decided by then (the controller's own time is not modelled: a command is there
when its tip pose is); an answer decided later is applied at the first tick after its decision,
as the driver applies the newest command it has. So o_{k+2} is the first observation u_k moves,
as on the graph. Rows follow the dataset convention (docs/architecture.md): row k holds o_k,
u_k (answering tick k) and r_k (window published at tick k; r_k[0] is the target for o_{k+1});
`RolloutResult.applied` holds what the motors actually ran from each tick on.

A `sink` (any callable) receives one TickRecord per tick, in tick order, once the tick is
complete (its command is known): a recorder writes the messages of the graph from it.
`excitation` (see tdcr_controller.excitation) perturbs commands or references during data
collection; what is recorded is what the graph would carry: the perturbed reference the
controller saw and the constrained command that was sent.
"""

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import (
    DT,
    LENGTHS,
    N_F,
    N_MOTORS,
    OBS_DIM,
    POSE_DIM,
    TIP_POSE,
    VELOCITIES,
    make_observation,
    rotation_error,
)
from tdcr_core.timing import applied_from
from tdcr_mocap_bridge.resampler import Resampler, ResamplerConfig
from tdcr_sim.plant import PlantConfig, TDCRPlant
from tdcr_sim.sim_mocap import SimulatedMocap


@dataclass(frozen=True)
class TickRecord:
    """Everything the graph carries for one tick (SI units, tdcr_base)."""

    index: int
    stamp: float  # tick time [s] since the plant's reset
    position: np.ndarray  # (9,) motor lengths l (motor_state.position)
    velocity: np.ndarray  # (9,) motor velocities v (motor_state.velocity)
    tip_pose: np.ndarray | None  # (6,) measured [p, rotvec] (tip_pose), None when stale
    reference: np.ndarray  # (n_f, 6) window published at this tick
    command: np.ndarray  # (9,) constrained command answering this tick (motor_command)
    true_tip_pose: np.ndarray  # (6,) the plant's true tip pose at this tick
    mocap_samples: tuple = field(default=())  # sim_mocap.MocapSample frames that arrived by this tick


@dataclass
class RolloutResult:
    """Per-tick arrays of one episode; row k as in the module docstring."""

    time: np.ndarray  # (T,) [s]
    obs: np.ndarray  # (T, 24) o_k with the measured tip pose (NaN where stale)
    cmd: np.ndarray  # (T, 9) u_k
    ref: np.ndarray  # (T, 6) r_k[0]
    true_pose: np.ndarray  # (T, 6) true tip pose at tick k
    pose_valid: np.ndarray  # (T,) bool: the measured tip pose of tick k exists
    windows: np.ndarray | None  # (T, n_f, 6) when store_windows
    tracking_start: float  # [s] where the trajectory's path begins
    info: dict  # trajectory, payload, day, seed, controller, resampler counters, late answers, wall time
    applied: np.ndarray | None = None  # (T, 9) velocity the motors ran over [t_k, t_{k+1}]
    noise_free_pose: np.ndarray | None = None  # (T, 6) with noise_free: the tip pose without mocap noise

    def __len__(self):
        return len(self.time)

    def tracking_errors(self, start: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position [m] and rotation [rad] errors of the TRUE tip at tick k+1 against r_k[0],
        for the rows with time >= start (default: tracking_start). Returns (time, e_p, e_r)."""
        start = self.tracking_start if start is None else start
        rows = np.nonzero(self.time[:-1] >= start)[0]
        if rows.size == 0:
            raise ValueError(f"no rows after t = {start} s (episode lasts {self.time[-1]:.2f} s)")
        reached = self.true_pose[rows + 1]
        target = self.ref[rows]
        return (self.time[rows], np.linalg.norm(reached[:, :3] - target[:, :3], axis=1),
                rotation_error(reached[:, 3:], target[:, 3:]))


# Plant overrides of a mocap without noise (its frames, dropouts and delays unchanged): noise_free.
NOISE_FREE_MOCAP = {"mocap": {"position_noise_std": 0.0, "rotation_noise_std_deg": 0.0}}
OSCILLATION_CUTOFF = 1.0  # [Hz] error content above this counts as oscillation
TRANSIENT_TIME = 2.0  # [s] after the path starts, left out of the oscillation measure


def oscillation(result: RolloutResult, cutoff: float = OSCILLATION_CUTOFF,
                transient: float = TRANSIENT_TIME) -> tuple[float, float]:
    """RMS [m] of the position tracking error's content above `cutoff` and its dominant frequency [Hz].

    Measured on the error vector (true tip at k+1 minus r_k[0]) from `transient` seconds after
    the path starts: the linear trend is removed per axis, the spectrum above the cutoff kept
    (FFT with a Hann window's energy correction); the dominant frequency is the peak of the
    summed power spectrum above the cutoff.
    """
    rows = np.nonzero(result.time[:-1] >= result.tracking_start + transient)[0]
    if rows.size < 16:
        raise ValueError("too few rows after the transient for an oscillation measure")
    error = result.true_pose[rows + 1, :3] - result.ref[rows, :3]
    t = result.time[rows]
    error = _detrend(t, error)
    window = np.hanning(len(rows))[:, None]
    spectrum = np.fft.rfft(error * window, axis=0)
    freqs = np.fft.rfftfreq(len(rows), DT)
    power = (np.abs(spectrum) ** 2).sum(axis=1)
    high = freqs > cutoff
    # Parseval with the window's mean square: sum |X|^2 over one side ~ N^2 mean(w^2) rms^2 / 2.
    rms = np.sqrt(2.0 * power[high].sum() / (len(rows) ** 2 * np.mean(window**2)))
    peak = float(freqs[high][np.argmax(power[high])]) if high.any() else float("nan")
    return float(rms), peak


def _detrend(t, values):
    design = np.stack([np.ones_like(t), t - t.mean()], -1)
    coefficients, *_ = np.linalg.lstsq(design, values, rcond=None)
    return values - design @ coefficients


def tracking_summary(result: RolloutResult) -> dict:
    """Mean position [m] / rotation [rad] error over the path and the oscillation measure."""
    _, e_p, e_r = result.tracking_errors()
    rms, peak = oscillation(result)
    return {"position_mean": float(e_p.mean()), "position_max": float(e_p.max()),
            "rotation_mean": float(e_r.mean()), "oscillation_rms": rms, "oscillation_frequency": peak}


def make_plant(payload: float = 0.0, day: int = 0, seed: int = 0, plant_config=None) -> TDCRPlant:
    """A TDCRPlant of a PlantConfig, a plant YAML path or (None) the default plant.yaml."""
    config = plant_config if isinstance(plant_config, PlantConfig) else PlantConfig.load(plant_config)
    return TDCRPlant(config, seed=seed, payload=payload, day=day)


def _resampler_config(plant, resampler_config):
    """The bridge's configuration with the mocap transform that matches the plant's mocap."""
    config = resampler_config if resampler_config is not None else ResamplerConfig.load()
    mocap = plant.config["mocap"]
    world_from_base = Rotation.from_quat(mocap["world_from_base_quaternion"])
    base_from_world = world_from_base.inv()
    translation = -base_from_world.apply(np.asarray(mocap["world_from_base_translation"], float))
    parameters = config.parameters()
    parameters["mocap_to_base.translation"] = [float(v) for v in translation]
    parameters["mocap_to_base.rotation"] = [float(v) for v in base_from_world.as_quat()]
    return ResamplerConfig.from_parameters(parameters)


def run_episode(controller, trajectory, *, duration=None, plant=None, payload=0.0, day=0, seed=0,
                plant_config=None, resampler_config=None, n_f=N_F, sink=None, excitation=None,
                store_windows=False, stop_error=None, noise_free=False):
    """Run `controller` (reset() / step(o, window) -> u) on `trajectory` for `duration` seconds
    (default: the trajectory's duration plus one second) and return a RolloutResult.

    stop_error [m]: the operator's stop of a data collection. The episode ends with the first
    tick whose measured tip is farther than this from the target of the tick before (a
    controller that has lost the robot); the result holds the ticks up to that one and
    info["stopped"] says why.

    plant: a TDCRPlant to use (it is reset); otherwise one is built from payload, day, seed and
    plant_config. The mocap noise stream is seeded from `seed` as the simulated driver does.
    A controller that raises ValueError or RuntimeError in step (the neural controller's model
    watch, say) faults the episode as it faults the node's ControllerLoop: zero velocity from
    that tick to the end, and info["fault"] says when and why.
    noise_free: also measure every tick as the bridge would with a mocap free of noise (the same
    frames, dropouts and delays; only the noise draws are scaled to zero) into
    RolloutResult.noise_free_pose (NaN where that measurement is stale); the episode is unchanged.
    Raises tdcr_sim.plant.PlantDivergedError if the physics fails (e.g. a runaway controller).
    """
    wall_start = time.perf_counter()
    plant = plant if plant is not None else make_plant(payload, day, seed, plant_config)
    mocap = SimulatedMocap(plant.config, seed=[plant.seed, 1])
    resampler = Resampler(_resampler_config(plant, resampler_config))
    if noise_free:
        quiet_mocap = SimulatedMocap(plant.config.replace(NOISE_FREE_MOCAP), seed=[plant.seed, 1])
        quiet_resampler = Resampler(resampler.config)
    duration = trajectory.duration + 1.0 if duration is None else float(duration)
    n_ticks = int(round(duration / DT)) + 1
    if excitation is not None:
        excitation.reset()
    controller.reset()

    obs = np.full((n_ticks, OBS_DIM), np.nan)
    cmd = np.zeros((n_ticks, N_MOTORS))
    ref = np.zeros((n_ticks, POSE_DIM))
    true_pose = np.zeros((n_ticks, POSE_DIM))
    valid = np.zeros(n_ticks, bool)
    windows = np.zeros((n_ticks, n_f, POSE_DIM)) if store_windows else None
    quiet_pose = np.full((n_ticks, POSE_DIM), np.nan) if noise_free else None
    ticks = {}  # index -> (l, v, window, true pose, mocap samples) until answered
    due = deque()  # (first tick it may be applied at, command), in answer order
    applied = np.zeros(N_MOTORS)
    applied_at = np.zeros((n_ticks, N_MOTORS))
    answered = late = 0
    stopped = fault = None

    o = plant.reset()
    # Extra steps let the last ticks be answered (at the latest, stale after decision_timeout).
    extra = int(np.ceil(resampler.config.decision_timeout / DT)) + 1
    for k in range(n_ticks + extra):
        if k > 0:
            o = plant.step(applied)  # the period [t_{k-1}, t_k] with the command of tick k - 1
        tip_samples = plant.tip_samples() if k > 0 else None
        samples = tuple(mocap.update(*tip_samples)) if k > 0 else ()
        for sample in samples:  # every frame that arrived by t_k
            resampler.add_sample(sample.stamp, sample.position, sample.quaternion)
        t_k = k * DT
        if noise_free:
            for sample in quiet_mocap.update(*tip_samples) if k > 0 else ():
                quiet_resampler.add_sample(sample.stamp, sample.position, sample.quaternion)
            if k < n_ticks:
                quiet_resampler.add_tick(t_k, k)
            for answer in quiet_resampler.resolve(now=t_k):
                if answer.pose is not None:
                    quiet_pose[answer.payload] = np.concatenate([answer.pose.p, answer.pose.rotvec])
        if k < n_ticks:
            window = trajectory.window(t_k, n_f=n_f, dt=DT)
            if excitation is not None:
                window = excitation.reference(t_k, window)
            ticks[k] = (o[LENGTHS].copy(), o[VELOCITIES].copy(), window, o[TIP_POSE].copy(), samples)
            resampler.add_tick(t_k, k)
        for answer in resampler.resolve(now=t_k):
            j = answer.payload
            l_j, v_j, window, true_j, samples_j = ticks.pop(j)
            if answer.pose is None:
                u = np.zeros(N_MOTORS)
                tip = None
                if hasattr(controller, "hold") and fault is None:  # as the node's ControllerLoop does on a stale tick
                    controller.hold(l_j, v_j)
            else:
                tip = np.concatenate([answer.pose.p, answer.pose.rotvec])
                o_j = make_observation(l_j, v_j, tip[:3], tip[3:])
                u = np.zeros(N_MOTORS)
                if fault is None:
                    try:
                        u = controller.step(o_j, window)
                    except (ValueError, RuntimeError) as error:
                        fault = f"tick {j} ({j * DT:.2f} s): {error}"
                if excitation is not None and fault is None:
                    u = apply_constraint(excitation.command(j * DT, u))
                obs[j] = o_j
                valid[j] = True
            obs[j, 0:18] = np.concatenate([l_j, v_j])
            cmd[j], ref[j], true_pose[j] = u, window[0], true_j
            if store_windows:
                windows[j] = window
            due.append((applied_from(j), u))
            late += applied_from(j) < k  # decided after the tick it was due at: a deadline miss on the graph
            if j != answered:
                raise RuntimeError(f"tick {j} answered out of order (expected {answered})")
            answered += 1
            if sink is not None:
                sink(TickRecord(j, j * DT, l_j, v_j, tip, window, u.copy(), true_j, samples_j))
            if stop_error is not None and tip is not None and j > 0:
                off = float(np.linalg.norm(tip[:3] - ref[j - 1, :3]))
                if off > stop_error:
                    stopped = f"tick {j} ({j * DT:.2f} s): tip {1e3 * off:.0f} mm from its target"
                    break
        if stopped is not None:
            n_ticks = answered
            break
        # Tick k: the driver applies the newest command that is due.
        while due and due[0][0] <= k:
            applied = due.popleft()[1]
        if k < n_ticks:
            applied_at[k] = applied
        if answered >= n_ticks:
            break
    if answered < n_ticks:
        raise RuntimeError(f"the resampler left ticks {answered}..{n_ticks - 1} unanswered")
    if stopped is not None:
        obs, cmd, ref, true_pose, valid, applied_at = (a[:n_ticks] for a in (obs, cmd, ref, true_pose, valid,
                                                                              applied_at))
        quiet_pose = quiet_pose[:n_ticks] if noise_free else None
        windows = windows[:n_ticks] if store_windows else None

    info = {
        "trajectory": trajectory.name, "payload": plant.payload, "day": plant.day, "seed": plant.seed,
        "controller": getattr(controller, "name", type(controller).__name__),
        "resampler": resampler.counters.as_dict(), "late_answers": int(late),
        "wall_time": time.perf_counter() - wall_start, "stopped": stopped, "fault": fault,
    }
    return RolloutResult(np.arange(n_ticks) * DT, obs, cmd, ref, true_pose, valid, windows,
                         trajectory.tracking_start, info, applied_at, quiet_pose)
