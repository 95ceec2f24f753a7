"""The one description of each ROS graph (config/graphs.yaml), for launch files and the runner.

`load_graph(name)` gives the node specifications, in tdcr_core.topics.NAMESPACE unless another
namespace is given; launch files turn them into launch_ros actions, and `GraphProcesses` starts
them as `python -m <module> --ros-args ...` processes where ros2cli and launch are not installed.
"""

import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from tdcr_core.resources import config_path
from tdcr_core.topics import NAMESPACE


@dataclass
class NodeSpec:
    """One node of a graph: what to start, under which name and namespace, with which parameters."""

    key: str
    name: str
    package: str
    executable: str
    module: str
    namespace: str
    parameter_files: list = field(default_factory=list)  # absolute paths
    parameters: dict = field(default_factory=dict)
    remappings: dict = field(default_factory=dict)
    lifecycle: bool = False

    def ros_args(self, overrides=None):
        """Command-line ROS arguments equivalent to what the launch file passes."""
        args = ["--ros-args", "-r", f"__node:={self.name}", "-r", f"__ns:={self.namespace}"]
        for path in self.parameter_files:
            args += ["--params-file", str(path)]
        for key, value in {**self.parameters, **(overrides or {})}.items():
            args += ["-p", f"{key}:={_param_literal(value)}"]
        for source, target in self.remappings.items():
            args += ["-r", f"{source}:={target}"]
        return args


def _param_literal(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_param_literal(v) for v in value) + "]"
    if value == "":
        return "''"  # rcl refuses `name:=` with nothing after it
    return str(value)


def _description(path=None):
    path = Path(path) if path else config_path("tdcr_bringup", "graphs.yaml")
    with open(path) as f:
        return yaml.safe_load(f)


def graph_names(path=None) -> list[str]:
    """The names of the graphs of config/graphs.yaml (or of the description at `path`)."""
    return sorted(_description(path)["graphs"])


def load_graph(name: str, path=None, namespace: str | None = None) -> list[NodeSpec]:
    """Node specifications of graph `name` in `namespace` (default NAMESPACE), parameter files
    resolved to absolute paths."""
    desc = _description(path)
    if name not in desc["graphs"]:
        raise KeyError(f"unknown graph {name!r}; known graphs: {', '.join(sorted(desc['graphs']))}")
    specs = []
    for key in desc["graphs"][name]["nodes"]:
        node = desc["nodes"][key]
        files = []
        for ref in node.get("parameter_files", []):
            package, file_name = ref.split("/", 1)
            files.append(config_path(package, file_name))
        specs.append(NodeSpec(
            key=key, name=node["name"], package=node["package"], executable=node["executable"],
            module=node["module"], namespace=namespace or NAMESPACE,
            parameter_files=files, parameters=dict(node.get("parameters") or {}),
            remappings=dict(node.get("remappings") or {}), lifecycle=bool(node.get("lifecycle", False)),
        ))
    return specs


class GraphProcesses:
    """Start the nodes of a graph as processes; stop them in reverse order (SIGINT first)."""

    def __init__(self, specs, env=None, log_dir=None, overrides=None):
        self.specs = specs
        self.env = dict(env or os.environ)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.log_dir = Path(log_dir) if log_dir else None
        self.overrides = overrides or {}
        self.processes = {}

    def start(self):
        """Start every node's process (output to log_dir/<name>.log when given); returns self."""
        for spec in self.specs:
            cmd = [sys.executable, "-m", spec.module, *spec.ros_args(self.overrides.get(spec.key))]
            out = subprocess.DEVNULL
            if self.log_dir:
                self.log_dir.mkdir(parents=True, exist_ok=True)
                out = open(self.log_dir / f"{spec.name}.log", "wb")
            self.processes[spec.key] = subprocess.Popen(
                cmd, env=self.env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        return self

    def dead(self):
        """Keys of nodes whose process has exited."""
        return [key for key, proc in self.processes.items() if proc.poll() is not None]

    def stop(self, timeout=5.0):
        """SIGINT to every node, last started first; SIGKILL to one still running after `timeout` s."""
        for key in reversed(list(self.processes)):
            proc = self.processes[key]
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.processes.values():
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
