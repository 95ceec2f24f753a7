"""Tracking evaluation on the simulated robot: the paper's Table II and payload study, in-process.

    evaluate_tracking --model models/cpu --out outputs/tracking                 # both studies
    evaluate_tracking --model models/cpu --out outputs/o --shapes O --speeds 1.0 --no-payload-study
    evaluate_tracking --model models/cpu --out outputs/csv --csv my_path.csv --payloads 0 0.075 --speeds 1 2
    evaluate_tracking --out outputs/stiff --controllers hybrid --set friction.base=0.5 --no-payload-study

Every episode runs the controller cores the nodes run (tdcr_controller.neural.NeuralController,
tdcr_controller.jacobian.JacobianController with the gains of docs/baselines.md) through the
in-process runner (tdcr_training.rollout: plant + simulated mocap + bridge resampler + reference,
the graph's timing), much faster than real time. Errors are those of the TRUE tip at tick k+1
against r_k[0] over the path (the approach to its start is left out), as tdcr_training.rollout
measures them; the oscillation measure is rollout.oscillation (RMS of the position error above
1 Hz after the first 2 s of the path, and its dominant frequency).

Studies:
- speed (Table II): every controller on the test shapes R, O, B, T, line at 1.0x, 1.7x, 2.5x,
  no payload; the table shows the mean over shapes (mm / deg), as the paper's does, with a chart
  of it against the speed and the xy paths of every shape and speed;
- payload (paper Fig. 7): every controller at 1.0x with tip payloads 0, 50, 100 g (never seen in
  training), with the oscillation measure and xy paths;
- --csv FILE: a user trajectory (tdcr_core.trajectories.load_csv) instead of the test
  shapes, for every controller, speed and payload; a speed factor s plays the file's path s
  times faster (its times divided by s; the approach to its start is not scaled).
A plant variant (--plant-config FILE, --set section.key=value; tdcr_sim.plant_options)
replaces the nominal simulated robot in every episode.
The report is report.md plus results.json and PNG plots in --out.
"""

import argparse
import itertools
import json
import multiprocessing
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tdcr_core.artifacts import METADATA, ModelMetadata
from tdcr_core.resources import shipped_model_dir
from tdcr_core.trajectories import TEST_SHAPES, Trajectory, load_csv, make_trajectory
from tdcr_sim.plant_options import PlantOptionError, add_plant_arguments, is_default, plant_config_from_args

CONTROLLERS = ("neural", "feedforward", "feedback", "hybrid")
SPEEDS = (1.0, 1.7, 2.5)
PAYLOADS = (0.0, 0.05, 0.1)  # [kg]
WATCH_OFF_LIMIT = 1.0  # [m] a --mismatch-limit from this on never trips: the watch is off
DEFAULT_MODEL = shipped_model_dir()


@dataclass(frozen=True)
class EpisodeSpec:
    """One tracking episode: study, controller, trajectory, speed, payload, day, seed."""

    study: str  # "speed", "payload" or "csv"
    controller: str
    trajectory: str  # a test shape or a CSV path
    speed: float
    payload: float  # [kg]
    day: int
    seed: int


def make_controller(name: str, model_dir: str | Path | None, mismatch_limit: float | None = None):
    """The controller core `name`: "neural" (the model in model_dir; mismatch_limit [m] of its
    model watch, None: the controller's default) or a JacobianController mode."""
    if name == "neural":
        from tdcr_controller.neural import NeuralController

        return NeuralController(model_dir, **({} if mismatch_limit is None else {"mismatch_limit": mismatch_limit}))
    from tdcr_controller.jacobian import JacobianController

    return JacobianController(name)


def time_scaled(trajectory: Trajectory, speed: float) -> Trajectory:
    """The trajectory with its path (from tracking_start on) played `speed` times faster."""
    start = trajectory.tracking_start
    times = np.where(trajectory.times > start, start + (trajectory.times - start) / speed, trajectory.times)
    return Trajectory(times, trajectory.poses, name=trajectory.name, tracking_start=start)


def make_reference(spec: EpisodeSpec) -> Trajectory:
    """The reference of an episode: its test shape or CSV trajectory at its speed."""
    if spec.study == "csv":
        return time_scaled(load_csv(spec.trajectory), spec.speed)
    return make_trajectory(spec.trajectory, speed=spec.speed)


