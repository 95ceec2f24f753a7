"""Stress run for the driver's watchdog (prints figures; never run in CI).

    python -m benchmarks.watchdog_stress                         # 60 s, sim_neural, 2 torch threads, churn
    python -m benchmarks.watchdog_stress --duration 30 --graph sim_jacobian --torch-threads 4

Runs the simulated graph (tdcr_bringup.graphs, the driver autostarted, the controller enabled)
on a ROS domain of its own and loads the machine while it runs: a process that keeps
`--torch-threads` torch threads busy with matrix products, the neural controller with as many
threads, and a churn process whose nodes join and leave the graph every `--churn-period`
seconds (each in a new DDS participant, with a motor_state subscription and a default-QoS
motor_command publisher, so the driver's graph lookups see endpoints come and go). It stops by
itself after `--duration` seconds and prints:

- the driver's tick thread as the observer sees it: gaps between motor_state stamps (a stalled
  tick thread leaves a gap; > 3 periods counted) and between their arrivals;
- the command ages the driver reports (DriverStatus.command_age, while enabled and not stopped
  for another reason), and the watchdog trips in the driver's log with their ages;
- the driver's own tick timing over the whole run (its log line at shutdown) and its tick-thread
  stalls (a tick more than 3 periods after the previous one), each with the part of it the thread
  was runnable but waiting for a CPU (Linux schedstat): all of it is an overloaded machine, little
  of it a thread blocked in the process (the GIL, a lock);
- how long a graph query (get_publishers_info_by_topic, the driver's sender lookup) takes in
  the observer under the same churn: p50 / max.
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import command_line, describe
from benchmarks.soak import SHIPPED_MODEL, _empty_domain, enable_when_up
from tdcr_core.observation import DT
from tdcr_core.topics import DRIVER_STATUS, MOTOR_COMMAND, MOTOR_STATE, NAMESPACE
from tdcr_testing.graph_helpers import stamp_ns

_BURNER = """
import sys, time, torch
torch.set_num_threads(int(sys.argv[1]))
a = torch.randn(512, 512)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    a = torch.tanh(a @ a / 512.0)
"""

_CHURN = """
import sys, time, rclpy
from rclpy.qos import qos_profile_sensor_data
from tdcr_core.topics import MOTOR_COMMAND, MOTOR_STATE, NAMESPACE
from tdcr_msgs.msg import MotorCommand, MotorState
period, end, topics = float(sys.argv[1]), time.monotonic() + float(sys.argv[2]), sys.argv[3].split(",")
k = 0
while time.monotonic() < end:
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(f"churn_{k}", namespace=NAMESPACE, context=context)
    if MOTOR_STATE in topics:
        node.create_subscription(MotorState, MOTOR_STATE, lambda m: None, qos_profile_sensor_data)
    if MOTOR_COMMAND in topics:
        node.create_publisher(MotorCommand, MOTOR_COMMAND, 10)
    time.sleep(period)
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    k += 1
"""

WATCHDOG_LINE = re.compile(r"watchdog: no command for (\d+) ms")
TIMING_LINE = re.compile(r"tick timing over .*")
STALL_LINE = re.compile(r"tick thread stalled: (\d+) ms since the previous tick(?:, (\d+) ms of it runnable)?")


def run(graph, duration, torch_threads, churn_period, log_dir, domain_id=None, startup_timeout=120.0,
        churn_topics=(MOTOR_STATE, MOTOR_COMMAND)):
    """Run the loaded graph for `duration` s after the controller is enabled; returns the figures."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from tdcr_bringup.graphs import GraphProcesses, load_graph
    from tdcr_driver import driver_core
    from tdcr_msgs.msg import DriverStatus, MotorState

    log_dir = Path(log_dir)
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    controller = "neural_controller" if graph == "sim_neural" else "jacobian_controller"
    overrides = {"driver_sim": {"autostart": True}, "reference": {"trajectory": "structured", "seed": 0,
                                                                  "duration": float(duration) + 30.0}}
    if graph == "sim_neural":
        overrides["neural_controller"] = {"model_dir": str(SHIPPED_MODEL), "threads": int(torch_threads)}
    context, node, executor = _empty_domain(domain_id)
    env["ROS_DOMAIN_ID"] = str(context.get_domain_id())
    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
    ticks, ages, queries = [], [], []
    node.create_subscription(MotorState, MOTOR_STATE, lambda m: ticks.append((stamp_ns(m.header),
                                                                              time.monotonic_ns())), qos)

    def on_status(msg):
        if msg.enabled and msg.stop_reason in (driver_core.RUNNING, driver_core.WATCHDOG):
            ages.append(msg.command_age)

    node.create_subscription(DriverStatus, DRIVER_STATUS, on_status, qos)
    topic = f"{NAMESPACE}/{MOTOR_COMMAND}"

    def query():
        start = time.perf_counter()
        node.get_publishers_info_by_topic(topic)
        queries.append(time.perf_counter() - start)

    node.create_timer(0.1, query)
    processes = GraphProcesses(load_graph(graph), env=env, log_dir=log_dir, overrides=overrides)
    processes.start()
    load = []
    try:
        enable_when_up(executor, node, controller, processes, lambda: bool(ticks), startup_timeout, log_dir)
        started = time.monotonic_ns()
        for code, args in ((_BURNER, [str(torch_threads), str(duration)]),
                           (_CHURN, [str(churn_period), str(duration), ",".join(churn_topics) or "-"])):
            load.append(subprocess.Popen([sys.executable, "-c", code, *args], env=env,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        end = time.monotonic() + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        dead = processes.dead()
    finally:
        for proc in load:
            proc.terminate()
            proc.wait(10)
        processes.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    driver_log = (log_dir / "driver.log").read_text(errors="replace") if (log_dir / "driver.log").exists() else ""
    loaded = np.array([t for t in ticks if t[1] >= started], np.int64).reshape(-1, 2)
    stamp_gaps = np.diff(loaded[:, 0]) * 1e-6 if len(loaded) > 1 else np.zeros(0)
    arrival_gaps = np.diff(loaded[:, 1]) * 1e-6 if len(loaded) > 1 else np.zeros(0)
    ages = np.array(ages) * 1e3
    queries = np.array(queries) * 1e3
    timing = TIMING_LINE.findall(driver_log)
    return {
        "graph": graph, "duration_s": duration, "torch_threads": torch_threads, "churn_period_s": churn_period,
        "churn_topics": list(churn_topics),
        "load_average": os.getloadavg()[0], "ticks": len(loaded), "dead": dead,
        "stamp_gap_max_ms": float(stamp_gaps.max()) if stamp_gaps.size else None,
        "stamp_gaps_over_3_periods": int(np.sum(stamp_gaps > 3e3 * DT)),
        "arrival_gap_max_ms": float(arrival_gaps.max()) if arrival_gaps.size else None,
        "command_age_p99_ms": float(np.percentile(ages[np.isfinite(ages)], 99)) if np.isfinite(ages).any() else None,
        "command_age_max_ms": float(ages[np.isfinite(ages)].max()) if np.isfinite(ages).any() else None,
        "watchdog_trips_ms": [int(v) for v in WATCHDOG_LINE.findall(driver_log)],
        "driver_timing": timing[-1] if timing else None,
        # (stall, of it runnable but waiting for a CPU) [ms], from the driver's log (throttled to 1/s)
        "tick_stalls_ms": [(int(a), int(b) if b else None) for a, b in STALL_LINE.findall(driver_log)],
        "graph_query_ms": {"p50": float(np.median(queries)), "max": float(queries.max())} if queries.size else None,
        "log_dir": str(log_dir),
    }


def _shown(value):
    """A figure as the report shows it: floats to 4 significant digits, also inside lists and dicts."""
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{key}: {_shown(item)}" for key, item in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_shown(item) for item in value) + "]"
    return str(value)


def write_report(figures, directory, command, machine):
    """<directory>/report.md (every figure, with the command and the machine) and figures.json."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    kept = {key: value for key, value in figures.items() if key != "log_dir"}
    (directory / "figures.json").write_text(json.dumps(kept, indent=1) + "\n")
    lines = ["# Stress run of the driver's watchdog", "", f"Written by `{command}` on {machine} at the start "
             "(benchmarks/watchdog_stress.py says what each figure is).", "", "| figure | value |", "|---|---|"]
    lines += [f"| {key} | {_shown(value)} |" for key, value in kept.items()]
    (directory / "report.md").write_text("\n".join(lines) + "\n")
    return directory / "report.md"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--graph", default="sim_neural", choices=("sim_neural", "sim_jacobian"))
    parser.add_argument("--duration", type=float, default=60.0, help="[s] loaded run after enable")
    parser.add_argument("--torch-threads", type=int, default=2)
    parser.add_argument("--churn-period", type=float, default=0.5, help="[s] each churn node's life")
    parser.add_argument("--churn-topics", default=f"{MOTOR_STATE},{MOTOR_COMMAND}",
                        help="what each churn node has: a motor_state subscription, a motor_command publisher, "
                             "both (comma-separated) or neither ('')")
    parser.add_argument("--domain-id", type=int, default=None)
    parser.add_argument("--log-dir", default=None)
    parser.add_argument("--report", type=Path, default=None,
                        help="also write report.md and figures.json into this directory")
    args = parser.parse_args(argv)
    if not (args.duration > 0 and args.torch_threads >= 1 and args.churn_period > 0):
        parser.error("--duration and --churn-period must be positive, --torch-threads at least 1")
    log_dir = args.log_dir or tempfile.mkdtemp(prefix="watchdog_stress_")
    machine = describe()  # before the run loads the machine
    figures = run(args.graph, args.duration, args.torch_threads, args.churn_period, log_dir, args.domain_id,
                  churn_topics=tuple(t for t in args.churn_topics.split(",") if t))
    for key, value in figures.items():
        print(f"{key}: {value}")
    if args.report:
        command = command_line("benchmarks.watchdog_stress", argv)
        print(f"report: {write_report(figures, args.report, command, machine)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
