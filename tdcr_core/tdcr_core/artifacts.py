"""Model directories: the metadata schema and the verified loading of the TorchScript artifacts.

A model directory holds
    dynamics.pt    TorchScript: forward(o, u, h) -> (o_next, h_next), initial_state(batch)
    policy.pt      TorchScript: forward(h_dyn, a_prev, o, r_window, g) -> (a, g_next), initial_state(batch)
    metadata.json  ModelMetadata: the common contract (observation layout and units, dt, u_max,
                   command sections, N_f) and one section per artifact (file, sha256, kind, shapes,
                   config, data)
Modules take and return SI values (layout of tdcr_core.observation); normalisation is inside.
`ModelMetadata` is the one definition of metadata.json: tdcr_training.export builds and writes
it, the controllers and the evaluation read it. `ModelMetadata.read` refuses a file with a field
that is missing, unknown or of the wrong type; `check` refuses one whose contract differs from
what this installation uses (or from what the caller expects); every refusal names the field.

How a model file is loaded, and what that does and does not protect against. A .pt file must be
a TorchScript archive (torch.jit.save): a zip holding TorchScript code (code/), tensor data and
pickle-format records (constants.pkl, data.pkl). Before anything else the file's sha256 must
equal its field in metadata.json, and the zip's directory must list TorchScript code and
constants; a torch.save file (a zip too, starting with the same "PK" magic, but with neither)
is refused there, before any of its records is read. torch.jit.load then reads the records with
TorchScript's own unpickler (C++), which builds tensors and TorchScript values: a record may
name torch's own tensor-rebuilding functions and the archive's TorchScript types, nothing else,
so a record that names a Python callable (the payload that runs on pickle.load or
torch.load(weights_only=False)) is refused as an unknown type and nothing of it runs. The
archive's TorchScript code does run, in the TorchScript interpreter, whenever the controller
calls the module: it is limited to torch operators, but those include file access
(torch.from_file) and unbounded computation. The sha256 in metadata.json detects a changed or
mixed-up file, not a hostile one whose author also rewrote the metadata: load model directories
only from sources you trust, as you would code.
"""

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import types
import typing
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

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

if TYPE_CHECKING:  # torch is imported where a model is loaded
    import torch

FORMAT = "tdcr-model/1"
METADATA = "metadata.json"
ARTIFACT_FILES = {"dynamics": "dynamics.pt", "policy": "policy.pt"}


# ----------------------------------------------------------------------------- field rules
def _is_file_name(value: str) -> bool:
    return value == Path(value).name and value not in ("", ".", "..")


def _is_shape(value: list) -> bool:
    return all(v > 0 for v in value)


FILE_NAME = {"rule": (_is_file_name, "a file name in the model directory")}
SHAPE = {"rule": (_is_shape, "a list of positive integers")}


# ----------------------------------------------------------------------------- the schema
@dataclass(frozen=True)
class ObservationLayout:
    """The observation o_t the modules take: tdcr_core.observation."""

    dim: int
    names: list[str]
    units: list[str]
    frame: str
    rotation: str


@dataclass(frozen=True)
class CommandLayout:
    """The command u_t the modules take and the policy gives."""

    dim: int
    unit: str
    sections: list[list[int]]
    meaning: str


@dataclass(frozen=True)
class Interface:
    """The module's methods in words, for a reader of metadata.json."""

    forward: str
    initial_state: str
    usage: str


@dataclass(frozen=True)
class Normalization:
    """The dynamics model's normaliser: means and standard deviations of o, u and o_{t+1} - o_t."""

    obs_mean: list[float]
    obs_std: list[float]
    cmd_mean: list[float]
    cmd_std: list[float]
    delta_mean: list[float]
    delta_std: list[float]


@dataclass(frozen=True)
class DynamicsSection:
    """dynamics.pt: the learned dynamics model (tdcr_training.models.DynamicsModel)."""

    file: str = field(metadata=FILE_NAME)
    sha256: str
    kind: str  # the model variant, e.g. "MultiResGRU"
    cell: str
    residual: bool
    training_feedback: str
    n_warmup: int  # N_i: ticks that warm up h from zero
    hidden_shape: list[int] = field(metadata=SHAPE)  # h per sample
    parameters: int
    dtype: str
    interface: Interface
    normalization: Normalization
    config: dict  # the training config
    training_data: dict  # summary of the training episodes (tdcr_training.episode.summarize)
    validation: dict  # figures of the exported epoch
    torch: str
    created_utc: str


