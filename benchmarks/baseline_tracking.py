"""Tracking errors of the Jacobian baselines on the simulated robot (prints tables, mm / deg).

    python benchmarks/baseline_tracking.py --doc docs/baselines.md --workers 2   # every table of docs/baselines.md
    python benchmarks/baseline_tracking.py --shapes O --modes hybrid --sweep k_p=1,2,3,4,6
    python benchmarks/baseline_tracking.py --speed 2.5 --payloads 0 0.05 0.1
    python benchmarks/baseline_tracking.py --shapes my_path.csv --set friction.base=0.5 --plant-config my_plant.yaml

--shapes takes test shapes (R, O, B, T, line) and CSV trajectory files (t,x,y,z,rx,ry,rz; --speed
plays their path faster). --plant-config / --set run a plant variant (tdcr_sim.plant_options).

Each row is one in-process episode (tdcr_training.rollout): true tip vs reference over the path
(the approach to its start left out); "osc" is the RMS of the position error above 1 Hz after
the first 2 s of the path, with its dominant frequency.

--doc runs the tables of docs/baselines.md (DOC_TABLES: the gain tuning, the payloads and the
oscillation per shape, the speeds) with --day, --seed and the plant options, and writes each
between its <!-- baselines:NAME:begin --> and <!-- baselines:NAME:end --> markers; an episode
two tables share runs once.
"""

import argparse
import contextlib
import itertools
import multiprocessing
import sys
from dataclasses import dataclass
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
from tdcr_core.doc_markers import check_marked, write_marked
from tdcr_core.trajectories import BASE_SPEED, TEST_SHAPES, load_csv, make_trajectory
from tdcr_sim.plant_options import add_plant_arguments, plant_config_from_args
from tdcr_training.evaluate_tracking import time_scaled

MODES = ("feedforward", "feedback", "hybrid")
GAINS = ("k_p", "k_ff", "k_d", "rotation_weight", "damping")
DEFAULT_GAINS = {"k_p": DEFAULT_K_P, "k_ff": DEFAULT_K_FF, "k_d": DEFAULT_K_D,
                 "rotation_weight": DEFAULT_ROTATION_WEIGHT, "damping": DEFAULT_DAMPING}
# The tuning table of docs/baselines.md: hybrid at these (k_p, lambda, w), every test shape at 0 and 100 g.
TUNING = ((3, 1, DEFAULT_ROTATION_WEIGHT), (3, 2, DEFAULT_ROTATION_WEIGHT), (4, 0.5, DEFAULT_ROTATION_WEIGHT),
          (4, 1, DEFAULT_ROTATION_WEIGHT), (4, 2, DEFAULT_ROTATION_WEIGHT), (4, 1, 0.0),
          (4.5, 1, DEFAULT_ROTATION_WEIGHT), (5, 1, DEFAULT_ROTATION_WEIGHT), (5, 2, DEFAULT_ROTATION_WEIGHT),
          (6, 1, DEFAULT_ROTATION_WEIGHT), (8, 1, DEFAULT_ROTATION_WEIGHT))
DOC_PAYLOADS = (0.0, 0.05, 0.1)  # [kg]
DOC_SPEEDS = (1.0, 1.7, 2.5)


@dataclass(frozen=True)
class Case:
    """One episode: a Jacobian mode with its gains ((name, value) pairs) on a shape (a test shape or
    a CSV file) at a payload [kg] and speed factor."""

    mode: str
    shape: str
    payload: float = 0.0
    speed: float = 1.0
    gains: tuple = tuple(DEFAULT_GAINS.items())


def gains(**changed) -> tuple:
    """The default gains with `changed` ones, as a Case's gains."""
    return tuple({**DEFAULT_GAINS, **changed}.items())


def run_case(case: Case, day: int = 0, seed: int = 0, plant_config=None) -> dict | None:
    """The case's errors (tdcr_training.rollout.tracking_summary, mm / deg), or None where the plant
    diverged (the robot folded over)."""
    import torch

    from tdcr_sim.plant import PlantDivergedError
    from tdcr_training.rollout import run_episode, tracking_summary

    torch.set_num_threads(1)
    try:
        result = run_episode(JacobianController(case.mode, **dict(case.gains)), _trajectory(case.shape, case.speed),
                             payload=case.payload, day=day, seed=seed, plant_config=plant_config)
    except PlantDivergedError:
        return None
    s = tracking_summary(result)
    return {"position_mean": 1e3 * s["position_mean"], "position_max": 1e3 * s["position_max"],
            "rotation_mean": float(np.degrees(s["rotation_mean"])), "oscillation_rms": 1e3 * s["oscillation_rms"],
            "oscillation_hz": s["oscillation_frequency"]}


def _run_star(job):
    return job[0], run_case(*job)


