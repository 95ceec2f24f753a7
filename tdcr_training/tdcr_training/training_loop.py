"""The training loop of both training commands (train_dynamics, train_policy), read top to bottom.

    with Processes(device) as processes:
        task = DynamicsTask(config, splits, processes)      # the model, its data and its loss
        summary = fit(task, config, out_dir, processes, checkpoints.DYNAMICS_CHECKPOINT, resume)

A task (Task below) brings what is its own: the model it trains, the batches of an epoch, the
loss of a batch, the validation figures, the state of its data sampling and its log lines.
`fit` does the rest, the same way for both:
- the optimizer: Adam with train.lr and train.weight_decay;
- per batch: loss, backward, the gradient norm clipped to train.grad_clip, an Adam step. A batch
  whose loss or gradient norm is not finite is skipped (no step) and counted; under data
  parallel the processes decide that together, so they never diverge. After
  train.max_bad_batches such batches in a row the run stops, naming the epoch, the batch and the
  last good checkpoint;
- per epoch, on rank 0: the task's validation, one record in the history, the checkpoint
  (last.pt, and best.pt when the validation loss is the lowest so far; all or nothing, see
  tdcr_training.checkpoints), the record's numbers to TensorBoard (tdcr_training.curves) and
  one log line; a tqdm bar shows the running loss of the epoch;
- a new run refuses an `out_dir` that already holds one and writes its config.yaml there;
  `resume=True` continues from last.pt: it refuses a config that differs in anything but
  train.epochs, restores model, optimizer, the task's sampling state and every process's torch
  RNG state, and so ends with the weights an uninterrupted run reaches.

A checkpoint holds: format, config, model (state dict), optimizer, the task's own entries
(Task.checkpoint_entries), rng (the torch RNG state of every process, by rank), world_size,
epoch, history, best (the best epoch's validation figures), skipped_batches, train_data.

Data parallel: under torchrun, Processes reads RANK, WORLD_SIZE and LOCAL_RANK and joins the
process group (gloo on CPU, nccl on GPU); the model goes into DistributedDataParallel for the
task's loss, which averages the gradients, and the task gives every rank its share of each
batch. Only rank 0 validates and writes files.
"""

import argparse
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import torch
import torch.distributed as dist
import yaml
from tqdm import tqdm

from tdcr_training.checkpoints import check_output_dir, load_checkpoint, save_epoch
from tdcr_training.curves import TrainingCurves
from tdcr_training.training_config import ConfigError

# Keys a resumed run may change; anything else would make it a different experiment.
RESUMABLE_CHANGES = {"train.epochs"}


# ----------------------------------------------------------------------------- processes
class Processes:
    """The processes of one run: torchrun's (RANK, WORLD_SIZE, LOCAL_RANK) or a single one.

    `device` is "cpu", "cuda", "cuda:N" or "auto"; under torchrun each process takes the GPU of
    its local rank. With data_parallel=False the run is one process whatever the environment says.
    Use it as a context manager: leaving it destroys the process group.
    """

    def __init__(self, device: str = "cpu", data_parallel: bool = True):
        self.world = int(os.environ.get("WORLD_SIZE", "1")) if data_parallel else 1
        self.rank = int(os.environ.get("RANK", "0")) if data_parallel else 0
        local = int(os.environ.get("LOCAL_RANK", "0"))
        device = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else
                              "cpu" if device == "auto" else device)
        if device.type == "cuda" and self.world > 1:
            device = torch.device("cuda", local)
        if device.index is not None:
            torch.cuda.set_device(device)
        self.device = device
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")

    def __enter__(self) -> "Processes":
        return self

    def __exit__(self, *exc_info) -> None:
        if self.world > 1 and dist.is_initialized():
            dist.destroy_process_group()

    @property
    def main(self) -> bool:
        """True on rank 0, the process that validates and writes."""
        return self.rank == 0

    def any(self, flag: bool) -> bool:
        """True on every rank when flag is True on any rank."""
        if self.world == 1:
            return bool(flag)
        value = torch.tensor([float(flag)], device=self.device)
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
        return bool(value.item() > 0)

    def gather(self, obj: object) -> list:
        """`obj` of every rank, by rank."""
        if self.world == 1:
            return [obj]
        out = [None] * self.world
        dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        """Wait until every rank is here."""
        if self.world > 1:
            dist.barrier()

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        """The module the loss runs: DistributedDataParallel over `model` with more than one process."""
        if self.world == 1:
            return model
        return torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[self.device.index] if self.device.type == "cuda" else None)


# ----------------------------------------------------------------------------- the task
@dataclass
class EpochPlan:
    """One epoch of a task: this rank's batches (drawn as the loop asks for them), how many there are,
    and the windows (samples) the whole epoch trains on, for the throughput curve."""

    batches: Iterable
    count: int
    windows: int


