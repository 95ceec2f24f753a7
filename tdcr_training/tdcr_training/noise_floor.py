"""The mocap's noise floor under the dynamics report's first-step errors (simulated robot).

    python -m tdcr_training.noise_floor --data datasets/paper --out reports/noise_floor [--workers 2]

A one-step prediction is scored against the measured tip pose o_{t+1}, which carries the
mocap's noise (plant.yaml `mocap`), so even a perfect model scores above zero. For every
episode of the held-out splits (test, traj, date) this reruns the recorded episode from its
campaign plan (manifest.json; the rerun must reproduce the bag's tip poses and motor lengths
exactly, or the bag is refused) and measures each tick a second time as the bridge would with
a mocap free of noise (same frames, dropouts and delays: tdcr_training.rollout, noise_free).
With c_t that noise-free measurement, it scores three predictions of o_{t+1} on every pair of
consecutive ticks measured both ways:

- no motion: o_t (the report's yardstick);
- the residual floor: o_t moved by the noise-free step (position o_t + c_{t+1} - c_t, rotation
  R(c_{t+1}) R(c_t)^-1 R(o_t)): a perfect residual model o_{t+1} = o_t + f(...) that carries the
  noise of its input o_t into its prediction, as it does unless f learns to filter it;
- the floor: c_{t+1}, what a perfect model scores (the noise of o_{t+1} is independent of
  everything before it).

Each is also given as a ratio to no motion, the scale of the first-step goal
(docs/dynamics.md). Output: <out>/report.md and <out>/results.json.
"""

import argparse
import json
import multiprocessing
import os
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from tdcr_core import bags
from tdcr_core.observation import LENGTHS, TIP_POSITION, TIP_ROTVEC, rotation_error

SPLITS = ("test", "traj", "date")
PREDICTIONS = {
    "no_motion": "no motion (o_{t+1} = o_t)",
    "residual_floor": "the residual floor (o_t + c_{t+1} - c_t)",
    "floor": "the floor (c_{t+1})",
}


class ReproductionError(ValueError):
    """A bag that its campaign plan does not reproduce."""


