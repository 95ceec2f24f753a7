"""Bad input to the training side: one line naming the file, exit 1, no traceback; a full disk
during a checkpoint keeps the previous one; pickle payloads never run."""

import errno
import json
import os
import pickle
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from tdcr_core.artifacts import load_dynamics, sha256_file
from tdcr_core.recorder import Recorder
from tdcr_training import checkpoints, dataset, train_dynamics, train_policy
from tdcr_training.checkpoints import DYNAMICS_CHECKPOINT, load_checkpoint
from tdcr_training.export import export_dynamics
from tdcr_training.models import DynamicsModel, Normalizer

TINY = ["model.hidden=16", "model.layers=1", "train.n_warmup=5", "train.n_rollout=5", "train.epochs=1",
        "train.windows_per_epoch=64", "train.batch_size=32", "data.val_windows=16"]


def run_files(run):
    """{name: bytes} of the files of a run directory (its tensorboard/ logs are not checkpoints)."""
    return {path.name: path.read_bytes() for path in run.iterdir() if path.is_file()}


def run_main(command, argv, capsys):
    """Exit status and the single stderr line of a command's main()."""
    status = command.main(argv)
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) <= 1 and "Traceback" not in err, err
    return status, err


@pytest.fixture
def in_memory_data(linear_splits, monkeypatch):
    """The commands' dataset loading replaced by in-memory episodes; everything after it runs for real."""
    monkeypatch.setattr(dataset, "load_splits", lambda path, **_: linear_splits)


def write_bag(path, steps=30):
    rng = np.random.default_rng(0)
    with Recorder(path) as recorder:
        for t in range(steps):
            stamp = 1_767_254_400_000_000_000 + t * 20_000_000
            recorder.motor_state(stamp, rng.normal(0, 1e-3, 9), np.zeros(9))
            recorder.tip_pose(stamp, [0.0, 0.0, 0.76], [0.0, 0.0, 0.0, 1.0])
            recorder.reference(stamp, np.tile([0.0, 0.0, 0.76, 0.0, 0.0, 0.0], (50, 1)))
            recorder.motor_command(stamp, np.zeros(9))


# ----------------------------------------------------------------------------- data paths
def test_missing_or_truncated_bag_path_is_one_line(tmp_path, capsys):
    out = ["--out", str(tmp_path / "run"), *TINY]
    status, err = run_main(train_dynamics, [*out, f"data.path={tmp_path / 'nowhere'}"], capsys)
    assert status == 1 and err.startswith("train_dynamics: no rosbag2 directories") and "nowhere" in err
    write_bag(tmp_path / "bags" / "ep")
    storage = next((tmp_path / "bags" / "ep").glob("*.mcap"))
    storage.write_bytes(storage.read_bytes()[: storage.stat().st_size // 2])
    status, err = run_main(train_dynamics, [*out, f"data.path={tmp_path / 'bags'}"], capsys)
    assert status == 1 and f"{storage}: corrupt or truncated bag" in err
    status, err = run_main(train_policy, ["--model", str(tmp_path / "m"), *out[:2], f"data.path={tmp_path}/bags"],
                           capsys)
    assert status == 1 and "truncated" in err


# ----------------------------------------------------------------------------- output paths
def test_output_paths_are_checked_before_any_work(tmp_path, in_memory_data, capsys, monkeypatch):
    trained = []
    monkeypatch.setattr(train_dynamics, "train", lambda *a, **k: trained.append(1))
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    status, err = run_main(train_dynamics, ["--out", str(blocker / "run"), "data.path=x", *TINY], capsys)
    assert status == 1 and err.startswith(f"train_dynamics: --out {blocker / 'run'}: cannot write there")
    status, err = run_main(train_dynamics, ["--out", str(tmp_path / "run"), "--export", str(blocker / "model"),
                                            "data.path=x", *TINY], capsys)
    assert status == 1 and f"--export {blocker / 'model'}: cannot write there" in err
    status, err = run_main(train_policy, ["--model", str(tmp_path), "--out", str(tmp_path / "p"), "--export",
                                          str(blocker / "m"), "data.path=x"], capsys)
    assert status == 1 and f"--export {blocker / 'm'}: cannot write there" in err
    assert not trained


# ----------------------------------------------------------------------------- checkpoints
def test_resume_with_a_truncated_checkpoint_is_one_line(tmp_path, in_memory_data, capsys):
    argv = ["--out", str(tmp_path / "run"), "--no-progress", "data.path=x", *TINY]
    assert train_dynamics.main(argv) == 0
    last = tmp_path / "run" / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])
    for resume in (["--resume"], ["--resume", "--config", "cpu"]):
        status, err = run_main(train_dynamics, [*resume, *argv, "train.epochs=2"], capsys)
        assert status == 1 and err.startswith(f"train_dynamics: {last}: truncated or corrupt checkpoint")
    status, err = run_main(train_policy, ["--resume", "--model", str(tmp_path), *argv[:2], "data.path=x"], capsys)
    assert status == 1 and f"{last}: truncated or corrupt checkpoint" in err


def epoch_lines(run):
    return [json.loads(line)["epoch"] for line in (run / "history.jsonl").read_text().splitlines()]


