"""Train the neural control policy by backpropagation through the frozen dynamics model.

    train_policy --model models/cpu --out runs/policy_cpu data.path=datasets/sim
    train_policy --model models/cpu --out runs/policy_cpu --resume     # continue after an interruption

--model is an exported model directory (tdcr_training.export) holding the dynamics model; the
policy is trained through exactly that TorchScript module (gradients flow through it, its
weights stay frozen and dropout is off) and, at the end, its best epoch is exported into the same
directory as policy.pt, bound to that dynamics model by sha256.

One training sample (see policy.py for the policy and the loss):
- a start t0 in a training episode; the dynamics hidden state is warmed up from h = 0 on the
  true (o, u) of the N_i steps before t0 (no gradient);
- the reference for t0+1 ... t0+N_r+N_f-1, from one of three sources (train.reference_mix):
  the reference recorded in the dataset, the poses the robot actually reached (feasible by
  construction), or a random data-collection path of tdcr_core.trajectories (never the
  test shapes R, O, B, T, line) placed at the current pose; then randomly shifted (policy.shift_reference);
- N_r closed-loop steps: the policy acts on the model's predicted observations, every action
  is constrained before it enters the dynamics, and the loss is back-propagated through the
  whole chain.
After every epoch the policy is evaluated on fixed validation windows and a checkpoint (policy,
optimizer, RNG states, history) is written atomically to last.pt, the best to best.pt.
"""

import argparse
import functools
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from tqdm import tqdm

from tdcr_core.observation import DT, N_F, TIP_POSE
from tdcr_core.trajectories import STRUCTURED_FAMILIES, make_trajectory
from tdcr_training import checkpoints, training_config
from tdcr_training.checkpoints import save_epoch
from tdcr_training.curves import TrainingCurves
from tdcr_training.episode import summarize
from tdcr_training.export import ARTIFACT_FILES, METADATA, export_policy, load_dynamics
from tdcr_training.policy import (
    LossConfig,
    Policy,
    PolicyConfig,
    ShiftConfig,
    policy_loss,
    rollout,
    shift_reference,
    sliding_windows,
)
from tdcr_training.train_dynamics import check_resumable
from tdcr_training.training_config import REFERENCE_SOURCES

PRESETS = training_config.POLICY_PRESETS
CHECKPOINT_FORMAT = "tdcr-policy-checkpoint/1"
RESUMABLE_CHANGES = {"train.epochs"}
LIBRARY_SIZE = 48  # random data-collection paths drawn once per run
LIBRARY_SPEEDS = (0.5, 3.0)  # range of their speed factors


# ----------------------------------------------------------------------------- configuration
def load_config(source="cpu", overrides=()):
    """A preset name ("paper", "cpu"), a YAML path or a dict, then `section.key=value` overrides,
    checked against the schema (tdcr_training.training_config.POLICY)."""
    return training_config.load_config(source, overrides, training_config.POLICY, PRESETS)


def validate_config(config):
    """The checked config dict with defaults filled in (ConfigError names the bad field)."""
    return training_config.check(config, training_config.POLICY)


# ----------------------------------------------------------------------------- training windows
@functools.lru_cache(maxsize=4)
def reference_library(seed, count=LIBRARY_SIZE):
    """Seeded data-collection paths (structured families and random walks), never the test shapes.
    A tuple of read-only Trajectory objects, built once per seed."""
    rng = np.random.default_rng(seed)
    names = list(STRUCTURED_FAMILIES) + ["random"]
    return tuple(make_trajectory(names[k % len(names)], speed=float(rng.uniform(*LIBRARY_SPEEDS)),
                                 seed=int(rng.integers(2**31)), duration=30.0) for k in range(count))


