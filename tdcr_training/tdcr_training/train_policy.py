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
- the reference for t0+1 ... t0+N_r+N_f-1, from one of four sources (train.reference_mix):
  the reference recorded in the dataset, the poses the robot actually reached (feasible by
  construction), or a random data-collection path of tdcr_core.trajectories (never the
  test shapes R, O, B, T, line) placed at the current pose, each then randomly shifted
  (policy.shift_reference); or one pose the robot reached within the span, held as a set point;
- N_r closed-loop steps: the policy acts on the model's predicted observations, every action
  is constrained before it enters the dynamics, and the loss is back-propagated through the
  whole chain.
After every epoch the policy is evaluated on fixed validation windows. The loop itself (NaN
guard, checkpoints last.pt / best.pt, exact resume, logging) is tdcr_training.training_loop;
the policy trains in one process.
"""

import argparse
import functools
import os
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from tdcr_core.artifacts import ARTIFACT_FILES, METADATA, ModelMetadata, PolicySection, load_dynamics
from tdcr_core.bags import BagError
from tdcr_core.observation import DT, N_F, TIP_POSE
from tdcr_core.trajectories import STRUCTURED_FAMILIES, make_trajectory
from tdcr_training import checkpoints, dataset, training_config
from tdcr_training.episode import Episode, summarize
from tdcr_training.export import export_policy
from tdcr_training.policy import (
    ActuationConfig,
    LossConfig,
    Policy,
    PolicyConfig,
    SensingConfig,
    ShiftConfig,
    policy_loss,
    rollout,
    shift_reference,
    sliding_windows,
)
from tdcr_training.training_config import REFERENCE_SOURCES
from tdcr_training.training_loop import EpochPlan, Processes, add_run_arguments, fit, run_config

LIBRARY_SIZE = 48  # random data-collection paths drawn once per run
LIBRARY_SPEEDS = (0.5, 3.0)  # range of their speed factors


def load_config(source: str | dict = "cpu", overrides: list[str] | tuple = ()) -> dict:
    """A preset name ("paper", "cpu"), a YAML path or a dict, then `section.key=value` overrides,
    checked against the schema (tdcr_training.training_config.POLICY)."""
    return training_config.load_config(source, overrides, training_config.POLICY, training_config.POLICY_PRESETS)


# ----------------------------------------------------------------------------- training windows
@functools.lru_cache(maxsize=4)
def reference_library(seed: int, count: int = LIBRARY_SIZE) -> tuple:
    """Seeded data-collection paths (structured families and random walks), never the test shapes.
    A tuple of read-only Trajectory objects, built once per seed."""
    rng = np.random.default_rng(seed)
    names = list(STRUCTURED_FAMILIES) + ["random"]
    return tuple(make_trajectory(names[k % len(names)], speed=float(rng.uniform(*LIBRARY_SPEEDS)),
                                 seed=int(rng.integers(2**31)), duration=30.0) for k in range(count))


class WindowSource:
    """Samples of one split: warm-up data, the start observation and shifted reference windows."""

    def __init__(self, episodes: list[Episode], n_warmup: int, n_rollout: int, mix: dict, shift: ShiftConfig,
                 library):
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

    def __len__(self) -> int:
        return len(self.starts)

    def _reference(self, episode, t0, source, rng):
        if source == "recorded":
            sequence = episode.ref[t0 : t0 + self.span]
        elif source == "measured":
            sequence = episode.obs[t0 + 1 : t0 + 1 + self.span, TIP_POSE]
        elif source == "held":
            # A pose the robot reached within the span, held: a feasible set point that the
            # policy must reach and then hold still at, unshifted (the steady state is the point).
            reached = episode.obs[t0 + 1 + int(rng.integers(self.span)), TIP_POSE]
            return np.repeat(reached[None], self.span, axis=0)
        else:
            path = self.library[int(rng.integers(len(self.library)))]
            start = rng.uniform(0.0, max(path.duration - self.span * DT, 0.0))
            sequence = path.sample(start + DT * np.arange(1, self.span + 1))
            sequence = sequence - sequence[0] + episode.obs[t0, TIP_POSE]
        return shift_reference(sequence, episode.obs[t0, TIP_POSE], rng, self.shift)

    def batch(self, rng: np.random.Generator, size: int) -> dict:
        """A batch of `size` random samples as float32 tensors (see `assemble`)."""
        picks = rng.integers(len(self.starts), size=size)
        return self.assemble([self.starts[i] for i in picks], rng)

    def assemble(self, starts: list, rng: np.random.Generator) -> dict:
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

    def fixed(self, count: int, seed: int) -> dict:
        """The same `count` evenly spaced samples (and reference draws) on every call."""
        rng = np.random.default_rng(seed)
        index = np.linspace(0, len(self.starts) - 1, min(count, len(self.starts))).round().astype(int)
        return self.assemble([self.starts[i] for i in index], rng)


# ----------------------------------------------------------------------------- the closed loop
def frozen_dynamics(model_dir: str | os.PathLike,
                    device: str | torch.device = "cpu") -> tuple[torch.jit.ScriptModule, ModelMetadata]:
    """The exported dynamics module (weights frozen, eval mode) and the model directory's ModelMetadata."""
    dynamics, metadata = load_dynamics(model_dir)
    dynamics.to(device).eval()
    for parameter in dynamics.parameters():
        parameter.requires_grad_(False)
    return dynamics, metadata


