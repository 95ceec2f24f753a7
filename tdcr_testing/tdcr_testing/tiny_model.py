"""A tiny exported model directory (dynamics.pt + policy.pt + metadata.json) for controller tests.

Built once per test process through the real pipeline at toy size: a short episode of the
simulated robot under the hybrid Jacobian controller (in-process runner), a dynamics model
trained for a few batches, a policy trained for a few batches through it, both exported.
"""

import shutil
from pathlib import Path

import numpy as np

from tdcr_core.observation import N_F
from tdcr_training.evaluate_tracking import WATCH_OFF_LIMIT

N_WARMUP = 5
# The tiny model predicts the robot only roughly (centimetres off), so the neural controller's
# model watch would fault at once: switched off wherever the tiny model drives.
WATCH_OFF = {"mismatch_limit": WATCH_OFF_LIMIT}
_cache = {}


def episodes_from(result, name):
    """Episodes of the rows with a measured tip pose (stale ticks cut the run)."""
    from tdcr_training.episode import Episode

    edges = np.flatnonzero(np.diff(np.concatenate([[0], result.pose_valid.astype(int), [0]])))
    return [Episode(result.obs[a:b], result.cmd[a:b], result.ref[a:b], {"name": f"{name}-{a}"})
            for a, b in zip(edges[::2], edges[1::2]) if b - a > N_WARMUP + 10 + N_F]


def tiny_model_dir(tmp_path_factory):
    """Path of the tiny model directory, built on first use in this process under pytest's
    temporary directory (treat it as read-only; see copy_of_tiny_model)."""
    if "dir" not in _cache:
        import torch

        from tdcr_controller.jacobian import JacobianController
        from tdcr_core.trajectories import make_trajectory
        from tdcr_training import train_dynamics, train_policy
        from tdcr_training.export import export_checkpoint
        from tdcr_training.rollout import run_episode

        torch.set_num_threads(1)
        torch.manual_seed(0)
        root = tmp_path_factory.mktemp("tiny_model")
        result = run_episode(JacobianController("hybrid"), make_trajectory("O", speed=2.5), duration=4.5)
        episodes = episodes_from(result, "tiny")
        splits = {"train": episodes, "test": episodes}
        quiet = lambda *_: None  # noqa: E731
        config = train_dynamics.load_config("cpu", [
            "model.hidden=16", "model.layers=1", "train.n_warmup=5", "train.n_rollout=5", "train.epochs=1",
            "train.windows_per_epoch=64", "train.batch_size=16", "data.val_windows=16"])
        train_dynamics.train(config, splits, root / "dynamics_run", progress=False, log=quiet)
        export_checkpoint(root / "dynamics_run" / "best.pt", root / "model")
        config = train_policy.load_config("cpu", [
            "policy.hidden=16", "train.n_rollout=10", "train.batch_size=4", "train.batches_per_epoch=2",
            "train.epochs=1", "data.val_windows=4"])
        train_policy.train(config, splits, root / "model", root / "policy_run", progress=False, log=quiet)
        train_policy.export_best(root / "policy_run", root / "model")
        _cache["dir"] = root / "model"
    return _cache["dir"]


def copy_of_tiny_model(tmp_path_factory, target):
    """A writable copy of the tiny model directory at `target`."""
    shutil.copytree(tiny_model_dir(tmp_path_factory), target)
    return Path(target)
