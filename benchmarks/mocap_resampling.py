"""Accuracy and cost of the mocap resampler (120 Hz -> 50 Hz) on an analytic trajectory.

Prints tip pose errors in mm / deg against the true pose at each tick, for noise-free and noisy
streams, with and without dropouts, next to taking the newest sample at each tick (what dropping
samples down to 50 Hz gives), the time per sample and per tick, and the time the simulated mocap
(tdcr_sim.sim_mocap) takes per plant step to turn the step's true tip poses into frames.

    python -m benchmarks.mocap_resampling      (from the repository root)
"""

import math
import time

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr_mocap_bridge.resampler import Resampler, ResamplerConfig
from tdcr_sim.plant import PlantConfig
from tdcr_sim.sim_mocap import SimulatedMocap
from tdcr_testing.mocap_streams import CIRCLE_PERIOD, CIRCLE_RADIUS, errors, mocap_stream, replay, tip_pose

DURATION = 20.0
TICKS = 0.1 + 0.02 * np.arange(int((DURATION - 0.2) / 0.02))
CONFIG = ResamplerConfig(
    mocap_to_base_translation=(0.3, -0.2, 0.05),
    mocap_to_base_rotation=Rotation.from_euler("xyz", [90, 0, 30], degrees=True).as_quat(),
)


def newest_sample_errors(stamps, positions, quats):
    """Errors of the zero-order hold: the newest sample at or before each tick, mapped to tdcr_base."""
    resampler = Resampler(CONFIG)
    index = np.searchsorted(stamps, TICKS, side="right") - 1
    true_p, true_r = tip_pose(TICKS)
    p_err, r_err = [], []
    for i, tp, tr in zip(index, true_p, true_r):
        resampler.add_sample(stamps[i], positions[i], quats[i])
        pose = resampler.pose_at(stamps[i])
        p_err.append(np.linalg.norm(pose.p - tp))
        r_err.append((tr.inv() * Rotation.from_rotvec(pose.rotvec)).magnitude())
    return np.array(p_err), np.array(r_err)


def sim_mocap_step_cost(steps=1000, substeps=8):
    """Time [s] of SimulatedMocap.update per 20 ms plant step (`substeps` true tip poses, as
    TDCRPlant.tip_samples() gives them) on the analytic trajectory, and the frames it made."""
    batches = []
    for k in range(steps):
        times = (k + np.arange(1, substeps + 1) / substeps) * 0.02
        positions, rotations = tip_pose(times)
        batches.append((times, positions, rotations.as_quat()))
    mocap = SimulatedMocap(PlantConfig.load(), seed=0)
    start = time.perf_counter()
    frames = sum(len(mocap.update(*batch)) for batch in batches)
    return (time.perf_counter() - start) / steps, frames


def row(name, position_error, rotation_error, answered):
    print(f"{name:58s} {1e3 * np.sqrt(np.mean(position_error**2)):8.4f} {1e3 * position_error.max():8.4f}"
          f" {math.degrees(np.sqrt(np.mean(rotation_error**2))):8.4f} {math.degrees(rotation_error.max()):8.4f}"
          f" {answered:>9s}")


def main():
    speed = 2 * math.pi * CIRCLE_RADIUS / CIRCLE_PERIOD
    print(f"trajectory: circle r = {CIRCLE_RADIUS * 1e3:.0f} mm at {speed * 1e3:.0f} mm/s plus rotation;"
          f" 120 Hz samples, +-1 ms stamp jitter; {len(TICKS)} ticks")
    print(f"{'case':58s} {'rms mm':>8s} {'max mm':>8s} {'rms deg':>8s} {'max deg':>8s} {'answered':>9s}")
    cases = [
        ("noise-free", {}, None),
        ("noise-free, every 3rd frame dropped", {}, 3),
        ("noise 0.2 mm / 0.1 deg per axis", {"position_noise": 0.2e-3, "rotation_noise": math.radians(0.1)}, None),
        ("noise 0.2 mm / 0.1 deg, every 3rd dropped",
         {"position_noise": 0.2e-3, "rotation_noise": math.radians(0.1)}, 3),
    ]
    for name, noise, drop_every in cases:
        stamps, positions, quats = mocap_stream(CONFIG, DURATION, jitter=0.001, seed=1, **noise)
        if drop_every:
            keep = np.arange(len(stamps)) % drop_every != 0
            stamps, positions, quats = stamps[keep], positions[keep], quats[keep]
        resampler = Resampler(CONFIG)
        answers = replay(resampler, stamps, positions, quats, TICKS)
        position_error, rotation_error = errors(answers)
        row(f"interpolated: {name}", position_error, rotation_error,
            f"{resampler.counters.ticks_answered}/{len(TICKS)}")
        row(f"newest sample: {name}", *newest_sample_errors(stamps, positions, quats), "-")
        if noise and not drop_every:
            true_p, true_r = tip_pose(stamps)
            mapped = Resampler(CONFIG)
            raw_p, raw_r = [], []
            for stamp, p, q, tp, tr in zip(stamps, positions, quats, true_p, true_r):
                mapped.add_sample(stamp, p, q)
                pose = mapped.pose_at(stamp)
                raw_p.append(np.linalg.norm(pose.p - tp))
                raw_r.append((tr.inv() * Rotation.from_rotvec(pose.rotvec)).magnitude())
            row(f"raw samples: {name}", np.array(raw_p), np.array(raw_r), "-")

    stamps, positions, quats = mocap_stream(CONFIG, DURATION, jitter=0.001, seed=2)
    resampler = Resampler(CONFIG)
    start = time.perf_counter()
    for stamp, p, q in zip(stamps, positions, quats):
        resampler.add_sample(stamp, p, q)
    per_sample = (time.perf_counter() - start) / len(stamps)
    start = time.perf_counter()
    for tick in TICKS[TICKS > DURATION - 0.9]:
        resampler.pose_at(tick)
    per_tick = (time.perf_counter() - start) / np.count_nonzero(TICKS > DURATION - 0.9)
    print(f"cost: add_sample {per_sample * 1e6:.0f} us, pose_at {per_tick * 1e6:.0f} us "
          f"({(2.4 * per_sample + per_tick) * 50 * 100:.2f} % of one core at 120 Hz in / 50 Hz out)")
    per_step, frames = sim_mocap_step_cost()
    print(f"cost: simulated mocap {per_step * 1e6:.0f} us per 20 ms plant step ({frames} frames in 1000 steps)")


if __name__ == "__main__":
    main()