def warm_up(dynamics: torch.jit.ScriptModule, warm_obs: torch.Tensor, warm_cmd: torch.Tensor) -> torch.Tensor:
    """Hidden state after the true warm-up steps, from h = 0, without a graph."""
    with torch.no_grad():
        h = dynamics.initial_state(warm_obs.shape[0]).to(warm_obs.device)
        for k in range(warm_obs.shape[1]):
            _, h = dynamics(warm_obs[:, k], warm_cmd[:, k], h)
    return h


def closed_loop_loss(policy: torch.nn.Module, dynamics: torch.jit.ScriptModule, batch: dict, loss_config: LossConfig,
                     constraint_mode: str, device: torch.device, gain: torch.Tensor | None = None,
                     delay: int = 0, sensing_noise: tuple | None = None) -> tuple[torch.Tensor, dict]:
    """(loss, parts) of N_r closed-loop steps from each sample of `batch` (see policy.policy_loss);
    gain and delay: the actuation the model receives, sensing_noise what the policy sees (policy.rollout)."""
    batch = {key: value.to(device, non_blocking=True) for key, value in batch.items()}
    h = warm_up(dynamics, batch["warm_obs"], batch["warm_cmd"])
    gain = gain.to(device) if gain is not None else None
    o_hat, u = rollout(policy, dynamics, h, batch["o0"], batch["u_prev0"], batch["refs"], constraint_mode,
                       gain, delay, sensing_noise)
    return policy_loss(o_hat, u, batch["u_prev0"], batch["refs"][:, :, 0], loss_config)


def build_policy(config: dict, metadata: ModelMetadata) -> Policy:
    """An untrained Policy per config["policy"] for the dynamics model of `metadata`."""
    dynamics = metadata.dynamics
    return Policy(PolicyConfig(**config["policy"]), dynamics.hidden_shape, dynamics.normalization.obs_mean,
                  dynamics.normalization.obs_std, metadata.u_max)