def run_one(spec: EpisodeSpec, model_dir: str | None, plant_config=None, mismatch_limit=None) -> dict:
    """One episode -> a JSON-ready row (errors in mm / deg, xy paths in m)."""
    import torch

    from tdcr_sim.plant import PlantDivergedError
    from tdcr_training.rollout import run_episode, tracking_summary

    torch.set_num_threads(1)
    row = asdict(spec)
    started = time.perf_counter()
    try:
        result = run_episode(make_controller(spec.controller, model_dir, mismatch_limit), make_reference(spec),
                             payload=spec.payload, day=spec.day, seed=spec.seed, plant_config=plant_config)
    except PlantDivergedError as error:
        row.update(status="diverged", reason=str(error), wall_time=time.perf_counter() - started)
        return row
    summary = tracking_summary(result)
    rows = result.time[:-1] >= result.tracking_start
    row.update(
        status="stopped" if result.info["fault"] else "ok",
        fault=result.info["fault"],
        position_mean_mm=1e3 * summary["position_mean"],
        position_max_mm=1e3 * summary["position_max"],
        rotation_mean_deg=float(np.degrees(summary["rotation_mean"])),
        oscillation_rms_mm=1e3 * summary["oscillation_rms"],
        oscillation_hz=summary["oscillation_frequency"],
        stale_ticks=int((~result.pose_valid).sum()),
        reference_xy=result.ref[:-1][rows, :2].tolist(),
        tip_xy=result.true_pose[1:][rows, :2].tolist(),
        wall_time=time.perf_counter() - started,
    )
    return row


def _run_star(args):
    return run_one(*args)


def run_all(specs: list[EpisodeSpec], model_dir: str | Path | None, workers: int = 1, progress: bool = True,
            plant_config=None, mismatch_limit=None) -> list[dict]:
    """Run the episodes (in `workers` processes); plant_config: a PlantConfig for every episode, or None;
    mismatch_limit: the neural controller's model watch (make_controller)."""
    from tqdm import tqdm

    jobs = [(spec, str(model_dir) if model_dir else None, plant_config, mismatch_limit) for spec in specs]
    bar = tqdm(total=len(jobs), desc="episodes", disable=not progress, dynamic_ncols=True)
    rows = []
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for row in pool.imap(_run_star, jobs):
                rows.append(row)
                bar.update()
    else:
        for job in jobs:
            rows.append(_run_star(job))
            bar.update()
    bar.close()
    return rows


def plan(controllers: list[str], shapes: list[str], speeds: list[float], payloads: list[float], csv: str | None = None,
         speed_study: bool = True, payload_study: bool = True, day: int = 0, seed: int = 0) -> list[EpisodeSpec]:
    """The episodes of the requested studies."""
    specs = []
    if csv is not None:
        for controller, speed, payload in itertools.product(controllers, speeds, payloads):
            specs.append(EpisodeSpec("csv", controller, str(csv), speed, payload, day, seed))
        return specs
    if speed_study:
        for controller, speed, shape in itertools.product(controllers, speeds, shapes):
            specs.append(EpisodeSpec("speed", controller, shape, speed, 0.0, day, seed))
    if payload_study:
        for controller, payload, shape in itertools.product(controllers, payloads, shapes):
            if speed_study and payload == 0.0 and 1.0 in speeds:
                continue  # the same episode as the speed study's 1.0x row
            specs.append(EpisodeSpec("payload", controller, shape, 1.0, payload, day, seed))
    return specs


# ----------------------------------------------------------------------------- report
def error_cell(rows, key_p="position_mean_mm", key_r="rotation_mean_deg"):
    """'p / r' mean over rows, or 'diverged (n/N)' / 'stopped (n/N)' when any diverged or was
    stopped by its controller's fault; with several seeds 'p ± s / r ± s': the mean and
    standard deviation over the seeds of each seed's mean."""
    bad = [r for r in rows if r["status"] != "ok"]
    if not rows:
        return "-"
    if bad:
        counts = {status: sum(r["status"] == status for r in bad) for status in ("diverged", "stopped")}
        return ", ".join(f"{status} ({n}/{len(rows)})" for status, n in counts.items() if n)
    per_seed = seed_means(rows, (key_p, key_r))
    if len(per_seed) == 1:
        return f"{per_seed[0, 0]:.2f} / {per_seed[0, 1]:.2f}°"
    mean, std = per_seed.mean(0), per_seed.std(0, ddof=1)
    return f"{mean[0]:.2f} ± {std[0]:.2f} / {mean[1]:.2f} ± {std[1]:.2f}°"


