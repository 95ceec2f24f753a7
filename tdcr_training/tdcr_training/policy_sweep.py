"""Train variants of the policy through one dynamics model, measure each on the simulated robot, write the table.

    python -m tdcr_training.policy_sweep delay --data runs/cpu/bags --doc docs/neural_policy.md
    python -m tdcr_training.policy_sweep delay rotation_tolerance --data runs/cpu/bags --workers 2
    python -m tdcr_training.policy_sweep delay rotation_tolerance --table-only --doc docs/neural_policy.md

A sweep is a list of rows in tdcr_training/config/policy_sweeps.yaml (or --sweeps-file), each a
label, a training seed and train_policy overrides of the cpu preset, after the overrides every
row of the sweep shares (the sweep's own `set`, if any). Every row runs:
  1. train_policy --model MODEL --config cpu SET train.seed=SEED, exported to its own copy of MODEL
  2. evaluate_tracking --controllers neural --seeds 0 --speeds 1.0 1.7 2.5 (with the payload study)
  3. held_target: the steady-state error on the held target off the axis
in <out>/<row>/, a directory named by the row's overrides (two sweeps that share a row share its
run), with each step's output in log.txt and the row's figures in row.json. A row whose row.json
exists is not run again, and an interrupted training resumes from its last checkpoint, so a sweep
stopped at any point continues where it was. Several sweeps run as one pool of rows (a row they
share runs once). Each sweep's figures are collected in <results>/<sweep>.json (default
docs/results/cpu/policy_sweeps, committed), written after every row; its table is printed and, with
--doc, written between <!-- sweep:<sweep>:begin --> and <!-- sweep:<sweep>:end -->, followed by
the rows not run yet. --table-only runs nothing: it collects what the rows in --out measured, if any,
and writes the tables.

Each row trains and evaluates on one core, one torch thread (its row.json records both wall times,
train_s and evaluate_s); --workers runs rows side by side.
"""

import argparse
import contextlib
import json
import multiprocessing
import re
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from tdcr_core.doc_markers import write_marked
from tdcr_core.resources import config_path, shipped_model_dir
from tdcr_training import checkpoints

SWEEPS = config_path("tdcr_training", "policy_sweeps.yaml")
SPEEDS = ("1.0", "1.7", "2.5")
PAYLOADS_G = (50, 100)
ROW_FILE = "row.json"
RESULTS = Path("docs/results/cpu/policy_sweeps")


def load_sweep(path: str | Path, name: str) -> dict:
    """The sweep `name` of a sweeps file: {"column": header of the label column, "rows": [{"label", "seed",
    "set"}, ...]}. A sweep's own `set` (optional) goes before every row's: the settings its rows share."""
    sweeps = yaml.safe_load(Path(path).read_text())
    if not isinstance(sweeps, dict) or name not in sweeps:
        raise ValueError(f"{path}: no sweep {name!r} (sweeps: {sorted(sweeps or {})})")
    sweep = sweeps[name]
    if not isinstance(sweep, dict) or not set(sweep) <= {"column", "set", "rows"} or not isinstance(
            sweep.get("set", []), list):
        raise ValueError(f"{path}: {name} may have only column, set (a list of key=value) and rows")
    for k, row in enumerate(sweep.get("rows") or []):
        if not isinstance(row, dict) or set(row) != {"label", "seed", "set"} or not isinstance(row["set"], list):
            raise ValueError(f"{path}: {name}.rows[{k}] must have exactly label, seed and set (a list of key=value)")
    if not sweep.get("rows") or not isinstance(sweep.get("column"), str):
        raise ValueError(f"{path}: {name} needs a column (str) and rows")
    shared = sweep.get("set", [])
    return {"column": sweep["column"], "rows": [{**row, "set": [*shared, *row["set"]]} for row in sweep["rows"]]}


def overrides(row: dict) -> list[str]:
    """The row's train_policy overrides: its `set` and its training seed."""
    return [*row["set"], f"train.seed={row['seed']}"]


def row_dir_name(row: dict) -> str:
    """A directory name that the row's overrides decide (rows of two sweeps with the same
    overrides share one run)."""
    return re.sub(r"[^A-Za-z0-9._=-]+", "-", "_".join(overrides(row)))


