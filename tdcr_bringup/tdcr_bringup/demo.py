"""The main job: track a shape with the simulated robot over a real ROS graph, then report.

Brings up the `sim_neural` graph of config/graphs.yaml (driver in sim mode with simulated
mocap, mocap bridge, reference node, neural controller with the shipped cpu-preset model),
enables the controller, follows the tracking error live for a fixed time, stops everything
and writes an animation of the robot's 3D backbone (robot.gif, with the reference and the tip
trace; its last frame robot.png), an xy plot and an error summary.

    python -m tdcr_bringup.demo --shape O --speed 1.0 --duration 40
    python -m tdcr_bringup.demo --payload 0.05 --day 3 --mocap-rate 100 --set friction.base=0.5

The summary gives two errors: the measured one (mocap tip pose of every tracked tick against the
target set for it, approach and final hold included) and evaluate_tracking's metric (the TRUE
tip, from the driver's `backbone` at 10 Hz, on the path only: targets of the approach and settle
left out), plus the HOLD ticks of the controller, the stale ticks of the bridge and the
driver's watchdog stops while tracking.
"""

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tdcr_bringup.graphs import GraphProcesses, load_graph
from tdcr_bringup.visualization import write_animation
from tdcr_core.observation import rotation_error
from tdcr_core.resources import shipped_model_dir
from tdcr_core.topics import BACKBONE, CONTROLLER_STATUS, DRIVER_STATUS, ENABLE_SERVICE, NAMESPACE, REFERENCE, TIP_POSE
from tdcr_core.trajectories import make_trajectory
from tdcr_sim.plant_options import (
    PlantOptionError,
    add_plant_arguments,
    is_default,
    plant_config_from_args,
    write_plant_config,
)

STATE_HOLD = 2  # tdcr_msgs/ControllerStatus.STATE_HOLD

DEFAULT_MODEL = shipped_model_dir()


