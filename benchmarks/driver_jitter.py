"""Timing of the driver node in sim mode over a real ROS graph (Fast DDS, localhost).

    python benchmarks/driver_jitter.py [--seconds 20] [--watchdog-trials 5] [--backend sim|plc] [--plc-timeout S]

Starts driver_node (config/driver.yaml, autostart) in its own process and domain; a controller
stand-in in this process answers every motor_state with a motor_command, as the controllers do.
Prints, in ms:
- tick period error |t_k - t_{k-1} - 1/rate| from the motor_state stamps (the driver's loop)
  and from their arrival times here (loop plus transport and this process's executor);
- mocap/pose rate and frames per tick (sim);
- watchdog reaction: from the last command sent to the driver_status saying "watchdog", and
  until every motor velocity reads below 0.5 mm/s;
- the driver's own summary of how late its ticks started (from its log).
With --backend plc a plc_simulator process on a free loopback port stands in for the PLC; a
Modbus request slower than the register map's timeout latches a backend error (printed).
"""

import argparse
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def percentiles(values_s):
    values = np.asarray(values_s) * 1e3
    return f"p50 {np.percentile(values, 50):6.2f}  p99 {np.percentile(values, 99):6.2f}  max {values.max():6.2f}"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="measured streaming time")
    parser.add_argument("--watchdog-trials", type=int, default=5)
    parser.add_argument("--backend", choices=("sim", "plc"), default="sim")
    parser.add_argument("--plc-timeout", type=float, default=None,
                        help="Modbus request timeout [s] (default: tdcr_core's config/plc_registers.yaml)")
    args = parser.parse_args()

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor

    from tdcr_core.constraint import apply_constraint
    from tdcr_core.observation import DT, U_MAX
    from tdcr_core.qos import create_command_publisher
    from tdcr_core.resources import config_path
    from tdcr_core.topics import DRIVER_STATUS, MOCAP_POSE, MOTOR_STATE, NAMESPACE
    from tdcr_msgs.msg import DriverStatus, MotorCommand, MotorState
    from tdcr_sim.plc_simulator import PlcSimulatorProcess

    domain = random.randint(1, 100)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    workdir = Path(tempfile.mkdtemp(prefix="driver_jitter_"))
    params = ["-p", "autostart:=true", "-p", f"backend:={args.backend}"]
    plc = None
    if args.backend == "plc":
        plc = PlcSimulatorProcess(workdir / "plc_simulator.log").start()
        params += ["-p", f"plc_port:={plc.port}"]
        if args.plc_timeout is not None:
            registers = workdir / "plc_registers.yaml"
            text = config_path("tdcr_core", "plc_registers.yaml").read_text()
            registers.write_text(re.sub(r"(?m)^(  timeout:)\s*[0-9.]+", rf"\1 {args.plc_timeout}", text))
            params += ["-p", f"plc_registers:={registers}"]
    log_path = workdir / "driver.log"
    driver = subprocess.Popen(
        [sys.executable, "-m", "tdcr_driver.driver_node", "--ros-args", "-r", f"__ns:={NAMESPACE}",
         "--params-file", str(config_path("tdcr_driver", "driver.yaml")), *params],
        env=env, stdout=open(log_path, "wb"), stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True)

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("jitter_probe", namespace=NAMESPACE)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    states, poses, statuses, sent = [], [], [], []
    answering = [True]
    # The driver takes commands only with the command QoS and a sender claim (tdcr_core.qos).
    command_pub, sender = create_command_publisher(node, MotorCommand)

    def on_state(msg):
        now = time.monotonic()
        states.append((now, msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, np.array(msg.velocity)))
        if answering[0]:
            t = len(states) * DT
            command = MotorCommand()
            command.header.stamp, command.header.frame_id = msg.header.stamp, sender
            raw = 0.6 * U_MAX * np.sin(2 * np.pi * 0.2 * t + np.arange(9) * 2.1)
            command.velocity = apply_constraint(raw)
            command_pub.publish(command)
            sent.append(time.monotonic())

    node.create_subscription(MotorState, MOTOR_STATE, on_state, 10)
    node.create_subscription(PoseStamped, MOCAP_POSE, lambda m: poses.append(time.monotonic()), 50)
    node.create_subscription(DriverStatus, DRIVER_STATUS, lambda m: statuses.append((time.monotonic(), m)), 10)

    def spin(seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            executor.spin_once(timeout_sec=0.01)
        return until()

    try:
        if not spin(60.0, lambda: bool(statuses) and statuses[-1][1].stop_reason == ""):
            raise RuntimeError(f"driver did not start running:\n{log_path.read_text()}")
        spin(1.0)  # settle
        start = time.monotonic()
        spin(args.seconds)
        window = [s for s in states if s[0] >= start]
        stamps = np.array([s[1] for s in window])
        arrivals = np.array([s[0] for s in window])
        period = 1.0 / 50.0
        print(f"driver_node backend={args.backend}, {len(window)} ticks over {args.seconds:.0f} s "
              f"({(len(stamps) - 1) / (stamps[-1] - stamps[0]):.2f} Hz by stamps)")
        print(f"  tick period error, stamps   [ms]: {percentiles(np.abs(np.diff(stamps) - period))}")
        print(f"  tick period error, arrivals [ms]: {percentiles(np.abs(np.diff(arrivals) - period))}")
        if args.backend == "sim":
            frames = [p for p in poses if p >= start]
            print(f"  mocap/pose: {len(frames) / args.seconds:.1f} Hz on average, "
                  f"{len(frames) / max(len(window), 1):.2f} frames per tick")

        reactions, settles = [], []
        for _ in range(args.watchdog_trials):
            answering[0] = True
            spin(5.0, lambda: statuses[-1][1].stop_reason == "")
            spin(1.0)
            answering[0] = False
            last = sent[-1]
            spin(2.0, lambda: statuses[-1][1].stop_reason == "watchdog")
            tripped = next((r for r, m in statuses if r > last and m.stop_reason == "watchdog"), None)
            spin(1.0)  # let the motors come to rest
            still = next((t for t, _, v in states if t > last and np.abs(v).max() < 5e-4), None)
            if tripped is not None:
                reactions.append(tripped - last)
            if still is not None:
                settles.append(still - last)
        if reactions:
            print(f"  watchdog (timeout 100 ms), last command -> status 'watchdog' [ms]: {percentiles(reactions)}"
                  f"  ({len(reactions)} trials)")
        if settles:
            print(f"  last command -> all motor velocities < 0.5 mm/s     [ms]: {percentiles(settles)}")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        driver.send_signal(signal.SIGINT)
        driver.wait(10.0)
        if plc is not None:
            plc.stop()
    lines = log_path.read_text().splitlines()
    timing = [line for line in lines if "tick timing" in line]
    if timing:
        print("  driver's log:", timing[-1].split("]: ", 1)[-1])
    for line in [line for line in lines if line.startswith("[ERROR]")][:3]:
        print("  driver error:", line.split("]: ", 1)[-1])


if __name__ == "__main__":
    main()