class WindowSource:
    """Samples of one split: warm-up data, the start observation and shifted reference windows."""

    def __init__(self, episodes, n_warmup, n_rollout, mix, shift: ShiftConfig, library):
        self.n_warmup, self.n_rollout = n_warmup, n_rollout
        span = n_rollout + N_F - 1  # reference poses for t0+1 .. t0+span
        self.span = span
        self.episodes = [e for e in episodes if len(e) >= n_warmup + span + 1]
        if not self.episodes:
            longest = max((len(e) for e in episodes), default=0)
            raise ValueError(f"no episode has the {n_warmup + span + 1} steps a sample needs "
                             f"(N_i + N_r + N_f); longest has {longest}")
        self.skipped_episodes = len(episodes) - len(self.episodes)
        self.starts = [(k, t0) for k, e in enumerate(self.episodes) for t0 in range(n_warmup, len(e) - span)]
        weights = np.array([float(mix[s]) for s in REFERENCE_SOURCES])
        self.mix = weights / weights.sum()
        self.shift = shift
        self.library = library

    def __len__(self):
        return len(self.starts)

    def _reference(self, episode, t0, source, rng):
        if source == "recorded":
            sequence = episode.ref[t0 : t0 + self.span]
        elif source == "measured":
            sequence = episode.obs[t0 + 1 : t0 + 1 + self.span, TIP_POSE]
        else:
            path = self.library[int(rng.integers(len(self.library)))]
            start = rng.uniform(0.0, max(path.duration - self.span * DT, 0.0))
            sequence = path.sample(start + DT * np.arange(1, self.span + 1))
            sequence = sequence - sequence[0] + episode.obs[t0, TIP_POSE]
        return shift_reference(sequence, episode.obs[t0, TIP_POSE], rng, self.shift)

    def batch(self, rng, size):
        """A batch of `size` random samples as float32 tensors (see `assemble`)."""
        picks = rng.integers(len(self.starts), size=size)
        return self.assemble([self.starts[i] for i in picks], rng)

    def assemble(self, starts, rng):
        """warm_obs (B, N_i, 24), warm_cmd (B, N_i, 9), o0 (B, 24), u_prev0 (B, 9), refs (B, N_r, N_F, 6)."""
        warm_obs, warm_cmd, o0, u_prev0, refs = [], [], [], [], []
        for k, t0 in starts:
            episode = self.episodes[k]
            source = REFERENCE_SOURCES[int(rng.choice(len(REFERENCE_SOURCES), p=self.mix))]
            warm_obs.append(episode.obs[t0 - self.n_warmup : t0])
            warm_cmd.append(episode.cmd[t0 - self.n_warmup : t0])
            o0.append(episode.obs[t0])
            u_prev0.append(episode.cmd[t0 - 1] if t0 > 0 else np.zeros_like(episode.cmd[0]))
            refs.append(sliding_windows(self._reference(episode, t0, source, rng), self.n_rollout))
        parts = {"warm_obs": warm_obs, "warm_cmd": warm_cmd, "o0": o0, "u_prev0": u_prev0, "refs": refs}
        return {key: torch.from_numpy(np.stack(arrays)).float() for key, arrays in parts.items()}

    def fixed(self, count, seed):
        """The same `count` evenly spaced samples (and reference draws) on every call."""
        rng = np.random.default_rng(seed)
        index = np.linspace(0, len(self.starts) - 1, min(count, len(self.starts))).round().astype(int)
        return self.assemble([self.starts[i] for i in index], rng)


# ----------------------------------------------------------------------------- the closed loop
def frozen_dynamics(model_dir, device="cpu"):
    """The exported dynamics module (weights frozen, eval mode) and the model directory's metadata."""
    dynamics, metadata = load_dynamics(model_dir)
    dynamics.to(device).eval()
    for parameter in dynamics.parameters():
        parameter.requires_grad_(False)
    return dynamics, metadata


def warm_up(dynamics, warm_obs, warm_cmd):
    """Hidden state after the true warm-up steps, from h = 0, without a graph."""
    with torch.no_grad():
        h = dynamics.initial_state(warm_obs.shape[0]).to(warm_obs.device)
        for k in range(warm_obs.shape[1]):
            _, h = dynamics(warm_obs[:, k], warm_cmd[:, k], h)
    return h


