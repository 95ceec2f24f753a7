"""Run the whole pipeline for a preset: campaign, dynamics, policy, evaluation reports.

    python -m tdcr_training.reproduce --preset cpu --out runs/cpu [--publish]

Steps (each one is the project's own command, so any of them can be rerun by hand):
  1. campaign           bags of the hybrid baseline with excitation noise over six simulated days
                        (the paper-scale plan; --campaign-episodes records only its first episodes),
                        twice: <out>/bags_payloads, with a tip payload on a share of the pool's
                        episodes (PAYLOAD_FRACTION; the shipped model's data), and, when the study
                        runs, <out>/bags, the same plan as the paper recorded it (the study's data)
  2. build_dataset      bags -> aligned episodes, splits train/test/traj/date and subsets
  3. train_dynamics     MultiResGRU on train of bags_payloads, exported to <out>/model
  4. train_policy       the policy through the frozen MultiResGRU, exported next to it
  5. evaluate_tracking  Table II analog (with a speed near u_max) and the payload study, 3 seeds,
                        neural, feedback and hybrid
     watch_off          the payload study of the neural controller with its model watch off
                        (0, 50, 75 and 100 g): what the watch stops
  6. evaluate_dynamics  the shipped model: first-step errors, error vs step, long free run;
     noise_floor        the mocap's noise floor under those first-step errors (the held-out
                        episodes rerun with a noise-free measurement beside the mocap's)
  7. train_dynamics     the study: MultiResGRU on train / small / 2days / clean (Table I) and
                        every ablation variant on train, each with 3 seeds (--study-seeds), all
                        with the same updates (STUDY_EPOCHS), the other cells at the width that
                        gives them the GRU's parameter count; --skip-table-i and
                        --skip-ablations leave parts out
  8. evaluate_dynamics  the study's report: Table I and the error-vs-step curves as mean ± std
                        over seeds, the long free run, and which of the paper's claims hold
  9. summary            <out>/reports/README.md: data size, updates and wall time of every
                        training, the wall time of every step and of the whole run
A step whose result already exists is skipped, so an interrupted run continues where it
stopped (training steps resume from their last checkpoint). --publish copies the model to
tdcr_bringup/models/<preset> and the reports to docs/results/<preset>.
"""

import argparse
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tdcr_core.artifacts import ARTIFACT_FILES, METADATA, ModelMetadata
from tdcr_core.observation import DT
from tdcr_core.resources import SHIPPED_MODEL
from tdcr_training import checkpoints, dataset, training_config
from tdcr_training.campaign import SCALES
from tdcr_training.evaluate_tracking import WATCH_OFF_LIMIT
from tdcr_training.models import VARIANTS, matched_hidden
from tdcr_training.windows import WindowSampler

SUBSETS = ["small", "2days", "clean"]
CAMPAIGN_SCALE = {"cpu": "paper", "paper": "paper"}
# Share of the pool's episodes with a tip payload (0-100 g) in the shipped model's campaign. A model
# that never saw a payload cannot show the policy the softer robot and lower first mode a payload
# brings (docs/neural_policy.md); the study keeps the paper's payload-free design.
PAYLOAD_FRACTION = 0.33
# Epochs of every study run (None: the preset's). The cpu study is 33 runs on 2 cores: at 3 epochs
# (192 updates of 256 windows each, 4-5 min a run two at a time) it takes about 75 minutes; the
# paper preset trains each run as long as the shipped model, as the paper did.
STUDY_EPOCHS = {"cpu": 3, "paper": None}
STUDY_SEEDS = 3
TRACKING_ARGS = ["--controllers", "neural", "feedback", "hybrid", "--seeds", "0", "1", "2",
                 "--speeds", "1.0", "1.7", "2.5", "3.5"]
WATCH_OFF_ARGS = ["--controllers", "neural", "--no-speed-study", "--payloads", "0", "0.05", "0.075", "0.1",
                  "--mismatch-limit", str(WATCH_OFF_LIMIT)]
