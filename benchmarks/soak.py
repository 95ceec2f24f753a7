"""Soak run of the full simulated graph at 50 Hz (prints figures; never run in CI).

    python -m benchmarks.soak                                   # sim_jacobian, 10 minutes
    python -m benchmarks.soak --duration 120 --graph sim_neural --model-dir tdcr_bringup/models/cpu
    python -m benchmarks.soak --graph sim_neural               # the shipped model (else the tiny test model)

Starts the graph's nodes as processes (tdcr_bringup.graphs, the description the launch files
read) on a ROS domain where no other node is seen (--domain-id to choose one), enables the
controller on a structured reference trajectory as long as the run, and watches from an
observer node in this process:

- missed ticks: gaps in the motor_state stamps (the driver skips a tick it cannot run in time),
  and ticks no motor_command answered;
- tick latency: motor_state stamp (the driver's clock at the tick) -> arrival of the command that
  answers it here, p50 / p99 / max, and the loop hop by hop with the driver's deadline misses
  (benchmarks/loop_timing.py; --report plots each hop's tail against the deadline);
- resident memory (VmRSS from /proc/<pid>/status) of every node process: after the warm-up, at the
  end and the peak, and the growth from the warm-up to the end;
- commands that are not finite, exceed u_max or break a section's zero sum (must be zero);
- nodes that died, the longest gap between two commands, the controller states and the driver's
  stop reasons seen.
"""

import argparse
import json
import os
import random
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from benchmarks.loop_timing import LoopTiming, plot_exceedance
from benchmarks.loop_timing import report as loop_report
from benchmarks.machine import command_line, describe
from tdcr_core.observation import DT
from tdcr_core.resources import SHIPPED_MODEL as SHIPPED_PACKAGE_PATH
from tdcr_core.resources import shipped_model_dir
from tdcr_core.topics import CONTROLLER_STATUS, DRIVER_STATUS, ENABLE_SERVICE, MOTOR_COMMAND, MOTOR_STATE, NAMESPACE
from tdcr_testing.graph_helpers import command_violations, stamp_ns

WARMUP = 10.0  # [s] after enable: memory baseline, latency counted from here
SHIPPED_MODEL = shipped_model_dir()
MEMORY_PERIOD = 5.0  # [s]
# The statuses are counted from the graph's start: the driver reports `watchdog` until the first command.
STOP_REASONS_SINCE = "from the start, `watchdog` until the first command"


def resident_memory(pid):
    """VmRSS of a process [bytes], None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


class _TempDirs:
    """The mktemp() of pytest's tmp_path_factory, for tdcr_testing/tdcr_testing/tiny_model.py outside pytest."""

    def __init__(self, root):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def mktemp(self, name):
        return Path(tempfile.mkdtemp(prefix=f"{name}_", dir=self.root))


