"""Model directories: the metadata contract and verified loading of the TorchScript artifacts.

A model directory holds
    dynamics.pt    TorchScript: forward(o, u, h) -> (o_next, h_next), initial_state(batch)
    policy.pt      TorchScript: forward(h_dyn, a_prev, o, r_window, g) -> (a, g_next), initial_state(batch)
    metadata.json  the common contract (observation layout and units, dt, u_max, constraint,
                   N_f) and one section per artifact (file, sha256, kind, shapes, config, data)
Modules take and return SI values (layout of tdcr_controller.observation); normalisation is
inside. Nothing is pickled: the modules are TorchScript archives and the metadata is JSON.
tdcr_training.export writes these directories; the controllers load them through this module,
which checks the sha256 of every file and the metadata against what this installation uses (or
what the caller expects) and refuses a mismatch, naming the field.
"""

import hashlib
import json
import math
from pathlib import Path

from tdcr_controller.observation import (
    BASE_FRAME,
    DT,
    N_F,
    N_MOTORS,
    OBS_DIM,
    OBS_NAMES,
    OBS_UNITS,
    SECTIONS,
    U_MAX,
)

FORMAT = "tdcr-model/1"
METADATA = "metadata.json"
ARTIFACT_FILES = {"dynamics": "dynamics.pt", "policy": "policy.pt"}


def common_metadata():
    """The contract every artifact of a model directory shares with the controller."""
    return {
        "format": FORMAT,
        "dt": DT,
        "u_max": U_MAX,
        "n_f": N_F,
        "observation": {"dim": OBS_DIM, "names": list(OBS_NAMES), "units": list(OBS_UNITS), "frame": BASE_FRAME,
                        "rotation": "rotation vector (axis * angle)"},
        "command": {"dim": N_MOTORS, "unit": "m/s", "sections": [list(s) for s in SECTIONS],
                    "meaning": "constrained motor velocity u_t applied after observing o_t"},
    }


def sha256_file(path):
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_metadata(model_dir):
    path = Path(model_dir) / METADATA
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: not a model directory")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from None


def check_metadata(metadata, expect, where="metadata"):
    """Raise ValueError naming the first field whose value differs from `expect` (dotted keys)."""
    for key, wanted in expect.items():
        found = metadata
        for part in key.split("."):
            if not isinstance(found, dict) or part not in found:
                raise ValueError(f"{where}: field {key!r} is missing (expected {wanted!r})")
            found = found[part]
        if not _same(found, wanted):
            raise ValueError(f"{where}: field {key!r} is {found!r}, expected {wanted!r}; "
                             "this model was made for a different setup")


def _same(a, b):
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def flatten(tree, prefix=""):
    """{"a": {"b": 1}} -> {"a.b": 1}."""
    out = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def default_expectations():
    """Fields a model directory must match for this installation's robot interface."""
    return flatten(common_metadata())


def load_artifact(model_dir, name, expect=None):
    """Load a verified TorchScript artifact: (module, metadata).

    Checks the common contract against this installation (observation layout and units, dt,
    u_max, N_f, command sections), then `expect` ({"dotted.key": value}, e.g.
    {"dynamics.kind": "MultiResGRU", "n_f": 50}), then the file's sha256.
    """
    import torch

    model_dir = Path(model_dir)
    where = str(model_dir / METADATA)
    metadata = read_metadata(model_dir)
    if name not in metadata:
        present = sorted(set(metadata) & set(ARTIFACT_FILES))
        raise ValueError(f"{where}: no {name!r} section; the directory has {present}")
    check_metadata(metadata, {**default_expectations(), **(expect or {})}, where)
    section = metadata[name]
    path = model_dir / section.get("file", ARTIFACT_FILES[name])
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found (named in {where})")
    digest = sha256_file(path)
    if digest != section.get("sha256"):
        raise ValueError(f"{path}: sha256 {digest} does not match field {name}.sha256 = {section.get('sha256')} "
                         f"in {where}; the file was changed or belongs to another export")
    return torch.jit.load(str(path), map_location="cpu"), metadata


def load_dynamics(model_dir, expect=None):
    """The verified dynamics module and the metadata (see load_artifact)."""
    module, metadata = load_artifact(model_dir, "dynamics", expect)
    shape = [int(s) for s in module.initial_state(1).shape[1:]]
    if shape != list(metadata["dynamics"]["hidden_shape"]):
        raise ValueError(f"{model_dir}: module hidden shape {shape} differs from field dynamics.hidden_shape "
                         f"{metadata['dynamics']['hidden_shape']}")
    return module, metadata


def load_controller_model(model_dir, expect=None):
    """Verified dynamics and policy of one model directory: (dynamics, policy, metadata).

    Besides each file's checks, the policy must have been trained through exactly this dynamics
    model (field policy.dynamics_sha256) and agree with it on the hidden state it reads.
    """
    dynamics, metadata = load_dynamics(model_dir, expect)
    policy, _ = load_artifact(model_dir, "policy", expect)
    where = str(Path(model_dir) / METADATA)
    section = metadata["policy"]
    check_metadata(metadata, {"policy.dynamics_sha256": metadata["dynamics"]["sha256"],
                              "policy.dynamics_hidden_shape": metadata["dynamics"]["hidden_shape"]}, where)
    g_shape = [int(s) for s in policy.initial_state(1).shape[1:]]
    if g_shape != list(section["state_shape"]):
        raise ValueError(f"{model_dir}: policy state shape {g_shape} differs from field policy.state_shape "
                         f"{section['state_shape']}")
    return dynamics, policy, metadata