ROOT = Path(__file__).resolve().parents[2]
TIMES = []  # (step, seconds) of the steps run by this process


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line of reproduce (module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=sorted(CAMPAIGN_SCALE), default="cpu")
    parser.add_argument("--out", type=Path, default=None, help="run directory (default runs/<preset>)")
    parser.add_argument("--device", default="cpu", help="device for training (cpu, cuda, auto)")
    parser.add_argument("--workers", type=int, default=2,
                        help="parallel processes for campaign, evaluation and the study's trainings")
    parser.add_argument("--skip-ablations", action="store_true", help="the study trains no ablation variant")
    parser.add_argument("--skip-table-i", action="store_true", help="the study trains no subset small / 2days / clean")
    parser.add_argument("--study-seeds", type=int, default=STUDY_SEEDS, help="seeds of every study run")
    parser.add_argument("--study-epochs", type=int, default=None,
                        help="epochs of every study run (default: STUDY_EPOCHS of the preset)")
    parser.add_argument("--campaign-episodes", type=int, default=None,
                        help="record only the first N episodes of the campaign plan (default: all)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per training process")
    parser.add_argument("--summary-only", action="store_true",
                        help="run no step: write reports/README.md of the run in --out (and --publish it)")
    parser.add_argument("--publish", action="store_true",
                        help="copy the model to tdcr_bringup/models/<preset> and the reports to docs/results/<preset>")
    parser.add_argument("--dynamics-epochs", type=int, default=None, help="override the preset's epochs")
    parser.add_argument("--policy-epochs", type=int, default=None, help="override the preset's epochs")
    return parser.parse_args(argv)


def split_steps(bags_dir: Path) -> dict[str, int]:
    """Steps per split of the dataset built from bags_dir (read from its cache)."""
    splits = dataset.load_splits(bags_dir, log=lambda *_: None)
    return {name: sum(len(e) for e in episodes) for name, episodes in splits.items()}


def subset_epochs(preset: str, epochs: int | None, train_steps: int, subset_steps: int) -> int:
    """Epochs for a subset so that it gets as many updates as train with `epochs` (None: the preset's).

    With a fixed number of windows per epoch every split gets the same updates per epoch; with
    full passes (windows_per_epoch null) a subset with fewer steps needs proportionally more epochs.
    """
    config = training_config.load_config(preset, (), training_config.DYNAMICS, training_config.DYNAMICS_PRESETS)
    train = config["train"]
    epochs = int(epochs or train["epochs"])
    if train["windows_per_epoch"] or subset_steps <= 0:
        return epochs
    return max(epochs, int(round(epochs * train_steps / subset_steps)))


def _run(title, args, done_marker=None):
    _run_all([(title, args, done_marker)], workers=1)


def _run_all(jobs, workers):
    """Run (title, args, done_marker) jobs, `workers` at a time, skipping those whose marker exists."""
    waiting = []
    for title, args, done_marker in jobs:
        if done_marker is not None and Path(done_marker).exists():
            print(f"[reproduce] {title}: done already ({done_marker})")
        else:
            waiting.append((title, args))
    running = []
    while waiting or running:
        while waiting and len(running) < workers:
            title, args = waiting.pop(0)
            print(f"[reproduce] {title}: {' '.join(str(a) for a in args)}", flush=True)
            running.append((title, subprocess.Popen([sys.executable, "-m", *map(str, args)]), time.monotonic()))
        time.sleep(0.5)
        for job in [job for job in running if job[1].poll() is not None]:
            running.remove(job)
            title, process, start = job
            if process.returncode != 0:
                for _, other, _ in running:
                    other.terminate()
                raise SystemExit(f"[reproduce] {title} failed with exit code {process.returncode}")
            TIMES.append((title, time.monotonic() - start))
            print(f"[reproduce] {title}: finished in {TIMES[-1][1]:.0f} s", flush=True)


def _train_job(out, preset, device, data, name, split, epochs, variant=None, export=None, threads=1,
               seed=None, hidden=None):
    run = out / "dynamics" / name
    args = ["tdcr_training.train_dynamics", "--config", preset, "--out", run, "--device", device,
            "--threads", threads, "--no-progress", f"data.path={data}", f"data.train_split={split}"]
    for key, value in (("model.variant", variant), ("train.epochs", epochs), ("train.seed", seed),
                       ("model.hidden", hidden)):
        if value is not None:
            args.append(f"{key}={value}")
    if export:
        args += ["--export", export]
    if (run / "last.pt").exists():
        args.append("--resume")
    # Resuming a finished run only re-reads its last checkpoint, so each run is called again.
    return run, (f"train_dynamics {name}", args, (export / ARTIFACT_FILES["dynamics"]) if export else None)