def run_cases(cases, workers: int = 1, day: int = 0, seed: int = 0, plant_config=None) -> dict:
    """{case: run_case(case)} for the distinct cases, in `workers` processes, with a progress bar."""
    from tqdm import tqdm

    jobs = [(case, day, seed, plant_config) for case in dict.fromkeys(cases)]
    results = {}
    with tqdm(total=len(jobs), desc="episodes", dynamic_ncols=True) as bar, contextlib.ExitStack() as stack:
        if workers > 1:
            finished = stack.enter_context(multiprocessing.get_context("spawn").Pool(workers)).imap_unordered(
                _run_star, jobs)
        else:
            finished = map(_run_star, jobs)
        for case, result in finished:
            results[case] = result
            bar.update()
    return results


# ----------------------------------------------------------------------------- the tables of docs/baselines.md
def _mean(results, cases) -> str:
    """Mean position / rotation error over the cases, or how many diverged."""
    rows = [results[case] for case in cases]
    diverged = sum(row is None for row in rows)
    if diverged:
        return f"{diverged} of {len(rows)} diverged"
    return (f"{np.mean([r['position_mean'] for r in rows]):.2f} mm / "
            f"{np.mean([r['rotation_mean'] for r in rows]):.2f} deg")


def _mm(value) -> str:
    """A length [mm] with its hundredths below 10 mm, its tenths below 100 mm."""
    return f"{value:.2f}" if value < 10 else f"{value:.1f}" if value < 100 else f"{value:.0f}"


def _errors(row) -> str:
    return "diverged" if row is None else (f"{_mm(row['position_mean'])} / {_mm(row['position_max'])}, "
                                           f"{row['rotation_mean']:.2f} deg")


def _oscillation(row) -> str:
    return "diverged" if row is None else f"{_mm(row['oscillation_rms'])} @ {row['oscillation_hz']:.1f}"


def _tuning_case(k_p, damping, weight, shape, payload):
    return Case("hybrid", shape, payload, gains=gains(k_p=k_p, damping=damping, rotation_weight=weight))


def tuning_table(results) -> str:
    lines = ["| k_p [1/s] | lambda | w [m/rad] | 0 g: mean over the shapes | 0 g, \"O\": oscillation [mm] @ [Hz] "
             "| 100 g: mean over the shapes | 100 g: largest error [mm] |", "|---|---|---|---|---|---|---|"]
    for k_p, damping, weight in TUNING:
        cells = [_mean(results, [_tuning_case(k_p, damping, weight, s, p) for s in TEST_SHAPES]) for p in (0.0, 0.1)]
        heavy = [results[_tuning_case(k_p, damping, weight, s, 0.1)] for s in TEST_SHAPES]
        largest = "-" if any(r is None for r in heavy) else f"{max(r['position_max'] for r in heavy):.0f}"
        if gains(k_p=k_p, damping=damping, rotation_weight=weight) == gains():  # the shipped gains
            cells[0] = f"**{cells[0]}**"
        ring = _oscillation(results[_tuning_case(k_p, damping, weight, "O", 0.0)])
        lines.append(f"| {k_p:g} | {damping:g} | {weight:g} | {cells[0]} | {ring} | {cells[1]} | {largest} |")
    return "\n".join(lines)


def payload_table(results) -> str:
    lines = [f"| payload | controller | {' | '.join(TEST_SHAPES)} | mean |", "|---" * (len(TEST_SHAPES) + 3) + "|"]
    for payload, mode in itertools.product(DOC_PAYLOADS, MODES):
        cases = [Case(mode, shape, payload) for shape in TEST_SHAPES]
        lines.append(f"| {payload * 1e3:.0f} g | {mode} | " + " | ".join(_errors(results[c]) for c in cases)
                     + f" | **{_mean(results, cases)}** |")
    return "\n".join(lines)


def oscillation_table(results) -> str:
    lines = [f"| payload | controller | {' | '.join(TEST_SHAPES)} |", "|---" * (len(TEST_SHAPES) + 2) + "|"]
    for payload, mode in itertools.product(DOC_PAYLOADS, MODES):
        lines.append(f"| {payload * 1e3:.0f} g | {mode} | "
                     + " | ".join(_oscillation(results[Case(mode, shape, payload)]) for shape in TEST_SHAPES) + " |")
    return "\n".join(lines)


def speed_table(results) -> str:
    lines = [f"| speed | {' | '.join(MODES)} |", "|---" * (len(MODES) + 1) + "|"]
    for speed in DOC_SPEEDS:
        lines.append(f"| {speed:.1f}x ({1e3 * BASE_SPEED * speed:.0f} mm/s) | "
                     + " | ".join(_mean(results, [Case(m, s, 0.0, speed) for s in TEST_SHAPES]) for m in MODES) + " |")
    return "\n".join(lines)


# name -> (the cases the table needs, the table of their results)
DOC_TABLES = {
    "tuning": ([_tuning_case(*variant, shape, payload) for variant in TUNING for payload in (0.0, 0.1)
                for shape in TEST_SHAPES], tuning_table),
    "payloads": ([Case(m, s, p) for p in DOC_PAYLOADS for m in MODES for s in TEST_SHAPES], payload_table),
    "oscillation": ([Case(m, s, p) for p in DOC_PAYLOADS for m in MODES for s in TEST_SHAPES], oscillation_table),
    "speeds": ([Case(m, s, 0.0, v) for v in DOC_SPEEDS for m in MODES for s in TEST_SHAPES], speed_table),
}


