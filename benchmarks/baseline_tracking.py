"""Tracking errors of the Jacobian baselines on the simulated robot (prints tables, mm / deg).

    python benchmarks/baseline_tracking.py                       # the docs/baselines.md table
    python benchmarks/baseline_tracking.py --shapes O --modes hybrid --sweep k_p=1,2,3,4,6
    python benchmarks/baseline_tracking.py --speed 2.5 --payloads 0 0.05 0.1

Each row is one in-process episode (tdcr_training.rollout): true tip vs reference over the path
(the approach to its start left out); "osc" is the RMS of the position error above 1 Hz after
the first 2 s of the path, with its dominant frequency.
"""

import argparse
import itertools

import numpy as np

from tdcr_controller.jacobian import (
    DEFAULT_DAMPING,
    DEFAULT_K_D,
    DEFAULT_K_FF,
    DEFAULT_K_P,
    DEFAULT_ROTATION_WEIGHT,
    JacobianController,
)
from tdcr_controller.trajectories import TEST_SHAPES, make_trajectory
from tdcr_driver.plant import PlantDivergedError
from tdcr_training.rollout import run_episode, tracking_summary


def _sweep(values):
    name, _, numbers = values.partition("=")
    if name not in ("k_p", "k_ff", "k_d", "rotation_weight", "damping") or not numbers:
        raise argparse.ArgumentTypeError("--sweep takes NAME=v1,v2,... with NAME one of k_p, k_ff, k_d, "
                                         "rotation_weight, damping")
    return name, [float(v) for v in numbers.split(",")]


def main(argv=None):
    import torch

    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", nargs="+", default=list(TEST_SHAPES))
    parser.add_argument("--modes", nargs="+", default=["feedforward", "feedback", "hybrid"])
    parser.add_argument("--payloads", nargs="+", type=float, default=[0.0, 0.1], help="tip payloads [kg]")
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--day", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--k-p", type=float, default=DEFAULT_K_P)
    parser.add_argument("--k-ff", type=float, default=DEFAULT_K_FF)
    parser.add_argument("--k-d", type=float, default=DEFAULT_K_D)
    parser.add_argument("--rotation-weight", type=float, default=DEFAULT_ROTATION_WEIGHT)
    parser.add_argument("--damping", type=float, default=DEFAULT_DAMPING)
    parser.add_argument("--sweep", type=_sweep, help="NAME=v1,v2,...: one row per value")
    args = parser.parse_args(argv)

    gains = {"k_p": args.k_p, "k_ff": args.k_ff, "k_d": args.k_d, "rotation_weight": args.rotation_weight,
             "damping": args.damping}
    sweep_name, sweep_values = args.sweep if args.sweep else (None, [None])
    print(f"speed {args.speed}x, day {args.day}, seed {args.seed}, gains {gains}")
    header = f"{'payload':>7} {'mode':>11} {'shape':>5}" + (f" {sweep_name:>8}" if sweep_name else "")
    print(header + "   pos mean / max [mm]   rot mean [deg]   osc [mm] @ [Hz]")
    means = {}
    for payload, mode, value, shape in itertools.product(args.payloads, args.modes, sweep_values, args.shapes):
        options = dict(gains, **({sweep_name: value} if sweep_name else {}))
        controller = JacobianController(mode, **options)
        trajectory = make_trajectory(shape, speed=args.speed)
        label = f"{payload * 1e3:5.0f} g {mode:>11} {shape:>5}" + (f" {value:8.3g}" if sweep_name else "")
        try:
            result = run_episode(controller, trajectory, payload=payload, day=args.day, seed=args.seed)
        except PlantDivergedError:
            print(f"{label}   diverged (the robot folded over)")
            continue
        s = tracking_summary(result)
        means.setdefault((payload, mode, value), []).append((s["position_mean"], s["rotation_mean"]))
        print(f"{label}   {s['position_mean'] * 1e3:8.2f} / {s['position_max'] * 1e3:6.2f}"
              f"   {np.degrees(s['rotation_mean']):12.2f}   {s['oscillation_rms'] * 1e3:8.2f} @ "
              f"{s['oscillation_frequency']:.2f}", flush=True)
    if len(args.shapes) > 1:
        print("\nmean over shapes")
        for (payload, mode, value), rows in means.items():
            p, r = np.mean(rows, axis=0)
            extra = f" {sweep_name}={value:g}" if sweep_name else ""
            print(f"{payload * 1e3:5.0f} g {mode:>11}{extra}: {p * 1e3:.2f} mm / {np.degrees(r):.2f} deg "
                  f"({len(rows)} shapes)")


if __name__ == "__main__":
    main()