def parse_args(argv=None):
    """The demo's command line (module docstring); plant options from tdcr_sim.plant_options."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shape", default="O", help='reference shape: R, O, B, T or line (default O)')
    parser.add_argument("--speed", type=float, default=1.0, help="speed factor (1.0x is about 23 mm/s)")
    parser.add_argument("--duration", type=float, default=40.0, help="tracking time [s] after enabling")
    parser.add_argument("--payload", type=float, default=0.0, help="tip payload of the simulated robot [kg]")
    parser.add_argument("--day", type=int, default=0, help="day of the simulated robot's parameter drift")
    parser.add_argument("--mocap-rate", type=float, default=0.0,
                        help="[Hz] simulated mocap frame rate (default: mocap.rate of the plant YAML)")
    parser.add_argument("--controller", default="neural", choices=["neural", "hybrid", "feedback", "feedforward"],
                        help="neural policy (default) or a Jacobian baseline on the same topics")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="model directory for the neural controller")
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"), help="where the plot and summary go")
    parser.add_argument("--startup-timeout", type=float, default=60.0, help="seconds to wait for the graph")
    add_plant_arguments(parser)
    return parser.parse_args(argv)


def graph_for(args, plant_file=""):
    """Graph name and parameter overrides; plant_file: the plant YAML for the driver ("" = its default)."""
    if args.controller == "neural":
        name = "sim_neural"
        controller = {"neural_controller": {"model_dir": str(args.model.resolve())}}
    else:
        name = "sim_jacobian"
        controller = {"jacobian_controller": {"mode": args.controller}}
    overrides = {
        "driver_sim": {"autostart": True, "payload": args.payload, "day": args.day,
                       "mocap_rate": float(args.mocap_rate), "plant_config": str(plant_file)},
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
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseStamped

        from tdcr_core.bags import stamp_to_ns
        from tdcr_core.conversions import pose_to_arrays, read_reference
        from tdcr_core.diagnostics import DIAGNOSTICS_TOPIC
        from tdcr_msgs.msg import ControllerStatus, DriverStatus, ReferenceWindow

        self._pose_to_arrays = pose_to_arrays
        self._read_reference = read_reference
        self._stamp_ns = stamp_to_ns
        self.windows = []  # (tick stamp [ns], target pose (6,)) of recent reference windows
        self.rows = []  # (t, p (3,), phi (3,), target (6,))
        self.frames = []  # (t, true backbone (n, 3), target (6,)) from the driver's backbone
        self.status = None
        self.tracking = False
        self.hold_ticks = 0
        self.watchdog_stops = 0
        self._watchdog = False
        self._stale = []  # the bridge's stale_ticks counter while tracking
        # The monitor node runs in the root namespace: the graph's topics by their full names.
        node.create_subscription(PoseStamped, f"{NAMESPACE}/{TIP_POSE}", self._on_tip, 10)
        node.create_subscription(ReferenceWindow, f"{NAMESPACE}/{REFERENCE}", self._on_reference, 10, raw=True)
        node.create_subscription(ControllerStatus, f"{NAMESPACE}/{CONTROLLER_STATUS}", self._on_status, 10)
        node.create_subscription(PoseArray, f"{NAMESPACE}/{BACKBONE}", self._on_backbone, 10)
        node.create_subscription(DriverStatus, f"{NAMESPACE}/{DRIVER_STATUS}", self._on_driver_status, 10)
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 10)

    def _on_reference(self, raw):
        stamp, _, window = self._read_reference(raw)
        if len(window):
            self.windows = self.windows[-9:] + [(self._stamp_ns(stamp), window[0])]

    def _on_tip(self, msg):
        tick = self._stamp_ns(msg.header.stamp)
        earlier = [target for stamp, target in self.windows if stamp < tick]
        if not earlier or not self.tracking:
            return
        target = earlier[-1]
        p, phi = self._pose_to_arrays(msg.pose)
        self.rows.append((tick * 1e-9, p, phi, target))

    def _on_status(self, msg):
        self.status = msg
        self.hold_ticks += int(self.tracking and msg.state == STATE_HOLD)

    def _on_backbone(self, msg):
        stamp = self._stamp_ns(msg.header.stamp)
        earlier = [target for tick, target in self.windows if tick < stamp]
        if self.tracking and earlier:
            points = np.array([(p.position.x, p.position.y, p.position.z) for p in msg.poses])
            self.frames.append((stamp * 1e-9, points, earlier[-1]))

    def _on_driver_status(self, msg):
        watchdog = msg.stop_reason == "watchdog" and msg.enabled
        self.watchdog_stops += int(self.tracking and watchdog and not self._watchdog)
        self._watchdog = watchdog

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith("mocap_bridge") and self.tracking:
                values = {kv.key: kv.value for kv in status.values}
                if values.get("stale_ticks", "").isdigit():
                    self._stale.append(int(values["stale_ticks"]))

    def stale_ticks(self):
        """Stale ticks of the bridge while tracking (its counter's growth between diagnostics)."""
        return self._stale[-1] - self._stale[0] if self._stale else 0

    def path_errors(self, trajectory):
        """evaluate_tracking's metric: TRUE tip against its target, path only (approach and settle
        left out): position errors [m]. A target is on the path when the trajectory's nearest
        sample to it lies at or after tracking_start."""
        if not self.frames:
            return np.zeros(0)
        times = np.arange(0.0, trajectory.duration + 1e-9, 0.01)
        samples = trajectory.sample(times)[:, :3]
        tip = np.array([f[1][-1] for f in self.frames])
        target = np.array([f[2][:3] for f in self.frames])
        nearest = np.argmin(np.linalg.norm(target[:, None, :] - samples[None], axis=2), axis=1)
        on_path = times[nearest] >= trajectory.tracking_start
        return np.linalg.norm(tip - target, axis=1)[on_path]

    def errors(self):
        """Measured errors of every tracked tick: position [m] and rotation [rad] against its target."""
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


ANIMATION_FRAMES = 120  # at most; longer runs play faster


def write_robot_animation(monitor, trajectory, out, title):
    """robot.gif (3D backbone, reference, true tip trace) and its last frame robot.png; None without frames."""
    if not monitor.frames:
        return None
    times = np.array([f[0] for f in monitor.frames])
    keep = np.unique(np.linspace(0, len(times) - 1, min(ANIMATION_FRAMES, len(times))).round().astype(int))
    reference = trajectory.sample(np.arange(0.0, trajectory.duration, 0.05))[:, :3]
    tips = (times, np.array([f[1][-1] for f in monitor.frames]))
    return write_animation(times[keep], [monitor.frames[i][1] for i in keep], reference, tips,
                           out / "robot.gif", still=out / "robot.png", title=title)


def write_report(monitor, args, out):
    """xy.png, the robot animation, summary.json and summary.md in `out`; returns the summary."""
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
    trajectory = make_trajectory(args.shape, speed=args.speed)
    path_err = monitor.path_errors(trajectory)
    title = f'"{args.shape}" at {args.speed:.1f}x, {args.controller}'
    animation = write_robot_animation(monitor, trajectory, out, title)
    summary = {
        "shape": args.shape, "speed": args.speed, "payload_kg": args.payload, "controller": args.controller,
        "day": args.day, "mocap_rate_hz": args.mocap_rate or "plant YAML",
        "plant": [str(args.plant_config or "plant.yaml"), *args.plant_set],
        "ticks": int(len(pos_err)),
        "position_error_mm": {"mean": float(np.mean(pos_err) * 1e3), "p95": float(np.percentile(pos_err, 95) * 1e3),
                              "max": float(np.max(pos_err) * 1e3)},
        "rotation_error_deg": {"mean": float(np.degrees(np.mean(rot_err))),
                               "max": float(np.degrees(np.max(rot_err)))},
        "path_true_tip_error_mm": {"mean": float(np.mean(path_err) * 1e3) if len(path_err) else None,
                                   "samples": int(len(path_err))},
        "hold_ticks": monitor.hold_ticks, "stale_ticks": monitor.stale_ticks(),
        "watchdog_stops": monitor.watchdog_stops,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "summary.md").write_text(
        f"# Demo: \"{args.shape}\" at {args.speed:.1f}x, {args.controller}, payload {args.payload * 1e3:.0f} g\n\n"
        f"| ticks | mean position error (measured) | p95 | max | mean rotation error | path, true tip "
        f"(evaluate_tracking) | HOLD ticks | stale ticks | watchdog stops |\n|---|---|---|---|---|---|---|---|---|\n"
        f"| {summary['ticks']} | {summary['position_error_mm']['mean']:.2f} mm | "
        f"{summary['position_error_mm']['p95']:.2f} mm | {summary['position_error_mm']['max']:.2f} mm | "
        f"{summary['rotation_error_deg']['mean']:.2f} deg | {_mm(summary['path_true_tip_error_mm']['mean'])} | "
        f"{monitor.hold_ticks} | {summary['stale_ticks']} | {monitor.watchdog_stops} |\n\n"
        + ("![robot](robot.gif)\n\n" if animation else "") + "![xy path](xy.png)\n")
    return summary


def _mm(value):
    return "-" if value is None else f"{value:.2f} mm"


def main(argv=None):
    """Run the demo: start the graph, enable the controller, track for --duration, stop, report."""
    args = parse_args(argv)
    if args.controller == "neural" and not (args.model / "metadata.json").exists():
        raise SystemExit(f"no model in {args.model}: train one with `make reproduce` or pass --model")
    if args.payload < 0 or args.mocap_rate < 0:
        raise SystemExit("demo: --payload and --mocap-rate must be >= 0")
    try:
        plant_file = "" if is_default(args) else write_plant_config(plant_config_from_args(args),
                                                                    args.out / "plant.yaml").resolve()
    except PlantOptionError as error:
        raise SystemExit(f"demo: {error}") from None
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    graph, overrides = graph_for(args, plant_file)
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
        _call_enable(node, executor, f"{NAMESPACE}/{controller_node}/{ENABLE_SERVICE}", args.startup_timeout)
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
    print(f"[demo] {summary['ticks']} ticks: mean position error {summary['position_error_mm']['mean']:.2f} mm "
          f"(measured), {_mm(summary['path_true_tip_error_mm']['mean'])} (path only, true tip, as evaluate_tracking), "
          f"mean rotation error {summary['rotation_error_deg']['mean']:.2f} deg; {summary['hold_ticks']} HOLD ticks, "
          f"{summary['stale_ticks']} stale ticks, {summary['watchdog_stops']} watchdog stops")
    print(f"[demo] wrote {args.out / 'robot.gif'}, {args.out / 'xy.png'} and {args.out / 'summary.md'}")


if __name__ == "__main__":
    main()
