"""Shared pieces of the graph tests: start a graph from its one description, watch it from an in-test node.

    nodes = launch_graph(launch_node, "sim_jacobian", {"driver_sim": {"autostart": True}})
    observer = Observer(ros_context)          # records every topic of the loop with receive times
    observer.wait_for(lambda: ..., 30.0, "what", nodes.values())
    observer.enable("jacobian_controller", nodes.values())
"""

import time

import numpy as np

from tdcr_bringup.graphs import load_graph
from tdcr_core.observation import SECTIONS, U_MAX
from tdcr_core.topics import (
    CONTROLLER_STATUS,
    DRIVER_STATUS,
    ENABLE_SERVICE,
    MOTOR_COMMAND,
    MOTOR_STATE,
    NAMESPACE,
    TIP_POSE,
)
from tdcr_testing.ros_fixtures import spin_until

REST_VELOCITY = 5e-4  # [m/s] above the encoder noise (0.05 mm/s std)


def stamp_ns(header):
    """A message header's stamp as integer nanoseconds."""
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def launch_spec(launch_node, spec, overrides=None):
    """Start one node of a graph description as the graph runner would (tdcr_bringup.graphs)."""
    return launch_node(spec.module, *spec.ros_args(overrides)[1:])


def launch_graph(launch_node, name, overrides=None, skip=()):
    """Start the nodes of graph `name` (minus the keys in `skip`); returns {key: NodeProcess}."""
    overrides = overrides or {}
    return {spec.key: launch_spec(launch_node, spec, overrides.get(spec.key))
            for spec in load_graph(name) if spec.key not in skip}


def graph_spec(name, key):
    """The NodeSpec of node `key` in graph `name` (StopIteration when it has none)."""
    return next(spec for spec in load_graph(name) if spec.key == key)


def logs_of(nodes):
    """The last 3000 characters of each node's output, under its module name, for assertion messages."""
    return "\n".join(f"--- {n.module}\n{n.output()[-3000:]}" for n in nodes)


def command_violations(commands, u_max=U_MAX):
    """The commands (9,) that are not finite, exceed u_max or break a section's zero sum."""
    bad = []
    for u in commands:
        u = np.asarray(u, float)
        if (u.shape != (9,) or not np.all(np.isfinite(u)) or np.abs(u).max() > u_max * (1 + 1e-12)
                or max(abs(u[list(s)].sum()) for s in SECTIONS) > 1e-12 * u_max):
            bad.append(u)
    return bad


class Observer:
    """An in-test node on the loop's topics. Every list holds receive order, with monotonic receive times:

    ticks [stamp ns] and states [(t, stamp ns, v (9,))] of motor_state; commands [(t, stamp ns, u (9,))];
    statuses [(t, ControllerStatus)]; driver_statuses [(t, DriverStatus)]; tip_poses [(t, stamp ns)].
    """

    def __init__(self, context, name="graph_observer"):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from tdcr_msgs.msg import ControllerStatus, DriverStatus, MotorCommand, MotorState

        self.context = context
        self.node = rclpy.create_node(name, namespace=NAMESPACE, context=context)
        # Best effort, as a listener should be; deep enough (10 s at 50 Hz) that a test process that
        # was not scheduled for a while still gets every message once it spins again.
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=500)
        # Reliable for the driver's statuses: a test judges the driver by the one status of a transition.
        status_qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=500)
        self.ticks, self.states, self.commands, self.statuses, self.driver_statuses, self.tip_poses = \
            [], [], [], [], [], []
        self._clients = {}

        def on_state(m):
            self.ticks.append(stamp_ns(m.header))
            self.states.append((time.monotonic(), stamp_ns(m.header), np.array(m.velocity)))

        self.node.create_subscription(MotorState, MOTOR_STATE, on_state, qos)
        self.node.create_subscription(
            MotorCommand, MOTOR_COMMAND,
            lambda m: self.commands.append((time.monotonic(), stamp_ns(m.header), np.array(m.velocity))), qos)
        self.node.create_subscription(ControllerStatus, CONTROLLER_STATUS,
                                      lambda m: self.statuses.append((time.monotonic(), m)), qos)
        self.node.create_subscription(DriverStatus, DRIVER_STATUS,
                                      lambda m: self.driver_statuses.append((time.monotonic(), m)), status_qos)
        self.node.create_subscription(PoseStamped, TIP_POSE,
                                      lambda m: self.tip_poses.append((time.monotonic(), stamp_ns(m.header))), qos)

    def spin(self, seconds):
        """Spin the observer node for `seconds` [s], collecting messages."""
        spin_until(self.context, self.node, lambda: False, seconds)

    def wait_for(self, condition, timeout, what, logs):
        """Spin until `condition()` holds; after `timeout` [s] fail naming `what`, with the logs of `logs`."""
        ok = spin_until(self.context, self.node, condition, timeout)
        assert ok, f"timed out waiting for {what}\n" + logs_of(logs)

    def enable(self, controller, logs, data=True):
        """Call <controller>/enable (std_srvs/SetBool, topics.ENABLE_SERVICE); returns the response."""
        from std_srvs.srv import SetBool

        if controller not in self._clients:
            self._clients[controller] = self.node.create_client(SetBool, f"{controller}/{ENABLE_SERVICE}")
        client = self._clients[controller]
        self.wait_for(client.service_is_ready, 60.0, f"the {controller}/{ENABLE_SERVICE} service", logs)
        future = client.call_async(SetBool.Request(data=data))
        self.wait_for(future.done, 10.0, f"the {controller}/{ENABLE_SERVICE} response", logs)
        return future.result()

    def driver_status(self):
        """The newest DriverStatus received, None before any."""
        return self.driver_statuses[-1][1] if self.driver_statuses else None

    def commands_since(self, t):
        """(receive time [s], stamp [ns], u (9,) [m/s]) of the commands received at or after monotonic time `t`."""
        return [(r, s, u) for r, s, u in self.commands if r >= t]

    def statuses_since(self, t):
        """The ControllerStatus messages received at or after monotonic time `t` [s]."""
        return [m for r, m in self.statuses if r >= t]

    def moving(self, since=None):
        """True when the latest motor_state (received after `since`) shows a motor faster than REST_VELOCITY."""
        latest = [v for r, _, v in self.states if since is None or r >= since]
        return bool(latest) and np.abs(latest[-1]).max() > REST_VELOCITY

    def at_rest(self, since=None):
        """True when the latest motor_state (received after `since`) shows every motor slower than REST_VELOCITY."""
        latest = [v for r, _, v in self.states if since is None or r >= since]
        return bool(latest) and np.abs(latest[-1]).max() < REST_VELOCITY

    def destroy(self):
        """Destroy the observer node."""
        self.node.destroy_node()
