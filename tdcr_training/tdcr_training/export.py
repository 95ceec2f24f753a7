"""Export trained models as a model directory: TorchScript modules plus metadata.json.

    python -m tdcr_training.export runs/cpu/best.pt models/cpu     # export a trained dynamics checkpoint

dynamics.pt and policy.pt are written with torch.jit.save (a TorchScript archive: code, tensor
data and pickle-format records in one zip); metadata.json is tdcr_core.artifacts.ModelMetadata,
built here from the trained model and written next to them. Modules take and return SI values
(layout of tdcr_core.observation); normalisation is inside. How the controllers load and check
these files, and what that does and does not protect against, is said in tdcr_core.artifacts.
"""

import argparse
import copy
import dataclasses
import datetime
import os
import sys
from pathlib import Path

import torch
from torch import nn

from tdcr_core.artifacts import (
    ARTIFACT_FILES,
    DYNAMICS_INTERFACE,
    METADATA,
    POLICY_INTERFACE,
    DynamicsSection,
    ModelMetadata,
    Normalization,
    PolicySection,
    sha256_file,
    torchscript_calls,
)
from tdcr_training import checkpoints
from tdcr_training.models import DynamicsModel, model_from_checkpoint
from tdcr_training.policy import Policy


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
        """One tick: (o_next, h_next) in float32."""
        return self.model.step(o.to(torch.float32), u.to(torch.float32), h.to(torch.float32))

    @torch.jit.export
    def initial_state(self, batch: int = 1) -> torch.Tensor:
        """h_0 = 0 for `batch` samples."""
        return torch.zeros([batch] + self.hidden_shape, dtype=torch.float32)


def script_dynamics(model: DynamicsModel) -> torch.jit.ScriptModule:
    """TorchScript of a trained DynamicsModel (a CPU float32 copy in eval mode)."""
    model = copy.deepcopy(model).to("cpu", torch.float32).eval()
    with torchscript_calls():
        return torch.jit.script(DynamicsStep(model))


# ----------------------------------------------------------------------------- writing
def save_artifact(module: torch.jit.ScriptModule, model_dir: str | os.PathLike, name: str) -> tuple[str, str]:
    """torch.jit.save a scripted module as the named artifact; returns (file name, sha256)."""
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    file = ARTIFACT_FILES[name]
    tmp = model_dir / f".{file}.tmp"
    with torchscript_calls():
        torch.jit.save(module, str(tmp))
    os.replace(tmp, model_dir / file)
    return file, sha256_file(model_dir / file)


def _store_section(model_dir, **section):
    """Write metadata.json with one artifact section set, keeping the other's; an existing file made
    for another setup (ModelMetadata.check) is refused."""
    model_dir = Path(model_dir)
    if (model_dir / METADATA).exists():
        metadata = ModelMetadata.read(model_dir)
        metadata.check(where=str(model_dir / METADATA))
    else:
        metadata = ModelMetadata.of_this_installation()
    dataclasses.replace(metadata, **section).write(model_dir)


def _now():
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def export_dynamics(model: DynamicsModel, model_dir: str | os.PathLike, config: dict | None = None,
                    training_data: dict | None = None, validation: dict | None = None) -> DynamicsSection:
    """Write dynamics.pt and its metadata section for a trained DynamicsModel; returns the section."""
    file, digest = save_artifact(script_dynamics(model), model_dir, "dynamics")
    info = model.describe()
    section = DynamicsSection(
        file=file,
        sha256=digest,
        kind=info["variant"],
        cell=info["cell"],
        residual=info["residual"],
        training_feedback=info["feedback"],
        n_warmup=info["n_warmup"],
        hidden_shape=info["hidden_shape"],
        parameters=info["parameters"],
        dtype="float32",
        interface=DYNAMICS_INTERFACE,
        normalization=Normalization(**{k: v.tolist() for k, v in model.normalizer.state_dict().items()}),
        config=config or {},
        training_data=training_data or {},
        validation=validation or {},
        torch=str(torch.__version__),
        created_utc=_now(),
    )
    _store_section(model_dir, dynamics=section)
    return section


def export_policy(policy: Policy, model_dir: str | os.PathLike, config: dict | None = None,
                  training_data: dict | None = None, validation: dict | None = None) -> PolicySection:
    """Write policy.pt and its metadata section for a trained tdcr_training.policy.Policy; returns the section.

    The directory must already hold the dynamics model the policy was trained through; the
    section records that model's sha256 so a policy is never run with another dynamics model.
    """
    dynamics = ModelMetadata.read(model_dir).dynamics
    if dynamics is None:
        raise ValueError(f"{model_dir}: export the dynamics model before its policy")
    with torchscript_calls():
        module = torch.jit.script(copy.deepcopy(policy).to("cpu", torch.float32).eval())
    file, digest = save_artifact(module, model_dir, "policy")
    section = PolicySection(
        file=file,
        sha256=digest,
        kind="RecurrentResidualPolicy",
        hidden_input="all" if policy.use_all_layers else "last",
        state_shape=[int(policy.hidden_size)],
        max_delta=policy.max_delta,
        dynamics_sha256=dynamics.sha256,
        dynamics_hidden_shape=dynamics.hidden_shape,
        n_warmup=int((config or {}).get("train", {}).get("n_warmup") or dynamics.n_warmup),
        parameters=sum(parameter.numel() for parameter in policy.parameters()),
        dtype="float32",
        interface=POLICY_INTERFACE,
        config=config or {},
        training_data=training_data or {},
        validation=validation or {},
        torch=str(torch.__version__),
        created_utc=_now(),
    )
    _store_section(model_dir, policy=section)
    return section


def export_checkpoint(checkpoint_path: str | os.PathLike, model_dir: str | os.PathLike) -> DynamicsSection:
    """Export the model of a train_dynamics checkpoint (typically best.pt); returns its metadata section."""
    checkpoint = checkpoints.load_checkpoint(checkpoint_path, checkpoints.DYNAMICS_CHECKPOINT)
    model = model_from_checkpoint(checkpoint)
    validation = {"epoch": checkpoint["epoch"], "split": checkpoint["config"]["data"]["val_split"],
                  **(checkpoint.get("best") or {})}
    return export_dynamics(model, model_dir, checkpoint["config"], checkpoint["train_data"], validation)


def main(argv: list[str] | None = None) -> int:
    """`python -m tdcr_training.export CHECKPOINT MODEL_DIR`; returns the exit status."""
    parser = argparse.ArgumentParser(description="Export a trained dynamics checkpoint as TorchScript + metadata.")
    parser.add_argument("checkpoint", type=Path, help="train_dynamics checkpoint (best.pt)")
    parser.add_argument("model_dir", type=Path, help="model directory to write")
    args = parser.parse_args(argv)
    try:
        section = export_checkpoint(args.checkpoint, args.model_dir)
    except (ValueError, OSError, KeyError) as error:
        print(f"export: {checkpoints.error_line(error)}", file=sys.stderr)
        return 1
    print(f"{args.model_dir / section.file}: {section.kind}, hidden {section.hidden_shape}, "
          f"sha256 {section.sha256[:12]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