def seed_means(rows, keys) -> np.ndarray:
    """(seeds, len(keys)): each seed's mean of each key over its rows, seeds in ascending order."""
    seeds = sorted({r.get("seed", 0) for r in rows})
    return np.array([[np.mean([r[key] for r in rows if r.get("seed", 0) == seed]) for key in keys] for seed in seeds])


def matching(rows, **match):
    """The rows whose fields equal `match`."""
    return [r for r in rows if all(r[k] == v for k, v in match.items())]


def no_payload(rows: list[dict]) -> list[dict]:
    """The episodes without payload of the speed and payload studies (not a --csv trajectory's)."""
    return [r for r in rows if r["payload"] == 0.0 and r["study"] in ("speed", "payload")]


def speed_table(rows: list[dict], controllers: list[str], speeds: list[float]) -> str:
    """Table II analog: mean over the shapes of position [mm] / rotation [deg] error."""
    base = no_payload(rows)
    lines = ["| Speed | " + " | ".join(controllers) + " |", "|---" * (len(controllers) + 1) + "|"]
    for speed in speeds:
        cells = [error_cell(matching(base, controller=c, speed=speed)) for c in controllers]
        lines.append(f"| {speed:.1f}x | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def per_shape_table(rows: list[dict], controllers: list[str], speeds: list[float], shapes: list[str]) -> str:
    """Position / rotation error per speed and shape (no payload)."""
    lines = ["| Speed | Shape | " + " | ".join(controllers) + " |", "|---" * (len(controllers) + 2) + "|"]
    for speed, shape in itertools.product(speeds, shapes):
        cells = [error_cell(matching(rows, controller=c, speed=speed, trajectory=shape, payload=0.0))
                 for c in controllers]
        lines.append(f"| {speed:.1f}x | {shape} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ran_oscillation(rows: list[dict]) -> float | None:
    """Mean oscillation (RMS above 1 Hz) [mm] over the episodes that ran to the end; None if none did."""
    ran = [r["oscillation_rms_mm"] for r in rows if r["status"] == "ok"]
    return float(np.mean(ran)) if ran else None


def payload_table(rows: list[dict], controllers: list[str], payloads: list[float], speed: float = 1.0) -> str:
    """Mean error and oscillation per controller and payload (at `speed`, mean over the shapes)."""
    at_1x = [r for r in rows if r["speed"] == speed]
    lines = ["| Payload | Controller | error mm / deg | oscillation RMS mm | dominant Hz | max error mm |",
             "|---|---|---|---|---|---|"]
    for payload, controller in itertools.product(payloads, controllers):
        sel = matching(at_1x, controller=controller, payload=payload)
        ok = [r for r in sel if r["status"] == "ok"]
        if not sel:
            continue
        osc = "-" if not ok else f"{ran_oscillation(ok):.2f}"
        freq = f"{np.median([r['oscillation_hz'] for r in ok]):.2f}" if ok else "-"
        peak = f"{np.max([r['position_max_mm'] for r in ok]):.1f}" if ok else "-"
        lines.append(f"| {payload * 1e3:.0f} g | {controller} | {error_cell(sel)} | {osc} | {freq} | {peak} |")
    return "\n".join(lines)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _xy_panel(ax, adjustable: str, bottom: bool, left: bool) -> None:
    """Equal axes and a grid; the axis labels on the grid's bottom row and left column only."""
    ax.set_aspect("equal", adjustable=adjustable)
    ax.grid(alpha=0.3)
    if bottom:
        ax.set_xlabel("x [mm]")
    if left:
        ax.set_ylabel("y [mm]")


def plot_speeds(rows: list[dict], controllers: list[str], speeds: list[float], path: Path) -> None:
    """The Table II analog as a chart: mean position and rotation error over the shapes against
    the speed, one line per controller, bars of one standard deviation over the seeds. A speed at
    which a controller stopped or diverged in any episode has no point."""
    plt = _pyplot()
    base = no_payload(rows)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, controller in enumerate(controllers):  # one colour per controller in every plot
        points = []
        for speed in speeds:
            sel = matching(base, controller=controller, speed=speed)
            if sel and all(r["status"] == "ok" for r in sel):
                per_seed = seed_means(sel, ("position_mean_mm", "rotation_mean_deg"))
                spread = per_seed.std(0, ddof=1) if len(per_seed) > 1 else np.zeros(2)
                points.append((speed, *per_seed.mean(0), *spread))
        if points:
            speed, position, rotation, position_std, rotation_std = np.array(points).T
            axes[0].errorbar(speed, position, position_std, marker="o", capsize=3, color=f"C{k}", label=controller)
            axes[1].errorbar(speed, rotation, rotation_std, marker="o", capsize=3, color=f"C{k}", label=controller)
    for ax, label in zip(axes, ("mean position error [mm]", "mean rotation error [deg]")):
        ax.set_xlabel("speed factor")
        ax.set_ylabel(label)
        ax.set_xticks(speeds)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=9)
    fig.suptitle("Tracking error against speed, mean over the test shapes, no payload")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_speed_paths(rows: list[dict], controllers: list[str], speeds: list[float], shapes: list[str],
                     path: Path) -> None:
    """Grid of xy paths (mm) without payload: one row per shape, one column per speed, the
    reference and every controller's tip (the first seed) in each panel, titled with each
    controller's mean position error there."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(shapes), len(speeds), figsize=(3.3 * len(speeds), 3.1 * len(shapes)), squeeze=False)
    base = no_payload(rows)
    first_seed = min(r.get("seed", 0) for r in base)
    for (i, shape), (j, speed) in itertools.product(enumerate(shapes), enumerate(speeds)):
        ax = axes[i][j]
        errors = []
        for k, controller in enumerate(controllers):
            sel = matching(base, controller=controller, speed=speed, trajectory=shape, seed=first_seed)
            if not sel or sel[0]["status"] != "ok":
                errors.append(f"{controller} {sel[0]['status'] if sel else '-'}")
                continue
            if not ax.lines:
                ref = 1e3 * np.asarray(sel[0]["reference_xy"])
                ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference")
            tip = 1e3 * np.asarray(sel[0]["tip_xy"])
            ax.plot(tip[:, 0], tip[:, 1], lw=1.0, color=f"C{k}", label=controller)
            errors.append(f"{controller} {sel[0]['position_mean_mm']:.1f}")
        ax.set_title(f"{shape}, {speed:g}x: " + ", ".join(errors), fontsize=7)
        _xy_panel(ax, "datalim", bottom=i == len(shapes) - 1, left=j == 0)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="k", ls="--", label="reference")]
    handles += [Line2D([], [], color=f"C{k}", label=controller) for k, controller in enumerate(controllers)]
    fig.legend(handles=handles, loc="upper right", fontsize=8, ncol=len(handles))
    fig.suptitle(f"Tip paths without payload (seed {first_seed}; mean position error in mm)", x=0.02, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_xy(rows: list[dict], controllers: list[str], payloads: list[float], trajectory: str, path: Path,
            speed: float = 1.0) -> None:
    """Grid of xy paths (mm): one row per payload, one column per controller. Every panel shows
    the reference's extent plus a margin, so a path that runs away leaves the frame (the title
    gives its largest error)."""
    plt = _pyplot()
    selected = {(payload, controller): matching(rows, controller=controller, payload=payload,
                                               trajectory=trajectory, speed=speed)
                for payload, controller in itertools.product(payloads, controllers)}
    refs = [1e3 * np.asarray(sel[0]["reference_xy"]) for sel in selected.values() if sel and sel[0]["status"] == "ok"]
    fig, axes = plt.subplots(len(payloads), len(controllers), figsize=(3.2 * len(controllers), 3.0 * len(payloads)),
                             squeeze=False)
    if refs:
        low, high = np.min([r.min(0) for r in refs], 0), np.max([r.max(0) for r in refs], 0)
        margin = max(20.0, 0.25 * float(np.max(high - low)))
        centre, half = (low + high) / 2, float(np.max(high - low)) / 2 + margin
    for (i, payload), (j, controller) in itertools.product(enumerate(payloads), enumerate(controllers)):
        ax = axes[i][j]
        sel = selected[(payload, controller)]
        if sel and sel[0]["status"] == "ok":
            ref = 1e3 * np.asarray(sel[0]["reference_xy"])
            tip = 1e3 * np.asarray(sel[0]["tip_xy"])
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference")
            ax.plot(tip[:, 0], tip[:, 1], lw=1.2, label="tip")
            ax.set_title(f"{controller}, {payload * 1e3:.0f} g: {sel[0]['position_mean_mm']:.1f} mm "
                         f"(max {sel[0]['position_max_mm']:.0f})", fontsize=9)
        elif sel:
            ax.set_title(f"{controller}, {payload * 1e3:.0f} g: diverged", fontsize=9)
        if refs:
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
        _xy_panel(ax, "box", bottom=i == len(payloads) - 1, left=j == 0)
    axes[0][0].legend(fontsize=8, loc="best")
    fig.suptitle(f"Tip paths, trajectory {Path(trajectory).stem}, {speed:g}x (mean / max position error)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def model_description(model_dir: str | Path | None) -> str:
    """One sentence on the model directory's dynamics and policy (from its metadata.json) for the report."""
    if not model_dir:
        return "no neural model"
    metadata = ModelMetadata.read(model_dir)
    dynamics, policy = metadata.dynamics, metadata.policy
    parts = []
    if dynamics is not None:
        parts.append(f"dynamics {dynamics.kind} hidden {dynamics.hidden_shape} (sha256 {dynamics.sha256[:12]})")
    if policy is not None:
        parts.append(f"policy {policy.kind} state {policy.state_shape} (sha256 {policy.sha256[:12]})")
    if dynamics is not None:
        parts.append(f"dynamics trained on {dynamics.training_data.get('steps', '?')} steps")
    return f"model `{model_dir}`: " + ", ".join(parts)


