"""Node parameters: every shipped parameter file matches its node's schema (names, types,
ranges, the defaults), every schema default is a legal value, and bad values are refused in one
line naming the parameter, before the node does anything (tdcr_core.parameters)."""

import math
import re

import pytest
import yaml

from tdcr_bringup.node_schemas import RECORDER, VISUALIZER
from tdcr_controller import node_schemas
from tdcr_core.observation import DT, U_MAX
from tdcr_core.parameters import Param, check
from tdcr_core.resources import config_path, node_parameters
from tdcr_driver.driver_schema import DRIVER
from tdcr_mocap_bridge.bridge_schema import BRIDGE

# (package, parameter file, node name, its schema): every node parameter file of the repository.
PARAMETER_FILES = [
    ("tdcr_controller", "reference.yaml", "reference", node_schemas.REFERENCE),
    ("tdcr_controller", "jacobian_controller.yaml", "jacobian_controller",
     {**node_schemas.JACOBIAN, **node_schemas.LOOP}),
    ("tdcr_controller", "neural_controller.yaml", "neural_controller", {**node_schemas.NEURAL, **node_schemas.LOOP}),
    ("tdcr_driver", "driver.yaml", "driver", DRIVER),
    ("tdcr_mocap_bridge", "mocap_bridge.yaml", "mocap_bridge", BRIDGE),
    ("tdcr_bringup", "recorder.yaml", "recorder", RECORDER),
    ("tdcr_bringup", "visualizer.yaml", "visualizer", VISUALIZER),
]


def _flat(values, prefix=""):
    """ROS's view of nested parameters: {"workspace": {"radius": 1}} -> {"workspace.radius": 1}."""
    flat = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _file_values(package, name, node):
    with open(config_path(package, name)) as stream:
        return _flat(node_parameters(yaml.safe_load(stream), node))


def _line_comments(text):
    """{flat parameter name: the comment on its line} of a parameter file (nesting by indentation)."""
    comments, path = {}, []  # path: (indent, key) of the enclosing keys
    for line in text.splitlines():
        match = re.match(r"^(\s*)([\w./*]+):(.*)$", line)
        if not match:
            continue
        indent = len(match[1])
        path = [entry for entry in path if entry[0] < indent] + [(indent, match[2])]
        keys = [key for _, key in path]
        if "ros__parameters" in keys[:-1]:
            comments[".".join(keys[keys.index("ros__parameters") + 1:])] = match[3].partition("#")[2].strip()
    return comments


def test_every_parameter_file_is_listed():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    found = set()
    for path in root.glob("*/config/*.yaml"):
        document = yaml.safe_load(path.read_text())
        sections = document.values() if isinstance(document, dict) else ()
        if any(isinstance(v, dict) and "ros__parameters" in v for v in sections):
            found.add(path.name)
    assert found == {name for _, name, _, _ in PARAMETER_FILES}


@pytest.mark.parametrize("package, name, node, schema", PARAMETER_FILES, ids=[p[1] for p in PARAMETER_FILES])
def test_parameter_file_matches_the_schema(package, name, node, schema):
    """The schema's parameters and no others, each of the declared type and in range, each the
    schema's default (the file documents the defaults; a launch or graph overrides what differs)
    unless the comment on its line says why, with the words "instead of the default"."""
    values = _file_values(package, name, node)
    assert sorted(values) == sorted(schema), f"{name}: parameters differ from the node's declarations"
    for key, value in values.items():
        default = schema[key].default
        # ROS parameters are typed: 1 is not 1.0, and the file's type is the declared one.
        kind = type(default[0]) if isinstance(default, list) else type(default)
        elements = value if isinstance(value, list) else [value]
        assert isinstance(value, list) == isinstance(default, list), f"{name}: {key}"
        assert all(type(v) is kind for v in elements), f"{name}: {key} should be {kind.__name__}"
    assert check(schema, values) == values  # every value in range
    comments = _line_comments(config_path(package, name).read_text())
    assert set(comments) >= set(values), f"{name}: parameter lines not found"
    unexplained = {key: value for key, value in values.items()
                   if value != schema[key].default and "instead of the default" not in comments[key]}
    assert unexplained == {}, f"{name}: values other than the defaults, without a reason on their line"


def test_line_comments_follow_the_nesting():
    text = ("/**/node:\n  ros__parameters:\n    rate: 5.0  # [Hz] instead of the default 10.0: a slow PC\n"
            "    group:\n      rate: 1.0\n    other: [1, 2]  # two\n")
    assert _line_comments(text) == {"rate": "[Hz] instead of the default 10.0: a slow PC", "group": "",
                                    "group.rate": "", "other": "two"}