def closed_loop_loss(policy, dynamics, batch, loss_config, constraint_mode):
    device = policy.obs_mean.device
    batch = {key: value.to(device, non_blocking=True) for key, value in batch.items()}
    h = warm_up(dynamics, batch["warm_obs"], batch["warm_cmd"])
    o_hat, u = rollout(policy, dynamics, h, batch["o0"], batch["u_prev0"], batch["refs"], constraint_mode)
    return policy_loss(o_hat, u, batch["u_prev0"], batch["refs"][:, :, 0], loss_config)


def validate(policy, dynamics, batches, loss_config, constraint_mode):
    policy.eval()
    totals = {"val_loss": 0.0, "val_pos_mm": 0.0, "val_rot_deg": 0.0, "val_du_mm_s": 0.0}
    count = 0
    with torch.no_grad():
        for batch in batches:
            loss, parts = closed_loop_loss(policy, dynamics, batch, loss_config, constraint_mode)
            n = batch["o0"].shape[0]
            totals["val_loss"] += float(loss) * n
            for key in ("pos_mm", "rot_deg", "du_mm_s"):
                totals[f"val_{key}"] += parts[key] * n
            count += n
    policy.train()
    return {k: v / count for k, v in totals.items()}


def _split_batches(batch, size):
    n = batch["o0"].shape[0]
    return [{k: v[i : i + size] for k, v in batch.items()} for i in range(0, n, size)]


# ----------------------------------------------------------------------------- training
def load_checkpoint(path):
    """A policy checkpoint (CheckpointError naming the file if it is missing, truncated or another kind)."""
    return checkpoints.load_checkpoint(path, CHECKPOINT_FORMAT)


def build_policy(config, metadata):
    norm = metadata["dynamics"]["normalization"]
    return Policy(PolicyConfig(**config["policy"]), metadata["dynamics"]["hidden_shape"],
                  norm["obs_mean"], norm["obs_std"], metadata["u_max"])


