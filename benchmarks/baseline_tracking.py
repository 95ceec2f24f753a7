"""Tracking errors of the Jacobian baselines on the simulated robot (prints tables, mm / deg).

    python benchmarks/baseline_tracking.py                       # the docs/baselines.md table
    python benchmarks/baseline_tracking.py --shapes O --modes hybrid --sweep k_p=1,2,3,4,6
    python benchmarks/baseline_tracking.py --speed 2.5 --payloads 0 0.05 0.1
    python benchmarks/baseline_tracking.py --shapes my_path.csv --set friction.base=0.5 --plant-config my_plant.yaml

--shapes takes test shapes (R, O, B, T, line) and CSV trajectory files (t,x,y,z,rx,ry,rz; --speed
plays their path faster). --plant-config / --set run a plant variant (tdcr_sim.plant_options).

Each row is one in-process episode (tdcr_training.rollout): true tip vs reference over the path
(the approach to its start left out); "osc" is the RMS of the position error above 1 Hz after
the first 2 s of the path, with its dominant frequency.
"""

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

from tdcr_controller.jacobian import (
    DEFAULT_DAMPING,
    DEFAULT_K_D,
    DEFAULT_K_FF,
    DEFAULT_K_P,
    DEFAULT_ROTATION_WEIGHT,
    JacobianController,
)
from tdcr_core.trajectories import TEST_SHAPES, load_csv, make_trajectory
from tdcr_sim.plant import PlantDivergedError
from tdcr_sim.plant_options import add_plant_arguments, plant_config_from_args
from tdcr_training.evaluate_tracking import time_scaled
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
    parser.add_argument("--shapes", nargs="+", default=list(TEST_SHAPES),
                        help=f"test shapes ({', '.join(TEST_SHAPES)}) or CSV trajectory files")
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
    add_plant_arguments(parser)
    args = parser.parse_args(argv)
    try:
        trajectories = {shape: _trajectory(shape, args.speed) for shape in args.shapes}
        plant_config = plant_config_from_args(args)
    except (ValueError, FileNotFoundError) as error:  # plant_options.PlantOptionError is a ValueError
        print(f"baseline_tracking: {error}", file=sys.stderr)
        return 1

    gains = {"k_p": args.k_p, "k_ff": args.k_ff, "k_d": args.k_d, "rotation_weight": args.rotation_weight,
             "damping": args.damping}
    sweep_name, sweep_values = args.sweep if args.sweep else (None, [None])
    plant = " ".join([str(args.plant_config or "nominal plant"), *args.plant_set])
    print(f"speed {args.speed}x, day {args.day}, seed {args.seed}, {plant}, gains {gains}")
    header = f"{'payload':>7} {'mode':>11} {'shape':>5}" + (f" {sweep_name:>8}" if sweep_name else "")
    print(header + "   pos mean / max [mm]   rot mean [deg]   osc [mm] @ [Hz]")
    means = {}
    for payload, mode, value, shape in itertools.product(args.payloads, args.modes, sweep_values, args.shapes):
        options = dict(gains, **({sweep_name: value} if sweep_name else {}))
        controller = JacobianController(mode, **options)
        trajectory = trajectories[shape]
        label = f"{payload * 1e3:5.0f} g {mode:>11} {trajectory.name:>5}" + (f" {value:8.3g}" if sweep_name else "")
        try:
            result = run_episode(controller, trajectory, payload=payload, day=args.day, seed=args.seed,
                                 plant_config=plant_config)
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
    return 0


def _trajectory(shape, speed):
    """A test shape, or a CSV file's trajectory with its path played at `speed`."""
    if shape in TEST_SHAPES:
        return make_trajectory(shape, speed=speed)
    if Path(shape).suffix.lower() == ".csv" or Path(shape).exists():
        return time_scaled(load_csv(shape), speed)
    raise ValueError(f"--shapes {shape!r}: neither a test shape ({', '.join(TEST_SHAPES)}) nor a CSV file")


if __name__ == "__main__":
    sys.exit(main())