def _empty_domain(domain_id=None, tries=10, listen=2.0):
    """(context, observer node, executor) on a ROS domain where no other node is seen: the given
    one, or a random one of 1..100 (graphs of other users on this host would mix into the figures)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    for _ in range(tries if domain_id is None else 1):
        domain = domain_id if domain_id is not None else random.randint(1, 100)
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain)
        node = rclpy.create_node("soak_observer", namespace=NAMESPACE, context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        end = time.monotonic() + listen
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        others = [name for name in node.get_node_names() if name != "soak_observer"]
        if not others:
            return context, node, executor
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    raise RuntimeError(f"ROS domain {domain} is in use by {others}; choose a free one")


def enable_when_up(executor, node, controller, processes, ready, startup_timeout, log_dir):
    """Spin `node` until the controller's ~/enable service is there and ready() (e.g. ticks came),
    then enable the controller; RuntimeError when the graph does not come up or refuses."""
    from std_srvs.srv import SetBool

    client = node.create_client(SetBool, f"{controller}/{ENABLE_SERVICE}")
    deadline = time.monotonic() + startup_timeout
    while not (client.service_is_ready() and ready()):
        if time.monotonic() > deadline or processes.dead():
            raise RuntimeError(f"graph did not come up (dead: {processes.dead()}; logs in {log_dir})")
        executor.spin_once(timeout_sec=0.1)
    future = client.call_async(SetBool.Request(data=True))
    executor.spin_until_future_complete(future, timeout_sec=10.0)
    if not (future.done() and future.result().success):
        raise RuntimeError(f"{controller} refused to enable (logs in {log_dir})")


def run_soak(graph="sim_jacobian", duration=600.0, model_dir=None, env=None, log_dir=None, startup_timeout=120.0,
             progress=print, domain_id=None):
    """Run the graph for `duration` seconds after enabling its controller; returns the figures (a dict).
    `domain_id`: the ROS domain (default: a random free one); `env`: the nodes' environment."""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from tdcr_bringup.graphs import GraphProcesses, load_graph
    from tdcr_msgs.msg import ControllerStatus, DriverStatus, MotorCommand, MotorState

    env = dict(env or os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    log_dir = Path(log_dir or tempfile.mkdtemp(prefix="soak_"))
    controller = "neural_controller" if graph == "sim_neural" else "jacobian_controller"
    overrides = {"driver_sim": {"autostart": True},
                 "reference": {"trajectory": "structured", "seed": 0, "duration": float(duration) + WARMUP}}
    if graph == "sim_neural":
        if model_dir is None and (SHIPPED_MODEL / "metadata.json").is_file():
            model_dir = SHIPPED_MODEL
        elif model_dir is None:
            from tdcr_testing.tiny_model import tiny_model_dir

            model_dir = tiny_model_dir(_TempDirs(log_dir))
        overrides["neural_controller"] = {"model_dir": str(Path(model_dir).resolve())}

    context, node, executor = _empty_domain(domain_id)
    env["ROS_DOMAIN_ID"] = str(context.get_domain_id())
    timing = LoopTiming(node)
    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
    ticks, commands, states, reasons = [], [], Counter(), Counter()
    violations = []

    def on_command(msg):
        u = np.array(msg.velocity)
        commands.append((time.time_ns(), stamp_ns(msg.header), bool(np.any(u))))
        violations.extend(command_violations([u]))

    node.create_subscription(MotorState, MOTOR_STATE, lambda m: ticks.append(stamp_ns(m.header)), qos)
    node.create_subscription(MotorCommand, MOTOR_COMMAND, on_command, qos)
    node.create_subscription(ControllerStatus, CONTROLLER_STATUS, lambda m: states.update([m.state]), qos)
    node.create_subscription(DriverStatus, DRIVER_STATUS, lambda m: reasons.update([m.stop_reason or "running"]),
                             qos)
    processes = GraphProcesses(load_graph(graph), env=env, log_dir=log_dir, overrides=overrides)
    processes.start()
    memory = {key: [] for key in processes.processes}
    try:
        enable_when_up(executor, node, controller, processes, lambda: bool(ticks), startup_timeout, log_dir)
        enabled = time.monotonic()
        counted_from = time.time_ns() + int(min(WARMUP, duration / 2) * 1e9)
        end = enabled + duration
        next_sample, next_report = enabled + min(WARMUP, duration / 2), enabled + 60.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            if not timing.recording and time.time_ns() >= counted_from:
                timing.start()
            if now >= next_sample:
                for key, proc in processes.processes.items():
                    memory[key].append(resident_memory(proc.pid))
                next_sample = now + MEMORY_PERIOD
            if now >= next_report:
                progress(f"  {now - enabled:5.0f} s: {len(commands)} commands, dead: {processes.dead() or 'none'}")
                next_report = now + 60.0
        dead = processes.dead()
        timing.stop()
    finally:
        processes.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    figures = _figures(graph, duration, ticks, commands, counted_from, memory, violations, dead, states, reasons,
                       log_dir)
    figures["loop"] = timing.summary()
    figures["hop_samples"] = timing.hop_samples()  # for the report's plot, not for figures.json
    if graph == "sim_neural":
        figures["model"] = _model_name(model_dir)
    return figures


def _model_name(model_dir):
    """The model directory (relative to here where it is below) and the sha256 of its policy."""
    from tdcr_core.artifacts import ModelMetadata

    path = Path(model_dir).resolve()
    if path == SHIPPED_MODEL.resolve():
        name = "/".join(SHIPPED_PACKAGE_PATH)
    else:
        name = str(path.relative_to(Path.cwd())) if path.is_relative_to(Path.cwd()) else str(path)
    policy = ModelMetadata.read(path).policy
    return f"`{name}`" + (f" (policy sha256 {policy.sha256[:12]})" if policy else "")


def _figures(graph, duration, ticks, commands, counted_from, memory, violations, dead, states, reasons, log_dir):
    ticks = np.array(sorted(set(ticks)), np.int64)
    ticks = ticks[ticks >= counted_from]
    answered = {}
    for received, stamp, _ in commands:
        answered.setdefault(stamp, received)
    gaps = np.diff(ticks) * 1e-9 if len(ticks) > 1 else np.zeros(0)
    skipped = int(np.sum(np.maximum(np.round(gaps / DT) - 1, 0)))
    latency = np.array([answered[t] - t for t in ticks if t in answered]) * 1e-6  # [ms]
    received = np.array([r for r, _, _ in commands if r >= counted_from], np.int64)
    command_gap = float(np.diff(received).max() * 1e-9) if len(received) > 1 else float("inf")
    rss = {}
    for key, samples in memory.items():
        values = [v for v in samples if v is not None]
        if values:
            rss[key] = {"start_mb": values[0] / 2**20, "end_mb": values[-1] / 2**20, "peak_mb": max(values) / 2**20,
                        "growth_mb": (values[-1] - values[0]) / 2**20}
    return {
        "graph": graph, "duration_s": duration, "ticks": len(ticks), "skipped_ticks": skipped,
        "unanswered_ticks": int(sum(t not in answered for t in ticks[:-5])),
        "latency_ms": {"p50": float(np.median(latency)), "p99": float(np.percentile(latency, 99)),
                       "max": float(latency.max())} if len(latency) else None,
        "commands": len(commands), "moving_commands": int(sum(m for _, _, m in commands)),
        "longest_command_gap_s": command_gap, "bad_commands": len(violations), "dead_nodes": dead,
        "rss": rss, "controller_states": dict(states), "driver_stop_reasons": dict(reasons), "log_dir": str(log_dir),
    }


def report(figures):
    f = figures
    lines = [f"soak {f['graph']}: {f['duration_s']:.0f} s at 50 Hz (figures from {WARMUP:.0f} s after enable)",
             f"  ticks {f['ticks']}, skipped by the driver {f['skipped_ticks']}, unanswered {f['unanswered_ticks']}"]
    if f["latency_ms"]:
        lat = f["latency_ms"]
        lines.append(f"  tick latency (motor_state stamp -> motor_command here): p50 {lat['p50']:.2f} ms, "
                     f"p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms")
    if f.get("loop"):
        lines.append(loop_report(f["loop"]))
    lines.append(f"  commands {f['commands']} ({f['moving_commands']} non-zero), longest gap "
                 f"{f['longest_command_gap_s'] * 1e3:.0f} ms; non-finite or out-of-limit: {f['bad_commands']}")
    lines.append(f"  dead nodes: {', '.join(f['dead_nodes']) or 'none'}")
    for key, m in f["rss"].items():
        lines.append(f"  RSS {key:<20} {m['start_mb']:7.1f} -> {m['end_mb']:7.1f} MB (peak {m['peak_mb']:.1f}, "
                     f"growth {m['growth_mb']:+.1f} MB)")
    names = {0: "idle", 1: "running", 2: "hold", 3: "fault"}
    lines.append("  controller states: " + ", ".join(f"{names.get(k, k)} {v}" for k, v in
                                                   sorted(f["controller_states"].items())))
    lines.append(f"  driver stop reasons ({STOP_REASONS_SINCE}): "
                 + ", ".join(f"{k} {v}" for k, v in sorted(f["driver_stop_reasons"].items())))
    lines.append(f"  logs: {f['log_dir']}")
    return "\n".join(lines)


def write_report(figures, directory, command, machine):
    """<directory>/report.md (the figures as tables, with the command and the machine) and figures.json."""
    f, loop = figures, figures.get("loop") or {}
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    kept = {key: value for key, value in f.items() if key not in ("log_dir", "hop_samples")}
    (directory / "figures.json").write_text(json.dumps(kept, indent=1) + "\n")
    lat, hops = f["latency_ms"], loop.get("hops", {})
    sampled, pose = hops.get("driver: tick -> motor_command (sampled)"), hops.get("tick -> tip_pose")
    misses = loop.get("deadline_misses")
    pose_p99 = "-" if not pose else f"{pose['p99']:.2f} ms"
    model = f" with the model {f['model']}" if f.get("model") else ""

    def three(stats):
        return "-" if not stats else f"{stats['p50']:.2f} / {stats['p99']:.2f} / {stats['max']:.2f} ms"

    lines = [f"# Soak of the simulated graph {f['graph']}", "",
             f"Written by `{command}` ({f['duration_s']:.0f} s at 50 Hz{model}; figures from {WARMUP:.0f} s after "
             f"enable on) on {machine} at the start.", "",
             "| ticks (skipped by the driver) | unanswered | deadline misses at the driver | tick -> motor_command "
             "here p50 / p99 / max | the driver's sample p50 / p99 / max | tick -> tip_pose p99 | answered here "
             "after the next tick (at a lost frame) | bad commands | dead nodes | largest RSS growth of a node |",
             "|---|---|---|---|---|---|---|---|---|---|",
             f"| {f['ticks']} ({f['skipped_ticks']}) | {f['unanswered_ticks']} | "
             + ("-" if misses is None else f"{misses} ({100.0 * misses / max(loop['ticks'], 1):.2f} %)")
             + f" | {three(lat)} | {three(sampled)} | {pose_p99}"
             + f" | {loop.get('answers_after_next_tick_here', '-')} ({loop.get('late_answers_lost_frame', '-')}) | "
             f"{f['bad_commands']} | {', '.join(f['dead_nodes']) or 'none'} | "
             f"{max((m['growth_mb'] for m in f['rss'].values()), default=0.0):+.1f} MB |", "",
             "Latency: the motor_state stamp (the driver's tick) to the arrival of the answering motor_command in an "
             "observer process; the driver's sample is its own delay of the newest command, taken with each "
             "driver_status that reports no new deadline miss (so it leaves the late answers out).", "",
             f"## The loop hop by hop ({loop.get('ticks', 0)} ticks, benchmarks/loop_timing.py)", "",
             "| hop | n | p50 [ms] | p99 [ms] | max [ms] |", "|---|---|---|---|---|"]
    lines += [f"| {name} | " + ("- | - | - | - |" if s is None else
                                f"{s['n']} | {s['p50']:.2f} | {s['p99']:.2f} | {s['max']:.2f} |")
              for name, s in hops.items()]
    lines += ["", f"A mocap frame was lost at {loop.get('ticks_lost_frame', 0)} ticks (the frames around the tick more "
              "than 1.75 camera periods apart).", ""]
    if f.get("hop_samples"):
        plot_exceedance(f["hop_samples"], directory / "latency.png",
                        f"{f['graph']}, {f['duration_s']:.0f} s: how many ticks each hop keeps waiting")
        lines += ["![latency.png](latency.png)", ""]
    lines += ["## Nodes", "",
              "| node | RSS after the warm-up [MB] | at the end | peak | growth |", "|---|---|---|---|---|"]
    lines += [f"| {key} | {m['start_mb']:.1f} | {m['end_mb']:.1f} | {m['peak_mb']:.1f} | {m['growth_mb']:+.1f} |"
              for key, m in f["rss"].items()]
    names = {0: "idle", 1: "running", 2: "hold", 3: "fault"}
    lines += ["", "Controller statuses: " + ", ".join(f"{names.get(k, k)} {v}" for k, v in
                                                     sorted(f["controller_states"].items()))
              + f"; driver stop reasons ({STOP_REASONS_SINCE}): "
              + ", ".join(f"{k} {v}" for k, v in sorted(f["driver_stop_reasons"].items()))
              + f"; longest gap between two commands {f['longest_command_gap_s'] * 1e3:.0f} ms.", ""]
    (directory / "report.md").write_text("\n".join(lines))
    return directory / "report.md"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--graph", default="sim_jacobian", choices=["sim_jacobian", "sim_neural"])
    parser.add_argument("--duration", type=float, default=600.0, help="[s] after the controller is enabled")
    parser.add_argument("--model-dir", type=Path, default=None,
                        help="exported model for sim_neural (default: tdcr_bringup/models/cpu, else the tiny "
                             "test model, built here)")
    parser.add_argument("--log-dir", type=Path, default=None)
    parser.add_argument("--domain-id", type=int, default=None, help="ROS domain (default: a random free one)")
    parser.add_argument("--report", type=Path, default=None,
                        help="also write report.md and figures.json into this directory (e.g. docs/results/cpu/soak)")
    args = parser.parse_args()
    machine = describe()  # before the graph loads the machine
    figures = run_soak(args.graph, args.duration, args.model_dir, log_dir=args.log_dir, domain_id=args.domain_id)
    print(report(figures))
    if args.report:
        print(f"report: {write_report(figures, args.report, command_line('benchmarks.soak'), machine)}")
    return 1 if figures["bad_commands"] or figures["dead_nodes"] else 0


if __name__ == "__main__":
    sys.exit(main())
