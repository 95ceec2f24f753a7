"""Train a dynamics model on windows of recorded episodes.

    train_dynamics --config cpu --out runs/cpu data.path=datasets/sim train.epochs=5
    train_dynamics --out runs/cpu --resume                 # continue after an interruption
    torchrun --nproc_per_node 4 -m tdcr_training.train_dynamics --config paper --device cuda ...

A window is N_i + N_r + 1 consecutive steps of one episode (see models.py). Each epoch visits
the valid window starts of the training split in a fresh random order. After every epoch the
model is evaluated on evenly spaced windows of the validation split (auto-regressive loss and
first-step tip errors in mm / deg), and a checkpoint holding model, optimizer, RNG states,
epoch and config is written atomically to `last.pt`; the best by validation loss also goes to
`best.pt`. `--resume` continues from `last.pt` and reaches exactly the weights an
uninterrupted run would have (same data order, dropout masks and optimizer state).

Data parallel: under torchrun every process takes a disjoint share of each global batch
(train.batch_size is the global batch) and DistributedDataParallel averages the gradients
(gloo on CPU, nccl on GPU). Only rank 0 validates and writes files.
"""

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import yaml
from tqdm import tqdm

from tdcr_training import checkpoints, training_config
from tdcr_training.checkpoints import save_epoch
from tdcr_training.curves import TrainingCurves
from tdcr_training.episode import summarize
from tdcr_training.models import Normalizer, build_model, pose_errors, prediction_loss

PRESETS = training_config.DYNAMICS_PRESETS
CHECKPOINT_FORMAT = "tdcr-dynamics-checkpoint/1"
# Keys a resumed run may change; anything else would make it a different experiment.
RESUMABLE_CHANGES = {"train.epochs"}


# ----------------------------------------------------------------------------- configuration
def load_config(source="cpu", overrides=()):
    """A preset name ("paper", "cpu"), a YAML path or a dict, then `section.key=value` overrides,
    checked against the schema (tdcr_training.training_config.DYNAMICS)."""
    return training_config.load_config(source, overrides, training_config.DYNAMICS, PRESETS)


def validate_config(config):
    """The checked config dict with defaults filled in (ConfigError names the bad field)."""
    return training_config.check(config, training_config.DYNAMICS)


def check_resumable(config, checkpoint_config, resumable_changes):
    """Refuses a resumed run whose config differs from its checkpoint's in keys outside `resumable_changes`."""
    saved = flatten(checkpoint_config)
    changed = sorted(k for k, v in flatten(config).items() if saved.get(k) != v and k not in resumable_changes)
    if changed:
        raise ValueError(f"--resume: config differs from the checkpoint in {changed}; only "
                         f"{sorted(resumable_changes)} may change when resuming")


def flatten(config, prefix=""):
    out = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


# ----------------------------------------------------------------------------- windows
class WindowSampler:
    """All episodes of a split in one tensor; a window is addressed by its first row."""

    def __init__(self, episodes, window, stride=1, device="cpu"):
        usable = [e for e in episodes if len(e) >= window]
        if not usable:
            longest = max((len(e) for e in episodes), default=0)
            raise ValueError(
                f"no episode has the {window} steps a window needs (N_i + N_r + 1); longest has {longest}"
            )
        self.window = window
        self.skipped_episodes = len(episodes) - len(usable)
        offsets = np.cumsum([0] + [len(e) for e in usable])
        self.starts = np.concatenate(
            [np.arange(o, o + len(e) - window + 1, stride) for o, e in zip(offsets, usable)]
        )
        self.obs = torch.from_numpy(np.concatenate([e.obs for e in usable])).float().to(device)
        self.cmd = torch.from_numpy(np.concatenate([e.cmd for e in usable])).float().to(device)
        self._steps = torch.arange(window, device=device)

    def __len__(self):
        return len(self.starts)

    def batch(self, starts):
        """(obs (B, W, 24), cmd (B, W, 9)) for window starts (array of row indices)."""
        rows = torch.as_tensor(starts, device=self.obs.device).unsqueeze(1) + self._steps
        return self.obs[rows], self.cmd[rows]

    def evenly_spaced(self, count):
        if count >= len(self.starts):
            return self.starts
        return self.starts[np.linspace(0, len(self.starts) - 1, count).round().astype(int)]