# ----------------------------------------------------------------------------- the task
class PolicyTask:
    """The policy, the frozen dynamics it learns through, its samples and its loss (training_loop.Task)."""

    divergence_hint = "check the model"

    def __init__(self, config: dict, splits: dict, model_dir: str | os.PathLike, device: torch.device):
        train, data = config["train"], config["data"]
        for name in (data["train_split"], data["val_split"]):
            if not splits.get(name):
                raise ValueError(f"split {name!r} is missing or empty; available: {sorted(splits)}")
        self.device, self.model_dir = device, model_dir
        self.dynamics, self.metadata = frozen_dynamics(model_dir, device)
        if train["n_warmup"] is None:
            train["n_warmup"] = self.metadata.dynamics.n_warmup
        self.train, self.policy_config = train, config["policy"]
        self.loss_config = LossConfig(**config["loss"])
        shift = ShiftConfig(**config["shift"])
        library = reference_library(train["seed"])
        train_episodes = splits[data["train_split"]]
        self.train_data = summarize(train_episodes)
        self.train_set = WindowSource(train_episodes, train["n_warmup"], train["n_rollout"], train["reference_mix"],
                                      shift, library)
        val_set = WindowSource(splits[data["val_split"]], train["n_warmup"], train["n_rollout"],
                               train["reference_mix"], shift, library)
        self.val_batches = _split_batches(val_set.fixed(int(data["val_windows"]), train["seed"] + 1),
                                          train["batch_size"])
        torch.manual_seed(train["seed"])
        self.sample_rng = np.random.default_rng(train["seed"])
        self.actuation = ActuationConfig(**config["actuation"])
        self.actuation_rng = torch.Generator().manual_seed(train["seed"])
        self.sensing_std = SensingConfig(**config["sensing"]).std()
        self.model = build_policy(config, self.metadata).to(device)

    def describe(self) -> str:
        """Policy size, the dynamics it sees, samples and device."""
        dynamics, skipped = self.metadata.dynamics, self.train_set.skipped_episodes
        parameters = sum(parameter.numel() for parameter in self.model.parameters())
        return (f"policy: {parameters:,} parameters, sees dynamics {dynamics.kind} hidden {dynamics.hidden_shape} "
                f"({self.policy_config['hidden_input']}); N_i {self.train['n_warmup']}, N_r {self.train['n_rollout']}; "
                f"{len(self.train_set):,} training starts from {len(self.train_set.episodes)} episodes"
                + (f" ({skipped} too short)" if skipped else "")
                + f"; {sum(b['o0'].shape[0] for b in self.val_batches)} validation windows; on {self.device}")

    def epoch_batches(self) -> EpochPlan:
        """train.batches_per_epoch batches of random samples, drawn as the loop asks for them."""
        count, size = self.train["batches_per_epoch"], self.train["batch_size"]
        return EpochPlan((self.train_set.batch(self.sample_rng, size) for _ in range(count)), count, count * size)

    def loss(self, net: torch.nn.Module, batch: dict) -> tuple[torch.Tensor, dict]:
        """The closed-loop loss of a batch (actuation drawn per sample), with its mean tracking error for the
        progress bar."""
        gain, delay = self.actuation.draw(batch["o0"].shape[0], self.actuation_rng)
        # The sensing noise draws from the actuation generator, whose state the checkpoint keeps.
        sensing = None if self.sensing_std is None else (self.sensing_std, self.actuation_rng)
        loss, parts = closed_loop_loss(net, self.dynamics, batch, self.loss_config, self.train["constraint_mode"],
                                       self.device, gain, delay, sensing)
        return loss, {"pos_mm": f"{parts['pos_mm']:.1f}"}

    def validate(self) -> dict:
        """Closed-loop loss and mean position / rotation error and command change over the validation windows,
        through the nominal model."""
        self.model.eval()
        totals = {"val_loss": 0.0, "val_pos_mm": 0.0, "val_rot_deg": 0.0, "val_du_mm_s": 0.0}
        count = 0
        with torch.no_grad():
            for batch in self.val_batches:
                loss, parts = closed_loop_loss(self.model, self.dynamics, batch, self.loss_config,
                                               self.train["constraint_mode"], self.device)
                n = batch["o0"].shape[0]
                totals["val_loss"] += float(loss) * n
                for key in ("pos_mm", "rot_deg", "du_mm_s"):
                    totals[f"val_{key}"] += parts[key] * n
                count += n
        self.model.train()
        return {k: v / count for k, v in totals.items()}

    def epoch_summary(self, record: dict) -> str:
        """Tracking error and command change of the epoch."""
        return (f"tracking {record['val_pos_mm']:.2f} mm {record['val_rot_deg']:.2f} deg"
                f"  du {record['val_du_mm_s']:.3f} mm/s")

    def checkpoint_entries(self) -> dict:
        """The sample and actuation generators and the dynamics model trained through (its sha256)."""
        return {"sample_rng": self.sample_rng.bit_generator.state, "actuation_rng": self.actuation_rng.get_state(),
                "dynamics_sha256": self.metadata.dynamics.sha256}

    def restore(self, checkpoint: dict) -> None:
        """The sample generator of a resumed run; refused if it was trained through another dynamics model."""
        if checkpoint["dynamics_sha256"] != self.metadata.dynamics.sha256:
            raise ValueError(f"--resume: the checkpoint was trained through another dynamics model "
                             f"(sha256 {checkpoint['dynamics_sha256'][:12]}, {self.model_dir} has "
                             f"{self.metadata.dynamics.sha256[:12]})")
        self.sample_rng.bit_generator.state = checkpoint["sample_rng"]
        self.actuation_rng.set_state(checkpoint["actuation_rng"])


