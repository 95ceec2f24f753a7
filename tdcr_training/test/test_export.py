"""Exported dynamics: TorchScript equals the Python model; metadata and checksums are enforced."""

import dataclasses
import json
import zipfile

import numpy as np
import pytest
import torch

from tdcr_core.artifacts import ModelMetadata, load_artifact, load_dynamics
from tdcr_core.observation import DT, OBS_NAMES, OBS_UNITS, U_MAX
from tdcr_core.resources import shipped_model_dir
from tdcr_training.export import export_checkpoint, export_dynamics, export_policy
from tdcr_training.models import DynamicsModel, Normalizer
from tdcr_training.policy import Policy, PolicyConfig
from tdcr_training.train_dynamics import load_config, train


def trained_like(variant, episodes):
    """A model with the training split's normalisation and random weights."""
    torch.manual_seed(3)
    return DynamicsModel(variant, 24, 2, 0.2, 6, Normalizer.from_episodes(episodes)).eval()


@pytest.mark.parametrize("variant", ["MultiResGRU", "MultiResLSTM", "MultiResRNN", "ResMLP", "MultiGRU"])
def test_torchscript_matches_the_python_model_over_a_rollout(variant, linear_splits, tmp_path):
    episode = linear_splits["test"][0]
    model = trained_like(variant, linear_splits["train"])
    export_dynamics(model, tmp_path)
    module, metadata = load_dynamics(tmp_path)
    assert metadata.dynamics.kind == variant
    assert list(module.initial_state(1).shape) == [1, *model.hidden_shape]
    # free auto-regression of 150 steps, the module fed float64 as a controller would
    o_py = torch.tensor(episode.obs[:1], dtype=torch.float32)
    o_ts = torch.tensor(episode.obs[:1], dtype=torch.float64)
    h_py, h_ts = model.initial_state(1), module.initial_state(1)
    with torch.no_grad():
        for t in range(150):
            u = episode.cmd[t : t + 1]
            o_py, h_py = model.step(o_py, torch.tensor(u, dtype=torch.float32), h_py)
            o_ts, h_ts = module(o_ts, torch.tensor(u), h_ts)
            torch.testing.assert_close(o_ts, o_py, rtol=0, atol=1e-5)
            torch.testing.assert_close(h_ts, h_py, rtol=0, atol=1e-5)
    assert o_ts.dtype == torch.float32


def test_batched_step_and_metadata_contract(linear_splits, tmp_path):
    export_dynamics(trained_like("MultiResGRU", linear_splits["train"]), tmp_path,
                    config={"model": {"variant": "MultiResGRU"}}, training_data={"sha256": "abc"})
    module, metadata = load_dynamics(tmp_path, expect={"dynamics.kind": "MultiResGRU", "n_f": 50})
    o, h = module(torch.zeros(5, 24), torch.zeros(5, 9), module.initial_state(5))
    assert o.shape == (5, 24) and h.shape == (5, 2, 24)
    assert metadata.observation.names == list(OBS_NAMES)
    assert metadata.observation.units == list(OBS_UNITS)
    assert metadata.dt == DT and metadata.u_max == U_MAX
    assert metadata.dynamics.hidden_shape == [2, 24]
    assert metadata.dynamics.training_data == {"sha256": "abc"}
    assert len(metadata.dynamics.normalization.obs_mean) == 24
    assert metadata.policy is None and "policy" not in json.loads((tmp_path / "metadata.json").read_text())
    # a TorchScript archive (its code travels in code/; a torch.save zip has none) and JSON
    with zipfile.ZipFile(tmp_path / "dynamics.pt") as archive:
        assert any("/code/" in name for name in archive.namelist())
    json.loads((tmp_path / "metadata.json").read_text())


def test_mismatching_metadata_is_refused_naming_the_field(linear_splits, tmp_path):
    export_dynamics(trained_like("MultiResGRU", linear_splits["train"]), tmp_path)
    path = tmp_path / "metadata.json"
    original = json.loads(path.read_text())
    for field, edit in (("dt", lambda m: m.update(dt=0.01)),
                        ("u_max", lambda m: m.update(u_max=0.02)),
                        ("observation.names", lambda m: m["observation"]["names"].reverse()),
                        ("observation.units", lambda m: m["observation"]["units"].__setitem__(0, "mm")),
                        ("command.sections",
                         lambda m: m["command"].update(sections=[[0, 3, 6], [1, 4, 7], [2, 5, 8]]))):
        changed = json.loads(json.dumps(original))
        edit(changed)
        path.write_text(json.dumps(changed))
        with pytest.raises(ValueError, match=f"field '{field}'"):
            load_dynamics(tmp_path)
    path.write_text(json.dumps(original))
    with pytest.raises(ValueError, match="field 'dynamics.kind' is 'MultiResGRU', expected 'ResGRU'"):
        load_dynamics(tmp_path, expect={"dynamics.kind": "ResGRU"})
    with pytest.raises(ValueError, match="field 'dynamics.horizon' is missing"):
        load_dynamics(tmp_path, expect={"dynamics.horizon": 3})
    with pytest.raises(ValueError, match="no 'policy' section"):
        load_artifact(tmp_path, "policy")
    load_dynamics(tmp_path)