@dataclass(frozen=True)
class PolicySection:
    """policy.pt: the control policy (tdcr_training.policy.Policy), bound to one dynamics model."""

    file: str = field(metadata=FILE_NAME)
    sha256: str
    kind: str
    hidden_input: str  # which part of the dynamics hidden state the policy reads
    state_shape: list[int] = field(metadata=SHAPE)  # the policy's own state g per sample
    max_delta: float  # [m/s] largest change of a command per tick
    dynamics_sha256: str  # the dynamics model it was trained through
    dynamics_hidden_shape: list[int] = field(metadata=SHAPE)
    n_warmup: int  # ticks of dynamics warm-up before the policy acts
    parameters: int
    dtype: str
    interface: Interface
    config: dict
    training_data: dict
    validation: dict
    torch: str
    created_utc: str


DYNAMICS_INTERFACE = Interface(
    forward="(o [B, 24] SI, u [B, 9] m/s, h [B, *hidden_shape]) -> (o_next [B, 24], h_next)",
    initial_state="initial_state(batch) -> zeros [batch, *hidden_shape]",
    usage="per tick: h = 0 at start; o_next_pred, h = dynamics(o_t, u_t, h) after sending u_t",
)
POLICY_INTERFACE = Interface(
    forward="(h_dyn [B, *dynamics.hidden_shape], a_prev [B, 9] m/s, o [B, 24] SI, r_window [B, n_f, 6] "
            "m and rad, g [B, *state_shape]) -> (a [B, 9] m/s raw, g_next)",
    initial_state="initial_state(batch) -> zeros [batch, *state_shape]",
    usage="per tick: a, g = policy(h, u_prev, o_t, r_t, g); u_t = constraint(a); send u_t; "
          "_, h = dynamics(o_t, u_t, h); u_prev = u_t",
)
_CONTRACT = ("format", "dt", "u_max", "n_f", "observation", "command")


@dataclass(frozen=True)
class ModelMetadata:
    """metadata.json of a model directory: the common contract and one section per artifact present."""

    format: str
    dt: float  # [s] control period
    u_max: float  # [m/s] motor velocity limit
    n_f: int  # reference poses per window
    observation: ObservationLayout
    command: CommandLayout
    dynamics: DynamicsSection | None = None
    policy: PolicySection | None = None

    @classmethod
    def of_this_installation(cls) -> "ModelMetadata":
        """The contract this installation's robot interface uses, without artifact sections."""
        return cls(
            format=FORMAT, dt=DT, u_max=U_MAX, n_f=N_F,
            observation=ObservationLayout(dim=OBS_DIM, names=list(OBS_NAMES), units=list(OBS_UNITS),
                                          frame=BASE_FRAME, rotation="rotation vector (axis * angle)"),
            command=CommandLayout(dim=N_MOTORS, unit="m/s", sections=[list(s) for s in SECTIONS],
                                  meaning="constrained motor velocity u_t applied after observing o_t"),
        )

    @classmethod
    def read(cls, model_dir: str | os.PathLike) -> "ModelMetadata":
        """metadata.json of `model_dir`, every field present and of its type.

        FileNotFoundError when there is no metadata.json; ValueError naming the first field that is
        missing, unknown, of the wrong type or outside its rule (a file name, a shape), or the format.
        """
        path = Path(model_dir) / METADATA
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: not a model directory")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"{path} is not valid JSON: {error}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
        if data.get("format") != FORMAT:
            raise ValueError(f"{path}: field 'format' is {data.get('format')!r}, expected {FORMAT!r}; "
                             "this directory was written in another format")
        return _parse(cls, data, "", str(path))

    def write(self, model_dir: str | os.PathLike) -> Path:
        """Write metadata.json into `model_dir` atomically (a reader never sees half a file); returns its path."""
        path = Path(model_dir) / METADATA
        data = {key: value for key, value in dataclasses.asdict(self).items() if value is not None}
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
        os.replace(tmp, path)
        return path

    def check(self, expect: dict | None = None, where: str = "metadata") -> None:
        """Refuse a contract that differs from this installation's, then any field that differs from
        `expect` ({"dotted.field": value}, e.g. {"dynamics.kind": "MultiResGRU", "n_f": 50}).

        ValueError names the first such field and both values.
        """
        installation = ModelMetadata.of_this_installation()
        for name in _CONTRACT:
            _compare(getattr(self, name), getattr(installation, name), name, where)
        for key, wanted in (expect or {}).items():
            found = _lookup(self, key)
            if found is _MISSING:
                raise ValueError(f"{where}: field {key!r} is missing (expected {wanted!r})")
            _compare(found, wanted, key, where)

    def check_binding(self, where: str = "metadata") -> None:
        """Refuse a policy that was not trained through this directory's dynamics model (its sha256
        and hidden shape), naming the field."""
        _compare(self.policy.dynamics_sha256, self.dynamics.sha256, "policy.dynamics_sha256", where)
        _compare(self.policy.dynamics_hidden_shape, self.dynamics.hidden_shape, "policy.dynamics_hidden_shape", where)