class Task(Protocol):
    """What a training command brings to `fit` (train_dynamics.DynamicsTask, train_policy.PolicyTask)."""

    model: torch.nn.Module  # the trained module, on the run's device
    train_data: dict  # summary of the training episodes (tdcr_training.episode.summarize)
    divergence_hint: str  # what to look at when training diverges, besides the learning rate

    def describe(self) -> str:
        """The run's first log line: model size, data, device."""

    def epoch_batches(self) -> EpochPlan:
        """The batches of the next epoch."""

    def loss(self, net: torch.nn.Module, batch: object) -> tuple[torch.Tensor, dict]:
        """(scalar loss with a graph, extra progress-bar fields) of one batch; `net` is `model`, wrapped
        for data parallel where there is more than one process."""

    def validate(self) -> dict:
        """Validation figures of `model` (val_loss first; eval mode inside, train mode after)."""

    def epoch_summary(self, record: dict) -> str:
        """The task's part of an epoch's log line, from the epoch's record."""

    def checkpoint_entries(self) -> dict:
        """The task's own checkpoint entries (its sampling generator's state, ...)."""

    def restore(self, checkpoint: dict) -> None:
        """Take back the entries of `checkpoint_entries` from a checkpoint being resumed (or refuse it)."""


# ----------------------------------------------------------------------------- the loop
def fit(task: Task, config: dict, out_dir: str | os.PathLike, processes: Processes, checkpoint_format: str,
        resume: bool = False, progress: bool = True, log: Callable[[str], None] = print,
        normalize_config: Callable[[dict], dict] | None = None) -> dict:
    """Train `task` per config["train"] into `out_dir`; returns the run's summary
    {out_dir, epochs, best, history, skipped_batches} (history and best only on rank 0).

    `normalize_config` fills a resumed checkpoint's config with the schema's defaults before it is
    compared with `config`, so a key the checkpoint predates counts as its default."""
    train = config["train"]
    out_dir = Path(out_dir)
    model = task.model
    optimizer = torch.optim.Adam(model.parameters(), lr=float(train["lr"]), weight_decay=float(train["weight_decay"]))
    state = {"epoch": 0, "history": [], "best": None, "skipped_batches": 0, "train_data": task.train_data}
    last_path = out_dir / "last.pt"
    if resume:
        state = _resume(task, optimizer, state, config, last_path, processes, checkpoint_format, log,
                        normalize_config)
    elif last_path.exists():  # checked on every rank, so all of them stop
        raise FileExistsError(f"{out_dir} already holds a run; use --resume or another --out")
    elif processes.main:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    processes.barrier()

    net = processes.wrap(model)
    if processes.main:
        log(task.describe())
    model.train()
    curves = TrainingCurves(out_dir) if processes.main else None
    for epoch in range(state["epoch"] + 1, train["epochs"] + 1):
        started = time.perf_counter()
        for group in optimizer.param_groups:
            group["lr"] = epoch_lr(train, epoch)
        plan = task.epoch_batches()
        bar = tqdm(plan.batches, total=plan.count, desc=f"epoch {epoch}/{train['epochs']}",
                   disable=not (progress and processes.main), leave=False, dynamic_ncols=True)
        loss_sum, good, skipped, bad_run = 0.0, 0, 0, 0
        for index, batch in enumerate(bar):
            loss, postfix = task.loss(net, batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            norm = torch.nn.utils.clip_grad_norm_(model.parameters(), float(train["grad_clip"]))
            loss_value = loss.detach().item()
            if processes.any(not (math.isfinite(loss_value) and math.isfinite(norm.item()))):
                skipped += 1
                bad_run += 1
                optimizer.zero_grad(set_to_none=True)
                if bad_run >= train["max_bad_batches"]:
                    raise RuntimeError(
                        f"training diverged: {bad_run} consecutive batches with non-finite loss or gradients "
                        f"(epoch {epoch}, batch {index + 1}); lower train.lr or {task.divergence_hint}. The last "
                        f"good state is {last_path if last_path.exists() else 'not saved yet'}"
                    )
                continue
            bad_run = 0
            optimizer.step()
            loss_sum += loss_value
            good += 1
            bar.set_postfix(loss=f"{loss_sum / good:.4g}", **postfix)
        bar.close()

        rng = processes.gather(_rng_state(processes.device))
        state["epoch"] = epoch
        if processes.main:
            record = {"epoch": epoch, "train_loss": loss_sum / good if good else float("nan"),
                      "skipped_batches": skipped}
            validation = task.validate()
            record.update(validation)
            record["seconds"] = round(time.perf_counter() - started, 2)
            state["history"].append(record)
            state["skipped_batches"] += skipped
            is_best = state["best"] is None or record["val_loss"] < state["best"]["val_loss"]
            if is_best:
                state["best"] = {"epoch": epoch, **validation}
            checkpoint = {"format": checkpoint_format, "config": config, "model": model.state_dict(),
                          "optimizer": optimizer.state_dict(), **task.checkpoint_entries(),
                          "rng": rng, "world_size": processes.world, **state}
            save_epoch(checkpoint, record, out_dir, is_best)
            curves.epoch(record, epoch, optimizer.param_groups[0]["lr"], plan.windows / max(record["seconds"], 1e-3))
            log(f"epoch {epoch:4d}/{train['epochs']}  train {record['train_loss']:.4g}  val {record['val_loss']:.4g}"
                f"  {task.epoch_summary(record)}  {record['seconds']:.1f} s"
                + (f"  skipped {skipped}" if skipped else "") + ("  *" if is_best else ""))
        processes.barrier()
    if curves is not None:
        curves.close()
    return {"out_dir": str(out_dir), "epochs": state["epoch"], "best": state["best"], "history": state["history"],
            "skipped_batches": state["skipped_batches"]}


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of every training command's run: --out, --resume, --device, --threads,
    --no-progress and the key=value overrides (each command adds its --config)."""
    parser.add_argument("--out", required=True, type=Path, help="run directory (checkpoints, history)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from last.pt")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads per process")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("overrides", nargs="*", metavar="key=value")


def run_config(args: argparse.Namespace, checkpoint_format: str, load_config: Callable) -> dict:
    """The checked config of a training command's run (add_run_arguments, --config): the preset or
    file of --config (default cpu) with the overrides, or with --resume and no --config the run's
    own; sets the torch threads and checks that --out can be written."""
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.resume and args.config is None:
        source = load_checkpoint(Path(args.out) / "last.pt", checkpoint_format)["config"]
    else:
        source = args.config or "cpu"
    config = load_config(source, args.overrides)
    if not config["data"]["path"]:
        raise ConfigError("data.path", "no dataset: set data.path=DIR")
    check_output_dir(args.out, "--out")
    return config


def epoch_lr(train: dict, epoch: int) -> float:
    """Learning rate of `epoch` (1-based): train["lr"] throughout, or with lr_decay "cosine" a half
    cosine from lr at the first epoch to lr / 10 at the last (a function of the epoch alone, so a
    resumed run continues on the same curve)."""
    lr = float(train["lr"])
    if train["lr_decay"] == "none" or train["epochs"] <= 1:
        return lr
    progress = (epoch - 1) / (train["epochs"] - 1)
    return lr / 10 + 0.9 * lr * 0.5 * (1 + math.cos(math.pi * progress))


def _resume(task, optimizer, state, config, last_path, processes, checkpoint_format, log, normalize_config=None):
    """The loop state of last.pt, with model, optimizer, the task's entries and the RNG states restored."""
    if not last_path.exists():
        raise FileNotFoundError(f"--resume: no checkpoint {last_path}")
    checkpoint = load_checkpoint(last_path, checkpoint_format)  # on the CPU: RNG states must stay CPU tensors
    saved = checkpoint["config"]
    check_resumable(config, normalize_config(saved) if normalize_config is not None else saved)
    task.restore(checkpoint)
    task.model.load_state_dict(checkpoint["model"])
    optimizer.load_state_dict(checkpoint["optimizer"])  # moves its state to the parameters' device
    if checkpoint["world_size"] == processes.world:
        _set_rng_state(checkpoint["rng"][processes.rank], processes.device)
    else:
        log(f"resuming with {processes.world} processes, checkpoint had {checkpoint['world_size']}: dropout "
            f"streams are reseeded, so the result differs from an uninterrupted run")
        torch.manual_seed(config["train"]["seed"] + 7919 * checkpoint["epoch"] + processes.rank)
    state = {key: checkpoint[key] for key in state}
    log(f"resumed {last_path} after epoch {state['epoch']}")
    return state


def check_resumable(config: dict, checkpoint_config: dict) -> None:
    """Refuse a resumed run whose config differs from its checkpoint's in keys outside RESUMABLE_CHANGES."""
    saved = _flatten(checkpoint_config)
    changed = sorted(key for key, value in _flatten(config).items()
                     if saved.get(key) != value and key not in RESUMABLE_CHANGES)
    if changed:
        raise ValueError(f"--resume: config differs from the checkpoint in {changed}; only "
                         f"{sorted(RESUMABLE_CHANGES)} may change when resuming")


def _flatten(config, prefix=""):
    out = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _rng_state(device):
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state, device):
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)
