"""The training configs: one schema for every value, one reader and one checker for both commands.

    config = load_config("cpu", ["train.epochs=40"], DYNAMICS, DYNAMICS_PRESETS)
    python -m tdcr_training.training_config        # the schema as Markdown tables (docs)

A config is a YAML mapping of sections (tdcr_training/config/dynamics_*.yaml, policy_*.yaml)
with `section.key=value` overrides on top (the value is read as YAML). Every key is declared
once below with its type, default, range and description: a dataclass per section whose fields
carry the range and description as metadata. The policy's own sections (policy, loss, shift)
take type and default from the dataclasses of tdcr_training.policy and add the range here.

The checker refuses unknown sections and keys, a value of the wrong type (`true` is not an
integer), a value out of range, NaN and infinity, and names the file or the override that set
the field. Keys a file leaves out take the default. YAML 1.1 reads `1e-3` as a string, so a
float field also takes a string that parses as a finite number.
"""

import copy
import dataclasses
import math
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from tdcr_core.constraint import MODES
from tdcr_core.resources import config_path
from tdcr_training.dataset import SPLITS
from tdcr_training.models import LOSS_WEIGHTS, VARIANTS
from tdcr_training.policy import (
    HIDDEN_INPUTS,
    ROTATION_AXES,
    ActuationConfig,
    LossConfig,
    PolicyConfig,
    SensingConfig,
    ShiftConfig,
)

DYNAMICS_PRESETS = {"paper": "dynamics_paper.yaml", "cpu": "dynamics_cpu.yaml"}
POLICY_PRESETS = {"paper": "policy_paper.yaml", "cpu": "policy_cpu.yaml"}
REFERENCE_SOURCES = ("recorded", "measured", "library", "held")
LR_DECAYS = ("none", "cosine")  # tdcr_training.training_loop.epoch_lr


class ConfigError(ValueError):
    """A config value that is unknown, of the wrong type or out of range; `key` is the dotted field."""

    def __init__(self, key, message):
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class Limits:
    """Range of a field: bounds (ge/gt/le/lt), allowed values, or the keys of a mapping of numbers."""

    description: str
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    keys: tuple | None = None  # a mapping of these keys (one left out takes its default), each value within the bounds
    positive_sum: bool = False  # a mapping whose values must not all be zero

    def text(self) -> str:
        """The range in words, e.g. ">= 1", "in (0, 1]", "one of ('a', 'b')"."""
        if self.choices is not None:
            return f"one of {self.choices}"
        low = (f"{_num(self.ge)}", "[") if self.ge is not None else (f"{_num(self.gt)}", "(") \
            if self.gt is not None else None
        high = (f"{_num(self.le)}", "]") if self.le is not None else (f"{_num(self.lt)}", ")") \
            if self.lt is not None else None
        if low and high:
            bounds = f"in {low[1]}{low[0]}, {high[0]}{high[1]}"
        elif low:
            bounds = f"{'>=' if low[1] == '[' else '>'} {low[0]}"
        elif high:
            bounds = f"{'<=' if high[1] == ']' else '<'} {high[0]}"
        else:
            bounds = ""
        if self.keys is not None:
            values = f"values {bounds}" if bounds else "numbers"
            return f"keys {list(self.keys)}, {values}" + (", not all zero" if self.positive_sum else "")
        return bounds


def _num(value):
    return f"{value:g}" if isinstance(value, float) else str(value)


def option(default: object, description: str, **limits) -> dataclasses.Field:
    """A dataclass field with its default, description and range (Limits keywords)."""
    meta = {"limits": Limits(description, **limits)}
    if isinstance(default, dict):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


# ----------------------------------------------------------------------------- the schema
@dataclass
class DynamicsModelOptions:
    """train_dynamics `model`: the variant and its size."""

    variant: str = option("MultiResGRU", "dynamics model (the paper's and its ablations)", choices=tuple(VARIANTS))
    hidden: int = option(1024, "width of each recurrent layer", ge=1)
    layers: int = option(3, "stacked recurrent layers", ge=1)
    dropout: float = option(0.3, "dropout on the candidate state and the head", ge=0.0, lt=1.0)