# ----------------------------------------------------------------------------- reading and comparing
_MISSING = object()


def _parse(kind, value, key, where):
    """`value` (parsed JSON) as `kind` (a schema dataclass, a list, a scalar type), or ValueError naming `key`."""
    def refuse(expected):
        raise ValueError(f"{where}: field {key!r} is {value!r}, expected {expected}")

    if dataclasses.is_dataclass(kind):
        if not isinstance(value, dict):
            refuse("an object")
        names = [f.name for f in dataclasses.fields(kind)]
        unknown = [name for name in value if name not in names]
        if unknown:
            raise ValueError(f"{where}: field {_join(key, unknown[0])!r} is not part of {FORMAT}")
        hints = typing.get_type_hints(kind)
        values = {}
        for f in dataclasses.fields(kind):
            sub = _join(key, f.name)
            if f.name not in value:
                if f.default is dataclasses.MISSING:
                    raise ValueError(f"{where}: field {sub!r} is missing")
                continue
            values[f.name] = _parse(hints[f.name], value[f.name], sub, where)
            rule, expected = f.metadata.get("rule", (None, None))
            if rule is not None and not rule(values[f.name]):
                raise ValueError(f"{where}: field {sub!r} is {value[f.name]!r}, expected {expected}")
        return kind(**values)
    if isinstance(kind, types.UnionType):  # an optional section: X | None
        if value is None:
            return None
        return _parse(next(k for k in typing.get_args(kind) if k is not type(None)), value, key, where)
    if not _is_a(value, kind):
        refuse(_type_name(kind))
    return _as(value, kind)


def _is_a(value, kind):
    """JSON type check of a scalar or (nested) list type: bool is not a number, an integer is also a float."""
    if typing.get_origin(kind) is list:
        return isinstance(value, list) and all(_is_a(v, typing.get_args(kind)[0]) for v in value)
    if kind is bool:
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    return isinstance(value, (int, float)) if kind is float else isinstance(value, kind)


def _as(value, kind):
    """A checked JSON value as `kind`: integers in float fields become floats."""
    if typing.get_origin(kind) is list:
        return [_as(v, typing.get_args(kind)[0]) for v in value]
    return float(value) if kind is float else value


def _type_name(kind):
    if typing.get_origin(kind) is list:
        item = typing.get_args(kind)[0]
        return f"a list of {item.__name__ if isinstance(item, type) else item}"
    return kind.__name__


def _join(prefix, name):
    return f"{prefix}.{name}" if prefix else name


def _lookup(metadata, dotted):
    """The value at a dotted field name (through sections and the free-form dicts), or _MISSING."""
    found = metadata
    for part in dotted.split("."):
        if dataclasses.is_dataclass(found) and part in {f.name for f in dataclasses.fields(found)}:
            found = getattr(found, part)
        elif isinstance(found, dict) and part in found:
            found = found[part]
        else:
            return _MISSING
    return found


def _compare(found, wanted, key, where):
    """Refuse `found` unless it equals `wanted` (floats to rounding; schema objects field by field)."""
    if dataclasses.is_dataclass(found) and dataclasses.is_dataclass(wanted):
        for f in dataclasses.fields(wanted):
            _compare(getattr(found, f.name), getattr(wanted, f.name), f"{key}.{f.name}", where)
        return
    if not _same(found, wanted):
        raise ValueError(f"{where}: field {key!r} is {found!r}, expected {wanted!r}; "
                         "this model was made for a different setup")


def _same(a, b):
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


