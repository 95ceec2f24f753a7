"""The graph description is complete: every node's executable, module and parameter file exist."""

import ast
import configparser
import importlib.util
import re
from pathlib import Path

import pytest
import yaml

from tdcr_bringup.graphs import graph_names, load_graph
from tdcr_core.resources import node_parameters

ROOT = Path(__file__).resolve().parents[2]


def _console_scripts(package):
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / package / "setup.cfg")
    lines = cfg.get("options.entry_points", "console_scripts", fallback="").split("\n")
    return dict(re.fullmatch(r"(\w+) = ([\w.]+):main", line).groups() for line in lines if line.strip())


@pytest.mark.parametrize("graph", graph_names())
def test_every_node_of_the_graph_exists(graph):
    specs = load_graph(graph)
    assert specs, f"graph {graph} has no nodes"
    assert len({s.name for s in specs}) == len(specs), "two nodes with the same name"
    for spec in specs:
        scripts = _console_scripts(spec.package)
        assert scripts.get(spec.executable) == spec.module, (
            f"{spec.package}/{spec.executable} is not registered as a console script for {spec.module}")
        assert importlib.util.find_spec(spec.module) is not None, f"module {spec.module} missing"
        for path in spec.parameter_files:
            document = yaml.safe_load(Path(path).read_text())
            assert f"/**/{spec.name}" in document, f"{path} must hold `/**/{spec.name}: ros__parameters:`"
            node_parameters(document, spec.name)


def test_ros_args_carry_name_namespace_files_and_overrides():
    spec = load_graph("sim_neural", namespace="/lab")[0]
    args = spec.ros_args({"payload": 0.1, "autostart": True})
    assert args[:5] == ["--ros-args", "-r", f"__node:={spec.name}", "-r", "__ns:=/lab"]
    assert "--params-file" in args and "payload:=0.1" in args and "autostart:=true" in args
    assert "plant_config:=''" in spec.ros_args({"plant_config": ""})


def test_launch_file_reads_the_same_description():
    source = (ROOT / "tdcr_bringup" / "launch" / "graph.launch.py").read_text()
    tree = ast.parse(source)
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                and node.module == "tdcr_bringup.graphs" for alias in node.names}
    assert {"load_graph", "graph_names"} <= imported


@pytest.mark.parametrize("package", ["tdcr_sim", "tdcr_driver", "tdcr_mocap_bridge", "tdcr_controller", "tdcr_training",
                                     "tdcr_bringup"])
def test_console_scripts_install_where_ros2_run_looks(package):
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / package / "setup.cfg")
    assert cfg["develop"]["script_dir"] == f"$base/lib/{package}"
    assert cfg["install"]["install_scripts"] == f"$base/lib/{package}"
    for module in _console_scripts(package).values():
        assert importlib.util.find_spec(module) is not None, f"console script target {module} missing"


def test_unknown_graph_is_a_clear_error():
    with pytest.raises(KeyError, match="known graphs"):
        load_graph("nonexistent")