def study_plan(preset: str, seeds: int, table_i: bool = True, ablations: bool = True) -> list[dict]:
    """The study's runs: {name, variant, split, seed, hidden}; hidden None keeps the preset's width,
    other cells get the width that matches the GRU's parameter count."""
    config = training_config.load_config(preset, (), training_config.DYNAMICS, training_config.DYNAMICS_PRESETS)
    model, train = config["model"], config["train"]
    configurations = [("MultiResGRU", "train")]
    configurations += [("MultiResGRU", subset) for subset in SUBSETS] if table_i else []
    configurations += [(variant, "train") for variant in VARIANTS if variant != "MultiResGRU"] if ablations else []
    plan = []
    for variant, split in configurations:
        width = matched_hidden(variant, model["hidden"], model["layers"], train["n_warmup"])
        for seed in range(seeds):
            plan.append({"name": f"study/{variant}_{split}_seed{seed}", "variant": variant, "split": split,
                         "seed": seed, "hidden": None if width == model["hidden"] else width})
    return plan


def training_rows(out: Path) -> list[tuple]:
    """One row per training run under out: data, epochs, updates, wall time (from its checkpoint and
    the dataset it names)."""
    datasets = {}
    runs = [(path, checkpoints.DYNAMICS_CHECKPOINT) for path in sorted((out / "dynamics").glob("*/last.pt"))]
    runs += [(path, checkpoints.DYNAMICS_CHECKPOINT) for path in sorted((out / "dynamics").glob("study/*/last.pt"))]
    runs += [(path, checkpoints.POLICY_CHECKPOINT) for path in [out / "policy" / "last.pt"] if path.exists()]
    rows = []
    for path, checkpoint_format in runs:
        checkpoint = checkpoints.load_checkpoint(path, checkpoint_format)
        config, history = checkpoint["config"], checkpoint["history"]
        train, split = config["train"], config["data"]["train_split"]
        if checkpoint_format == checkpoints.DYNAMICS_CHECKPOINT:
            data = config["data"]["path"]
            if data not in datasets:
                datasets[data] = dataset.load_splits(data, log=lambda *_: None)
            splits = datasets[data]
            name = f"dynamics {config['model']['variant']} ({split})"
            window = train["n_warmup"] + train["n_rollout"] + 1
            windows = train["windows_per_epoch"] or len(WindowSampler(splits[split], window, train["window_stride"]))
            updates = len(history) * math.ceil(windows / train["batch_size"])
        else:
            name = f"policy ({split}, N_r {train['n_rollout']})"
            updates = len(history) * train["batches_per_epoch"]
        updates -= checkpoint["skipped_batches"]
        steps = checkpoint["train_data"]["steps"]
        rows.append((name, steps, len(history), updates, train["batch_size"], sum(r["seconds"] for r in history)))
    return rows


def dynamics_from_elsewhere(model_dir: Path) -> str:
    """The sentence for a run whose dynamics model was not trained in it (a policy trained through
    a model directory that came with its dynamics model): what its metadata says of it."""
    dynamics = ModelMetadata.read(model_dir).dynamics
    steps = int(dynamics.training_data["steps"])
    return (f"The dynamics model ({dynamics.kind}, sha256 {dynamics.sha256[:12]}) was not trained in this run: it "
            f"came with the model directory, trained on {steps:,} steps ({steps * DT / 3600:.2f} h) with training "
            f"data sha256 {dynamics.training_data['sha256'][:12]}, as its metadata records.")


