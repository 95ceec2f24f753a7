"""ROS plumbing every controller node shares: topics, enable service, status, safety timer.

A controller node is `ControllerNode(name, kind, make_core)`: it declares the loop's parameters
(tdcr_controller.node_schemas.LOOP: timeouts, workspace), builds the core with `make_core(node)`
and runs a ControllerLoop on the graph:

    subscribes  motor_state (MotorState), tip_pose (PoseStamped), reference (ReferenceWindow)
    publishes   motor_command (MotorCommand, stamped with the tick it answers), controller_status
    service     ~/enable (std_srvs/SetBool): true starts motion (and clears a fault), false stops

All decisions live in the loop; this class only converts messages and keeps time.
"""

import gc
import signal
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import SetBool

from tdcr_controller.controller_loop import ControllerLoop, LoopConfig, Workspace
from tdcr_controller.node_schemas import LOOP
from tdcr_core.conversions import make_motor_command, pose_to_arrays, reference_to_array, stamp_to_seconds
from tdcr_core.diagnostics import DIAGNOSTICS_PERIOD, DIAGNOSTICS_TOPIC, controller_diagnostics
from tdcr_core.observation import BASE_FRAME, N_MOTORS
from tdcr_core.parameters import load
from tdcr_core.topics import REFERENCE, REFERENCE_QOS, create_command_publisher, publisher_endpoints
from tdcr_msgs.msg import ControllerStatus, MotorCommand, MotorState, ReferenceWindow

# Inputs: best effort matches reliable and best-effort publishers alike. Depth 10: a controller
# process that was not scheduled for a few ticks still answers each tick in order (the neural
# core's state sees every tick, a recording has every command) and catches up in a few ms; depth 3
# lost ticks on a loaded 2-core machine.
INPUT_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=10)
STATUS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
STAMPS_KEPT = 16