def train(config, splits, model_dir, out_dir, resume=False, progress=True, log=print, device="cpu"):
    """Train per `config` through the dynamics of `model_dir` on `device`; returns the run's summary dict."""
    config = validate_config(config)
    out_dir = Path(out_dir)
    tcfg, dcfg = config["train"], config["data"]
    for name in (dcfg["train_split"], dcfg["val_split"]):
        if not splits.get(name):
            raise ValueError(f"split {name!r} is missing or empty; available: {sorted(splits)}")
    device = torch.device("cuda" if device == "auto" and torch.cuda.is_available() else
                          "cpu" if device == "auto" else device)
    dynamics, metadata = frozen_dynamics(model_dir, device)
    if tcfg["n_warmup"] is None:
        tcfg["n_warmup"] = int(metadata["dynamics"]["n_warmup"])
    loss_config = LossConfig(**config["loss"])
    shift = ShiftConfig(**config["shift"])
    library = reference_library(tcfg["seed"])
    train_episodes = splits[dcfg["train_split"]]
    train_set = WindowSource(train_episodes, tcfg["n_warmup"], tcfg["n_rollout"], tcfg["reference_mix"], shift, library)
    val_set = WindowSource(splits[dcfg["val_split"]], tcfg["n_warmup"], tcfg["n_rollout"], tcfg["reference_mix"],
                           shift, library)
    val_batches = _split_batches(val_set.fixed(int(dcfg["val_windows"]), tcfg["seed"] + 1), tcfg["batch_size"])

    torch.manual_seed(tcfg["seed"])
    rng = np.random.default_rng(tcfg["seed"])
    policy = build_policy(config, metadata).to(device)
    optimizer = torch.optim.Adam(policy.parameters(), lr=float(tcfg["lr"]), weight_decay=float(tcfg["weight_decay"]))
    state = {"epoch": 0, "history": [], "best": None, "skipped_batches": 0,
             "train_data": summarize(train_episodes), "dynamics_sha256": metadata["dynamics"]["sha256"]}

    last_path = out_dir / "last.pt"
    if resume:
        if not last_path.exists():
            raise FileNotFoundError(f"--resume: no checkpoint {last_path}")
        checkpoint = load_checkpoint(last_path)
        check_resumable(config, checkpoint["config"], RESUMABLE_CHANGES)
        if checkpoint["dynamics_sha256"] != state["dynamics_sha256"]:
            raise ValueError(f"--resume: the checkpoint was trained through another dynamics model "
                             f"(sha256 {checkpoint['dynamics_sha256'][:12]}, {model_dir} has "
                             f"{state['dynamics_sha256'][:12]})")
        policy.load_state_dict(checkpoint["policy"])
        optimizer.load_state_dict(checkpoint["optimizer"])  # moves its state to the parameters' device
        rng.bit_generator.state = checkpoint["sample_rng"]
        torch.set_rng_state(checkpoint["torch_rng"])
        state = {k: checkpoint[k] for k in state}
        log(f"resumed {last_path} after epoch {state['epoch']}")
    else:
        if last_path.exists():
            raise FileExistsError(f"{out_dir} already holds a run; use --resume or another --out")
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))

    log(f"policy: {sum(p.numel() for p in policy.parameters()):,} parameters, sees dynamics "
        f"{metadata['dynamics']['kind']} hidden {metadata['dynamics']['hidden_shape']} "
        f"({config['policy']['hidden_input']});"
        f" N_i {tcfg['n_warmup']}, N_r {tcfg['n_rollout']}; {len(train_set):,} training starts from "
        f"{len(train_set.episodes)} episodes" + (f" ({train_set.skipped_episodes} too short)"
                                                  if train_set.skipped_episodes else "")
        + f"; {sum(b['o0'].shape[0] for b in val_batches)} validation windows; on {device}")

    policy.train()
    mode = tcfg["constraint_mode"]
    curves = TrainingCurves(out_dir)
    for epoch in range(state["epoch"] + 1, tcfg["epochs"] + 1):
        started = time.perf_counter()
        bar = tqdm(range(tcfg["batches_per_epoch"]), desc=f"epoch {epoch}/{tcfg['epochs']}", disable=not progress,
                   leave=False, dynamic_ncols=True)
        loss_sum, good, skipped, bad_run = 0.0, 0, 0, 0
        for index in bar:
            batch = train_set.batch(rng, tcfg["batch_size"])
            loss, parts = closed_loop_loss(policy, dynamics, batch, loss_config, mode)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), float(tcfg["grad_clip"]))
            if not (math.isfinite(float(loss.detach())) and math.isfinite(float(norm))):
                skipped += 1
                bad_run += 1
                optimizer.zero_grad(set_to_none=True)
                if bad_run >= tcfg["max_bad_batches"]:
                    raise RuntimeError(
                        f"training diverged: {bad_run} consecutive batches with non-finite loss or gradients "
                        f"(epoch {epoch}, batch {index + 1}); lower train.lr or check the model. The last "
                        f"good state is {last_path if last_path.exists() else 'not saved yet'}")
                continue
            bad_run = 0
            optimizer.step()
            loss_sum += float(loss.detach())
            good += 1
            bar.set_postfix(loss=f"{loss_sum / good:.4g}", pos_mm=f"{parts['pos_mm']:.1f}")
        bar.close()

        record = {"epoch": epoch, "train_loss": loss_sum / good if good else float("nan"), "skipped_batches": skipped}
        record.update(validate(policy, dynamics, val_batches, loss_config, mode))
        record["seconds"] = round(time.perf_counter() - started, 2)
        state["history"].append(record)
        state["skipped_batches"] += skipped
        is_best = state["best"] is None or record["val_loss"] < state["best"]["val_loss"]
        if is_best:
            state["best"] = {"epoch": epoch, **{k: v for k, v in record.items() if k.startswith("val")}}
        state["epoch"] = epoch
        checkpoint = {"format": CHECKPOINT_FORMAT, "config": config, "policy": policy.state_dict(),
                      "optimizer": optimizer.state_dict(), "sample_rng": rng.bit_generator.state,
                      "torch_rng": torch.get_rng_state(), **state}
        save_epoch(checkpoint, record, out_dir, is_best)
        windows = tcfg["batches_per_epoch"] * tcfg["batch_size"]
        curves.epoch(record, epoch, optimizer.param_groups[0]["lr"], windows / max(record["seconds"], 1e-3))
        log(f"epoch {epoch:4d}/{tcfg['epochs']}  train {record['train_loss']:.4g}  val {record['val_loss']:.4g}"
            f"  tracking {record['val_pos_mm']:.2f} mm {record['val_rot_deg']:.2f} deg"
            f"  du {record['val_du_mm_s']:.3f} mm/s  {record['seconds']:.1f} s"
            + (f"  skipped {skipped}" if skipped else "") + ("  *" if is_best else ""))
    curves.close()
    return {"out_dir": str(out_dir), "epochs": state["epoch"], "best": state["best"], "history": state["history"],
            "skipped_batches": state["skipped_batches"]}


