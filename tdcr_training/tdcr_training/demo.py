"""The main job: track a shape with the simulated robot over a real ROS graph, then report.

Brings up the `sim_neural` graph of config/graphs.yaml (driver in sim mode with simulated
mocap, mocap bridge, reference node, neural controller with the shipped cpu-preset model),
enables the controller, follows the tracking error live for a fixed time, stops everything
and writes an xy plot and an error summary.

    python -m tdcr_training.demo --shape O --speed 1.0 --duration 40
"""

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tdcr_controller.observation import rotation_error
from tdcr_training.graphs import GraphProcesses, load_graph

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "cpu"


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shape", default="O", help='reference shape: R, O, B, T or line (default O)')
    parser.add_argument("--speed", type=float, default=1.0, help="speed factor (1.0x is about 23 mm/s)")
    parser.add_argument("--duration", type=float, default=40.0, help="tracking time [s] after enabling")
    parser.add_argument("--payload", type=float, default=0.0, help="tip payload of the simulated robot [kg]")
    parser.add_argument("--controller", default="neural", choices=["neural", "hybrid", "feedback", "feedforward"],
                        help="neural policy (default) or a Jacobian baseline on the same topics")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="model directory for the neural controller")
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"), help="where the plot and summary go")
    parser.add_argument("--startup-timeout", type=float, default=60.0, help="seconds to wait for the graph")
    return parser.parse_args(argv)


def graph_for(args):
    if args.controller == "neural":
        name = "sim_neural"
        controller = {"neural_controller": {"model_dir": str(args.model.resolve())}}
    else:
        name = "sim_jacobian"
        controller = {"jacobian_controller": {"mode": args.controller}}
    overrides = {
        "driver_sim": {"autostart": True, "payload": args.payload},
        "reference": {"trajectory": args.shape, "speed": args.speed},
        **controller,
    }
    return name, overrides


class Monitor:
    """In-process observer: pairs each tick's tip pose with the target the reference set for it.

    The window published at tick k holds the desired poses from the next tick on, so the tip
    pose of a tick is compared with poses[0] of the newest window stamped before it (tick
    stamps jitter, so they are matched by order, not by adding dt).
    """

    def __init__(self, node, controller_name):
        from geometry_msgs.msg import PoseStamped

        from tdcr_controller.conversions import pose_to_arrays, reference_to_array
        from tdcr_msgs.msg import ControllerStatus, ReferenceWindow

        self._pose_to_arrays = pose_to_arrays
        self._reference_to_array = reference_to_array
        self.windows = []  # (tick stamp [ns], target pose (6,)) of recent reference windows
        self.rows = []  # (t, p (3,), phi (3,), target (6,))
        self.status = None
        self.tracking = False
        node.create_subscription(PoseStamped, "/tdcr/tip_pose", self._on_tip, 10)
        node.create_subscription(ReferenceWindow, "/tdcr/reference", self._on_reference, 10)
        node.create_subscription(ControllerStatus, "/tdcr/controller_status", self._on_status, 10)

    @staticmethod
    def _stamp_ns(header):
        return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec

    def _on_reference(self, msg):
        window = self._reference_to_array(msg)
        if len(window):
            self.windows = self.windows[-9:] + [(self._stamp_ns(msg.header), window[0])]

    def _on_tip(self, msg):
        tick = self._stamp_ns(msg.header)
        earlier = [target for stamp, target in self.windows if stamp < tick]
        if not earlier or not self.tracking:
            return
        target = earlier[-1]
        p, phi = self._pose_to_arrays(msg.pose)
        self.rows.append((tick * 1e-9, p, phi, target))

    def _on_status(self, msg):
        self.status = msg

    def errors(self):
        if not self.rows:
            return np.zeros(0), np.zeros(0)
        p = np.array([r[1] for r in self.rows])
        phi = np.array([r[2] for r in self.rows])
        target = np.array([r[3] for r in self.rows])
        return np.linalg.norm(p - target[:, :3], axis=1), rotation_error(phi, target[:, 3:])


def _call_enable(node, executor, service, timeout):
    from std_srvs.srv import SetBool

    client = node.create_client(SetBool, service)
    deadline = time.monotonic() + timeout
    while not client.service_is_ready():
        if time.monotonic() > deadline:
            raise TimeoutError(f"service {service} did not appear within {timeout:.0f} s")
        executor.spin_once(timeout_sec=0.1)
    future = client.call_async(SetBool.Request(data=True))
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    if not future.done() or not future.result().success:
        message = future.result().message if future.done() else "no answer"
        raise RuntimeError(f"{service} refused to enable: {message}")