class ControllerNode(Node):
    def __init__(self, name, kind, make_core):
        super().__init__(name)
        value = load(self, LOOP).__getitem__
        workspace = Workspace(
            shape=value("workspace.shape"), center=tuple(value("workspace.center")),
            radius=float(value("workspace.radius")), z_min=float(value("workspace.z_min")),
            z_max=float(value("workspace.z_max")), box_min=tuple(value("workspace.box_min")),
            box_max=tuple(value("workspace.box_max")))
        config = LoopConfig(pose_timeout=float(value("pose_timeout")), input_timeout=float(value("input_timeout")),
                            reference_timeout=float(value("reference_timeout")), workspace=workspace)
        self.kind = kind
        self.loop = ControllerLoop(make_core(self), config)
        self._stamps = {}  # tick time [s] -> the motor_state stamp message, to stamp answers exactly
        self._last_status = None
        self._command_pub, self._sender = create_command_publisher(self, MotorCommand)
        self._status_pub = self.create_publisher(ControllerStatus, "controller_status", STATUS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._last_status_msg = None
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        self.create_subscription(MotorState, "motor_state", self._on_motor_state, INPUT_QOS)
        self.create_subscription(PoseStamped, "tip_pose", self._on_tip_pose, INPUT_QOS)
        # Live publishers of reference are counted by liveliness (tdcr_core.topics.REFERENCE_QOS).
        self.create_subscription(ReferenceWindow, REFERENCE, self._on_reference, REFERENCE_QOS,
                                 event_callbacks=SubscriptionEventCallbacks(liveliness=self._on_reference_liveliness))
        self.create_service(SetBool, "~/enable", self._on_enable)
        self.create_timer(float(value("check_period")), self._on_check)
        self.get_logger().info(f"{kind} controller ready, workspace {workspace.describe()}; "
                               f"zero velocity until {self.resolve_service_name('~/enable')} is called with true")

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    # ---------------------------------------------------------------- callbacks
    def _on_motor_state(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        self._stamps[stamp] = msg.header.stamp
        if len(self._stamps) > STAMPS_KEPT:
            del self._stamps[min(self._stamps)]
        self._send(self.loop.on_motor_state(stamp, msg.position, msg.velocity, self._now()))

    def _on_tip_pose(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        try:
            if msg.header.frame_id != BASE_FRAME:  # e.g. mocap-world coordinates with the bridge bypassed
                raise ValueError(f"frame {msg.header.frame_id!r}, expected {BASE_FRAME!r}")
            position, rotvec = pose_to_arrays(msg.pose)
        except ValueError as error:  # its tick is answered with zero, the loop holds and says why
            self._send(self.loop.on_refused_tip_pose(stamp, str(error), self._now()))
            return
        self._send(self.loop.on_tip_pose(stamp, position, rotvec, self._now()))

    def _on_reference(self, msg):
        try:
            self.loop.on_reference(stamp_to_seconds(msg.header.stamp), reference_to_array(msg), msg.dt)
        except ValueError as error:
            self.get_logger().warning(f"reference ignored: {error}", throttle_duration_sec=2.0)

    def _on_reference_liveliness(self, event):
        names = sorted(publisher_endpoints(self, self.resolve_topic_name(REFERENCE)).values())
        self.loop.set_reference_publishers(event.alive_count, names)

    def _on_check(self):
        self._send(self.loop.check(self._now()))

    def _on_enable(self, request, response):
        response.success, response.message = self.loop.enable() if request.data else self.loop.disable()
        self.get_logger().info(f"{'enable' if request.data else 'disable'} requested: {response.message}")
        return response

    # ---------------------------------------------------------------- output
    def send_zero(self):
        self._publish_command(make_motor_command(np.zeros(N_MOTORS), self.get_clock().now().to_msg()))

    def _publish_command(self, command):
        command.header.frame_id = self._sender  # the claim the driver checks (tdcr_core.topics)
        self._command_pub.publish(command)

    def _send(self, outputs):
        for out in outputs:
            stamp = self._stamps.get(out.stamp) if out.stamp is not None else None
            command = make_motor_command(out.command, stamp or self.get_clock().now().to_msg())
            self._publish_command(command)
            self._publish_status(out, command.header.stamp)

    def _publish_status(self, out, stamp):
        status = ControllerStatus()
        status.header.stamp = stamp
        status.controller = self.kind
        status.active = out.active
        status.state = out.state
        status.reason = out.reason
        status.position_error = out.position_error
        status.rotation_error = out.rotation_error
        self._last_status_msg = status
        if (out.state, out.reason) != self._last_status:
            # One call site per severity: rclpy refuses to change the severity of a call site.
            if out.state <= ControllerStatus.STATE_RUNNING:
                self.get_logger().info(f"state {out.state}: {out.reason or 'running'}")
            else:
                self.get_logger().warning(f"state {out.state}: {out.reason or 'running'}")
            self._last_status = (out.state, out.reason)
            self._publish_diagnostics()
        self._status_pub.publish(status)

    def _publish_diagnostics(self):
        """/diagnostics: the state and reason of the latest controller_status (idle before the first)."""
        s = self._last_status_msg or ControllerStatus(controller=self.kind, position_error=float("nan"),
                                                      rotation_error=float("nan"))
        self._diag_pub.publish(controller_diagnostics(self.get_clock().now().to_msg(), self.get_name(), s.controller,
                                                      s.state, s.reason, s.position_error, s.rotation_error))


def spin_until_signal(node):
    """Spin `node` until SIGINT or SIGTERM (or an external shutdown), leaving the context up so the
    caller can still publish on the way out. Initialise rclpy with
    signal_handler_options=SignalHandlerOptions.NO: rclpy's own handler shuts the context down from
    the signal, which races the executor (taking a message can then raise RuntimeError) and leaves
    nothing to publish a last message on."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    executor = EventsExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not stop.is_set() and node.context.ok():
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run(make_node, name, args=None):
    """Spin a controller node until SIGINT or SIGTERM; on the way out send zero velocity once.

    Returns the process exit code: 1, with the reason on stderr, when the node cannot be set up
    (bad parameters, a missing or mismatching model).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = make_node()
        # What start-up allocated (torch, the model, rclpy) lives as long as the process; a full
        # collection over it took 70-260 ms on a loaded machine, a stall of several ticks.
        gc.freeze()
        spin_until_signal(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, FileNotFoundError) as error:
        print(f"{name}: {error}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            if rclpy.ok():
                node.send_zero()
                time.sleep(0.1)  # let DDS deliver it before the publisher goes
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
