"""Model directories: the metadata contract and verified loading of the TorchScript artifacts.

A model directory holds
    dynamics.pt    TorchScript: forward(o, u, h) -> (o_next, h_next), initial_state(batch)
    policy.pt      TorchScript: forward(h_dyn, a_prev, o, r_window, g) -> (a, g_next), initial_state(batch)
    metadata.json  the common contract (observation layout and units, dt, u_max, constraint,
                   N_f) and one section per artifact (file, sha256, kind, shapes, config, data)
Modules take and return SI values (layout of tdcr_core.observation); normalisation is
inside. tdcr_training.export writes these directories; the controllers load them through this
module, which checks the metadata (every field it reads present, with its type, and equal to what
this installation uses or the caller expects) and the sha256 of every file, and refuses a
mismatch, naming the field.

How a model file is loaded, and what that protects against: a .pt file is a TorchScript archive
(a zip of TorchScript code, tensor data and pickle-format records) loaded only by
torch.jit.load. Its pickle records are read by TorchScript's own unpickler (C++), which builds
tensors and TorchScript values and cannot import or call Python objects, so a payload of the
kind that runs on pickle.load or torch.load(weights_only=False) does not run; a torch.save file
is refused as "not a TorchScript archive". The archive's code does run, in the TorchScript
interpreter, whenever the controller calls the module: it is limited to torch operators, but
those include file access (torch.from_file) and unbounded computation. The sha256 in
metadata.json catches a changed or mixed-up file, not an author who writes both: load model
directories only from sources you trust, as you would code.
"""

import hashlib
import json
import math
from pathlib import Path

from tdcr_core.observation import (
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
# Fields of each artifact section that loading and the controllers read, with their JSON types.
SECTION_FIELDS = {
    "dynamics": {"file": str, "sha256": str, "kind": str, "hidden_shape": list, "n_warmup": int,
                 "normalization.obs_mean": list, "normalization.obs_std": list},
    "policy": {"file": str, "sha256": str, "state_shape": list, "n_warmup": int, "dynamics_sha256": str,
               "dynamics_hidden_shape": list},
}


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
        metadata = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"{path} is not valid JSON: {error}") from None
    if not isinstance(metadata, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(metadata).__name__}")
    return metadata


def check_section(metadata, name, where="metadata"):
    """Raise ValueError naming the first field of section `name` that is missing or of the wrong type."""
    section = metadata.get(name)
    if not isinstance(section, dict):
        raise ValueError(f"{where}: field {name!r} is {section!r}, expected an object")
    for key, kind in SECTION_FIELDS[name].items():
        value = section
        for part in key.split("."):
            if not isinstance(value, dict) or part not in value:
                raise ValueError(f"{where}: field '{name}.{key}' is missing")
            value = value[part]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ValueError(f"{where}: field '{name}.{key}' is {value!r}, expected {kind.__name__}")
        if key == "file" and value != Path(value).name:
            raise ValueError(f"{where}: field '{name}.file' is {value!r}, expected a file name in the model directory")
        if key.endswith("shape") and not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value):
            raise ValueError(f"{where}: field '{name}.{key}' is {value!r}, expected a list of positive integers")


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
    check_section(metadata, name, where)
    section = metadata[name]
    path = model_dir / section["file"]
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found (named in {where})")
    digest = sha256_file(path)
    if digest != section["sha256"]:
        raise ValueError(f"{path}: sha256 {digest} does not match field {name}.sha256 = {section['sha256']} "
                         f"in {where}; the file was changed or belongs to another export")
    try:
        return torch.jit.load(str(path), map_location="cpu"), metadata
    except (RuntimeError, ValueError, OSError) as error:  # what torch raises for a file that is no archive
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ValueError(f"{path}: not a TorchScript archive ({first})") from None


def _state_shape(module, path):
    """The per-sample shape of module.initial_state(1), or ValueError naming the file."""
    try:
        return [int(s) for s in module.initial_state(1).shape[1:]]
    except (AttributeError, RuntimeError, TypeError) as error:
        raise ValueError(f"{path}: the module has no usable initial_state(batch) ({type(error).__name__})") from None


def load_dynamics(model_dir, expect=None):
    """The verified dynamics module and the metadata (see load_artifact)."""
    module, metadata = load_artifact(model_dir, "dynamics", expect)
    shape = _state_shape(module, Path(model_dir) / metadata["dynamics"]["file"])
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
    g_shape = _state_shape(policy, Path(model_dir) / section["file"])
    if g_shape != list(section["state_shape"]):
        raise ValueError(f"{model_dir}: policy state shape {g_shape} differs from field policy.state_shape "
                         f"{section['state_shape']}")
    return dynamics, policy, metadata