def run_row(row: dict, directory: Path, model: Path, data: Path) -> dict:
    """Train, evaluate and measure one row in `directory`; returns (and writes) its figures."""
    import torch

    from tdcr_training import evaluate_tracking, held_target, train_policy

    torch.set_num_threads(1)
    directory.mkdir(parents=True, exist_ok=True)
    run, row_model, tracking = directory / "policy", directory / "model", directory / "tracking"
    started = time.monotonic()
    with open(directory / "log.txt", "a") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        train_args = ["--model", str(model), "--config", "cpu", "--out", str(run), "--export", str(row_model),
                      "--no-progress", f"data.path={data}", *overrides(row)]
        if (run / "last.pt").exists():
            train_args.append("--resume")
        if train_policy.main(train_args) != 0:
            raise RuntimeError(f"{directory}: train_policy failed (see {directory / 'log.txt'})")
        trained = time.monotonic()
        if evaluate_tracking.main(["--model", str(row_model), "--out", str(tracking), "--controllers", "neural",
                                   "--seeds", "0", "--speeds", *SPEEDS, "--no-progress"]) != 0:
            raise RuntimeError(f"{directory}: evaluate_tracking failed (see {directory / 'log.txt'})")
        held_m, held_rad = held_target.steady_state_error(row_model)
    figures = row_figures(json.loads((tracking / "results.json").read_text()))
    result = {**row, "directory": directory.name, **figures, "held_target_mm": 1e3 * held_m,
              "held_target_deg": float(np.degrees(held_rad)),
              "train_s": trained - started, "evaluate_s": time.monotonic() - trained}
    (directory / ROW_FILE).write_text(json.dumps(result, indent=1) + "\n")
    return result


def row_figures(results: list[dict]) -> dict:
    """The figures of one row from evaluate_tracking's results.json: the speed study's cells, and at
    1.0x per payload the oscillation (RMS above 1 Hz, mean over the episodes that ran to the end;
    None if none did) and the episodes stopped."""
    from tdcr_training.evaluate_tracking import error_cell, matching, no_payload, ran_oscillation

    at_1x = [r for r in results if r["speed"] == 1.0]
    oscillation, stopped = {}, {}
    for grams in (0, *PAYLOADS_G):
        episodes = matching(at_1x, payload=grams / 1e3)
        oscillation[f"{grams} g"] = ran_oscillation(episodes)
        stopped[f"{grams} g"] = [sum(r["status"] == "stopped" for r in episodes), len(episodes)]
    return {"speeds": {s: error_cell(matching(no_payload(results), speed=float(s))) for s in SPEEDS},
            "oscillation_rms_mm": oscillation, "stopped": stopped}


def table(sweep: dict, rows: list[dict]) -> str:
    """The markdown table of a sweep's rows, in the sweep's order, and the rows not run yet."""
    done = {result["directory"]: result for result in rows}
    heavy = f"{PAYLOADS_G[-1]} g"
    episodes = {f"{g} g": rows[0]["stopped"][f"{g} g"][1] if rows else 0 for g in PAYLOADS_G}
    lines = [f"| {sweep['column']} | training seed | " + " | ".join(f"{s}x" for s in SPEEDS)
             + " | RMS above 1 Hz at 0 g [mm] | " + " | ".join(f"stopped at {g} (of {n})" for g, n in episodes.items())
             + f" | RMS above 1 Hz at {heavy}, the episodes that ran [mm] | held target |",
             "|---" * (len(SPEEDS) + 5 + len(PAYLOADS_G)) + "|"]
    for row in sweep["rows"]:
        result = done.get(row_dir_name(row))
        if result is None:
            continue
        rms = {key: "-" if value is None else f"{value:.2f}" for key, value in result["oscillation_rms_mm"].items()}
        lines.append(f"| {row['label']} | {row['seed']} | " + " | ".join(result["speeds"][s] for s in SPEEDS)
                     + f" | {rms['0 g']} | " + " | ".join(str(result["stopped"][f"{g} g"][0]) for g in PAYLOADS_G)
                     + f" | {rms[heavy]} | {result['held_target_mm']:.2f} / {result['held_target_deg']:.2f}° |")
    missing = [f"{row['label']} (seed {row['seed']})" for row in sweep["rows"] if row_dir_name(row) not in done]
    if missing:
        lines += ["", "Not run yet: " + "; ".join(missing) + "."]
    return "\n".join(lines)


def _run_star(args):
    return run_row(*args)


