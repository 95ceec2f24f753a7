"""What the mocap's timing alone allows the control loop (prints figures; never run in CI).

    python -m benchmarks.mocap_timing_floor                  (from the repository root)
    python -m benchmarks.mocap_timing_floor --minutes 10 --seeds 0 1 2 3 4
    python -m benchmarks.mocap_timing_floor --doc docs/faults.md   # its table of the floor

The tip pose of tick k is decided by the first accepted mocap frame after t_k (the bridge never
extrapolates, tdcr_mocap_bridge.resampler), so however fast the nodes are, the answer to a tick
cannot reach the driver before that frame plus the time from frame to command (the budget b:
bridge, controller and the transport between them; the soak measures about 3 ms). This replays
the simulated mocap's own statistics (tdcr_sim `plant.yaml`: 120 Hz, latency and jitter,
dropouts, tracking gaps) into the bridge's resampler, event by event on one clock with no process
in between: the frames at their arrival times, the ticks at t_k, the bridge's resolve timer.
The timing of frames does not depend on where the tip is, so the tip holds still.

Printed per seed (each seed draws a camera phase of its own against the 50 Hz ticks):
- tick -> the arrival of the first frame after the tick, p50 / p99 / max, and the share of ticks
  at which a frame was lost (a dropout or a tracking gap; benchmarks/loop_timing.lost_frame_at);
- tick -> the resampler's decision (a pose, or stale), p50 / p99 / max;
- the deadline-miss floor: the share of ticks decided later than DT - b, for each budget b, and
  its ratio to the loop's 0.1 % target; the same without the ticks at which a frame was lost; and the floor
  of the p50 of tick -> command (the decision's p50 plus b) as a ratio to its 8 ms target.
A tick is counted when the resampler decides it; on the graph its tip_pose (or tip_pose_stale)
still has to reach the controller and its answer the driver, so each share is a lower bound.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from benchmarks.loop_timing import lost_frame_at
from tdcr_core.doc_markers import check_marked, write_marked
from tdcr_core.observation import DT
from tdcr_mocap_bridge.bridge_node import RESOLVE_PERIOD
from tdcr_mocap_bridge.resampler import Resampler, ResamplerConfig
from tdcr_sim.plant import PlantConfig
from tdcr_sim.sim_mocap import SimulatedMocap

BUDGETS = (0.0, 0.001, 0.002, 0.003, 0.004, 0.005)  # [s] frame -> command at the driver
GOAL_MISS_SHARE = 0.001  # the loop's target: deadline misses <= 0.1 % of ticks
GOAL_P50 = 0.008  # [s] the loop's target: tick -> command at the driver, p50
DOC_BUDGET = 0.003  # [s] the budget of the --doc table: about what the soak measures


def replay(minutes, seed, plant_config=None, resampler_config=None):
    """Per tick: the arrival of the first frame after it - t_k and the decision time - t_k [s] (nan
    where none came before the replay ended), and whether a frame was lost at the tick (bool)."""
    plant_config = plant_config if plant_config is not None else PlantConfig.load()
    resampler = Resampler(resampler_config if resampler_config is not None else ResamplerConfig.load())
    mocap = SimulatedMocap(plant_config, seed=[seed, 1])
    n_ticks = int(round(minutes * 60.0 / DT))
    substeps, step = plant_config.substeps, float(plant_config["simulation"]["timestep"])  # one batch of poses a tick
    position, quaternion = np.array([[0.0, 0.0, 0.76]]), np.array([[0.0, 0.0, 0.0, 1.0]])
    decided = np.full(n_ticks, np.nan)
    arrivals = []
    next_timer = np.random.default_rng(seed).uniform(0.0, RESOLVE_PERIOD)  # the bridge's timer, own phase

    def resolve(now):
        for answer in resampler.resolve(now=now):
            decided[answer.payload] = now - answer.payload * DT

    for k in range(n_ticks + int(np.ceil(resampler.config.decision_timeout / DT)) + 1):
        t_k = k * DT
        if k > 0:
            times = t_k - DT + step * np.arange(substeps + 1)
            frames = mocap.update(times, np.repeat(position, len(times), 0), np.repeat(quaternion, len(times), 0))
            for frame in frames:  # arrival order, all in (t_{k-1}, t_k]
                while next_timer < frame.stamp:
                    resolve(next_timer)
                    next_timer += RESOLVE_PERIOD
                arrivals.append(frame.stamp)
                resampler.add_sample(frame.stamp, frame.position, frame.quaternion)
                resolve(frame.stamp)
            while next_timer < t_k:
                resolve(next_timer)
                next_timer += RESOLVE_PERIOD
        if k < n_ticks:
            resampler.add_tick(t_k, k)
        resolve(t_k)
    arrivals = np.array(arrivals)
    ticks = DT * np.arange(n_ticks)
    first = np.minimum(np.searchsorted(arrivals, ticks), len(arrivals) - 1)  # a frame stamped at t_k decides t_k
    first_frame = np.where(arrivals[first] >= ticks, arrivals[first] - ticks, np.nan)
    return first_frame, decided, lost_frame_at(arrivals, ticks, 1.0 / mocap.rate)


def figures(first_frame, decided, lost):
    """The printed figures of one replay (its three arrays), as a dict."""
    stats = {}
    for name, values in (("first frame", first_frame), ("decision", decided)):
        values = values[np.isfinite(values)]
        stats[name] = (np.median(values), np.percentile(values, 99), values.max())
    misses = {b: (float(np.mean(~(decided <= DT - b))), float(np.mean(~(decided[~lost] <= DT - b))))
              for b in BUDGETS}
    return {"ticks": len(decided), "lost": float(np.mean(lost)), "stats": stats, "misses": misses}


def report(seed, result):
    lines = [f"seed {seed}: {result['ticks']} ticks, {100 * result['lost']:.2f} % had a frame lost at them"]
    for name, (p50, p99, worst) in result["stats"].items():
        lines.append(f"  tick -> {name:<12} p50 {1e3 * p50:6.2f}  p99 {1e3 * p99:6.2f}  max {1e3 * worst:7.2f} ms")
    p50 = result["stats"]["decision"][0]
    lines.append("  budget b (frame -> command)   misses floor  / goal   without lost-frame ticks   p50 floor / goal")
    for b, (share, kept) in result["misses"].items():
        lines.append(f"  {1e3 * b:4.1f} ms                    {100 * share:8.3f} %  {share / GOAL_MISS_SHARE:6.2f}x"
                     f"   {100 * kept:8.3f} %                 {(p50 + b) / GOAL_P50:6.2f}x")
    return "\n".join(lines)


def table(results, minutes, doc):
    """Markdown of {seed: figures} for `doc`: the decision times and the floors at no budget and at
    DOC_BUDGET, and the command that wrote it."""
    b = f"{1e3 * DOC_BUDGET:g} ms"
    lines = ["| seed | ticks | a frame lost at | tick -> first frame p50 / p99 / max [ms] | tick -> decision p50 / "
             f"p99 / max [ms] | deadline-miss floor, b = 0 | b = {b} | b = {b}, without the lost-frame ticks | "
             f"tick -> command p50 floor, b = {b} |", "|---" * 9 + "|"]
    for seed, result in results.items():
        first, decision = (" / ".join(f"{1e3 * v:.2f}" for v in result["stats"][name]) for name in
                           ("first frame", "decision"))
        misses, p50_floor = result["misses"], result["stats"]["decision"][0] + DOC_BUDGET
        lines.append(f"| {seed} | {result['ticks']} | {100 * result['lost']:.2f} % | {first} | {decision} | "
                     f"{100 * misses[0.0][0]:.3f} % | {100 * misses[DOC_BUDGET][0]:.3f} % | "
                     f"{100 * misses[DOC_BUDGET][1]:.3f} % | {1e3 * p50_floor:.2f} ms |")
    lines += ["", f"`python -m benchmarks.mocap_timing_floor --minutes {minutes:g} --seeds "
              f"{' '.join(map(str, results))} --doc {doc}`: {minutes:g} minutes of the simulated mocap per seed."]
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="mocap time replayed per seed (default 10)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--doc", type=Path, default=None,
                        help="also write the table between the file's <!-- mocap_floor:begin/end --> markers")
    args = parser.parse_args()
    if args.doc:
        try:
            check_marked(args.doc, ["mocap_floor"])  # before ten minutes of replay per seed
        except (ValueError, OSError) as error:
            print(f"mocap_timing_floor: {error}", file=sys.stderr)
            return 1
    results = {}
    for seed in args.seeds:
        results[seed] = figures(*replay(args.minutes, seed))
        print(report(seed, results[seed]), flush=True)
    if args.doc:
        write_marked(args.doc, "mocap_floor", table(results, args.minutes, args.doc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
