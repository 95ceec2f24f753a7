"""Dynamics report: metrics and their phases, and the report files."""

import json

import numpy as np
import pytest
import torch

from tdcr_training import checkpoints, evaluate_dynamics, train_dynamics
from tdcr_training.evaluate_dynamics import (
    evaluate,
    first_step_errors,
    load_runs,
    long_phases,
    long_test,
    no_motion_errors,
)
from tdcr_training.models import DynamicsModel, Normalizer, pose_errors
from tdcr_training.train_dynamics import load_config, train

TINY = ["model.hidden=16", "model.layers=1", "train.n_warmup=5", "train.n_rollout=5", "train.epochs=1",
        "train.windows_per_epoch=64", "data.val_windows=16"]


def model_for(episodes, variant="MultiResGRU"):
    torch.manual_seed(0)
    return DynamicsModel(variant, 16, 1, 0.0, 5, Normalizer.from_episodes(episodes)).eval()


def test_first_step_errors_match_a_continuous_one_step_run(linear_splits):
    episode = linear_splits["test"][0]
    model = model_for(linear_splits["train"])
    position, rotation = first_step_errors(model, [episode], chunk=37)
    assert position.shape == (len(episode) - 5 - 1,)
    # chunks re-warm the hidden state, so compare with a run restarted the same way per chunk
    predicted = long_test(model, episode, free_from=len(episode), free_until=len(episode))
    expected, _ = pose_errors(predicted[6:43], episode.obs[6:43])
    np.testing.assert_allclose(position[:37], expected, rtol=1e-4, atol=1e-7)
    still_p, _ = no_motion_errors([episode], 5)
    assert still_p.shape == position.shape


def test_long_test_feeds_predictions_only_in_the_free_phase(linear_splits):
    episode = linear_splits["test"][0]
    model = model_for(linear_splits["train"])
    one_step = long_test(model, episode, 0, 0)
    free = long_test(model, episode, 50, 120)
    np.testing.assert_allclose(free[:51], one_step[:51], atol=1e-7)  # identical until the first fed-back step
    assert not np.allclose(free[52:120], one_step[52:120])
    # during the free phase the model sees only commands: changing the truth there changes nothing
    altered = type(episode)(episode.obs.copy(), episode.cmd, episode.ref, episode.tags)
    altered.obs[51:120] += 0.01
    np.testing.assert_allclose(long_test(model, altered, 50, 120)[:121], free[:121], atol=1e-7)


def test_long_phases_scale_to_short_episodes():
    assert long_phases(400.0) == ((150.0, 300.0, 350.0), 1.0)
    (t1, t2, end), scale = long_phases(35.0)
    assert scale == pytest.approx(0.1) and (t1, t2, end) == pytest.approx((15.0, 30.0, 35.0))
    # a 217 s episode keeps a 100 s free run; the one-step phases share the rest 3:1 as in the full test
    (t1, t2, end), scale = long_phases(217.0)
    assert (t1, t2, end) == pytest.approx((87.75, 187.75, 217.0)) and scale == pytest.approx(117.0 / 200.0)


def test_report_from_training_runs(linear_splits, tmp_path):
    splits = dict(linear_splits, small=linear_splits["train"][:2], date=linear_splits["test"][:1])
    runs = []
    for name, overrides in (("base", []), ("small", ["data.train_split=small"]), ("tf", ["model.variant=ResGRU_TF"])):
        train(load_config("cpu", TINY + overrides), splits, tmp_path / name, progress=False, log=lambda *_: None)
        runs.append(tmp_path / name)
    results = evaluate(load_runs(runs), splits, tmp_path / "report", max_windows=50, log=lambda *_: None)
    assert [row["train_split"] for row in results["table"]["rows"]] == ["train", "small"]
    assert results["table"]["columns"] == ["own", "test", "date"]
    assert set(results["steps"]["curves"]) == {"MultiResGRU (train)", "ResGRU_TF (train)"}
    assert len(results["steps"]["curves"]["MultiResGRU (train)"]["mm"]) == 5
    assert results["long"]["scale"] < 1.0
    report = (tmp_path / "report" / "report.md").read_text()
    assert "| D_small |" in report and "scaled by" in report and "no motion" in report
    for png in ("step_errors.png", "long_test.png"):
        assert (tmp_path / "report" / png).read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "report" / "results.json").read_text())["table"]["variant"] == "MultiResGRU"


def test_command_lines_train_resume_export_and_report(linear_splits, tmp_path, monkeypatch, capsys):
    # the dataset is replaced by in-memory episodes; everything after loading runs for real
    import tdcr_training.dataset as dataset

    monkeypatch.setattr(dataset, "load_splits", lambda path, **_: linear_splits)
    run, model_dir = tmp_path / "run", tmp_path / "model"
    args = ["--out", str(run), "--no-progress", "data.path=unused"] + TINY
    assert train_dynamics.main(["--config", "cpu"] + args) == 0
    assert train_dynamics.main(["--resume", "--export", str(model_dir)] + args[:-len(TINY)] + ["train.epochs=2"]) == 0
    assert checkpoints.load_checkpoint(run / "last.pt", checkpoints.DYNAMICS_CHECKPOINT)["epoch"] == 2
    assert (model_dir / "dynamics.pt").exists() and (model_dir / "metadata.json").exists()
    assert train_dynamics.main(["--config", "cpu"] + args) == 1  # the run exists: refused, not overwritten
    assert "already holds a run" in capsys.readouterr().err
    assert evaluate_dynamics.main([str(run), "--data", "unused", "--out", str(tmp_path / "report")]) == 0
    assert (tmp_path / "report" / "report.md").exists()
    assert train_dynamics.main(["--out", str(tmp_path / "x"), "train.nope=1"]) == 1
    assert "override 'train.nope=1': unknown config key 'train.nope'" in capsys.readouterr().err


def test_seeds_of_a_configuration_are_reported_as_mean_and_spread_and_the_claims_get_verdicts(linear_splits, tmp_path):
    splits = dict(linear_splits, small=linear_splits["train"][:2])
    runs = []
    for name, overrides in (("s0", []), ("s1", ["train.seed=1"]), ("tf", ["model.variant=ResGRU_TF"]),
                            ("small", ["data.train_split=small"])):
        train(load_config("cpu", TINY + overrides), splits, tmp_path / name, progress=False, log=lambda *_: None)
        runs.append(tmp_path / name)
    results = evaluate(load_runs(runs), splits, tmp_path / "report", max_windows=50, log=lambda *_: None)
    curve = results["steps"]["curves"]["MultiResGRU (train)"]
    assert curve["seeds"] == 2 and all(std > 0 for std in curve["mm_std"])
    assert results["steps"]["curves"]["ResGRU_TF (train)"]["mm_std"] == [0.0] * 5
    row = results["table"]["rows"][0]
    assert row["train_split"] == "train" and row["seeds"] == 2 and row["test"]["mm_std"] > 0
    claims = {(c["higher"], c["metric"]): c for c in results["claims"]}
    assert set(claims) == {("ResGRU_TF (train)", "free run"), ("MultiResGRU (small)", "first step on D_test")}
    assert all(c["verdict"] in ("holds", "reversed", "not separated") for c in results["claims"])
    report = (tmp_path / "report" / "report.md").read_text()
    assert "| D_train | 2 |" in report and " ± " in report and "The paper's claims on this data" in report
    with pytest.raises(ValueError, match="same seed"):
        evaluate(load_runs([runs[0], runs[0]]), splits, tmp_path / "again", max_windows=50, log=lambda *_: None)
