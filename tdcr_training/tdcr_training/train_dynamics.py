"""Train a dynamics model on windows of recorded episodes.

    train_dynamics --config cpu --out runs/cpu data.path=datasets/sim train.epochs=5
    train_dynamics --out runs/cpu --resume                 # continue after an interruption
    torchrun --nproc_per_node 4 -m tdcr_training.train_dynamics --config paper --device cuda ...

A window is N_i + N_r + 1 consecutive steps of one episode (tdcr_training.windows,
tdcr_training.models). Each epoch visits the valid window starts of the training split in a
fresh random order. After every epoch the model is evaluated on evenly spaced windows of the
validation split (auto-regressive loss and first-step tip errors in mm / deg). The loop itself
(NaN guard, checkpoints last.pt / best.pt, exact resume, data parallel, logging) is
tdcr_training.training_loop; this file holds the dynamics model's data, loss and validation.

Data parallel: under torchrun every process takes a disjoint share of each global batch
(train.batch_size is the global batch) and DistributedDataParallel averages the gradients
(gloo on CPU, nccl on GPU). Only rank 0 validates and writes files.
"""

import argparse
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch

from tdcr_core.bags import BagError
from tdcr_training import checkpoints, dataset, training_config
from tdcr_training.episode import summarize
from tdcr_training.export import export_checkpoint
from tdcr_training.models import DynamicsModel, Normalizer, build_model, pose_errors, prediction_loss
from tdcr_training.training_loop import EpochPlan, Processes, add_run_arguments, fit, run_config
from tdcr_training.windows import WindowSampler


def load_config(source: str | dict = "cpu", overrides: list[str] | tuple = ()) -> dict:
    """A preset name ("paper", "cpu"), a YAML path or a dict, then `section.key=value` overrides,
    checked against the schema (tdcr_training.training_config.DYNAMICS)."""
    return training_config.load_config(source, overrides, training_config.DYNAMICS, training_config.DYNAMICS_PRESETS)


# ----------------------------------------------------------------------------- the task
class DynamicsTask:
    """The dynamics model, its training and validation windows and its loss (training_loop.Task)."""

    divergence_hint = "check the data"

    def __init__(self, config: dict, splits: dict, processes: Processes):
        train, data = config["train"], config["data"]
        for name in (data["train_split"], data["val_split"]):
            if not splits.get(name):
                raise ValueError(f"split {name!r} is missing or empty; available: {sorted(splits)}")
        if train["batch_size"] % processes.world:
            raise ValueError(f"train.batch_size {train['batch_size']} is not divisible by {processes.world} processes")
        self.train, self.processes = train, processes
        self.window = train["n_warmup"] + train["n_rollout"] + 1
        train_episodes = splits[data["train_split"]]
        self.episode_count = len(train_episodes)
        self.train_data = summarize(train_episodes)
        self.train_set = WindowSampler(train_episodes, self.window, train["window_stride"], processes.device)
        self.val_set = WindowSampler(splits[data["val_split"]], self.window, 1, processes.device)
        self.val_starts = self.val_set.evenly_spaced(int(data["val_windows"]))
        self.weights = {k: float(v) for k, v in train["loss_weights"].items()}
        torch.manual_seed(train["seed"])  # the same initial weights on every rank
        self.model = build_model(config["model"], train["n_warmup"],
                                 Normalizer.from_episodes(train_episodes)).to(processes.device)
        torch.manual_seed(train["seed"] + 1 + processes.rank)  # a dropout stream per rank
        self.order_rng = np.random.default_rng(train["seed"])

    def describe(self) -> str:
        """Model size, windows and processes."""
        info = self.model.describe()
        skipped = self.train_set.skipped_episodes
        return (f"{info['variant']}: {info['parameters']:,} parameters, hidden {info['hidden_shape']}; "
                f"{len(self.train_set):,} training windows of {self.window} steps from {self.episode_count} episodes"
                + (f" ({skipped} too short)" if skipped else "")
                + f"; {len(self.val_starts)} validation windows; {self.processes.world} process(es) on "
                f"{self.processes.device}")

    def epoch_batches(self) -> EpochPlan:
        """The window starts in a fresh order (cut to train.windows_per_epoch), this rank's share of each batch."""
        order = self.order_rng.permutation(self.train_set.starts)
        if self.train["windows_per_epoch"]:
            order = order[: int(self.train["windows_per_epoch"])]
        shares = list(batches_of_epoch(order, self.train["batch_size"], self.processes.world, self.processes.rank))
        return EpochPlan((self.train_set.batch(starts) for starts in shares), len(shares), len(order))

    def loss(self, net: torch.nn.Module, batch: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, dict]:
        """The weighted prediction loss of the variant's training rollout over the N_r steps."""
        obs, cmd = batch
        loss, _ = prediction_loss(net(obs, cmd), obs[:, self.train["n_warmup"] + 1 :], self.weights)
        return loss, {}

    def validate(self) -> dict:
        """Auto-regressive loss and first / last step tip errors on the validation windows."""
        return validate(self.model, self.val_set, self.val_starts, self.weights, self.train["batch_size"])

    def epoch_summary(self, record: dict) -> str:
        """First-step and last-step tip errors of the epoch."""
        return (f"first step {record['first_step_mm']:.3f} mm {record['first_step_deg']:.3f} deg"
                f"  step {self.train['n_rollout']} {record['last_step_mm']:.2f} mm {record['last_step_deg']:.2f} deg")

    def checkpoint_entries(self) -> dict:
        """The data-order generator."""
        return {"order_rng": self.order_rng.bit_generator.state}

    def restore(self, checkpoint: dict) -> None:
        """The data-order generator of a resumed run."""
        self.order_rng.bit_generator.state = checkpoint["order_rng"]