def test_a_failed_best_checkpoint_write_keeps_every_previous_file(tmp_path, in_memory_data, capsys, monkeypatch):
    """Stand-in for a disk that fills between last.pt and best.pt: ENOSPC injected into the writer."""
    run = tmp_path / "run"
    argv = ["--out", str(run), "--no-progress", "data.path=x", *TINY]
    assert train_dynamics.main(argv) == 0
    before = run_files(run)
    stage = checkpoints._stage

    def full_at_best(path, content):
        if path.name == "best.pt":
            raise OSError(errno.ENOSPC, "No space left on device")
        return stage(path, content)

    monkeypatch.setattr(checkpoints, "_stage", full_at_best)
    status, err = run_main(train_dynamics, ["--resume", *argv, "train.epochs=3"], capsys)
    assert status == 1 and "disk full: the checkpoint of epoch 2" in err and "unchanged" in err
    assert run_files(run) == before  # no temporary file left either


@pytest.fixture
def tiny_tmpfs(tmp_path):
    """A real 4 MiB tmpfs (needs root or CAP_SYS_ADMIN; skipped where mounting is not allowed)."""
    mount = tmp_path / "tmpfs"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)], capture_output=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=True)


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")  # no traceback of the curves' writer
def test_a_full_disk_during_a_checkpoint_keeps_the_previous_one(tiny_tmpfs, in_memory_data, capsys):
    run = tiny_tmpfs / "run"
    argv = ["--out", str(run), "--no-progress", "data.path=x", *TINY]
    assert train_dynamics.main(argv) == 0
    before = run_files(run)
    filler = tiny_tmpfs / "filler"
    with open(filler, "wb") as f, pytest.raises(OSError, match="No space left"):
        while True:
            f.write(b"\0" * 65536)
            f.flush()
    status, err = run_main(train_dynamics, ["--resume", *argv, "train.epochs=2"], capsys)
    assert status == 1 and "disk full: the checkpoint of epoch 2" in err
    assert run_files(run) == before
    assert load_checkpoint(run / "last.pt", DYNAMICS_CHECKPOINT)["epoch"] == 1 and epoch_lines(run) == [1]
    filler.unlink()  # space again: the run goes on from the kept checkpoint
    assert train_dynamics.main(["--resume", *argv, "train.epochs=2"]) == 0
    assert load_checkpoint(run / "last.pt", DYNAMICS_CHECKPOINT)["epoch"] == 2 and epoch_lines(run) == [1, 2]


# ----------------------------------------------------------------------------- pickles
class Payload:
    """Creates `marker` when unpickled by an unrestricted unpickler."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def payload_file(path, marker):
    torch.save({"format": DYNAMICS_CHECKPOINT, "model": Payload(marker)}, path)
    return path


def exported_model(linear_splits, model_dir):
    export_dynamics(DynamicsModel("MultiResGRU", 8, 1, 0.0, 3, Normalizer.from_episodes(linear_splits["train"])),
                    model_dir)
    return model_dir


def replace_model_file(model_dir, content):
    """dynamics.pt replaced by `content`, its sha256 in metadata.json too: what a hostile author writes."""
    (model_dir / "dynamics.pt").write_bytes(content)
    metadata = json.loads((model_dir / "metadata.json").read_text())
    metadata["dynamics"]["sha256"] = sha256_file(model_dir / "dynamics.pt")
    (model_dir / "metadata.json").write_text(json.dumps(metadata))


def test_a_torch_save_pickle_is_refused_and_its_payload_never_runs(linear_splits, tmp_path):
    live = tmp_path / "live"
    torch.load(payload_file(tmp_path / "probe.pt", live), weights_only=False)
    assert live.exists()  # the payload is real: an unrestricted load runs it

    model_dir = exported_model(linear_splits, tmp_path / "model")
    marker = tmp_path / "ran"
    replace_model_file(model_dir, payload_file(tmp_path / "pickle.pt", marker).read_bytes())
    assert (model_dir / "dynamics.pt").read_bytes()[:2] == b"PK"  # a zip, as a TorchScript archive is
    with pytest.raises(ValueError, match=f"^{model_dir / 'dynamics.pt'}: not a TorchScript archive "
                                         r"\(no TorchScript code in the zip: a torch.save file\?\)"):
        load_dynamics(model_dir)
    with pytest.raises(checkpoints.CheckpointError, match="refused, it holds objects other than tensors"):
        load_checkpoint(payload_file(tmp_path / "last.pt", marker), DYNAMICS_CHECKPOINT)
    assert not marker.exists()


class Command:
    """Runs a shell command when unpickled by an unrestricted unpickler."""

    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def test_a_torchscript_archive_with_a_pickle_payload_is_refused_by_its_unpickler(linear_splits, tmp_path):
    """A real archive whose data.pkl names a Python callable: the layout check passes, TorchScript's
    unpickler refuses the record and the payload never runs."""
    model_dir = exported_model(linear_splits, tmp_path / "model")
    marker = tmp_path / "ran"
    payload = pickle.dumps(Command(f"touch {marker}"), protocol=2)
    hostile = tmp_path / "hostile.pt"
    with zipfile.ZipFile(model_dir / "dynamics.pt") as archive, zipfile.ZipFile(hostile, "w") as out:
        for name in archive.namelist():
            out.writestr(name, payload if name.endswith("/data.pkl") else archive.read(name))
    replace_model_file(model_dir, hostile.read_bytes())
    with pytest.raises(ValueError, match=f"^{model_dir / 'dynamics.pt'}: not a TorchScript archive "
                                         r"\(Unknown type name '(posix|os)\.system'"):
        load_dynamics(model_dir)
    assert not marker.exists()


def test_a_garbage_model_file_is_one_line(linear_splits, tmp_path):
    model_dir = exported_model(linear_splits, tmp_path / "model")
    replace_model_file(model_dir, np.random.default_rng(0).bytes(5000))
    with pytest.raises(ValueError, match=r"dynamics.pt: not a TorchScript archive \(.*\)$"):
        load_dynamics(model_dir)
    assert Path(model_dir / "dynamics.pt").exists()