# ----------------------------------------------------------------------------- distributed
class Distributed:
    """torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK), or a single process."""

    def __init__(self, device):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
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

    @property
    def main(self):
        return self.rank == 0

    def any(self, flag):
        """True on every rank when flag is True on any rank."""
        if self.world == 1:
            return bool(flag)
        value = torch.tensor([float(flag)], device=self.device)
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
        return bool(value.item() > 0)

    def gather(self, obj):
        if self.world == 1:
            return [obj]
        out = [None] * self.world
        dist.all_gather_object(out, obj)
        return out

    def barrier(self):
        if self.world > 1:
            dist.barrier()

    def close(self):
        if self.world > 1 and dist.is_initialized():
            dist.destroy_process_group()


# ----------------------------------------------------------------------------- checkpoints
def load_checkpoint(path, device="cpu"):
    """A dynamics checkpoint (CheckpointError naming the file if it is missing, truncated or another kind)."""
    return checkpoints.load_checkpoint(path, CHECKPOINT_FORMAT, device)


def load_checkpoint_model(path, device="cpu"):
    """The trained model (eval mode) and the checkpoint dict it came from."""
    checkpoint = load_checkpoint(path, device)
    model = build_model(checkpoint["config"]["model"], checkpoint["config"]["train"]["n_warmup"])
    model.load_state_dict(checkpoint["model"])
    return model.to(device).eval(), checkpoint


def _rng_state(device):
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state, device):
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


# ----------------------------------------------------------------------------- training
def validate(model, sampler, starts, weights, batch_size):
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
    (p0, r0), (p1, r1) = [tuple(np.concatenate(parts) for parts in zip(*errs)) for errs in (first, last)]
    return {
        "val_loss": total / count,
        "first_step_mm": 1e3 * float(p0.mean()),
        "first_step_deg": float(np.degrees(r0.mean())),
        "last_step_mm": 1e3 * float(p1.mean()),
        "last_step_deg": float(np.degrees(r1.mean())),
    }