def _split_batches(batch, size):
    n = batch["o0"].shape[0]
    return [{k: v[i : i + size] for k, v in batch.items()} for i in range(0, n, size)]


def train(config: dict, splits: dict, model_dir: str | os.PathLike, out_dir: str | os.PathLike, resume: bool = False,
          progress: bool = True, log: Callable[[str], None] = print, device: str = "cpu") -> dict:
    """Train per `config` through the dynamics of `model_dir` on `device`; returns the run's summary dict."""
    config = training_config.check(config, training_config.POLICY)
    with Processes(device, data_parallel=False) as processes:
        task = PolicyTask(config, splits, model_dir, processes.device)
        return fit(task, config, out_dir, processes, checkpoints.POLICY_CHECKPOINT, resume, progress, log,
                   normalize_config=lambda saved: training_config.check(saved, training_config.POLICY))


def export_best(run_dir: str | os.PathLike, model_dir: str | os.PathLike,
                export_dir: str | os.PathLike | None = None) -> PolicySection:
    """Export best.pt of a run into model_dir (or a copy of it at export_dir) as policy.pt; returns its section."""
    model_dir = Path(model_dir)
    target = Path(export_dir) if export_dir else model_dir
    if target.resolve() != model_dir.resolve():
        target.mkdir(parents=True, exist_ok=True)
        for name in (ARTIFACT_FILES["dynamics"], METADATA):
            shutil.copy2(model_dir / name, target / name)
    checkpoint = checkpoints.load_checkpoint(Path(run_dir) / "best.pt", checkpoints.POLICY_CHECKPOINT)
    _, metadata = frozen_dynamics(target)
    if checkpoint["dynamics_sha256"] != metadata.dynamics.sha256:
        raise ValueError(f"{target}: its dynamics model is not the one the policy was trained through")
    policy = build_policy(checkpoint["config"], metadata)
    policy.load_state_dict(checkpoint["model"])
    validation = {"split": checkpoint["config"]["data"]["val_split"], **(checkpoint["best"] or {})}
    return export_policy(policy, target, checkpoint["config"], checkpoint["train_data"], validation)


# ----------------------------------------------------------------------------- command line
def main(argv: list[str] | None = None) -> int:
    """The train_policy command; returns the exit status (1 with one line on stderr for bad input)."""
    parser = argparse.ArgumentParser(
        description="Train the TDCR neural control policy through a frozen dynamics model "
                    "(see tdcr_training/config/policy_*.yaml).",
        epilog="Overrides: section.key=value, e.g. train.n_rollout=150 policy.hidden=256 data.path=datasets/sim",
    )
    parser.add_argument("--model", required=True, type=Path, help="exported model directory with dynamics.pt")
    parser.add_argument("--config", default=None, help=f"preset {sorted(training_config.POLICY_PRESETS)} or YAML "
                        "file (default: cpu, or the checkpoint's config with --resume)")
    parser.add_argument("--export", type=Path, default=None,
                        help="write policy.pt into this directory (a copy of --model) instead of --model itself")
    parser.add_argument("--no-export", action="store_true", help="train only; do not write policy.pt")
    add_run_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = run_config(args, checkpoints.POLICY_CHECKPOINT, load_config)
        if args.export and not args.no_export:
            checkpoints.check_output_dir(args.export, "--export")
        elif not args.no_export and args.model.is_dir():
            checkpoints.check_output_dir(args.model, "--model (policy.pt is written there)")
        splits = dataset.load_splits(config["data"]["path"])
        result = train(config, splits, args.model, args.out, resume=args.resume, progress=not args.no_progress,
                       device=args.device)
        best = result["best"]
        print(f"best epoch {best['epoch']}: val {best['val_loss']:.4g}, tracking {best['val_pos_mm']:.2f} mm "
              f"{best['val_rot_deg']:.2f} deg -> {args.out / 'best.pt'}")
        if not args.no_export:
            section = export_best(args.out, args.model, args.export)
            print(f"exported {section.file} (sha256 {section.sha256[:12]}) to {args.export or args.model}")
    except (ValueError, RuntimeError, OSError, KeyError, BagError) as error:
        print(f"train_policy: {checkpoints.error_line(error)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
