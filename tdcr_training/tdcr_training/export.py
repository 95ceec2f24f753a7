"""Model artifacts: TorchScript modules plus one metadata.json, and their verified loading.

A model directory holds
    dynamics.pt    TorchScript: forward(o, u, h) -> (o_next, h_next), initial_state(batch)
    policy.pt      TorchScript policy (written by the policy training)
    metadata.json  the common contract (observation layout and units, dt, u_max, constraint,
                   N_f) and one section per artifact (file, sha256, kind, shapes, config, data)
Modules take and return SI values (layout of tdcr_core.observation); normalisation is
inside. The modules are TorchScript archives (loaded only by torch.jit.load, whose unpickler
builds tensors and TorchScript values, never Python objects; see tdcr_core.artifacts for
what that does and does not protect against) and the metadata is JSON.

    python -m tdcr_training.export runs/cpu/best.pt models/cpu     # export a trained checkpoint

Loading checks the sha256 of the file and the metadata against what this installation
uses (or what the caller expects) and refuses a mismatch, naming the field.
"""

import argparse
import contextlib
import copy
import datetime
import json
import os
import sys
import warnings
from pathlib import Path

import torch
from torch import nn

# The contract and the verified loading live with the controllers, which must not import this
# package; they are re-exported here for the training side.
from tdcr_core.artifacts import (  # noqa: F401
    ARTIFACT_FILES,
    FORMAT,
    METADATA,
    check_metadata,
    common_metadata,
    default_expectations,
    load_artifact,
    load_dynamics,
    read_metadata,
    sha256_file,
)
from tdcr_core.artifacts import flatten as _flatten