def batches_of_epoch(order, batch_size, world, rank):
    """The slices of `order` this rank trains on: equal-sized shares of each global batch."""
    batch_size = min(batch_size, len(order) // world * world)
    if batch_size < world:
        raise ValueError(f"{len(order)} windows cannot feed {world} processes")
    share = batch_size // world
    for i in range(len(order) // batch_size):
        yield order[i * batch_size + rank * share : i * batch_size + (rank + 1) * share]


def train(config, splits, out_dir, resume=False, device="cpu", progress=True, log=print):
    """Train per `config` on `splits` (name -> list of Episode); returns the run's summary dict."""
    config = validate_config(config)
    out_dir = Path(out_dir)
    dd = Distributed(device)
    try:
        return _train(config, splits, out_dir, resume, dd, progress, log)
    finally:
        dd.close()


def _train(config, splits, out_dir, resume, dd, progress, log):
    tcfg, dcfg = config["train"], config["data"]
    for name in (dcfg["train_split"], dcfg["val_split"]):
        if not splits.get(name):
            raise ValueError(f"split {name!r} is missing or empty; available: {sorted(splits)}")
    if tcfg["batch_size"] % dd.world:
        raise ValueError(f"train.batch_size {tcfg['batch_size']} is not divisible by {dd.world} processes")
    window = tcfg["n_warmup"] + tcfg["n_rollout"] + 1
    train_episodes = splits[dcfg["train_split"]]
    train_set = WindowSampler(train_episodes, window, tcfg["window_stride"], dd.device)
    val_set = WindowSampler(splits[dcfg["val_split"]], window, 1, dd.device)
    val_starts = val_set.evenly_spaced(int(dcfg["val_windows"]))
    weights = {k: float(v) for k, v in tcfg["loss_weights"].items()}

    torch.manual_seed(tcfg["seed"])  # the same initial weights on every rank
    model = build_model(config["model"], tcfg["n_warmup"], Normalizer.from_episodes(train_episodes)).to(dd.device)
    torch.manual_seed(tcfg["seed"] + 1 + dd.rank)  # a dropout stream per rank
    order_rng = np.random.default_rng(tcfg["seed"])
    optimizer = torch.optim.Adam(model.parameters(), lr=float(tcfg["lr"]), weight_decay=float(tcfg["weight_decay"]))
    state = {"epoch": 0, "history": [], "best": None, "skipped_batches": 0,
             "train_data": summarize(train_episodes)}

    last_path = out_dir / "last.pt"
    if resume:
        if not last_path.exists():
            raise FileNotFoundError(f"--resume: no checkpoint {last_path}")
        checkpoint = load_checkpoint(last_path)  # on the CPU: RNG states must stay CPU tensors
        check_resumable(config, checkpoint["config"], RESUMABLE_CHANGES)
        model.load_state_dict(checkpoint["model"])
        optimizer.load_state_dict(checkpoint["optimizer"])
        order_rng.bit_generator.state = checkpoint["order_rng"]
        if checkpoint["world_size"] == dd.world:
            _set_rng_state(checkpoint["rng"][dd.rank], dd.device)
        else:
            log(f"resuming with {dd.world} processes, checkpoint had {checkpoint['world_size']}: dropout "
                f"streams are reseeded, so the result differs from an uninterrupted run")
            torch.manual_seed(tcfg["seed"] + 7919 * checkpoint["epoch"] + dd.rank)
        state = {k: checkpoint[k] for k in state}
        log(f"resumed {last_path} after epoch {state['epoch']}")
    elif last_path.exists():  # checked on every rank, so all of them stop
        raise FileExistsError(f"{out_dir} already holds a run; use --resume or another --out")
    elif dd.main:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    dd.barrier()

    net = model
    if dd.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[dd.device.index] if dd.device.type == "cuda" else None
        )
    if dd.main:
        info = model.describe()
        log(f"{info['variant']}: {info['parameters']:,} parameters, hidden {info['hidden_shape']}; "
            f"{len(train_set):,} training windows of {window} steps from {len(train_episodes)} episodes"
            + (f" ({train_set.skipped_episodes} too short)" if train_set.skipped_episodes else "")
            + f"; {len(val_starts)} validation windows; {dd.world} process(es) on {dd.device}")

    model.train()
    curves = TrainingCurves(out_dir) if dd.main else None
    for epoch in range(state["epoch"] + 1, tcfg["epochs"] + 1):
        started = time.perf_counter()
        order = order_rng.permutation(train_set.starts)
        if tcfg["windows_per_epoch"]:
            order = order[: int(tcfg["windows_per_epoch"])]
        shares = list(batches_of_epoch(order, tcfg["batch_size"], dd.world, dd.rank))
        bar = tqdm(shares, desc=f"epoch {epoch}/{tcfg['epochs']}", disable=not (progress and dd.main),
                   leave=False, dynamic_ncols=True)
        loss_sum, good, skipped, bad_run = 0.0, 0, 0, 0
        for index, starts in enumerate(bar):
            obs, cmd = train_set.batch(starts)
            prediction = net(obs, cmd)
            loss, _ = prediction_loss(prediction, obs[:, tcfg["n_warmup"] + 1 :], weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            norm = torch.nn.utils.clip_grad_norm_(model.parameters(), float(tcfg["grad_clip"]))
            loss_value = loss.detach().item()
            if dd.any(not (math.isfinite(loss_value) and math.isfinite(norm.item()))):
                skipped += 1
                bad_run += 1
                optimizer.zero_grad(set_to_none=True)
                if bad_run >= tcfg["max_bad_batches"]:
                    raise RuntimeError(
                        f"training diverged: {bad_run} consecutive batches with non-finite loss or gradients "
                        f"(epoch {epoch}, batch {index + 1}); lower train.lr or check the data. The last "
                        f"good state is {last_path if last_path.exists() else 'not saved yet'}"
                    )
                continue
            bad_run = 0
            optimizer.step()
            loss_sum += loss_value
            good += 1
            bar.set_postfix(loss=f"{loss_sum / good:.4g}")
        bar.close()

        rng = dd.gather(_rng_state(dd.device))
        if dd.main:
            record = {"epoch": epoch, "train_loss": loss_sum / good if good else float("nan"),
                      "skipped_batches": skipped}
            record.update(validate(model, val_set, val_starts, weights, tcfg["batch_size"]))
            record["seconds"] = round(time.perf_counter() - started, 2)
            state["history"].append(record)
            state["skipped_batches"] += skipped
            is_best = state["best"] is None or record["val_loss"] < state["best"]["val_loss"]
            if is_best:
                state["best"] = {"epoch": epoch,
                                 **{k: v for k, v in record.items() if k.startswith(("val", "first", "last"))}}
            state["epoch"] = epoch
            checkpoint = {"format": CHECKPOINT_FORMAT, "config": config, "model": model.state_dict(),
                          "optimizer": optimizer.state_dict(), "order_rng": order_rng.bit_generator.state,
                          "rng": rng, "world_size": dd.world, **state}
            save_epoch(checkpoint, record, out_dir, is_best)
            curves.epoch(record, epoch, optimizer.param_groups[0]["lr"], len(order) / max(record["seconds"], 1e-3))
            log(f"epoch {epoch:4d}/{tcfg['epochs']}  train {record['train_loss']:.4g}  val {record['val_loss']:.4g}"
                f"  first step {record['first_step_mm']:.3f} mm {record['first_step_deg']:.3f} deg"
                f"  step {tcfg['n_rollout']} {record['last_step_mm']:.2f} mm {record['last_step_deg']:.2f} deg"
                f"  {record['seconds']:.1f} s" + (f"  skipped {skipped}" if skipped else "")
                + ("  *" if is_best else ""))
        else:
            state["epoch"] = epoch
        dd.barrier()
    if curves is not None:
        curves.close()
    return {"out_dir": str(out_dir), "epochs": state["epoch"], "best": state["best"],
            "history": state["history"], "skipped_batches": state["skipped_batches"]}


# ----------------------------------------------------------------------------- command line
def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Train a TDCR dynamics model (see tdcr_training/config/dynamics_*.yaml).",
        epilog="Overrides: section.key=value, e.g. model.variant=ResGRU train.epochs=200 data.train_split=small",
    )
    parser.add_argument("--config", default=None, help=f"preset {sorted(PRESETS)} or YAML file (default: cpu, "
                        "or the checkpoint's config with --resume)")
    parser.add_argument("--out", required=True, type=Path, help="run directory (checkpoints, history)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from last.pt")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads per process")
    parser.add_argument("--export", type=Path, default=None, help="export best.pt to this model directory")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("overrides", nargs="*", metavar="key=value")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from tdcr_core.bags import BagError
    from tdcr_training.dataset import load_splits

    try:
        if args.resume and args.config is None:
            source = load_checkpoint(args.out / "last.pt")["config"]
        else:
            source = args.config or "cpu"
        config = load_config(source, args.overrides)
        if not config["data"]["path"]:
            raise training_config.ConfigError("data.path", "no dataset: set data.path=DIR")
        checkpoints.check_output_dir(args.out, "--out")
        if args.export:
            checkpoints.check_output_dir(args.export, "--export")
        splits = load_splits(config["data"]["path"])
        result = train(config, splits, args.out, resume=args.resume, device=args.device,
                       progress=not args.no_progress)
        if int(os.environ.get("RANK", "0")) == 0:
            best = result["best"]
            print(f"best epoch {best['epoch']}: val {best['val_loss']:.4g}, first step {best['first_step_mm']:.3f} mm "
                  f"{best['first_step_deg']:.3f} deg -> {args.out / 'best.pt'}")
            if args.export:
                from tdcr_training.export import export_checkpoint

                export_checkpoint(args.out / "best.pt", args.export)
                print(f"exported to {args.export}")
    except (ValueError, RuntimeError, OSError, KeyError, BagError) as error:
        print(f"train_dynamics: {checkpoints.error_line(error)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