def episode_errors(result) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Position [m] and rotation [rad] errors of the three predictions (module docstring) of every
    o_{t+1} whose tick and the one before were measured both ways, for one
    tdcr_training.rollout.RolloutResult run with noise_free."""
    measured = result.pose_valid & np.isfinite(result.noise_free_pose).all(axis=1)
    rows = np.nonzero(measured[:-1] & measured[1:])[0]
    p, rotvec = result.obs[:, TIP_POSITION], result.obs[:, TIP_ROTVEC]
    clean_p, clean_rotvec = result.noise_free_pose[:, :3], result.noise_free_pose[:, 3:]
    clean_step = Rotation.from_rotvec(clean_rotvec[rows + 1]) * Rotation.from_rotvec(clean_rotvec[rows]).inv()
    predictions = {
        "no_motion": (p[rows], rotvec[rows]),
        "residual_floor": (p[rows] + clean_p[rows + 1] - clean_p[rows],
                           (clean_step * Rotation.from_rotvec(rotvec[rows])).as_rotvec()),
        "floor": (clean_p[rows + 1], clean_rotvec[rows + 1]),
    }
    return {name: (np.linalg.norm(position - p[rows + 1], axis=1), rotation_error(rot, rotvec[rows + 1]))
            for name, (position, rot) in predictions.items()}


def check_reproduced(result, recording, bag: str) -> None:
    """ReproductionError unless the rerun's measured tip positions and motor lengths are the bag's."""
    recorded_tip = recording.streams["tip_pose"].fields["position"]
    recorded_lengths = recording.streams["motor_state"].fields["position"]
    rerun_tip = result.obs[result.pose_valid][:, TIP_POSITION]
    rerun_lengths = result.obs[:, LENGTHS]
    if rerun_tip.shape != recorded_tip.shape or rerun_lengths.shape != recorded_lengths.shape:
        raise ReproductionError(f"{bag}: the rerun of its plan gives {len(rerun_lengths)} ticks with "
                                f"{len(rerun_tip)} tip poses, the bag holds {len(recorded_lengths)} and "
                                f"{len(recorded_tip)} (recorded with another plan or plant)")
    off = max(np.abs(rerun_tip - recorded_tip).max(initial=0.0), np.abs(rerun_lengths - recorded_lengths).max())
    if off > 0.0:
        raise ReproductionError(f"{bag}: the rerun of its plan differs from the bag by up to {off * 1e3:.3g} mm "
                                "(recorded with another plan or plant)")


def _rerun(job):
    from tdcr_training.campaign import simulate

    spec, bag_dir = job
    result = simulate(spec, noise_free=True)
    check_reproduced(result, bags.read_bag(bag_dir / spec.bag), spec.bag)
    return spec.bag, episode_errors(result)


def measure(data: Path, splits=SPLITS, workers: int = 1, progress: bool = True) -> dict:
    """Rerun every episode of `splits` and return the report's figures: per split the episodes,
    the scored pairs and, per prediction, mean position [m] and rotation [rad] error."""
    from tdcr_training.campaign import planned_specs
    from tdcr_training.dataset import load_splits

    specs = planned_specs(data)
    chosen = load_splits(data, workers=workers, log=lambda *_: None)
    members = {split: sorted({e.tags["bag"] for e in chosen[split]}) for split in splits}
    missing = sorted(bag for names in members.values() for bag in names if bag not in specs)
    if missing:
        raise ReproductionError(f"{data / 'manifest.json'}: no plan for {', '.join(missing)}")
    jobs = [(specs[bag], data) for bag in sorted({bag for names in members.values() for bag in names})]
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with multiprocessing.get_context("spawn").Pool(max(1, min(workers, len(jobs)))) as pool:
        errors = dict(tqdm(pool.imap_unordered(_rerun, jobs), total=len(jobs), desc="episodes", unit="ep",
                           disable=not progress))
    figures = {}
    for split, names in members.items():
        pairs = {name: tuple(np.concatenate([errors[bag][name][i] for bag in names]) for i in (0, 1))
                 for name in PREDICTIONS}
        figures[split] = {"episodes": len(names), "pairs": int(len(pairs["no_motion"][0])),
                          **{name: {"position": float(e_p.mean()), "rotation": float(e_r.mean())}
                             for name, (e_p, e_r) in pairs.items()}}
    return figures


def markdown(figures: dict, data: Path, mocap: dict) -> str:
    """The report: one table of the three predictions per split, in mm / deg and as ratios to no motion."""
    lines = ["# The mocap's noise floor under the first-step errors", "",
             f"Generated {datetime.now(UTC).isoformat(timespec='seconds')} by `python -m tdcr_training.noise_floor` "
             f"from `{data}`: every episode of the splits rerun from its campaign plan (each reproduces its bag "
             "exactly) and measured a second time without mocap noise (c_t). Simulated mocap: "
             f"{mocap['rate']:g} Hz, {mocap['position_noise_std'] * 1e3:g} mm and "
             f"{mocap['rotation_noise_std_deg']:g} deg noise per axis, resampled to the ticks by the bridge.", "",
             "Mean error of each prediction of the measured o_{t+1} (mm / deg, and position as a ratio to no motion):",
             "", "| split | episodes | pairs | " + " | ".join(PREDICTIONS.values()) + " |",
             "|---|---|---|" + "---|" * len(PREDICTIONS)]
    for split, row in figures.items():
        base = row["no_motion"]["position"]
        cells = [f"{row[name]['position'] * 1e3:.2f} / {np.degrees(row[name]['rotation']):.2f}° "
                 f"({row[name]['position'] / base:.2f}x)" for name in PREDICTIONS]
        lines.append(f"| {split} | {row['episodes']} | {row['pairs']} | " + " | ".join(cells) + " |")
    lines += ["", "A model scored against the mocap cannot go below the floor on average; a residual model that "
              "does not filter the noise of its input o_t cannot go below the residual floor.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """The command; returns the exit status (1, with one line naming the bag or file, on bad input)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="bag directory of a campaign (with manifest.json)")
    parser.add_argument("--out", type=Path, required=True, help="report directory (report.md, results.json)")
    parser.add_argument("--splits", nargs="+", choices=SPLITS, default=list(SPLITS))
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    from tdcr_sim.plant import PlantConfig

    try:
        figures = measure(args.data, args.splits, args.workers, progress=not args.no_progress)
    except (ValueError, FileNotFoundError) as error:  # a refused bag, plan or dataset, named
        print(f"noise_floor: {error}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(figures, indent=1))
    (args.out / "report.md").write_text(markdown(figures, args.data, PlantConfig.load()["mocap"]))
    print(f"noise_floor: {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
