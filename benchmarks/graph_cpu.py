"""CPU time of every node process of a running simulated graph, per control tick (prints figures;
never run in CI).

    python -m benchmarks.graph_cpu                          # sim_jacobian, 30 s
    python -m benchmarks.graph_cpu --graph sim_neural --seconds 60

Starts the graph's nodes (tdcr_bringup.graphs), enables the controller on a structured reference
and, after a warm-up, reads each process's user + system CPU time (/proc/<pid>/stat) at the start
and the end of the window. The figure per node is CPU milliseconds per 20 ms tick, which does not
depend much on what else runs (a node that takes 10 ms of CPU per tick uses half a core), and its
sum over the graph against the machine's cores says how close the loop is to saturating it.
"""

import argparse
import os
import tempfile
import time
from pathlib import Path

from benchmarks.soak import SHIPPED_MODEL, _empty_domain, enable_when_up
from tdcr_core.observation import DT
from tdcr_core.topics import MOTOR_STATE
from tdcr_testing.graph_helpers import stamp_ns

WARMUP = 5.0  # [s] after enable, before the window starts


def cpu_seconds(pid):
    """User + system CPU time [s] of a process so far, None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime (fields 14, 15)


def measure(graph="sim_jacobian", seconds=30.0, model_dir=None, startup_timeout=120.0):
    """{node key: CPU ms per tick} over `seconds` of the running graph, and the ticks seen."""
    import rclpy

    from tdcr_bringup.graphs import GraphProcesses, load_graph
    from tdcr_msgs.msg import MotorState

    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    log_dir = Path(tempfile.mkdtemp(prefix="graph_cpu_"))
    controller = "neural_controller" if graph == "sim_neural" else "jacobian_controller"
    overrides = {"driver_sim": {"autostart": True},
                 "reference": {"trajectory": "structured", "seed": 0, "duration": seconds + 3 * WARMUP}}
    if graph == "sim_neural":
        overrides["neural_controller"] = {"model_dir": str(Path(model_dir or SHIPPED_MODEL).resolve())}
    context, node, executor = _empty_domain()
    env["ROS_DOMAIN_ID"] = str(context.get_domain_id())
    ticks = []
    node.create_subscription(MotorState, MOTOR_STATE, lambda m: ticks.append(stamp_ns(m.header)), 100)
    processes = GraphProcesses(load_graph(graph), env=env, log_dir=log_dir, overrides=overrides)
    processes.start()
    try:
        enable_when_up(executor, node, controller, processes, lambda: bool(ticks), startup_timeout, log_dir)
        end = time.monotonic() + WARMUP
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        start = {key: cpu_seconds(proc.pid) for key, proc in processes.processes.items()}
        own_start, first_tick = time.process_time(), len(ticks)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        stop = {key: cpu_seconds(proc.pid) for key, proc in processes.processes.items()}
        own = time.process_time() - own_start
        count = len(ticks) - first_tick
        dead = processes.dead()
    finally:
        processes.stop()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if dead:
        raise RuntimeError(f"nodes died during the run: {dead} (logs in {log_dir})")
    per_tick = {key: 1e3 * (stop[key] - start[key]) / max(count, 1) for key in start}
    return per_tick, count, 1e3 * own / max(count, 1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--graph", default="sim_jacobian", choices=["sim_jacobian", "sim_neural"])
    parser.add_argument("--seconds", type=float, default=30.0, help="measured window after the warm-up")
    parser.add_argument("--model-dir", type=Path, help="exported model for sim_neural (default: the shipped one)")
    args = parser.parse_args(argv)
    per_tick, count, observer = measure(args.graph, args.seconds, args.model_dir)
    cores = os.cpu_count()
    print(f"{args.graph}: {count} ticks in {args.seconds:.0f} s ({count * DT / args.seconds:.2f} of the 50 Hz ticks), "
          f"{cores} cores")
    print(f"{'node':<22} {'CPU ms / tick':>13} {'share of a core':>16}")
    for key, ms in sorted(per_tick.items(), key=lambda item: -item[1]):
        print(f"{key:<22} {ms:13.2f} {ms / (1e3 * DT):16.0%}")
    total = sum(per_tick.values())
    print(f"{'graph':<22} {total:13.2f} {total / (1e3 * DT):16.0%}  ({total / (1e3 * DT) / cores:.0%} of the machine)")
    print(f"{'(this observer)':<22} {observer:13.2f} {observer / (1e3 * DT):16.0%}")


if __name__ == "__main__":
    main()