def write_summary(out: Path, bags_dir: Path, reports: Path, preset: str, wall_s: float | None) -> Path:
    """reports/README.md: data, trainings (updates, wall time) and, with wall_s [s], the step times of this run."""
    splits = dataset.load_splits(bags_dir, log=lambda *_: None)
    made = (f"`python -m tdcr_training.reproduce --preset {preset}` (`make reproduce`), which ran the steps below"
            if wall_s is not None else f"`python -m tdcr_training.reproduce --preset {preset} --out "
            f"{os.path.relpath(out)} --summary-only` from the run directory's dataset and checkpoints")
    lines = [f"# Results of the {preset} preset on the simulated robot", "", f"Written by {made}.", "",
             "## Data", "", f"The shipped model's campaign ({os.path.relpath(bags_dir, out)}):", "",
             "| split | episodes | steps | robot time | with a tip payload (steps) |", "|---|---|---|---|---|"]
    for name, episodes in splits.items():
        steps = sum(len(e) for e in episodes)
        loaded = [e for e in episodes if float(e.tags.get("payload") or 0.0) > 0.0]
        lines.append(f"| {name} | {len(episodes)} | {steps:,} | {steps * DT / 3600:.2f} h | {len(loaded)} "
                     f"({sum(len(e) for e in loaded):,}) |")
    trajectories = sorted({str(e.tags.get("trajectory")) for name in ("train", "test") for e in splits[name]})
    lines += ["", f"Trajectories of train and test: {', '.join(trajectories)} (the test shapes R, O, B, T, line "
              "are never recorded into them). The payloads are drawn uniformly in 0-"
              f"{1e3 * SCALES[CAMPAIGN_SCALE[preset]].max_payload:.0f} g; the study "
              "(Table I, ablations) trains on bags/, the same plan without payloads, as the paper recorded.", "",
              "## Trainings", "", "| run | training steps | epochs | updates | batch | wall time |",
              "|---|---|---|---|---|---|"]
    rows = training_rows(out)
    for name, steps, epochs, updates, batch, seconds in rows:
        lines.append(f"| {name} | {steps:,} ({steps * DT / 3600:.2f} h) | {epochs} | {updates:,} | {batch} | "
                     f"{seconds / 60:.1f} min |")
    if not any(name.startswith("dynamics") for name, *_ in rows) and (out / "model" / METADATA).exists():
        lines += ["", dynamics_from_elsewhere(out / "model")]
    if wall_s is not None:
        lines += ["", "## Steps of this run", "", "| step | wall time |", "|---|---|"]
        lines += [f"| {title} | {seconds / 60:.1f} min |" for title, seconds in TIMES]
        lines += ["", f"Whole run: {wall_s / 60:.0f} min on this machine (steps done by an earlier run are skipped "
                  "and not counted)."]
    lines.append("")
    for name, title in (("tracking", "Table II analog and the payload study"),
                        ("watch_off", "the payload study with the neural controller's model watch off"),
                        ("dynamics", "the shipped dynamics model: first step, error vs step, long free run"),
                        ("noise_floor", "the mocap's noise floor under the first-step errors"),
                        ("study", "Table I and the ablations with seeds, and which of the paper's claims hold")):
        if (reports / name / "report.md").exists():
            lines.append(f"- [{name}/report.md]({name}/report.md): {title}.")
    reports.mkdir(parents=True, exist_ok=True)
    (reports / "README.md").write_text("\n".join(lines) + "\n")
    return reports / "README.md"


def publish(model_dir: Path, reports: Path, preset: str) -> None:
    """The model into tdcr_bringup/models/<preset>, the reports into docs/results/<preset>."""
    target = ROOT / SHIPPED_MODEL[0] / "models" / preset
    target.mkdir(parents=True, exist_ok=True)
    for name in (*ARTIFACT_FILES.values(), METADATA):
        shutil.copy2(model_dir / name, target / name)
    docs = ROOT / "docs" / "results" / preset
    shutil.copytree(reports, docs, dirs_exist_ok=True, ignore=shutil.ignore_patterns("results.json"))
    print(f"[reproduce] published {target} and {docs}")