@dataclass
class DynamicsTrainOptions:
    """train_dynamics `train`: windows, optimizer, epochs, seed, NaN guard, loss weights."""

    n_warmup: int = option(50, "N_i: true steps that warm up the hidden state from h = 0", ge=1)
    n_rollout: int = option(50, "N_r: auto-regressive steps in the loss", ge=1)
    batch_size: int = option(512, "global batch (split over data-parallel processes)", ge=1)
    lr: float = option(1e-5, "Adam learning rate", gt=0.0)
    weight_decay: float = option(3e-4, "Adam's L2 penalty", ge=0.0)
    grad_clip: float = option(2.0, "max global gradient norm", gt=0.0)
    epochs: int = option(100, "epochs (the only key a resumed run may change)", ge=1)
    seed: int = option(0, "seed of weights, data order and dropout", ge=0)
    windows_per_epoch: int | None = option(None, "windows per epoch (null: every start once)", ge=1)
    window_stride: int = option(1, "steps between window starts", ge=1)
    max_bad_batches: int = option(20, "abort after this many consecutive non-finite batches", ge=1)
    lr_decay: str = option("none", "learning rate over the epochs: none, or cosine from lr to lr / 10",
                           choices=LR_DECAYS)
    loss_weights: dict = option(LOSS_WEIGHTS, "per-group MSE weights in SI", keys=tuple(LOSS_WEIGHTS), ge=0.0,
                                positive_sum=True)


@dataclass
class DataOptions:
    """`data` of both commands: the dataset and its splits."""

    path: str | None = option(None, "dataset: bag directory or dataset cache (tdcr_training.dataset)")
    train_split: str = option("train", "split trained on", choices=SPLITS)
    val_split: str = option("test", "split validated on after every epoch", choices=SPLITS)
    val_windows: int = option(4096, "evenly spaced validation windows", ge=1)


@dataclass
class PolicyTrainOptions:
    """train_policy `train`: rollout, optimizer, epochs, seed, NaN guard, constraint, reference sources."""

    n_warmup: int | None = option(None, "N_i: true steps that warm up the dynamics state (null: the model's)", ge=1)
    n_rollout: int = option(250, "N_r: closed-loop steps through the dynamics model", ge=1)
    batch_size: int = option(256, "samples per batch", ge=1)
    lr: float = option(1e-5, "Adam learning rate", gt=0.0)
    weight_decay: float = option(3e-4, "Adam's L2 penalty", ge=0.0)
    grad_clip: float = option(2.0, "max global gradient norm", gt=0.0)
    epochs: int = option(100, "epochs (the only key a resumed run may change)", ge=1)
    batches_per_epoch: int = option(200, "batches per epoch", ge=1)
    seed: int = option(0, "seed of weights, samples and reference draws", ge=0)
    max_bad_batches: int = option(20, "abort after this many consecutive non-finite batches", ge=1)
    constraint_mode: str = option("rescale", "constraint applied to every action in training", choices=MODES)
    reference_mix: dict = option({"recorded": 0.4, "measured": 0.4, "library": 0.2, "held": 0.0},
                                 "where each window's reference comes from (weights, normalised)",
                                 keys=REFERENCE_SOURCES, ge=0.0, positive_sum=True)
    lr_decay: str = option("none", "learning rate over the epochs: none, or cosine from lr to lr / 10",
                           choices=LR_DECAYS)


POLICY_LIMITS = {
    "hidden": Limits("encoder and GRU width", ge=1),
    "hidden_input": Limits("dynamics hidden state the policy sees", choices=HIDDEN_INPUTS),
    "max_delta_fraction": Limits("|a_t - a_{t-1}| <= this * u_max per motor and tick", gt=0.0, le=2.0),
}
LOSS_LIMITS = {
    "discount": Limits("lambda, weight of step i is lambda^i", gt=0.0, le=1.0),
    "position_tolerance": Limits("m per axis; position weight 1/tol^2", gt=0.0),
    "rotation_tolerance": Limits("rad per axis; rotation weight 1/tol^2", gt=0.0),
    "command_change_tolerance": Limits("m/s per motor and tick; command-change weight 1/tol^2", gt=0.0),
    "position_rate_tolerance": Limits("m/s per axis; weight 1/tol^2 of the position error's rate (null: off)",
                                      gt=0.0),
    "position_acceleration_tolerance": Limits("m/s^2 per axis; weight 1/tol^2 of the position error's second "
                                              "derivative (null: off)", gt=0.0),
}
SHIFT_LIMITS = {
    "position_bias": Limits("m, uniform +-", ge=0.0),
    "rotation_bias": Limits("rad, uniform +-", ge=0.0),
    "sine_amplitude": Limits("m, at most", ge=0.0),
    "sine_max_hz": Limits("Hz, at most", ge=0.0),
    "jump_rate": Limits("random-walk jumps per step", ge=0.0, le=1.0),
    "jump_size": Limits("m, at most", ge=0.0),
    "rotation_axes": Limits("rotation offsets on all axes, or bending only (none about the tip's axis)",
                            choices=ROTATION_AXES),
}
SENSING_LIMITS = {
    "tip_position_noise": Limits("m per axis, noise on the tip position the policy sees in training", ge=0.0),
    "tip_rotation_noise": Limits("rad per axis, noise on the tip rotation it sees", ge=0.0),
}
ACTUATION_LIMITS = {
    "gain_min": Limits("smallest gain on the commands the dynamics model receives", gt=0.0),
    "gain_max": Limits("largest gain (>= gain_min)", gt=0.0),
    "max_delay": Limits("ticks, the commands the model receives are 0 .. this old", ge=0),
}