def test_contract_values_come_from_the_contract():
    """The driver's velocity limit is U_MAX or lower; the reference window's spacing and length
    are no parameters (N_F poses DT apart, tdcr_core.observation); the timeouts are checked once a tick."""
    assert DRIVER["u_max"].default == U_MAX and DRIVER["u_max"].high == U_MAX
    assert not {"dt", "n_f"} & set(node_schemas.REFERENCE)
    assert node_schemas.LOOP["check_period"].default == DT


def test_schema_defaults_are_legal_and_described():
    for _, name, _, schema in PARAMETER_FILES:
        assert check(schema, {}) == {k: p.default for k, p in schema.items()}, name
        for key, param in schema.items():
            descriptor = param.descriptor(key)
            assert descriptor.read_only and descriptor.description, f"{name}: {key}"


@pytest.mark.parametrize("schema, key, value, message", [
    (DRIVER, "command_timeout", math.inf, r"parameter 'command_timeout' must be in \(0, 1\], got inf"),
    (DRIVER, "command_timeout", 3.0, r"parameter 'command_timeout' must be in \(0, 1\], got 3.0"),
    (DRIVER, "command_timeout", 0.0, r"'command_timeout' must be in \(0, 1\]"),
    (DRIVER, "rate", -50.0, r"parameter 'rate' must be in \(0, 1000\]"),
    (DRIVER, "rate", math.nan, r"parameter 'rate' must be"),
    (DRIVER, "backend", "can", r"parameter 'backend' must be one of \('sim', 'plc'\), got 'can'"),
    (DRIVER, "plc_port", 70000, r"parameter 'plc_port' must be in \[0, 65535\]"),
    (DRIVER, "u_max", 1.0, r"parameter 'u_max' must be in \(0, 0.0125664\]"),
    (DRIVER, "autostart", 1, r"parameter 'autostart' must be a boolean, got 1"),
    (DRIVER, "day", True, r"parameter 'day' must be an integer, got True"),
    (node_schemas.LOOP, "pose_timeout", -0.05, r"parameter 'pose_timeout' must be in \(0, 1\]"),
    (node_schemas.LOOP, "input_timeout", math.inf, r"parameter 'input_timeout' must be in \(0, 1\]"),
    (node_schemas.LOOP, "check_period", 0.0, r"'check_period' must be in \(0, 1\]"),
    (node_schemas.LOOP, "workspace.center", [0.0], r"'workspace.center' must have 2 elements"),
    (node_schemas.REFERENCE, "dt", 0.01, r"unknown parameter 'dt'"),
    (node_schemas.REFERENCE, "speed", 0.0, r"parameter 'speed' must be in \(0, 10\]"),
    (node_schemas.REFERENCE, "trajectory", "Z", r"parameter 'trajectory' must be one of"),
    (node_schemas.REFERENCE, "duration", 1e12, r"parameter 'duration' must be in \(0, 3600\]"),
    (node_schemas.JACOBIAN, "k_p", -4.0, r"parameter 'k_p' must be in \[0, 100\]"),
    (node_schemas.NEURAL, "threads", 0, r"parameter 'threads' must be in \[1, 64\]"),
    (BRIDGE, "decision_timeout", 0.0, r"'decision_timeout' must be in \(0, 1\]"),
    (BRIDGE, "reacquire_samples", 0, r"'reacquire_samples' must be in \[1, 1000\]"),
    (RECORDER, "topics", ["motor_state", "nope"], r"parameter 'topics' must be one of .*, got 'nope'"),
    (RECORDER, "min_free_space", -1, r"parameter 'min_free_space' must be >= 0"),
    (VISUALIZER, "rate", 0.0, r"parameter 'rate' must be in \(0, 100\]"),
])
def test_bad_values_are_refused_naming_the_parameter(schema, key, value, message):
    with pytest.raises(ValueError, match=message):
        check(schema, {key: value})


def test_unknown_parameter_is_named():
    with pytest.raises(ValueError, match="unknown parameter 'command_timout'"):
        check(DRIVER, {"command_timout": 0.1})


def test_descriptor_ranges():
    descriptor = DRIVER["command_timeout"].descriptor("command_timeout")
    assert (descriptor.floating_point_range[0].from_value, descriptor.floating_point_range[0].to_value) == (0.0, 1.0)
    assert "(in (0, 1])" in descriptor.description
    assert DRIVER["plc_port"].descriptor("plc_port").integer_range[0].to_value == 65535
    assert not Param(0.0, "unbounded above", low=0.0).descriptor("x").floating_point_range  # no finite range


@pytest.mark.parametrize("args, message", [
    (["command_timeout:=.inf"], "driver: parameter 'command_timeout' must be a number in (0, 1]"),
    (["rate:=50"], "driver: parameter 'rate' must be a number in (0, 1000]"),
])
def test_the_driver_exits_with_one_line_before_it_connects(args, message):
    import subprocess
    import sys

    ros_args = [a for arg in args for a in ("-p", arg)]
    result = subprocess.run([sys.executable, "-m", "tdcr_driver.driver_node", "--ros-args", *ros_args],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), result.stderr