def export_best(run_dir, model_dir, export_dir=None):
    """Export best.pt of a run into model_dir (or a copy of it at export_dir) as policy.pt."""
    model_dir = Path(model_dir)
    target = Path(export_dir) if export_dir else model_dir
    if target.resolve() != model_dir.resolve():
        target.mkdir(parents=True, exist_ok=True)
        for name in (ARTIFACT_FILES["dynamics"], METADATA):
            shutil.copy2(model_dir / name, target / name)
    checkpoint = load_checkpoint(Path(run_dir) / "best.pt")
    _, metadata = frozen_dynamics(target)
    if checkpoint["dynamics_sha256"] != metadata["dynamics"]["sha256"]:
        raise ValueError(f"{target}: its dynamics model is not the one the policy was trained through")
    policy = build_policy(checkpoint["config"], metadata)
    policy.load_state_dict(checkpoint["policy"])
    validation = {"split": checkpoint["config"]["data"]["val_split"], **(checkpoint["best"] or {})}
    return export_policy(policy, target, checkpoint["config"], checkpoint["train_data"], validation)


# ----------------------------------------------------------------------------- command line
def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Train the TDCR neural control policy through a frozen dynamics model "
                    "(see tdcr_training/config/policy_*.yaml).",
        epilog="Overrides: section.key=value, e.g. train.n_rollout=150 policy.hidden=256 data.path=datasets/sim",
    )
    parser.add_argument("--model", required=True, type=Path, help="exported model directory with dynamics.pt")
    parser.add_argument("--config", default=None, help=f"preset {sorted(PRESETS)} or YAML file (default: cpu, "
                        "or the checkpoint's config with --resume)")
    parser.add_argument("--out", required=True, type=Path, help="run directory (checkpoints, history)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from last.pt")
    parser.add_argument("--export", type=Path, default=None,
                        help="write policy.pt into this directory (a copy of --model) instead of --model itself")
    parser.add_argument("--no-export", action="store_true", help="train only; do not write policy.pt")
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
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
        if args.export and not args.no_export:
            checkpoints.check_output_dir(args.export, "--export")
        elif not args.no_export and args.model.is_dir():
            checkpoints.check_output_dir(args.model, "--model (policy.pt is written there)")
        splits = load_splits(config["data"]["path"])
        result = train(config, splits, args.model, args.out, resume=args.resume, progress=not args.no_progress,
                       device=args.device)
        best = result["best"]
        print(f"best epoch {best['epoch']}: val {best['val_loss']:.4g}, tracking {best['val_pos_mm']:.2f} mm "
              f"{best['val_rot_deg']:.2f} deg -> {args.out / 'best.pt'}")
        if not args.no_export:
            section = export_best(args.out, args.model, args.export)
            print(f"exported {section['file']} (sha256 {section['sha256'][:12]}) to {args.export or args.model}")
    except (ValueError, RuntimeError, OSError, KeyError, BagError) as error:
        print(f"train_policy: {checkpoints.error_line(error)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

