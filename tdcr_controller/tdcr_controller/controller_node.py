"""ROS plumbing every controller node shares: topics, enable service, status, safety timer.

A controller node is `ControllerNode(name, kind, make_core)`: it declares the loop's parameters
(tdcr_controller.node_schemas.LOOP: timeouts, workspace), builds the core with `make_core(node)`
and runs a ControllerLoop on the graph (names and QoS: tdcr_core.topics):

    subscribes  motor_state (MotorState), tip_pose (PoseStamped), tip_pose_stale (Header),
                reference (ReferenceWindow, read from its bytes)
    publishes   motor_command (MotorCommand, stamped with the tick it answers), controller_status
    service     ~/enable (std_srvs/SetBool): true starts motion (and clears a fault), false stops

All decisions live in the loop; this class only converts messages and keeps time.
"""

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from std_msgs.msg import Header
from std_srvs.srv import SetBool

from tdcr_controller.controller_loop import ControllerLoop, LoopConfig, Workspace
from tdcr_controller.node_schemas import LOOP
from tdcr_core.conversions import make_motor_command, pose_to_arrays, read_reference, stamp_to_seconds
from tdcr_core.diagnostics import DIAGNOSTICS_PERIOD, DIAGNOSTICS_TOPIC, controller_diagnostics
from tdcr_core.node_main import run_node
from tdcr_core.observation import BASE_FRAME, N_MOTORS
from tdcr_core.parameters import load
from tdcr_core.qos import INPUT_QOS, REFERENCE_QOS, STREAM_QOS, create_command_publisher, publisher_endpoints
from tdcr_core.topics import CONTROLLER_STATUS, ENABLE_SERVICE, MOTOR_STATE, REFERENCE, TIP_POSE, TIP_POSE_STALE
from tdcr_msgs.msg import ControllerStatus, MotorCommand, MotorState, ReferenceWindow

STAMPS_KEPT = 16
ZERO_DELIVERY = 0.1  # [s] the process stays this long after its last zero command, so DDS delivers it


class ControllerNode(Node):
    """A controller core on the graph: topics, ~/enable, status and the safety timer around a ControllerLoop."""

    def __init__(self, name, kind, make_core):
        super().__init__(name)
        values = load(self, LOOP)
        workspace = Workspace(
            shape=values["workspace.shape"], center=tuple(values["workspace.center"]),
            radius=float(values["workspace.radius"]), z_min=float(values["workspace.z_min"]),
            z_max=float(values["workspace.z_max"]), box_min=tuple(values["workspace.box_min"]),
            box_max=tuple(values["workspace.box_max"]))
        config = LoopConfig(pose_timeout=float(values["pose_timeout"]), input_timeout=float(values["input_timeout"]),
                            reference_timeout=float(values["reference_timeout"]), workspace=workspace)
        self.kind = kind
        self.loop = ControllerLoop(make_core(self), config)
        self._stamps = {}  # tick time [s] -> the motor_state stamp message, to stamp answers exactly
        self._last_status = None
        self._command_pub, self._sender = create_command_publisher(self, MotorCommand)
        self._status_pub = self.create_publisher(ControllerStatus, CONTROLLER_STATUS, STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._last_status_msg = None
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        self.create_subscription(MotorState, MOTOR_STATE, self._on_motor_state, INPUT_QOS)
        self.create_subscription(PoseStamped, TIP_POSE, self._on_tip_pose, INPUT_QOS)
        self.create_subscription(Header, TIP_POSE_STALE, self._on_stale_tip_pose, INPUT_QOS)
        # Live publishers of reference are counted by liveliness (tdcr_core.qos.REFERENCE_QOS).
        # Raw: the window is read from its bytes (tdcr_core.conversions.read_reference).
        self.create_subscription(ReferenceWindow, REFERENCE, self._on_reference, REFERENCE_QOS, raw=True,
                                 event_callbacks=SubscriptionEventCallbacks(liveliness=self._on_reference_liveliness))
        self.create_service(SetBool, f"~/{ENABLE_SERVICE}", self._on_enable)
        self.create_timer(float(values["check_period"]), self._on_check)
        self.get_logger().info(f"{kind} controller ready, workspace {workspace.describe()}; zero velocity until "
                               f"{self.resolve_service_name(f'~/{ENABLE_SERVICE}')} is called with true")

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

    def _on_stale_tip_pose(self, msg):
        self._send(self.loop.on_stale_tip_pose(stamp_to_seconds(msg.stamp), self._now()))

    def _on_reference(self, raw):
        try:
            stamp, dt, window = read_reference(raw)
            self.loop.on_reference(stamp_to_seconds(stamp), window, dt)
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
        """Publish one zero-velocity command now (the last command of a controller that stops)."""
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
        latest = self._last_status_msg or ControllerStatus(controller=self.kind, position_error=float("nan"),
                                                           rotation_error=float("nan"))
        self._diag_pub.publish(controller_diagnostics(
            self.get_clock().now().to_msg(), self.get_name(), latest.controller, latest.state, latest.reason,
            latest.position_error, latest.rotation_error))


def _send_last_zero(node):
    if node.context.ok():  # after an external shutdown there is nothing left to publish on
        node.send_zero()


def run_controller(name, kind, make_core, args=None):
    """Run ControllerNode(name, kind, make_core) until SIGINT or SIGTERM, on rclpy's EventsExecutor
    with the garbage collector's view of the set-up frozen; on the way out it sends zero velocity
    once. Returns the exit status: 1, with the reason on stderr, when the node cannot be set up
    (bad parameters, a missing or mismatching model)."""
    return run_node(name, lambda: ControllerNode(name, kind, make_core), args,
                    final_action=_send_last_zero, linger=ZERO_DELIVERY)