def write_report(monitor, args, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    pos_err, rot_err = monitor.errors()
    p = np.array([r[1] for r in monitor.rows]) * 1e3
    target = np.array([r[3] for r in monitor.rows])[:, :3] * 1e3
    fig, ax = plt.subplots(figsize=(5, 5), dpi=110)
    ax.plot(target[:, 0], target[:, 1], "k--", lw=1, label="reference")
    ax.plot(p[:, 0], p[:, 1], "C3", lw=1.2, label=f"tip ({args.controller})")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f'"{args.shape}" at {args.speed:.1f}x, payload {args.payload * 1e3:.0f} g')
    ax.legend(loc="best")
    fig.tight_layout()
    fig.savefig(out / "xy.png")
    plt.close(fig)
    summary = {
        "shape": args.shape, "speed": args.speed, "payload_kg": args.payload, "controller": args.controller,
        "ticks": int(len(pos_err)),
        "position_error_mm": {"mean": float(np.mean(pos_err) * 1e3), "p95": float(np.percentile(pos_err, 95) * 1e3),
                              "max": float(np.max(pos_err) * 1e3)},
        "rotation_error_deg": {"mean": float(np.degrees(np.mean(rot_err))),
                               "max": float(np.degrees(np.max(rot_err)))},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(
        f"# Demo: \"{args.shape}\" at {args.speed:.1f}x, {args.controller}, payload {args.payload * 1e3:.0f} g\n\n"
        f"| ticks | mean position error | p95 | max | mean rotation error |\n|---|---|---|---|---|\n"
        f"| {summary['ticks']} | {summary['position_error_mm']['mean']:.2f} mm | "
        f"{summary['position_error_mm']['p95']:.2f} mm | {summary['position_error_mm']['max']:.2f} mm | "
        f"{summary['rotation_error_deg']['mean']:.2f} deg |\n\n![xy path](xy.png)\n")
    return summary


def main(argv=None):
    args = parse_args(argv)
    if args.controller == "neural" and not (args.model / "metadata.json").exists():
        raise SystemExit(f"no model in {args.model}: train one with `make reproduce` or pass --model")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    graph, overrides = graph_for(args)
    controller_node = "neural_controller" if args.controller == "neural" else "jacobian_controller"
    rclpy.init()
    node = rclpy.create_node("demo_monitor")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    monitor = Monitor(node, controller_node)
    processes = GraphProcesses(load_graph(graph), log_dir=args.out / "logs", overrides=overrides)
    print(f"[demo] starting graph {graph}: {', '.join(s.name for s in processes.specs)} (logs in {args.out / 'logs'})")
    processes.start()
    try:
        _call_enable(node, executor, f"/tdcr/{controller_node}/enable", args.startup_timeout)
        monitor.tracking = True
        start = time.monotonic()
        with tqdm(total=math.ceil(args.duration), unit="s", desc=f"tracking {args.shape}") as bar:
            while (elapsed := time.monotonic() - start) < args.duration:
                executor.spin_once(timeout_sec=0.05)
                if processes.dead():
                    raise RuntimeError(f"node(s) exited: {processes.dead()} (see {args.out / 'logs'})")
                if int(elapsed) > bar.n:
                    pos_err, _ = monitor.errors()
                    live = pos_err[-50:].mean() * 1e3 if len(pos_err) else float("nan")
                    state = monitor.status.reason if monitor.status and monitor.status.reason else "running"
                    bar.set_postfix_str(f"error {live:5.2f} mm, {state}")
                    bar.update(int(elapsed) - bar.n)
        monitor.tracking = False
    finally:
        processes.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    if not monitor.rows:
        raise SystemExit("no tracked ticks were received; see the node logs in " + str(args.out / "logs"))
    summary = write_report(monitor, args, args.out)
    print(f"[demo] {summary['ticks']} ticks: mean position error {summary['position_error_mm']['mean']:.2f} mm, "
          f"mean rotation error {summary['rotation_error_deg']['mean']:.2f} deg")
    print(f"[demo] wrote {args.out / 'xy.png'} and {args.out / 'summary.md'}")


if __name__ == "__main__":
    main()