def write_doc_tables(doc: Path, workers: int, day: int, seed: int, plant_config, caption: str) -> None:
    """Run every case of DOC_TABLES once and write each table between its markers in `doc`."""
    results = run_cases([case for cases, _ in DOC_TABLES.values() for case in cases], workers, day, seed, plant_config)
    for name, (_, table) in DOC_TABLES.items():
        text = f"{table(results)}\n\n{caption}"
        print(f"\n{name}\n{text}")
        write_marked(doc, f"baselines:{name}", text)


# ----------------------------------------------------------------------------- command line
def _sweep(values):
    name, _, numbers = values.partition("=")
    if name not in GAINS or not numbers:
        raise argparse.ArgumentTypeError(f"--sweep takes NAME=v1,v2,... with NAME one of {', '.join(GAINS)}")
    return name, [float(v) for v in numbers.split(",")]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shapes", nargs="+", default=list(TEST_SHAPES),
                        help=f"test shapes ({', '.join(TEST_SHAPES)}) or CSV trajectory files")
    parser.add_argument("--modes", nargs="+", default=list(MODES))
    parser.add_argument("--payloads", nargs="+", type=float, default=[0.0, 0.1], help="tip payloads [kg]")
    parser.add_argument("--speed", type=float, default=1.0)
    parser.add_argument("--day", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    for name in GAINS:
        parser.add_argument(f"--{name.replace('_', '-')}", type=float, default=DEFAULT_GAINS[name])
    parser.add_argument("--sweep", type=_sweep, help="NAME=v1,v2,...: one row per value")
    parser.add_argument("--doc", type=Path, default=None,
                        help="run the tables of docs/baselines.md and write them into this file (module docstring)")
    parser.add_argument("--workers", type=int, default=1, help="episodes run in parallel processes")
    add_plant_arguments(parser)
    args = parser.parse_args(argv)
    try:
        # a clear line for a bad shape before any episode, and the name each row shows
        shown = {shape: _trajectory(shape, args.speed).name for shape in args.shapes}
        plant_config = plant_config_from_args(args)
        if args.doc:
            if not args.doc.exists():
                raise FileNotFoundError(f"--doc {args.doc} does not exist")
            check_marked(args.doc, [f"baselines:{name}" for name in DOC_TABLES])
    except (ValueError, FileNotFoundError) as error:  # plant_options.PlantOptionError is a ValueError
        print(f"baseline_tracking: {error}", file=sys.stderr)
        return 1
    plant = " ".join([str(args.plant_config or "nominal plant"), *args.plant_set])
    caption = f"Day {args.day}, seed {args.seed}, {plant}."
    if args.doc:
        write_doc_tables(args.doc, args.workers, args.day, args.seed, plant_config, caption)
        return 0

    chosen = {name: getattr(args, name) for name in GAINS}
    sweep_name, sweep_values = args.sweep if args.sweep else (None, [None])
    print(f"speed {args.speed}x, day {args.day}, seed {args.seed}, {plant}, gains {chosen}")
    def case(payload, mode, value, shape):
        changed = {sweep_name: value} if sweep_name else {}
        return Case(mode, shape, payload, args.speed, tuple({**chosen, **changed}.items()))

    cases = {key: case(*key) for key in itertools.product(args.payloads, args.modes, sweep_values, args.shapes)}
    results = run_cases(cases.values(), args.workers, args.day, args.seed, plant_config)
    header = f"{'payload':>7} {'mode':>11} {'shape':>5}" + (f" {sweep_name:>8}" if sweep_name else "")
    print(header + "   pos mean / max [mm]   rot mean [deg]   osc [mm] @ [Hz]")
    for (payload, mode, value, shape), case in cases.items():
        label = (f"{payload * 1e3:5.0f} g {mode:>11} {shown[shape]:>5}"
                 + (f" {value:8.3g}" if sweep_name else ""))
        s = results[case]
        if s is None:
            print(f"{label}   diverged (the robot folded over)")
            continue
        print(f"{label}   {s['position_mean']:8.2f} / {s['position_max']:6.2f}   {s['rotation_mean']:12.2f}   "
              f"{s['oscillation_rms']:8.2f} @ {s['oscillation_hz']:.2f}")
    if len(args.shapes) > 1:
        print("\nmean over shapes")
        for payload, mode, value in itertools.product(args.payloads, args.modes, sweep_values):
            extra = f" {sweep_name}={value:g}" if sweep_name else ""
            print(f"{payload * 1e3:5.0f} g {mode:>11}{extra}: "
                  f"{_mean(results, [cases[(payload, mode, value, s)] for s in args.shapes])}")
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
