"""A plant variant from the command line: `--plant-config FILE` and `--set section.key=value`.

Shared by evaluate_tracking, benchmarks/baseline_tracking.py and the demo, so each reads the
same options the same way:

    parser = argparse.ArgumentParser(); add_plant_arguments(parser)
    args = parser.parse_args(["--set", "friction.base=0.5"])
    config = plant_config_from_args(args)     # PlantConfig, or PlantOptionError with one clear line

`--set` values are read as YAML (numbers, lists such as [1.0, 2.0], booleans); the key must
exist in the plant YAML, so a misspelt parameter is refused instead of silently ignored.
"""

from pathlib import Path

import yaml

from tdcr_core.resources import config_path
from tdcr_sim.plant import PlantConfig, TDCRPlant


class PlantOptionError(ValueError):
    """A plant file or `--set` override that cannot be used; the message names it."""


def add_plant_arguments(parser):
    """Add --plant-config and --set to an argparse parser."""
    parser.add_argument("--plant-config", type=Path, default=None,
                        help="plant YAML of the simulated robot (default: tdcr_driver's config/plant.yaml)")
    parser.add_argument("--set", dest="plant_set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="change one plant parameter, e.g. --set friction.base=0.5 (repeatable)")


def parse_override(text):
    """'section.key=value' -> {section: {key: value}} with the value read as YAML."""
    name, sep, value = text.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key or not value.strip():
        raise PlantOptionError(f"--set {text!r}: expected SECTION.KEY=VALUE, e.g. friction.base=0.5")
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError:
        raise PlantOptionError(f"--set {text!r}: the value is not valid YAML") from None
    return {section: {key: parsed}}


def load_plant_variant(path=None, overrides=()):
    """PlantConfig from `path` (default: the package's plant.yaml) with the `section.key=value` overrides."""
    source = Path(path) if path is not None else config_path("tdcr_sim", "plant.yaml")
    if not source.is_file():
        raise PlantOptionError(f"--plant-config {source}: no such file")
    try:
        config = PlantConfig.load(source)
    except (ValueError, TypeError, KeyError, yaml.YAMLError) as error:
        raise PlantOptionError(f"{source}: {error}") from None
    for text in overrides:
        change = parse_override(text)
        (section, values), = change.items()
        (key, _), = values.items()
        if not isinstance(config.params.get(section), dict) or key not in config.params[section]:
            raise PlantOptionError(f"--set {text!r}: {source} has no parameter {section}.{key}")
        try:
            config = config.replace(change)
        except (ValueError, TypeError) as error:
            raise PlantOptionError(f"--set {text!r}: {error}") from None
    try:  # build it once, so a value MuJoCo cannot use is refused before any episode or node starts
        TDCRPlant(config)
    except (ValueError, TypeError) as error:
        raise PlantOptionError(f"plant {source} {' '.join(overrides)}: {error}".replace("  ", " ")) from None
    return config


def plant_config_from_args(args):
    """The PlantConfig of parsed --plant-config / --set options."""
    return load_plant_variant(args.plant_config, args.plant_set)


def is_default(args):
    """True when neither --plant-config nor --set was given."""
    return args.plant_config is None and not args.plant_set


def write_plant_config(config, path):
    """Write a PlantConfig as YAML (for a node that takes a file, such as the driver's plant_config)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(config.params, sort_keys=False))
    return path