# ----------------------------------------------------------------------------- files
def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _check_torchscript_archive(path):
    """Refuse a file that is not a zip holding TorchScript code and constants, reading only the zip's
    directory: a torch.save file is refused here, before any of its pickle records is read."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError) as error:
        raise ValueError(f"{path}: not a TorchScript archive ({error})") from None
    entries = [name.split("/")[1:] for name in names]  # below the archive's one top-level folder
    if not (["constants.pkl"] in entries and any(entry[:1] == ["code"] for entry in entries)):
        raise ValueError(f"{path}: not a TorchScript archive (no TorchScript code in the zip: a torch.save "
                         "file?); refused before reading any of its records")


@contextlib.contextmanager
def torchscript_calls():
    """Silence torch's deprecation warning of torch.jit while entered: TorchScript is this
    project's artifact format (loadable without the Python model code), and recent torch releases
    flag every torch.jit call as deprecated."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.\w+` is deprecated", category=DeprecationWarning)
        yield


def load_artifact(model_dir: str | os.PathLike, name: str,
                  expect: dict | None = None) -> tuple["torch.jit.ScriptModule", ModelMetadata]:
    """A verified TorchScript artifact of `model_dir`: (module, ModelMetadata).

    Reads and checks metadata.json (ModelMetadata.read, then check with `expect`), then the file's
    sha256 against its section and its archive layout, then loads it with torch.jit.load on the CPU.
    """
    import torch  # only where a model is loaded: the rest of tdcr_core runs without torch

    model_dir = Path(model_dir)
    where = str(model_dir / METADATA)
    metadata = ModelMetadata.read(model_dir)
    section = getattr(metadata, name)
    if section is None:
        present = [artifact for artifact in ARTIFACT_FILES if getattr(metadata, artifact) is not None]
        raise ValueError(f"{where}: no {name!r} section; the directory has {present}")
    metadata.check(expect, where)
    path = model_dir / section.file
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found (named in {where})")
    digest = sha256_file(path)
    if digest != section.sha256:
        raise ValueError(f"{path}: sha256 {digest} does not match field {name}.sha256 = {section.sha256} "
                         f"in {where}; the file was changed or belongs to another export")
    _check_torchscript_archive(path)
    try:
        with torchscript_calls():
            return torch.jit.load(str(path), map_location="cpu"), metadata
    except (RuntimeError, ValueError, OSError) as error:  # a damaged archive, or a record naming a non-TorchScript type
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ValueError(f"{path}: not a TorchScript archive ({first})") from None


def _state_shape(module, path):
    """The per-sample shape of module.initial_state(1), or ValueError naming the file."""
    try:
        return [int(s) for s in module.initial_state(1).shape[1:]]
    except (AttributeError, RuntimeError, TypeError) as error:
        raise ValueError(f"{path}: the module has no usable initial_state(batch) ({type(error).__name__})") from None


def load_dynamics(model_dir: str | os.PathLike,
                  expect: dict | None = None) -> tuple["torch.jit.ScriptModule", ModelMetadata]:
    """The verified dynamics module and the metadata: (module, ModelMetadata) (see load_artifact)."""
    module, metadata = load_artifact(model_dir, "dynamics", expect)
    shape = _state_shape(module, Path(model_dir) / metadata.dynamics.file)
    if shape != metadata.dynamics.hidden_shape:
        raise ValueError(f"{model_dir}: module hidden shape {shape} differs from field dynamics.hidden_shape "
                         f"{metadata.dynamics.hidden_shape}")
    return module, metadata


def load_controller_model(model_dir: str | os.PathLike, expect: dict | None = None
                          ) -> tuple["torch.jit.ScriptModule", "torch.jit.ScriptModule", ModelMetadata]:
    """Verified dynamics and policy of one model directory: (dynamics, policy, ModelMetadata).

    Besides each file's checks, the policy must have been trained through exactly this dynamics
    model (ModelMetadata.check_binding) and its module must have the state shape its section says.
    """
    dynamics, metadata = load_dynamics(model_dir, expect)
    policy, _ = load_artifact(model_dir, "policy", expect)
    metadata.check_binding(str(Path(model_dir) / METADATA))
    g_shape = _state_shape(policy, Path(model_dir) / metadata.policy.file)
    if g_shape != metadata.policy.state_shape:
        raise ValueError(f"{model_dir}: policy state shape {g_shape} differs from field policy.state_shape "
                         f"{metadata.policy.state_shape}")
    return dynamics, policy, metadata