def main(argv: list[str] | None = None) -> int:
    """The policy_sweep command (module docstring); returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", nargs="+", metavar="sweep", help="sweep names in --sweeps-file, run together")
    parser.add_argument("--sweeps-file", type=Path, default=SWEEPS, help=f"sweeps file (default {SWEEPS})")
    parser.add_argument("--data", type=Path, help="bags directory the policies train on (data.path)")
    parser.add_argument("--model", type=Path, default=shipped_model_dir(),
                        help="model directory with the dynamics model (default: the shipped one)")
    parser.add_argument("--out", type=Path, default=Path("runs/policy_sweeps"), help="run directory of the rows")
    parser.add_argument("--results", type=Path, default=RESULTS,
                        help=f"directory of the sweeps' figures, <sweep>.json (default {RESULTS})")
    parser.add_argument("--doc", type=Path, default=None, help="markdown file with the sweeps' markers")
    parser.add_argument("--workers", type=int, default=1, help="rows run side by side")
    parser.add_argument("--rows", type=int, default=None, help="run only the first N rows of each sweep")
    parser.add_argument("--table-only", action="store_true",
                        help="run nothing: collect what the rows in --out measured and write the tables")
    args = parser.parse_args(argv)
    if not args.table_only and args.data is None:
        parser.error("--data is needed to train (or use --table-only)")
    try:
        sweeps = {name: load_sweep(args.sweeps_file, name) for name in args.sweeps}
        stored = {name: _read_results(args.results, name) for name in sweeps}
        if not args.table_only:
            checkpoints.check_output_dir(args.out, "--out")
        stored = _sweep(sweeps, stored, args, run=not args.table_only)
        for name, sweep in sweeps.items():
            text = table(sweep, stored[name])
            if args.doc:
                write_marked(args.doc, f"sweep:{name}", text)
            print(f"{name}:\n{text}\n")
    except (ValueError, RuntimeError, OSError, yaml.YAMLError) as error:
        print(f"policy_sweep: {checkpoints.error_line(error)}", file=sys.stderr)
        return 1
    return 0


def _read_results(directory, name):
    path = Path(directory) / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else []


def _sweep(sweeps, stored, args, run=True):
    """Collect what the rows of `sweeps` in --out have measured (their figures taken anew from
    their evaluation) and, with `run`, run the rows not done yet, each once however many sweeps
    have it; every sweep's results are written after each row. Returns each sweep's figures,
    those stored before included."""
    known = {name: {result["directory"]: result for result in rows} for name, rows in stored.items()}
    pending = {}  # directory -> (row, directory, model, data), in the order of the sweeps
    for name, sweep in sweeps.items():
        for row in sweep["rows"][: args.rows]:
            directory = args.out / row_dir_name(row)
            if (directory / ROW_FILE).exists():
                evaluation = directory / "tracking" / "results.json"
                figures = row_figures(json.loads(evaluation.read_text())) if evaluation.exists() else {}
                known[name][directory.name] = {**json.loads((directory / ROW_FILE).read_text()), **figures, **row}
            elif directory.name not in known[name] and run:
                pending.setdefault(directory.name, (row, directory, args.model.resolve(), args.data.resolve()))

    def write():
        args.results.mkdir(parents=True, exist_ok=True)
        for name, results in known.items():
            (args.results / f"{name}.json").write_text(json.dumps([results[d] for d in sorted(results)], indent=1)
                                                       + "\n")

    write()
    if not run:
        return {name: [results[d] for d in sorted(results)] for name, results in known.items()}
    print(f"policy_sweep: {len(pending)} rows to run in {args.out}", flush=True)
    jobs = list(pending.values())
    with tqdm(total=len(jobs), desc="rows", unit="row") as bar, contextlib.ExitStack() as stack:
        if args.workers > 1 and len(jobs) > 1:
            pool = stack.enter_context(multiprocessing.get_context("spawn").Pool(min(args.workers, len(jobs))))
            finished = pool.imap_unordered(_run_star, jobs)
        else:
            finished = (run_row(*job) for job in jobs)
        for result in finished:
            for name, sweep in sweeps.items():  # under each sweep's own label
                for row in sweep["rows"]:
                    if row_dir_name(row) == result["directory"]:
                        known[name][result["directory"]] = {**result, **row}
            write()
            bar.update()
    return {name: [results[d] for d in sorted(results)] for name, results in known.items()}


if __name__ == "__main__":
    sys.exit(main())
