"""Run the whole pipeline for a preset: campaign, dynamics, policy, evaluation reports.

    python -m tdcr_training.reproduce --preset cpu --out runs/cpu

Steps (each one is the project's own command, so any of them can be rerun by hand):
  1. campaign           bags of the hybrid baseline with excitation noise over six simulated days
  2. build_dataset      bags -> aligned episodes, splits train/test/traj/date and subsets
  3. train_dynamics     MultiResGRU on train, exported to <out>/model
  4. train_policy       the policy through the frozen MultiResGRU, exported next to it
  5. evaluate_tracking  Table II analog and the payload study
  6. train_dynamics     MultiResGRU on small / 2days / clean (Table I) and every ablation
                        variant on train (error-vs-step curves)
  7. evaluate_dynamics  Table I, the error-vs-step curves, the long-trajectory test
A step whose result already exists is skipped, so an interrupted run continues where it
stopped (training steps resume from their last checkpoint).
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path

VARIANTS = ["MultiResGRU", "ResGRU", "ResGRU_TF", "MultiGRU", "GRU", "MultiResLSTM", "MultiResRNN", "ResMLP"]
SUBSETS = ["small", "2days", "clean"]
CAMPAIGN_SCALE = {"cpu": "small", "paper": "paper"}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=sorted(CAMPAIGN_SCALE), default="cpu")
    parser.add_argument("--out", type=Path, default=None, help="run directory (default runs/<preset>)")
    parser.add_argument("--device", default="cpu", help="device for training (cpu, cuda, auto)")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes for campaign and evaluation")
    parser.add_argument("--skip-ablations", action="store_true", help="train only MultiResGRU and the subsets")
    parser.add_argument("--dynamics-epochs", type=int, default=None, help="override the preset's epochs")
    parser.add_argument("--ablation-epochs", type=int, default=None,
                        help="epochs of the ablation variants (default: as --dynamics-epochs)")
    parser.add_argument("--policy-epochs", type=int, default=None, help="override the preset's epochs")
    return parser.parse_args(argv)


def split_steps(bags_dir):
    """Steps per split of the dataset built from bags_dir (read from its cache)."""
    from tdcr_training.dataset import load_splits

    splits = load_splits(bags_dir, log=lambda *_: None)
    return {name: sum(len(e) for e in episodes) for name, episodes in splits.items()}


def subset_epochs(preset, epochs, train_steps, subset_steps):
    """Epochs for a subset so that it gets as many updates as train with `epochs` (None: the preset's).

    With a fixed number of windows per epoch every split gets the same updates per epoch; with
    full passes (windows_per_epoch null) a subset with fewer steps needs proportionally more epochs.
    """
    from tdcr_training.train_dynamics import load_config

    train = load_config(preset)["train"]
    epochs = int(epochs or train["epochs"])
    if train["windows_per_epoch"] or subset_steps <= 0:
        return epochs
    return max(epochs, int(round(epochs * train_steps / subset_steps)))


def _run(title, args, done_marker=None):
    if done_marker is not None and Path(done_marker).exists():
        print(f"[reproduce] {title}: done already ({done_marker})")
        return
    print(f"[reproduce] {title}: {' '.join(str(a) for a in args)}", flush=True)
    start = time.monotonic()
    result = subprocess.run([sys.executable, "-m", *map(str, args)])
    if result.returncode != 0:
        raise SystemExit(f"[reproduce] {title} failed with exit code {result.returncode}")
    print(f"[reproduce] {title}: finished in {time.monotonic() - start:.0f} s", flush=True)


def _train(out, preset, device, data, name, split, epochs, variant=None, export=None):
    run = out / "dynamics" / name
    args = ["tdcr_training.train_dynamics", "--config", preset, "--out", run, "--device", device,
            f"data.path={data}", f"data.train_split={split}"]
    if variant:
        args.append(f"model.variant={variant}")
    if epochs:
        args.append(f"train.epochs={epochs}")
    if export:
        args += ["--export", export]
    if (run / "last.pt").exists():
        args.append("--resume")
    # Resuming a finished run only re-reads its last checkpoint, so each run is called again.
    _run(f"train_dynamics {name}", args, done_marker=(export / "dynamics.pt") if export else None)
    return run


def main(argv=None):
    opts = parse_args(argv)
    out = (opts.out or Path("runs") / opts.preset).resolve()
    bags_dir, model_dir, reports = out / "bags", out / "model", out / "reports"
    out.mkdir(parents=True, exist_ok=True)

    _run("campaign", ["tdcr_training.campaign", "--out", bags_dir, "--scale", CAMPAIGN_SCALE[opts.preset],
                      "--workers", opts.workers], done_marker=bags_dir / "manifest.json")
    _run("build_dataset", ["tdcr_training.dataset", bags_dir, "--workers", opts.workers])

    epochs = opts.dynamics_epochs
    main_run = _train(out, opts.preset, opts.device, bags_dir, "MultiResGRU", "train", epochs, export=model_dir)

    policy_args = ["tdcr_training.train_policy", "--model", model_dir, "--config", opts.preset,
                   "--out", out / "policy", f"data.path={bags_dir}"]
    if opts.policy_epochs:
        policy_args.append(f"train.epochs={opts.policy_epochs}")
    if (out / "policy" / "last.pt").exists():
        policy_args.append("--resume")
    _run("train_policy", policy_args, done_marker=model_dir / "policy.pt")
    _run("evaluate_tracking", ["tdcr_training.evaluate_tracking", "--model", model_dir, "--out", reports / "tracking",
                               "--workers", opts.workers], done_marker=reports / "tracking" / "report.md")

    # Table I compares subsets at equal updates (the paper: 100 epochs on train, 200 on the
    # half-size subsets).
    counts = split_steps(bags_dir)
    runs = [main_run] + [_train(out, opts.preset, opts.device, bags_dir, f"MultiResGRU_{subset}", subset,
                                subset_epochs(opts.preset, epochs, counts["train"], counts[subset]))
                         for subset in SUBSETS]
    if not opts.skip_ablations:
        for variant in VARIANTS[1:]:
            runs.append(_train(out, opts.preset, opts.device, bags_dir, variant, "train",
                               opts.ablation_epochs or epochs, variant=variant))
    _run("evaluate_dynamics", ["tdcr_training.evaluate_dynamics", *runs, "--data", bags_dir,
                               "--out", reports / "dynamics"])
    print(f"[reproduce] done: model in {model_dir}, reports in {reports}")


if __name__ == "__main__":
    main()