def test_changed_file_is_refused_by_checksum(linear_splits, tmp_path):
    export_dynamics(trained_like("MultiResGRU", linear_splits["train"]), tmp_path)
    other = tmp_path / "other"
    export_dynamics(trained_like("ResGRU", linear_splits["train"]), other)
    (tmp_path / "dynamics.pt").write_bytes((other / "dynamics.pt").read_bytes())
    with pytest.raises(ValueError, match="sha256 .* does not match field dynamics.sha256"):
        load_dynamics(tmp_path)
    (tmp_path / "dynamics.pt").unlink()
    with pytest.raises(FileNotFoundError, match="dynamics.pt not found"):
        load_dynamics(tmp_path)


def test_sections_of_other_artifacts_are_kept(linear_splits, tmp_path):
    model = trained_like("MultiResGRU", linear_splits["train"])
    export_dynamics(model, tmp_path)
    untrained = Policy(PolicyConfig(hidden=8), model.hidden_shape, np.zeros(24), np.ones(24))
    (tmp_path / "no_dynamics").mkdir()
    ModelMetadata.of_this_installation().write(tmp_path / "no_dynamics")
    with pytest.raises(ValueError, match="export the dynamics model before its policy"):
        export_policy(untrained, tmp_path / "no_dynamics")
    policy = export_policy(untrained, tmp_path)
    dynamics = export_dynamics(trained_like("ResGRU", linear_splits["train"]), tmp_path)
    metadata = ModelMetadata.read(tmp_path)
    assert metadata.policy == policy and metadata.dynamics == dynamics


def test_the_schema_reads_and_writes_the_shipped_metadata_unchanged(tmp_path):
    shipped = shipped_model_dir()
    metadata = ModelMetadata.read(shipped)
    metadata.check()
    metadata.write(tmp_path)
    assert (tmp_path / "metadata.json").read_text() == (shipped / "metadata.json").read_text()


def test_unknown_or_mistyped_fields_and_other_formats_are_refused(linear_splits, tmp_path):
    export_dynamics(trained_like("MultiResGRU", linear_splits["train"]), tmp_path)
    path = tmp_path / "metadata.json"
    original = json.loads(path.read_text())
    for message, edit in (("field 'dynamics.horizon' is not part of tdcr-model/1",
                           lambda m: m["dynamics"].update(horizon=3)),
                          ("field 'planner' is not part of", lambda m: m.update(planner={})),
                          ("field 'dynamics.residual' is 1, expected bool", lambda m: m["dynamics"].update(residual=1)),
                          ("field 'dynamics.hidden_shape' is \\[2, 'a'\\], expected a list of int",
                           lambda m: m["dynamics"].update(hidden_shape=[2, "a"])),
                          ("field 'dynamics.normalization.obs_mean' is .*, expected a list of float",
                           lambda m: m["dynamics"]["normalization"]["obs_mean"].__setitem__(0, None)),
                          ("field 'command.sections' is .*, expected a list of list\\[int\\]",
                           lambda m: m["command"].update(sections=[[0, 1, 2], "345"])),
                          ("field 'format' is 'tdcr-model/2', expected 'tdcr-model/1'",
                           lambda m: m.update(format="tdcr-model/2"))):
        changed = json.loads(json.dumps(original))
        edit(changed)
        path.write_text(json.dumps(changed))
        with pytest.raises(ValueError, match=f"metadata.json: {message}"):
            ModelMetadata.read(tmp_path)
    path.write_text(json.dumps(original))
    assert dataclasses.replace(ModelMetadata.read(tmp_path), dynamics=None) == ModelMetadata.of_this_installation()


def test_export_of_a_training_checkpoint(linear_splits, tmp_path):
    config = load_config("cpu", ["model.hidden=16", "model.layers=1", "train.n_warmup=5", "train.n_rollout=5",
                                 "train.epochs=1", "train.windows_per_epoch=64", "data.val_windows=16"])
    train(config, linear_splits, tmp_path / "run", progress=False, log=lambda *_: None)
    section = export_checkpoint(tmp_path / "run" / "best.pt", tmp_path / "model")
    assert section.config == config
    assert section.training_data["episodes"] == len(linear_splits["train"])
    assert len(section.training_data["sha256"]) == 64
    assert section.validation["split"] == "test" and np.isfinite(section.validation["first_step_mm"])
    assert load_dynamics(tmp_path / "model")[1].dynamics == section
