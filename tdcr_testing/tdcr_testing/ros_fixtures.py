"""Fixtures shared by all tests (every test directory's conftest.py imports them): isolated ROS 2 graphs.

Every test that touches ROS gets its own ROS_DOMAIN_ID and localhost-only discovery, so tests
running at the same time (or another graph on this machine) cannot see each other's topics: the
domain is one that no DDS participant on this host listens on yet.
"""

import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

_used_domains = set()
# RTPS well-known ports (DDSI-RTPS 9.6.1.1, as Fast DDS binds them): participant p of domain d
# takes the discovery (metatraffic unicast) port 7400 + 250 d + 10 + 2 p.
PARTICIPANTS_CHECKED = 16


def _domain_in_use(domain):
    """True when a DDS participant on this host (another test run, a demo) is on `domain`."""
    for participant in range(PARTICIPANTS_CHECKED):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("", 7400 + 250 * domain + 10 + 2 * participant))
            except OSError:
                return True
    return False


def _free_domain_id():
    # 1..100 stays inside the range for which Fast DDS computes valid ports on Linux.
    candidates = [domain for domain in range(1, 101) if domain not in _used_domains]
    random.Random(os.getpid() * 1000 + time.time_ns()).shuffle(candidates)
    for domain in candidates:
        if not _domain_in_use(domain):
            _used_domains.add(domain)
            return domain
    raise RuntimeError("no ROS domain in 1..100 is free on this host")


@pytest.fixture
def ros_domain_id():
    """A ROS domain id in 1..100 that no DDS participant on this host uses, for one test.

    Given back at teardown (after the test's nodes and context are gone, as fixtures tear down in
    reverse order), so a long session (`--count 3`) does not run out of the 100 domains; a
    participant still lingering on it is seen by the port probe before the domain is reused."""
    domain = _free_domain_id()
    yield domain
    _used_domains.discard(domain)


@pytest.fixture
def ros_env(ros_domain_id):
    """Environment for node subprocesses: unique domain, discovery limited to this host."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(ros_domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    return env


@pytest.fixture
def ros_context(ros_domain_id, monkeypatch):
    """An initialised rclpy context on the test's domain; shut down after the test."""
    import rclpy

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain_id)
    yield context
    if context.ok():
        rclpy.shutdown(context=context)


class NodeProcess:
    """A node started as `python -m module --ros-args ...`; its output goes to a log file."""

    def __init__(self, module, args, env, log_path):
        self.module = module
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            env=env, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True,
        )

    def output(self):
        """Everything the node printed so far (stdout and stderr)."""
        self._log.flush()
        return Path(self.log_path).read_text(errors="replace")

    def alive(self):
        """True while the process runs."""
        return self.proc.poll() is None

    def stop(self, sig=signal.SIGINT, timeout=5.0):
        """Stop the node (SIGINT first, as Ctrl-C would); returns its exit code."""
        if self.alive():
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout)
        self._log.close()
        return self.proc.returncode

    def dds_shared_memory(self):
        """The Fast DDS shared-memory files the process has mapped (none when it sends over UDP only)."""
        with open(f"/proc/{self.proc.pid}/maps") as maps:
            return sorted({line.split()[-1] for line in maps if "/dev/shm/fastrtps" in line})

    def kill(self):
        """kill -9, as a crash would."""
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5.0)


@pytest.fixture
def launch_node(ros_env, tmp_path):
    """Start node processes on the test's domain: launch_node(module, *ros_args, params={...}).

    `params` become `-p name:=value` arguments; `params_file` a `--params-file`. All nodes are
    stopped at teardown.
    """
    started = []

    def _launch(module, *ros_args, params=None, params_file=None, name=None, namespace=None):
        args = ["--ros-args"]
        if name:
            args += ["-r", f"__node:={name}"]
        if namespace:
            args += ["-r", f"__ns:={namespace}"]
        if params_file:
            args += ["--params-file", str(params_file)]
        for key, value in (params or {}).items():
            if isinstance(value, bool):
                value = str(value).lower()
            args += ["-p", f"{key}:={value}"]
        args += list(ros_args)
        log = tmp_path / f"{module.rsplit('.', 1)[-1]}-{len(started)}.log"
        node = NodeProcess(module, args, ros_env, log)
        started.append(node)
        return node

    yield _launch
    for node in started:
        node.stop()


def spin_until(context, node, condition, timeout):
    """Spin `node` until condition() is true or timeout [s] passes; returns condition()."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout
    try:
        while not condition() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
    return condition()