def validate(model: DynamicsModel, sampler: WindowSampler, starts: np.ndarray, weights: dict, batch_size: int) -> dict:
    """Auto-regressive loss and tip errors of evenly spaced windows (eval mode, no dropout)."""
    model.eval()
    total, count, first, last = 0.0, 0, [], []
    with torch.no_grad():
        for i in range(0, len(starts), batch_size):
            obs, cmd = sampler.batch(starts[i : i + batch_size])
            prediction = model.rollout(obs, cmd, "grad")
            target = obs[:, model.n_warmup + 1 :]
            loss, _ = prediction_loss(prediction, target, weights)
            total += float(loss) * len(obs)
            count += len(obs)
            first.append(pose_errors(prediction[:, 0], target[:, 0]))
            last.append(pose_errors(prediction[:, -1], target[:, -1]))
    model.train()
    (position0, rotation0), (position1, rotation1) = [
        tuple(np.concatenate(parts) for parts in zip(*errors)) for errors in (first, last)]
    return {
        "val_loss": total / count,
        "first_step_mm": 1e3 * float(position0.mean()),
        "first_step_deg": float(np.degrees(rotation0.mean())),
        "last_step_mm": 1e3 * float(position1.mean()),
        "last_step_deg": float(np.degrees(rotation1.mean())),
    }


def batches_of_epoch(order: np.ndarray, batch_size: int, world: int, rank: int) -> Iterator[np.ndarray]:
    """The slices of `order` this rank trains on: equal-sized shares of each global batch."""
    batch_size = min(batch_size, len(order) // world * world)
    if batch_size < world:
        raise ValueError(f"{len(order)} windows cannot feed {world} processes")
    share = batch_size // world
    for i in range(len(order) // batch_size):
        yield order[i * batch_size + rank * share : i * batch_size + (rank + 1) * share]


def train(config: dict, splits: dict, out_dir: str | os.PathLike, resume: bool = False, device: str = "cpu",
          progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Train per `config` on `splits` (name -> list of Episode); returns the run's summary dict."""
    config = training_config.check(config, training_config.DYNAMICS)
    with Processes(device) as processes:
        task = DynamicsTask(config, splits, processes)
        return fit(task, config, out_dir, processes, checkpoints.DYNAMICS_CHECKPOINT, resume, progress, log,
                   normalize_config=lambda saved: training_config.check(saved, training_config.DYNAMICS))


# ----------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    """The train_dynamics command; returns the exit status (1 with one line on stderr for bad input)."""
    presets = sorted(training_config.DYNAMICS_PRESETS)
    parser = argparse.ArgumentParser(
        description="Train a TDCR dynamics model (see tdcr_training/config/dynamics_*.yaml).",
        epilog="Overrides: section.key=value, e.g. model.variant=ResGRU train.epochs=200 data.train_split=small",
    )
    parser.add_argument("--config", default=None, help=f"preset {presets} or YAML file (default: cpu, "
                        "or the checkpoint's config with --resume)")
    parser.add_argument("--export", type=Path, default=None, help="export best.pt to this model directory")
    add_run_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = run_config(args, checkpoints.DYNAMICS_CHECKPOINT, load_config)
        if args.export:
            checkpoints.check_output_dir(args.export, "--export")
        splits = dataset.load_splits(config["data"]["path"])
        result = train(config, splits, args.out, resume=args.resume, device=args.device,
                       progress=not args.no_progress)
        if int(os.environ.get("RANK", "0")) == 0:
            best = result["best"]
            print(f"best epoch {best['epoch']}: val {best['val_loss']:.4g}, first step {best['first_step_mm']:.3f} mm "
                  f"{best['first_step_deg']:.3f} deg -> {args.out / 'best.pt'}")
            if args.export:
                export_checkpoint(args.out / "best.pt", args.export)
                print(f"exported to {args.export}")
    except (ValueError, RuntimeError, OSError, KeyError, BagError) as error:
        print(f"train_dynamics: {checkpoints.error_line(error)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