def main(argv: list[str] | None = None) -> None:
    """Run the pipeline's steps (module docstring), skipping those already done."""
    opts = parse_args(argv)
    started = time.monotonic()
    out = (opts.out or Path("runs") / opts.preset).resolve()
    bags_dir, model_dir, reports = out / "bags", out / "model", out / "reports"
    model_bags = out / "bags_payloads"
    out.mkdir(parents=True, exist_ok=True)
    if opts.summary_only:
        print(f"[reproduce] {write_summary(out, model_bags, reports, opts.preset, None)}")
        if opts.publish:
            publish(model_dir, reports, opts.preset)
        return

    episodes = opts.campaign_episodes
    study = not (opts.skip_table_i and opts.skip_ablations)
    campaigns = [("campaign with payloads", model_bags, ["--payload-fraction", PAYLOAD_FRACTION])]
    campaigns += [("campaign", bags_dir, [])] if study else []
    for title, bags, payloads in campaigns:
        _run(title, ["tdcr_training.campaign", "--out", bags, "--scale", CAMPAIGN_SCALE[opts.preset],
                     "--workers", opts.workers, "--no-progress", *payloads]
             + (["--max-episodes", episodes] if episodes else []), done_marker=bags / "manifest.json")
        _run(f"build_dataset {bags.name}", ["tdcr_training.dataset", bags, "--workers", opts.workers])

    epochs = opts.dynamics_epochs
    main_run, job = _train_job(out, opts.preset, opts.device, model_bags, "MultiResGRU", "train", epochs,
                               export=model_dir, threads=opts.threads)
    _run(*job)

    policy_args = ["tdcr_training.train_policy", "--model", model_dir, "--config", opts.preset,
                   "--out", out / "policy", "--threads", opts.threads, "--no-progress", f"data.path={model_bags}"]
    if opts.policy_epochs:
        policy_args.append(f"train.epochs={opts.policy_epochs}")
    if (out / "policy" / "last.pt").exists():
        policy_args.append("--resume")
    _run("train_policy", policy_args, done_marker=model_dir / ARTIFACT_FILES["policy"])
    _run("evaluate_tracking", ["tdcr_training.evaluate_tracking", "--model", model_dir, "--out", reports / "tracking",
                               "--workers", opts.workers, "--no-progress", *TRACKING_ARGS],
         done_marker=reports / "tracking" / "report.md")
    _run("watch_off", ["tdcr_training.evaluate_tracking", "--model", model_dir, "--out", reports / "watch_off",
                       "--workers", opts.workers, "--no-progress", *WATCH_OFF_ARGS],
         done_marker=reports / "watch_off" / "report.md")

    _run("evaluate_dynamics", ["tdcr_training.evaluate_dynamics", main_run, "--data", model_bags,
                               "--out", reports / "dynamics", "--threads", opts.threads],
         done_marker=reports / "dynamics" / "report.md")
    _run("noise_floor", ["tdcr_training.noise_floor", "--data", model_bags, "--out", reports / "noise_floor",
                         "--workers", opts.workers, "--no-progress"], done_marker=reports / "noise_floor" / "report.md")

    # The study: every run with the same updates, so a subset's or a variant's row differs from
    # MultiResGRU's on train by the data or the variant alone (the paper: 100 epochs on train,
    # 200 on the half-size subsets).
    plan = study_plan(opts.preset, opts.study_seeds, not opts.skip_table_i, not opts.skip_ablations) if study else []
    study_epochs = opts.study_epochs or STUDY_EPOCHS[opts.preset] or epochs
    counts = split_steps(bags_dir) if plan else {}
    jobs = [_train_job(out, opts.preset, opts.device, bags_dir, run["name"], run["split"],
                       subset_epochs(opts.preset, study_epochs, counts["train"], counts[run["split"]]),
                       variant=run["variant"], threads=opts.threads, seed=run["seed"], hidden=run["hidden"])
            for run in plan]
    _run_all([job for _, job in jobs], workers=opts.workers)
    if jobs:
        runs = [run for run, _ in jobs]
        _run("evaluate_dynamics study", ["tdcr_training.evaluate_dynamics", *runs, "--data", bags_dir,
                                         "--out", reports / "study", "--threads", opts.threads],
             done_marker=reports / "study" / "report.md")
    summary = write_summary(out, model_bags, reports, opts.preset, time.monotonic() - started)
    if opts.publish:
        publish(model_dir, reports, opts.preset)
    print(f"[reproduce] done in {(time.monotonic() - started) / 60:.0f} min: model in {model_dir}, "
          f"reports in {reports} ({summary})")


if __name__ == "__main__":
    main()