# section -> (dataclass, limits of fields that carry none in their metadata)
DYNAMICS = {"model": (DynamicsModelOptions, {}), "train": (DynamicsTrainOptions, {}), "data": (DataOptions, {})}
POLICY = {"policy": (PolicyConfig, POLICY_LIMITS), "loss": (LossConfig, LOSS_LIMITS),
          "shift": (ShiftConfig, SHIFT_LIMITS), "actuation": (ActuationConfig, ACTUATION_LIMITS),
          "sensing": (SensingConfig, SENSING_LIMITS),
          "train": (PolicyTrainOptions, {}), "data": (DataOptions, {})}


@dataclass(frozen=True)
class Spec:
    """One field of a schema: its dotted key, type, default and range."""

    key: str
    type: object
    default: object
    limits: Limits


def specs(schema: dict) -> list[Spec]:
    """Every field of a schema as Spec, in order."""
    out = []
    for section, (cls, overlay) in schema.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            out.append(Spec(f"{section}.{f.name}", hints[f.name], default, f.metadata.get("limits") or overlay[f.name]))
    return out


# ----------------------------------------------------------------------------- the checker
def check(config: dict, schema: dict) -> dict:
    """The config with defaults filled in and values normalised; ConfigError for the first bad field."""
    if not isinstance(config, dict):
        raise ConfigError("", f"a config is a mapping of sections {sorted(schema)}, got {type(config).__name__}")
    unknown = sorted(set(config) - set(schema))
    if unknown:
        raise ConfigError(unknown[0], f"unknown config section {unknown[0]!r}; expected {sorted(schema)}")
    out = {}
    by_section = {}
    for spec in specs(schema):
        by_section.setdefault(spec.key.split(".")[0], []).append(spec)
    for section, section_specs in by_section.items():
        values = config.get(section)
        values = {} if values is None else values
        if not isinstance(values, dict):
            raise ConfigError(section, f"config section {section!r} must be a mapping, got {values!r}")
        known = [s.key.split(".", 1)[1] for s in section_specs]
        for key in values:
            if key not in known:
                raise ConfigError(f"{section}.{key}", f"unknown config key '{section}.{key}'; known in this "
                                                      f"section: {sorted(known)}")
        out[section] = {name: check_value(spec, values.get(name, spec.default))
                        for name, spec in zip(known, section_specs)}
    return out


