"""Mocap bridge node: mocap poses (120 Hz) in, `tip_pose` in tdcr_base once per motor_state tick out.

Subscribes `mocap/pose` (the input adapter's message type, best effort) and `motor_state` (its
header stamp defines the tick); publishes `tip_pose` (geometry_msgs/PoseStamped, frame tdcr_base,
stamped with the tick's stamp) when the tick has a valid pose, `tip_pose_stale` (std_msgs/Header,
stamped with the tick's stamp) the moment it decides that a tick has none, so that a controller
answers that tick at once instead of waiting for a pose that will not come, and `/diagnostics`.
All resampling logic lives in tdcr_mocap_bridge.resampler.
"""

import importlib
import math
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Header

from tdcr_core.diagnostics import DIAGNOSTICS_TOPIC, diagnostic_array
from tdcr_core.node_main import run_node
from tdcr_core.observation import BASE_FRAME
from tdcr_core.parameters import load
from tdcr_core.qos import INPUT_QOS, STREAM_QOS
from tdcr_core.topics import MOCAP_POSE, MOTOR_STATE, TIP_POSE, TIP_POSE_STALE
from tdcr_mocap_bridge.adapters import get_adapter, stamp_seconds
from tdcr_mocap_bridge.bridge_schema import BRIDGE
from tdcr_mocap_bridge.resampler import Resampler, ResamplerConfig
from tdcr_msgs.msg import MotorState

STALE_ERROR_TICKS = 50  # one second of ticks without a pose turns the diagnostic from WARN to ERROR
RESOLVE_PERIOD = 0.005  # [s] how often pending ticks are checked against decision_timeout (and told stale)
LOG_THROTTLE = 2.0  # [s] between two warnings of one kind
# Samples and ticks stamped further ahead of this node's clock are refused: the resampler takes
# stamps in increasing order only, so one far-future stamp would block every later one.
MAX_STAMP_AHEAD = 1.0  # [s]


def _message_class(type_name):
    package, _, name = type_name.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except ImportError as error:
        raise ValueError(f"input adapter needs {type_name}, which is not installed ({error})") from error


class MocapBridge(Node):
    """The bridge: mocap samples into the resampler, one tip_pose per decided tick out (module docstring)."""

    def __init__(self):
        super().__init__("mocap_bridge")
        values = load(self, BRIDGE)
        self._resampler = Resampler(ResamplerConfig.from_parameters(values))
        self._rigid_body_name = values["rigid_body_name"]
        self._adapter = get_adapter(values["input_adapter"], self._rigid_body_name)
        self._health = None
        self._future_stamps = 0
        self._next_warning = {}  # kind -> monotonic time [s] before which that kind stays quiet

        self._tip_pub = self.create_publisher(PoseStamped, TIP_POSE, STREAM_QOS)
        self._stale_pub = self.create_publisher(Header, TIP_POSE_STALE, STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.create_subscription(_message_class(self._adapter.message_type), MOCAP_POSE,
                                 self._on_mocap, qos_profile_sensor_data)
        self.create_subscription(MotorState, MOTOR_STATE, self._on_tick, INPUT_QOS)
        self.create_timer(RESOLVE_PERIOD, self._resolve)
        self.create_timer(values["diagnostics_period"], self._publish_diagnostics)
        self.get_logger().info(
            f"bridging {self.resolve_topic_name(MOCAP_POSE)} ({self._adapter.message_type}) to "
            f"{self.resolve_topic_name(TIP_POSE)} at the ticks of {self.resolve_topic_name(MOTOR_STATE)}")

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _warn(self, kind, text):
        # Throttled here, per kind, so the logger (whose own throttle looks up the caller's frame
        # on every call) is called only for a warning that prints.
        now = time.monotonic()
        if now < self._next_warning.get(kind, -math.inf):
            return
        self._next_warning[kind] = now + LOG_THROTTLE
        self.get_logger().warning(text)

    def _on_mocap(self, message):
        samples = self._adapter.samples(message, self._rigid_body_name)
        if not samples:
            self._warn("missing body", f"rigid body {self._rigid_body_name!r} missing from a mocap message")
        for stamp, position, quat in samples:
            if self._ahead_of_clock(stamp, "mocap sample"):
                continue
            if not self._resampler.add_sample(stamp, position, quat):
                self._warn("rejected sample", self._resampler.last_rejection)
        self._resolve()

    def _on_tick(self, message):
        tick = stamp_seconds(message.header.stamp)
        if self._ahead_of_clock(tick, "motor_state tick"):
            return
        try:
            self._resampler.add_tick(tick, message.header.stamp)
        except ValueError as error:  # a tick not newer than the previous one (clock jump, replay)
            self._warn("old tick", f"motor_state tick ignored: {error}")
        self._resolve()

    def _ahead_of_clock(self, stamp, what):
        ahead = stamp - self._now()
        if ahead > MAX_STAMP_AHEAD:
            self._future_stamps += 1
            self._warn("future stamp", f"{what} ignored: stamped {ahead:.3f} s ahead of this node's clock")
            return True
        return False

    def _resolve(self):
        if not self._resampler.pending_ticks:
            return
        for answer in self._resampler.resolve(self._now()):
            if answer.pose is None:
                self._stale_pub.publish(Header(stamp=answer.payload, frame_id=BASE_FRAME))
                self._warn("stale tick", answer.reason)
            else:
                self._publish_tip(answer.payload, answer.pose)
            self._update_health()

    def _publish_tip(self, stamp, pose):
        message = PoseStamped()
        message.header.stamp = stamp
        message.header.frame_id = BASE_FRAME
        message.pose.position.x, message.pose.position.y, message.pose.position.z = (float(v) for v in pose.p)
        (message.pose.orientation.x, message.pose.orientation.y,
         message.pose.orientation.z, message.pose.orientation.w) = (float(v) for v in pose.quat)
        self._tip_pub.publish(message)

    def _level(self):
        counters = self._resampler.counters
        if counters.ticks_answered + counters.stale_ticks == 0:
            return DiagnosticStatus.WARN, "waiting for ticks and mocap samples"
        if counters.consecutive_stale == 0:
            return DiagnosticStatus.OK, "tip pose valid"
        if counters.consecutive_stale >= STALE_ERROR_TICKS:
            return DiagnosticStatus.ERROR, "no tip pose for more than a second"
        return DiagnosticStatus.WARN, "tip pose stale"

    def _update_health(self):
        health = self._level()
        if health != self._health:
            self._health = health
            self._publish_diagnostics()

    def _publish_diagnostics(self):
        level, text = self._level()
        values = {**self._resampler.diagnostics(), "future_stamps": self._future_stamps}
        self._diag_pub.publish(diagnostic_array(self.get_clock().now().to_msg(), f"{self.get_name()}: tip pose",
                                                level, text, "mocap", values))


def main(args=None):
    """Run the mocap bridge node until SIGINT or SIGTERM; returns the exit status."""
    return run_node("mocap_bridge", MocapBridge, args)


if __name__ == "__main__":
    sys.exit(main())
