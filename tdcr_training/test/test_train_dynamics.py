"""Dynamics training: learning, exact resume (also after a kill), NaN guard, data parallel."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import torch

from tdcr_training import checkpoints, training_config
from tdcr_training.episode import Episode
from tdcr_training.models import pose_errors
from tdcr_training.train_dynamics import load_config, train
from tdcr_training.training_config import ConfigError
from tdcr_training.windows import WindowSampler

TINY = ["model.hidden=16", "model.layers=1", "model.dropout=0.1", "train.n_warmup=5", "train.n_rollout=5",
        "train.epochs=2", "train.windows_per_epoch=128", "train.batch_size=32", "data.val_windows=32"]


def tiny(*overrides):
    return load_config("cpu", TINY + list(overrides))


def quiet(*_):
    pass


def load_checkpoint(path):
    return checkpoints.load_checkpoint(path, checkpoints.DYNAMICS_CHECKPOINT)


def assert_same_state(a, b):
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    for key, value in a["optimizer"]["state"].items():
        for name, tensor in value.items():
            assert torch.equal(tensor, b["optimizer"]["state"][key][name]), (key, name)


def test_tiny_run_on_the_plant_learns(plant_splits, tmp_path):
    config = tiny("model.hidden=48", "train.epochs=6", "train.windows_per_epoch=512", "train.lr=3e-3",
                  "model.dropout=0.0")
    result = train(config, plant_splits, tmp_path / "run", progress=False, log=quiet)
    history = result["history"]
    assert history[-1]["train_loss"] < 0.5 * history[0]["train_loss"]
    assert history[-1]["val_loss"] < history[0]["val_loss"]
    # better than predicting "no motion" on the held-out episode
    test = plant_splits["test"][0].obs
    still_mm = 1e3 * pose_errors(test[5:-1], test[6:])[0].mean()
    assert result["best"]["first_step_mm"] < still_mm
    assert (tmp_path / "run" / "best.pt").exists() and (tmp_path / "run" / "history.jsonl").exists()


def test_resume_reaches_the_uninterrupted_result(linear_splits, tmp_path):
    train(tiny(), linear_splits, tmp_path / "full", progress=False, log=quiet)
    train(tiny("train.epochs=1"), linear_splits, tmp_path / "split", progress=False, log=quiet)
    train(tiny(), linear_splits, tmp_path / "split", resume=True, progress=False, log=quiet)
    full, split = load_checkpoint(tmp_path / "full" / "last.pt"), load_checkpoint(tmp_path / "split" / "last.pt")
    assert split["epoch"] == full["epoch"] == 2
    assert_same_state(full, split)
    strip = [{k: v for k, v in r.items() if k != "seconds"} for r in full["history"]]
    assert strip == [{k: v for k, v in r.items() if k != "seconds"} for r in split["history"]]


KILLABLE = textwrap.dedent(
    """
    import sys
    import torch
    torch.set_num_threads(1)
    from tdcr_testing.episodes import linear_episodes
    from tdcr_training.train_dynamics import load_config, train
    splits = {{"train": linear_episodes(4, 300, seed=0), "test": linear_episodes(2, 200, seed=1)}}
    train(load_config("cpu", {overrides!r}), splits, sys.argv[1], resume="--resume" in sys.argv,
          progress=False)
    """
)


def test_resume_after_kill(linear_splits, tmp_path):
    overrides = TINY + ["train.windows_per_epoch=2048"]
    script = tmp_path / "run.py"
    script.write_text(KILLABLE.format(overrides=overrides))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, str(script), str(run)], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (run / "last.pt").exists():
            assert process.poll() is None, "training ended before its first checkpoint"
            assert time.monotonic() < deadline
            time.sleep(0.05)
        process.send_signal(signal.SIGKILL)
        process.wait(10)
    finally:
        if process.poll() is None:
            process.kill()
    killed_at = load_checkpoint(run / "last.pt")["epoch"]
    assert killed_at == 1
    subprocess.run([sys.executable, str(script), str(run), "--resume"], env=env, check=True,
                   capture_output=True, timeout=120)
    train(load_config("cpu", overrides), linear_splits, tmp_path / "full", progress=False, log=quiet)
    assert_same_state(load_checkpoint(tmp_path / "full" / "last.pt"), load_checkpoint(run / "last.pt"))


@pytest.fixture
def corrupt_training_batches(monkeypatch):
    """Put a NaN into the chosen training batches (by index) of the first sampler built."""
    samplers, which, seen = [], set(), [0]
    init, batch = WindowSampler.__init__, WindowSampler.batch

    def recording_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        samplers.append(self)

    def corrupting_batch(self, starts):
        obs, cmd = batch(self, starts)
        if self is samplers[0]:
            seen[0] += 1
            if which == {"all"} or seen[0] in which:
                obs = obs.clone()
                obs[0, 0, 0] = float("nan")
        return obs, cmd

    monkeypatch.setattr(WindowSampler, "__init__", recording_init)
    monkeypatch.setattr(WindowSampler, "batch", corrupting_batch)
    return which


def test_non_finite_batch_is_skipped(linear_splits, tmp_path, corrupt_training_batches):
    corrupt_training_batches.add(2)
    result = train(tiny(), linear_splits, tmp_path / "run", progress=False, log=quiet)
    assert result["skipped_batches"] == 1
    assert result["history"][0]["skipped_batches"] == 1
    state = load_checkpoint(tmp_path / "run" / "last.pt")
    assert all(torch.isfinite(v).all() for v in state["model"].values())


def test_divergence_aborts_with_a_clear_message(linear_splits, tmp_path, corrupt_training_batches):
    corrupt_training_batches.add("all")
    with pytest.raises(RuntimeError, match="diverged: 3 consecutive batches with non-finite"):
        train(tiny("train.max_bad_batches=3"), linear_splits, tmp_path / "run", progress=False, log=quiet)


DDP_SCRIPT = textwrap.dedent(
    """
    import sys
    import torch
    torch.set_num_threads(1)
    from tdcr_testing.episodes import linear_episodes
    from tdcr_training.train_dynamics import load_config, train
    splits = {{"train": linear_episodes(4, 300, seed=0), "test": linear_episodes(2, 200, seed=1)}}
    train(load_config("cpu", {overrides!r}), splits, sys.argv[1], progress=False)
    """
)


@pytest.mark.timeout(180)
def test_two_process_data_parallel_matches_one_process(linear_splits, tmp_path):
    # without dropout, two halves of each global batch average to the full batch's gradient
    overrides = TINY + ["train.epochs=1", "model.dropout=0.0"]
    script = tmp_path / "ddp.py"
    script.write_text(DDP_SCRIPT.format(overrides=overrides))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script),
         str(tmp_path / "ddp")], env=env, capture_output=True, text=True, timeout=170,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 process(es) on cpu" in done.stdout
    train(load_config("cpu", overrides), linear_splits, tmp_path / "single", progress=False, log=quiet)
    ddp, single = load_checkpoint(tmp_path / "ddp" / "last.pt"), load_checkpoint(tmp_path / "single" / "last.pt")
    assert ddp["world_size"] == 2 and len(ddp["rng"]) == 2
    for key, value in single["model"].items():
        torch.testing.assert_close(ddp["model"][key], value, rtol=1e-4, atol=1e-6)


def test_windows_never_cross_episode_boundaries():
    def episode(length, offset):
        obs = np.zeros((length, 24))
        obs[:, 0] = offset + np.arange(length)
        return Episode(obs, np.zeros((length, 9)), np.zeros((length, 6)))

    sampler = WindowSampler([episode(10, 0), episode(3, 100), episode(7, 200)], window=5)
    assert sampler.skipped_episodes == 1
    obs, _ = sampler.batch(sampler.starts)
    assert len(sampler) == 6 + 3
    steps = obs[:, :, 0]
    assert torch.all(steps[:, 1:] - steps[:, :-1] == 1)  # consecutive rows of one episode
    with pytest.raises(ValueError, match="no episode has the 50 steps"):
        WindowSampler([episode(10, 0)], window=50)


def test_config_errors_are_clear(linear_splits, tmp_path):
    with pytest.raises(ConfigError, match="unknown config key 'train.learning_rate'"):
        tiny("train.learning_rate=1")
    with pytest.raises(ConfigError, match="model.variant must be one of"):
        tiny("model.variant=Transformer")
    with pytest.raises(ValueError, match="split 'date' is missing"):
        train(tiny("data.val_split=date"), linear_splits, tmp_path / "a", progress=False, log=quiet)
    train(tiny("train.epochs=1"), linear_splits, tmp_path / "run", progress=False, log=quiet)
    with pytest.raises(FileExistsError, match="already holds a run"):
        train(tiny(), linear_splits, tmp_path / "run", progress=False, log=quiet)
    with pytest.raises(ValueError, match=r"config differs from the checkpoint in \['train.lr'\]"):
        train(tiny("train.lr=0.1"), linear_splits, tmp_path / "run", resume=True, progress=False, log=quiet)


def test_presets_load():
    paper, cpu = load_config("paper"), load_config("cpu")
    assert paper["model"] == {"variant": "MultiResGRU", "hidden": 1024, "layers": 3, "dropout": 0.3}
    assert paper["train"]["n_warmup"] == paper["train"]["n_rollout"] == 50
    assert (paper["train"]["batch_size"], paper["train"]["lr"], paper["train"]["grad_clip"]) == (512, 1e-5, 2.0)
    assert cpu["model"]["hidden"] < paper["model"]["hidden"]
    assert training_config.DYNAMICS_PRESETS.keys() == {"paper", "cpu"}
