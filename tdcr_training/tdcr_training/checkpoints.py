"""Run directories of the training commands: output checks, checkpoints that survive a full disk.

A run directory holds last.pt, best.pt (torch.save of tensors and plain values; the entries are
listed in tdcr_training.training_loop) and history.jsonl (one JSON line per epoch). At the end
of an epoch every file that changes is first written in full to a temporary file next to it;
only when all of them are on disk are they renamed into place. A disk that fills up (or any
other write error) therefore leaves the previous checkpoints and history exactly as they were,
and the error says which it was.

Checkpoints load with torch.load(weights_only=True): torch's restricted unpickler, which builds
tensors, plain containers and values and a fixed list of torch types (dtype, Size, ...) and
refuses any other class or function a file names.
"""

import errno
import io
import json
import os
import pickle
import tempfile
from pathlib import Path

import torch

DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
# The `format` entry of each command's checkpoints (tdcr_training.training_loop writes them).
DYNAMICS_CHECKPOINT = "tdcr-dynamics-checkpoint/1"
POLICY_CHECKPOINT = "tdcr-policy-checkpoint/3"


class CheckpointError(ValueError):
    """A checkpoint or run directory that cannot be read or written; the message names the file."""


def error_line(error: BaseException) -> str:
    """The first line of an exception's message (KeyError without its quotes)."""
    text = error.args[0] if isinstance(error, KeyError) and error.args else str(error)
    return str(text).strip().splitlines()[0] if str(text).strip() else type(error).__name__


def check_output_dir(path: str | os.PathLike, what: str) -> None:
    """Create directory `path` if needed and write a probe file into it, so that an output that
    cannot be written is refused before any work; `what` names it (e.g. "--out")."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-"):
            pass
    except OSError as error:
        raise CheckpointError(f"{what} {path}: cannot write there ({error.strerror or error_line(error)})") from None


def load_checkpoint(path: str | os.PathLike, checkpoint_format: str, device: str | torch.device = "cpu") -> dict:
    """The checkpoint dict of `path`, which must carry `format` == checkpoint_format."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        checkpoint = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as error:
        raise CheckpointError(f"{path}: refused, it holds objects other than tensors and plain values "
                              f"({error_line(error)})") from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: truncated or corrupt checkpoint ({error_line(error)})") from None
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != checkpoint_format:
        found = checkpoint.get("format") if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise CheckpointError(f"{path}: not a {checkpoint_format} checkpoint (format {found!r})")
    return checkpoint


def save_epoch(checkpoint: dict, record: dict, out_dir: str | os.PathLike, is_best: bool) -> None:
    """End of an epoch: last.pt (and best.pt when it improved) and one more history line, all or nothing."""
    out_dir = Path(out_dir)
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    data = buffer.getvalue()
    history = out_dir / "history.jsonl"
    lines = history.read_bytes() if history.exists() else b""
    files = [(out_dir / "last.pt", data)] + ([(out_dir / "best.pt", data)] if is_best else [])
    files.append((history, lines + (json.dumps(record) + "\n").encode()))
    staged = []
    try:
        for path, content in files:
            staged.append((_stage(path, content), path))
    except OSError as error:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        epoch = record.get("epoch")
        kept = "last.pt, best.pt and history.jsonl are unchanged"
        if error.errno in DISK_FULL:
            raise CheckpointError(f"disk full: the checkpoint of epoch {epoch} ({len(data) / 1e6:.1f} MB) does not "
                                  f"fit in {out_dir}; {kept}: free space, then --resume") from None
        raise CheckpointError(f"cannot write the checkpoint of epoch {epoch} to {out_dir} "
                              f"({error.strerror or error_line(error)}); {kept}") from None
    for tmp, path in staged:
        os.replace(tmp, path)


def _stage(path, content):
    """Write `content` to a temporary file next to `path` and fsync it; removed again on failure."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(content)
            f.flush()
            os.fsync(f.fileno())
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    return tmp