# ----------------------------------------------------------------------------- the dynamics module
class DynamicsStep(nn.Module):
    """Stateless dynamics tick for deployment: the caller holds the hidden state h.

    forward(o (B, 24), u (B, 9), h (B, *hidden_shape)) -> (o_next (B, 24), h_next), float32,
    any float dtype accepted. initial_state(batch) gives h_0 = 0.
    """

    def __init__(self, model):
        super().__init__()
        self.model = model
        self.hidden_shape = [int(s) for s in model.hidden_shape]

    def forward(self, o: torch.Tensor, u: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.model.step(o.to(torch.float32), u.to(torch.float32), h.to(torch.float32))

    @torch.jit.export
    def initial_state(self, batch: int = 1) -> torch.Tensor:
        return torch.zeros([batch] + self.hidden_shape, dtype=torch.float32)


def script_dynamics(model):
    """TorchScript of a trained DynamicsModel (a CPU float32 copy in eval mode)."""
    model = copy.deepcopy(model).to("cpu", torch.float32).eval()
    with _torchscript():
        return torch.jit.script(DynamicsStep(model))


@contextlib.contextmanager
def _torchscript():
    """TorchScript is this project's artifact format (loadable without the Python model code);
    recent torch releases flag torch.jit as deprecated at every call, which is noise here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.\w+` is deprecated", category=DeprecationWarning)
        yield


# ----------------------------------------------------------------------------- metadata
def write_metadata(model_dir, **sections):
    """Create or update metadata.json: the common contract plus the given artifact sections.

    write_metadata(d, dynamics={...}) and later write_metadata(d, policy={...}) keep each
    other's sections. An existing file whose common contract differs is refused.
    """
    model_dir = Path(model_dir)
    unknown = set(sections) - set(ARTIFACT_FILES)
    if unknown:
        raise ValueError(f"unknown artifact sections {sorted(unknown)}; expected {sorted(ARTIFACT_FILES)}")
    metadata = common_metadata()
    if (model_dir / METADATA).exists():
        existing = read_metadata(model_dir)
        check_metadata(existing, _flatten(metadata), where=str(model_dir / METADATA))
        metadata.update({k: v for k, v in existing.items() if k in ARTIFACT_FILES})
    metadata.update(sections)
    _write_atomic(model_dir / METADATA, json.dumps(metadata, indent=2, sort_keys=False) + "\n")
    return metadata


def _write_atomic(path, text):
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ----------------------------------------------------------------------------- export and load
def save_artifact(module, model_dir, name):
    """torch.jit.save a scripted module as the named artifact; returns (file name, sha256)."""
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    file = ARTIFACT_FILES[name]
    tmp = model_dir / f".{file}.tmp"
    with _torchscript():
        torch.jit.save(module, str(tmp))
    os.replace(tmp, model_dir / file)
    return file, sha256_file(model_dir / file)


def export_dynamics(model, model_dir, config=None, training_data=None, validation=None):
    """Write dynamics.pt and its metadata section for a trained DynamicsModel."""
    module = script_dynamics(model)
    file, digest = save_artifact(module, model_dir, "dynamics")
    info = model.describe()
    section = {
        "file": file,
        "sha256": digest,
        "kind": info["variant"],
        "cell": info["cell"],
        "residual": info["residual"],
        "training_feedback": info["feedback"],
        "n_warmup": info["n_warmup"],
        "hidden_shape": info["hidden_shape"],
        "parameters": info["parameters"],
        "dtype": "float32",
        "interface": {
            "forward": "(o [B, 24] SI, u [B, 9] m/s, h [B, *hidden_shape]) -> (o_next [B, 24], h_next)",
            "initial_state": "initial_state(batch) -> zeros [batch, *hidden_shape]",
            "usage": "per tick: h = 0 at start; o_next_pred, h = dynamics(o_t, u_t, h) after sending u_t",
        },
        "normalization": {k: v.tolist() for k, v in model.normalizer.state_dict().items()},
        "config": config or {},
        "training_data": training_data or {},
        "validation": validation or {},
        "torch": torch.__version__,
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    write_metadata(model_dir, dynamics=section)
    return section


def export_policy(policy, model_dir, config=None, training_data=None, validation=None):
    """Write policy.pt and its metadata section for a trained tdcr_training.policy.Policy.

    The directory must already hold the dynamics model the policy was trained through; the
    section records that model's sha256 so a policy is never run with another dynamics model.
    """
    metadata = read_metadata(model_dir)
    if "dynamics" not in metadata:
        raise ValueError(f"{model_dir}: export the dynamics model before its policy")
    with _torchscript():
        module = torch.jit.script(copy.deepcopy(policy).to("cpu", torch.float32).eval())
    file, digest = save_artifact(module, model_dir, "policy")
    section = {
        "file": file,
        "sha256": digest,
        "kind": "RecurrentResidualPolicy",
        "hidden_input": "all" if policy.use_all_layers else "last",
        "state_shape": [int(policy.hidden_size)],
        "max_delta": policy.max_delta,
        "dynamics_sha256": metadata["dynamics"]["sha256"],
        "dynamics_hidden_shape": metadata["dynamics"]["hidden_shape"],
        "n_warmup": int((config or {}).get("train", {}).get("n_warmup") or metadata["dynamics"]["n_warmup"]),
        "parameters": sum(p.numel() for p in policy.parameters()),
        "dtype": "float32",
        "interface": {
            "forward": "(h_dyn [B, *dynamics.hidden_shape], a_prev [B, 9] m/s, o [B, 24] SI, r_window [B, n_f, 6] "
                       "m and rad, g [B, *state_shape]) -> (a [B, 9] m/s raw, g_next)",
            "initial_state": "initial_state(batch) -> zeros [batch, *state_shape]",
            "usage": "per tick: a, g = policy(h, u_prev, o_t, r_t, g); u_t = constraint(a); send u_t; "
                     "_, h = dynamics(o_t, u_t, h); u_prev = u_t",
        },
        "config": config or {},
        "training_data": training_data or {},
        "validation": validation or {},
        "torch": torch.__version__,
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    write_metadata(model_dir, policy=section)
    return section


def export_checkpoint(checkpoint_path, model_dir):
    """Export the model of a train_dynamics checkpoint (typically best.pt)."""
    from tdcr_training.train_dynamics import load_checkpoint_model

    model, checkpoint = load_checkpoint_model(checkpoint_path)
    best = checkpoint.get("best") or {}
    validation = {"epoch": checkpoint["epoch"], "split": checkpoint["config"]["data"]["val_split"], **best}
    return export_dynamics(model, model_dir, checkpoint["config"], checkpoint["train_data"], validation)


def main(argv=None):
    parser = argparse.ArgumentParser(description="Export a trained dynamics checkpoint as TorchScript + metadata.")
    parser.add_argument("checkpoint", type=Path, help="train_dynamics checkpoint (best.pt)")
    parser.add_argument("model_dir", type=Path, help="model directory to write")
    args = parser.parse_args(argv)
    section = export_checkpoint(args.checkpoint, args.model_dir)
    print(f"{args.model_dir / section['file']}: {section['kind']}, hidden {section['hidden_shape']}, "
          f"sha256 {section['sha256'][:12]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