def watch_description(mismatch_limit: float | None) -> str:
    """How the report names a model watch limit other than the controller's default."""
    if mismatch_limit is None:
        return ""
    if mismatch_limit >= WATCH_OFF_LIMIT:
        return f"; the model watch OFF (limit {mismatch_limit:g} m, beyond any tip error)"
    return f"; the model watch at {1e3 * mismatch_limit:g} mm"


def write_report(rows: list[dict], out: str | Path, controllers: list[str], shapes: list[str], speeds: list[float],
                 payloads: list[float], model_dir: str | Path | None, csv: str | None = None, day: int = 0,
                 seed: int | str = 0, plant: str = "the nominal plant", mismatch_limit: float | None = None) -> Path:
    """results.json, report.md (tables, plots) of the episodes' rows into `out`; returns the report's path.
    mismatch_limit [m]: the neural controller's model watch limit the episodes ran with (None: its default)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(rows) + "\n")
    lines = ["# Tracking on the simulated robot", "",
             f"{model_description(model_dir)}{watch_description(mismatch_limit)}; {plant}, day {day}, seed(s) {seed}. "
             "Errors of the true tip against the reference over the path (approach left out), mean position error "
             "mm / mean rotation error deg.", ""]
    plots = []
    if csv is not None:
        lines += [f"## Trajectory `{csv}`", ""]
        for speed in speeds:
            name = "xy_csv.png" if len(speeds) == 1 else f"xy_csv_{speed:g}x.png"
            lines += [f"### {speed:g}x", "", payload_table(rows, controllers, payloads, speed), ""]
            plot_xy(rows, controllers, payloads, str(csv), out / name, speed)
            plots.append(name)
    else:
        if any(r["study"] == "speed" for r in rows):
            lines += ["## Average tracking errors of the controllers (Table II analog)", "",
                      f"Mean over the shapes {', '.join(shapes)}; no payload.", "",
                      speed_table(rows, controllers, speeds), "", "![speeds.png](speeds.png)", "",
                      "### Per shape", "", per_shape_table(rows, controllers, speeds, shapes), "",
                      "![xy_speeds.png](xy_speeds.png)", ""]
            plot_speeds(rows, controllers, speeds, out / "speeds.png")
            plot_speed_paths(rows, controllers, speeds, shapes, out / "xy_speeds.png")
        if any(r["study"] == "payload" for r in rows):
            lines += ["## Tip payloads (1.0x)", "",
                      "Oscillation: RMS of the position error above 1 Hz after the first 2 s of the path "
                      "(tdcr_training.rollout.oscillation) and its dominant frequency.", "",
                      payload_table(rows, controllers, payloads), ""]
            for shape in shapes:
                name = f"xy_payload_{shape}.png"
                plot_xy(rows, controllers, payloads, shape, out / name)
                plots.append(name)
    stopped = [r for r in rows if r["status"] == "stopped"]
    if stopped:
        lines += ["## Episodes a controller stopped", "",
                  "The controller faulted and sent zero velocity from then on, as the node does; the tables "
                  "count these episodes as stopped, not by their errors.", "",
                  "| Controller | Shape | Speed | Payload | Seed | why |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['controller']} | {r['trajectory']} | {r['speed']:.1f}x | {r['payload'] * 1e3:.0f} g | "
                  f"{r.get('seed', 0)} | {r['fault']} |" for r in stopped]
        lines.append("")
    lines += [f"![{name}]({name})" for name in plots]
    wall = sum(r["wall_time"] for r in rows)
    lines += ["", f"{len(rows)} episodes, {wall:.0f} s of compute."]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return out / "report.md"


# ----------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    """The evaluate_tracking command; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=None,
                        help=f"model directory for the neural controller (default {DEFAULT_MODEL} if present)")
    parser.add_argument("--out", type=Path, default=Path("outputs/tracking"), help="report directory")
    parser.add_argument("--controllers", nargs="+", default=list(CONTROLLERS), choices=CONTROLLERS)
    parser.add_argument("--shapes", nargs="+", default=list(TEST_SHAPES), choices=TEST_SHAPES)
    parser.add_argument("--speeds", nargs="+", type=float, default=None,
                        help=f"speed factors (default {' '.join(map(str, SPEEDS))}; 1.0 with --csv)")
    parser.add_argument("--payloads", nargs="+", type=float, default=list(PAYLOADS), help="tip payloads [kg]")
    parser.add_argument("--csv", type=Path, default=None, help="a user trajectory (t,x,y,z,rx,ry,rz; SI)")
    parser.add_argument("--no-speed-study", action="store_true")
    parser.add_argument("--no-payload-study", action="store_true")
    parser.add_argument("--day", type=int, default=0, help="plant day (parameter drift)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="run every episode with each of these seeds (mocap and plant noise); tables show "
                             "mean ± std over the seeds (default: --seed)")
    parser.add_argument("--workers", type=int, default=1, help="episodes run in parallel processes")
    parser.add_argument("--mismatch-limit", type=float, default=None,
                        help="[m] the neural controller's model watch (default: the controller's, "
                             f"tdcr_controller.neural); from {WATCH_OFF_LIMIT:g} m on it is off (the report says so)")
    parser.add_argument("--replot", action="store_true",
                        help="rewrite report.md and the plots from --out/results.json without running episodes")
    parser.add_argument("--no-progress", action="store_true")
    add_plant_arguments(parser)
    args = parser.parse_args(argv)
    if args.speeds is None:
        args.speeds = [1.0] if args.csv is not None else list(SPEEDS)
    try:
        plant_config = None if is_default(args) else plant_config_from_args(args)
    except PlantOptionError as error:
        print(f"evaluate_tracking: {error}", file=sys.stderr)
        return 1
    plant = "the nominal plant" if plant_config is None else (
        f"plant `{args.plant_config or 'plant.yaml'}`" + "".join(f", `{s}`" for s in args.plant_set))

    model_dir = args.model
    if args.replot:
        rows = json.loads((args.out / "results.json").read_text())
        seeds = " ".join(map(str, sorted({r.get("seed", 0) for r in rows})))
        report = write_report(rows, args.out, [c for c in args.controllers if any(r["controller"] == c for r in rows)],
                              args.shapes, args.speeds, args.payloads, model_dir, args.csv, args.day, seeds,
                              plant, args.mismatch_limit)
        print(f"report: {report}")
        return 0
    if "neural" in args.controllers:
        model_dir = model_dir or (DEFAULT_MODEL if (DEFAULT_MODEL / METADATA).exists() else None)
        if model_dir is None:
            parser.error("the neural controller needs --model DIR (an exported model directory)")
        try:
            make_controller("neural", model_dir, args.mismatch_limit)  # refuse a bad model or limit before any episode
        except (ValueError, FileNotFoundError) as error:
            print(f"evaluate_tracking: {error}", file=sys.stderr)
            return 1
    if args.csv is not None:
        try:
            load_csv(args.csv)  # clear error for a malformed file before any episode runs
        except (ValueError, FileNotFoundError) as error:
            print(f"evaluate_tracking: {error}", file=sys.stderr)
            return 1
    if any(payload < 0 for payload in args.payloads) or any(s <= 0 for s in args.speeds):
        parser.error("payloads must be >= 0 kg and speeds > 0")
    seeds = args.seeds or [args.seed]
    specs = [spec for seed in seeds for spec in plan(args.controllers, args.shapes, args.speeds, args.payloads,
                                                      args.csv, not args.no_speed_study, not args.no_payload_study,
                                                      args.day, seed)]
    if not specs:
        parser.error("nothing to run")
    rows = run_all(specs, model_dir, args.workers, progress=not args.no_progress, plant_config=plant_config,
                   mismatch_limit=args.mismatch_limit)
    report = write_report(rows, args.out, args.controllers, args.shapes, args.speeds, args.payloads, model_dir,
                          args.csv, args.day, " ".join(map(str, seeds)), plant, args.mismatch_limit)
    print(report.read_text().split("![")[0])
    print(f"report: {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