def check_value(spec: Spec, value: object) -> object:
    """One field's value, normalised (ints stay ints, numbers become floats); ConfigError if it is bad."""
    kinds = typing.get_args(spec.type) if isinstance(spec.type, types.UnionType) else (spec.type,)
    nullable = type(None) in kinds
    kind = next(k for k in kinds if k is not type(None))
    limits = spec.limits

    def bad(got=value, key=spec.key, rule=None):
        if rule is None:
            what = {int: "an integer", float: "a number", str: "a string", dict: "a mapping"}[kind]
            rule = limits.text() if limits.choices is not None else \
                f"{what}{', ' if kind is dict else ' '}{limits.text()}".rstrip()
            rule += " or null" if nullable else ""
        raise ConfigError(key, f"{key} must be {rule}, got {got!r}")

    if value is None:
        if nullable:
            return None
        bad()
    if kind is dict:
        if not isinstance(value, dict) or not set(value) <= set(limits.keys):
            bad()
        value = {**spec.default, **value}
        entry = Limits(limits.description, limits.ge, limits.gt, limits.le, limits.lt)
        entries = {}
        for name in limits.keys:
            def bad_entry(got=value[name], name=name):
                bad(got, f"{spec.key}.{name}", f"a number {entry.text()}")
            entries[name] = _number(value[name], entry, bad_entry)
        if limits.positive_sum and not any(v > 0 for v in entries.values()):
            bad()
        return entries
    if kind is str:
        if not isinstance(value, str) or (limits.choices is not None and value not in limits.choices):
            bad()
        return value
    if kind is int:
        if not isinstance(value, int) or isinstance(value, bool):
            bad()
        _bounds(value, limits, bad)
        return value
    return _number(value, limits, bad)


def _number(value, limits, bad):
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            bad()
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        bad()
    value = float(value)
    _bounds(value, limits, bad)
    return value


def _bounds(value, limits, bad):
    if ((limits.ge is not None and not value >= limits.ge) or (limits.gt is not None and not value > limits.gt)
            or (limits.le is not None and not value <= limits.le) or (limits.lt is not None and not value < limits.lt)):
        bad()


# ----------------------------------------------------------------------------- reading
def read_config(source: str | dict, overrides: list[str] | tuple, presets: dict) -> tuple[dict, str, list]:
    """(config, origin of the file values) from a key of `presets`, a YAML path or a dict, with overrides
    applied; the overrides as a list of (dotted key, text) for naming them in errors."""
    if isinstance(source, dict):
        config, origin = copy.deepcopy(source), "config"
    else:
        path = config_path("tdcr_training", presets[source]) if source in presets else Path(source)
        origin = str(path)
        if not Path(path).is_file():
            raise ConfigError("", f"config {source!r} is neither a preset {sorted(presets)} nor a file")
        try:
            config = yaml.safe_load(Path(path).read_text())
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
            raise ConfigError("", f"{path}: not a readable YAML file ({' '.join(str(error).split())})") from None
        if not isinstance(config, dict):
            raise ConfigError("", f"{path}: a config is a mapping of sections, got {type(config).__name__}")
    applied = []
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ConfigError("", f"override {item!r} must look like section.key=value")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ConfigError(key, f"override {item!r}: the value is not valid YAML") from None
        _set_key(config, key, value, item)
        applied.append((key, item))
    return config, origin, applied


def _set_key(config, dotted, value, item):
    *parents, leaf = dotted.split(".")
    node = config
    for part in parents:
        if node.get(part) is None:
            node[part] = {}
        if not isinstance(node[part], dict):
            raise ConfigError(dotted, f"override {item!r}: {part!r} is not a section")
        node = node[part]
    node[leaf] = value


def load_config(source: str | dict, overrides: list[str] | tuple, schema: dict, presets: dict) -> dict:
    """The checked config of a preset, YAML file or dict plus `section.key=value` overrides.

    Raises ConfigError with one line that names the override or the file that set the bad field.
    """
    config, origin, applied = read_config(source, overrides, presets)
    try:
        return check(config, schema)
    except ConfigError as error:
        for key, item in reversed(applied):
            if error.key == key or error.key.startswith(key + ".") or key.startswith(error.key + "."):
                raise ConfigError(error.key, f"override {item!r}: {error}") from None
        raise ConfigError(error.key, f"{origin}: {error}") from None


def markdown(schema: dict) -> str:
    """The schema as a Markdown table: key, type, default, range, description."""
    lines = ["| key | type | default | range | description |", "|---|---|---|---|---|"]
    for spec in specs(schema):
        kind = typing.get_args(spec.type) if isinstance(spec.type, types.UnionType) else (spec.type,)
        name = " or ".join("null" if k is type(None) else k.__name__ for k in kind)
        default = "null" if spec.default is None else spec.default
        lines.append(f"| `{spec.key}` | {name} | {default} | {spec.limits.text()} | {spec.limits.description} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the schemas of both training commands as Markdown."""
    del argv
    print("### train_dynamics\n\n" + markdown(DYNAMICS) + "\n\n### train_policy\n\n" + markdown(POLICY))
    return 0


if __name__ == "__main__":
    sys.exit(main())
