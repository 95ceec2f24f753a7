"""The driver node: a managed (lifecycle) node between the controllers and the robot.

    configure   connect the backend (simulated robot or PLC) and start the 50 Hz tick
    activate    enable the motors; commands move them from now on
    deactivate  zero velocity, disable the motors (motor_state keeps flowing)
    cleanup     zero velocity, disconnect
    shutdown    (also SIGINT / SIGTERM) zero velocity, disable, disconnect

Each tick runs on its own thread on an absolute 50 Hz grid: the measured state goes out on
motor_state stamped with the tick time (it describes the robot at that time), the safety core
decides the velocity, the backend applies it (and steps the simulated robot over the coming
period); in sim mode the mocap frames of that period go out on mocap/pose one by one at their
arrival times, paced by the wall clock, as a real mocap delivers them. Commands come in on
motor_command; the command answering tick k is applied from tick k + 1 on
(tdcr_core.timing), one that comes later counts as a deadline miss. driver_status goes
out at 10 Hz and on every change (every miss included). Everything that can stop the motors
lives in tdcr_driver.driver_core.
"""

import math
import sys
import threading
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.time import Time

from tdcr_core.conversions import make_motor_state
from tdcr_core.diagnostics import DIAGNOSTICS_PERIOD, DIAGNOSTICS_TOPIC, ERROR, OK, WARN, diagnostic_array
from tdcr_core.node_main import run_node
from tdcr_core.observation import BASE_FRAME, DT, N_MOTORS
from tdcr_core.parameters import load
from tdcr_core.plc_registers import PlcRegisterMap
from tdcr_core.qos import COMMAND_QOS, STREAM_QOS, publisher_endpoints
from tdcr_core.timing import DeadlineMonitor
from tdcr_core.topics import (
    BACKBONE,
    COMMAND_LIVELINESS_LEASE,
    DRIVER_STATUS,
    MOCAP_POSE,
    MOTOR_COMMAND,
    MOTOR_STATE,
    sender_of,
)
from tdcr_driver import driver_core
from tdcr_driver.backends import BackendError, PlcBackend, SimBackend
from tdcr_driver.driver_core import DriverCore, PeriodicSchedule, TickTiming
from tdcr_driver.driver_schema import DRIVER
from tdcr_msgs.msg import DriverStatus, MotorCommand, MotorState
from tdcr_sim.sim_mocap import ReleaseClock

STATUS_PERIOD = 0.1  # [s] driver_status rate and how often the command publishers are counted
LOG_THROTTLE = 1.0  # [s] between repeated error lines of the same kind
BACKBONE_PERIOD = 0.1  # [s] sim only: the true body chain on `backbone`, for visualization
STALL_TICKS = 3  # a tick thread that starts this many periods after its previous start stalled: say why
STATUS_DELIVERY = 0.3  # [s] the process stays this long after shutting down, so the last status is delivered
# /diagnostics level of each stop_reason: a safety stop warns, a failed backend is an error.
DIAGNOSTIC_LEVELS = {driver_core.RUNNING: OK, driver_core.NOT_ENABLED: OK, driver_core.WATCHDOG: WARN,
                     driver_core.BAD_COMMAND: WARN, driver_core.MULTIPLE_PUBLISHERS: WARN,
                     driver_core.BACKEND_ERROR: ERROR, driver_core.SHUTDOWN: WARN}


def _stamp(nanoseconds):
    return Time(nanoseconds=int(nanoseconds)).to_msg()


class DriverNode(LifecycleNode):
    """The driver: lifecycle transitions, the tick thread, command arbitration and status (module docstring)."""

    def __init__(self, **kwargs):
        super().__init__("driver", **kwargs)
        # Checked once here: a bad value ends the process before the backend connects.
        self._config = load(self, DRIVER)
        self._lock = threading.RLock()  # core and backend: tick thread, callbacks, transitions
        self._status_lock = threading.Lock()
        self._core = None
        self._backend = None
        self._period = DT
        self._tick_thread = None
        self._stop_ticks = threading.Event()
        self._timing = TickTiming()
        self._deadlines = DeadlineMonitor()
        self._last_output = None
        self._published_status = None
        self._mocap_clock = ReleaseClock()
        self._mocap_due = deque()  # (release, stamp_ns, frame) of this tick, tick thread only
        self._mocap_pub = None
        self._mocap_frame = "mocap"
        self._command_publishers = []
        self._live_publishers = 0
        self._finalized = False
        self._command_topic = self.resolve_topic_name(MOTOR_COMMAND)
        self._state_pub = self.create_publisher(MotorState, MOTOR_STATE, STREAM_QOS)
        self._status_pub = self.create_publisher(DriverStatus, DRIVER_STATUS, STREAM_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._diagnostics_sent = (None, -math.inf)  # (status key, monotonic time)
        self._backbone_pub = self.create_publisher(PoseArray, BACKBONE, STREAM_QOS)
        self.create_timer(BACKBONE_PERIOD, self._publish_backbone)
        self.create_subscription(MotorCommand, MOTOR_COMMAND, self._on_command, COMMAND_QOS,
                                 event_callbacks=SubscriptionEventCallbacks(liveliness=self._on_liveliness))
        self.create_timer(STATUS_PERIOD, self._on_status_timer)

    # -- lifecycle -------------------------------------------------------------------------------
    def on_configure(self, state):
        """Build the core and connect the backend with the motors disabled, then start the ticks (they
        send zero velocity until activation); FAILURE, naming the cause, for a bad parameter or backend."""
        try:
            core, backend, summary = self._build()
            backend.connect()
        except Exception as error:  # any bad parameter or file: stay unconfigured, say why
            self.get_logger().error(f"configure failed: {error}")
            return TransitionCallbackReturn.FAILURE
        with self._lock:
            # The publishers known so far: liveliness events only report changes.
            core.set_command_publishers(publisher_endpoints(self, self._command_topic))
            core.set_live_publishers(self._live_publishers, time.monotonic())
            self._core, self._backend = core, backend
            self._timing = TickTiming()
            self._deadlines = DeadlineMonitor()
            self._last_output = None
        if isinstance(backend, SimBackend) and backend.mocap is not None:
            self._mocap_pub = self.create_publisher(PoseStamped, MOCAP_POSE, STREAM_QOS)
        self._start_ticks()
        self.get_logger().info(f"configured: {summary}")
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        """Enable the motors at zero velocity; they move only on a command received after this.
        FAILURE (motors stay disabled) when the backend cannot enable."""
        with self._lock:
            try:
                self._backend.enable()
            except BackendError as error:
                self.get_logger().error(f"activate failed, motors stay disabled: {error}")
                return TransitionCallbackReturn.FAILURE
            self._core.set_enabled(True, time.monotonic())
        self.get_logger().info("active: motors enabled, waiting for motor_command")
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state):
        """Write zero velocity and disable the motors; the ticks go on publishing the state."""
        self._stop_motors(disable=True)
        self.get_logger().info("inactive: zero velocity, motors disabled")
        self._log_timing()
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state):
        """Zero velocity, motors disabled, ticks stopped and the backend disconnected."""
        self._disconnect()
        self.get_logger().info("unconfigured: backend disconnected")
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        """Stop for good: zero velocity, motors disabled, backend disconnected; they never move again."""
        with self._lock:
            if self._core is not None:
                self._core.shutdown()
        self._disconnect()
        self._finalized = True
        self.get_logger().info("shut down: zero velocity written, motors disabled, backend disconnected")
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    @property
    def finalized(self):
        """True once the node has shut down (motors at zero, disabled, backend disconnected)."""
        return self._finalized

    def on_error(self, state):
        """After a failed transition: zero velocity, motors disabled, backend disconnected."""
        self._disconnect()
        self.get_logger().error("error during a transition: zero velocity, backend disconnected")
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def _build(self):
        config = self._config
        rate = config["rate"]
        core = DriverCore(float(config["command_timeout"]), float(config["u_max"]), str(config["constraint_mode"]),
                          COMMAND_LIVELINESS_LEASE)
        if config["backend"] == "sim":
            if abs(rate * DT - 1.0) > 1e-9:
                raise ValueError(f"the simulated robot steps {DT} s per tick: rate must be {1.0 / DT:g} Hz")
            # A parameter set here wins over the plant YAML; mocap_rate 0 leaves the YAML's mocap.rate.
            payload, mocap_rate = float(config["payload"]), float(config["mocap_rate"])
            backend = SimBackend(config["plant_config"] or None, payload, int(config["day"]), int(config["seed"]),
                                 bool(config["mocap"]), mocap_rate or None)
            rate_text = f"{mocap_rate:g} Hz" if mocap_rate else "at the plant YAML's rate"
            where = f"simulated robot (payload {payload * 1e3:.0f} g, day {config['day']}, seed {config['seed']}" + (
                f", mocap {rate_text})" if config["mocap"] else ", no mocap)")
        elif config["backend"] == "plc":
            register_map = PlcRegisterMap.load(config["plc_registers"] or None)
            backend = PlcBackend(register_map, config["plc_host"] or None, int(config["plc_port"]) or None)
            where = f"PLC at {backend.host}:{backend.port} (unit {register_map.unit_id}, {register_map.codec.kind})"
        else:
            raise ValueError(f"backend must be 'sim' or 'plc', got {config['backend']!r}")
        self._period = 1.0 / rate
        self._mocap_frame = str(config["mocap_frame"])
        summary = (f"{where}, {rate:g} Hz, command timeout {core.command_timeout * 1e3:.0f} ms, "
                   f"u_max {core.u_max * 1e3:.3f} mm/s ({core.constraint_mode})")
        return core, backend, summary

    def _stop_motors(self, disable):
        with self._lock:
            if self._core is None:
                return
            self._core.set_enabled(False, time.monotonic())
            try:
                self._backend.write_velocity(np.zeros(N_MOTORS))
                if disable:
                    self._backend.disable()
            except BackendError as error:
                self._core.report_backend_error(str(error))
                self.get_logger().error(f"could not confirm zero velocity: {error}")

    def _disconnect(self):
        self._stop_motors(disable=True)
        self._stop_tick_thread()
        with self._lock:
            if self._backend is not None:
                self._backend.close()
            self._backend = None
            self._core = None
            self._last_output = None
        if self._mocap_pub is not None:
            self.destroy_publisher(self._mocap_pub)
            self._mocap_pub = None
        self._log_timing()

    # -- tick ------------------------------------------------------------------------------------
    def _start_ticks(self):
        self._stop_ticks.clear()
        self._tick_thread = threading.Thread(target=self._run_ticks, name="driver_tick", daemon=True)
        self._tick_thread.start()

    def _stop_tick_thread(self):
        if self._tick_thread is not None:
            self._stop_ticks.set()
            self._tick_thread.join()
            self._tick_thread = None

    def _run_ticks(self):
        schedule = PeriodicSchedule(self._period, time.monotonic())
        waited = _run_queue_wait(threading.get_native_id())
        previous = None
        while not self._stop_ticks.is_set():
            delay = schedule.deadline - time.monotonic()
            if delay > 0 and self._stop_ticks.wait(delay):
                break
            # The tick's stamp and the watchdog's clock are read together, before anything else.
            start, stamp_ns = time.monotonic(), self.get_clock().now().nanoseconds
            self._timing.record(start, schedule.deadline, self._period)
            now_waited = _run_queue_wait(threading.get_native_id())
            if previous is not None and start - previous > STALL_TICKS * self._period:
                # The watchdog measures command age on this thread: a stall here is a late watchdog.
                ready = "" if waited is None else (f", {(now_waited - waited) * 1e3:.0f} ms of it runnable but "
                                                   "waiting for a CPU (machine overloaded)")
                self.get_logger().warning(f"tick thread stalled: {(start - previous) * 1e3:.0f} ms since the "
                                          f"previous tick{ready}", throttle_duration_sec=LOG_THROTTLE)
            previous, waited = start, now_waited
            try:
                self._tick(start, stamp_ns)
            except Exception as error:  # the tick must go on: stop the motors and say why
                self.get_logger().error(f"internal error in the tick: {error!r}", throttle_duration_sec=LOG_THROTTLE)
                with self._lock:
                    self._stop_after_failure(f"internal error in the tick: {error!r}")
            schedule.advance(time.monotonic())

    def _stop_after_failure(self, message):
        """Latch the stop in the core and make a best effort to leave the motors at zero, disabled."""
        if self._core is None:
            return
        self._core.report_backend_error(message)
        try:
            self._backend.write_velocity(np.zeros(N_MOTORS))
            self._backend.disable()
        except BackendError:
            pass

    def _tick(self, now, stamp_ns):
        with self._lock:
            core, backend = self._core, self._backend
            if core is None:
                return
            state = None
            try:
                # The state at the tick first: it describes the robot at t_k, before the
                # velocity of the coming period is applied.
                state = backend.read_state()
            except BackendError as error:
                self._backend_failed(error)
            # The answer to the previous tick must be here by now (tdcr_core.timing).
            miss = self._deadlines.tick(stamp_ns, core.enabled and math.isfinite(core.command_age(now)))
            output = core.tick(now)
            events = output.events
            if state is not None:
                self._state_pub.publish(make_motor_state(*state, stamp=_stamp(stamp_ns)))
            mocap = isinstance(backend, SimBackend) and backend.plant is not None and self._mocap_pub is not None
            try:
                if mocap:
                    # Frames measured before the tick may fall due while the plant computes the period.
                    self._mocap_clock.start_tick(backend.plant.time, now, stamp_ns)
                    self._mocap_due.extend(self._mocap_clock.schedule(backend.take_mocap_in_flight()))
                backend.write_velocity(output.velocity)
                backend.step(self._period, self._publish_due_mocap if mocap else None)
                if mocap:
                    self._mocap_due.extend(self._mocap_clock.schedule(backend.take_mocap_samples()))
            except BackendError as error:
                self._backend_failed(error)
                output = core.tick(now)
                events += output.events
            self._last_output = output
            status_changed = miss or self._status_key(core, output) != self._published_status
            self._publish_due_mocap()
        self._log_events(events)
        if status_changed:
            self._publish_status()
        self._release_mocap()

    def _backend_failed(self, error):
        self.get_logger().error(f"backend: {error}", throttle_duration_sec=LOG_THROTTLE)
        self._stop_after_failure(str(error))

    def _log_events(self, events):
        # One call site per severity: rclpy refuses a severity change at the same call site.
        logger = self.get_logger()
        for event in events:
            if event.level == "error":
                logger.error(event.message)
            elif event.level == "warn":
                logger.warning(event.message)
            else:
                logger.info(event.message)

    def _publish_due_mocap(self):
        """Send the frames whose arrival the wall clock has reached."""
        now = time.monotonic()
        while self._mocap_due and self._mocap_due[0][0] <= now:
            _, stamp_ns, frame = self._mocap_due.popleft()
            msg = PoseStamped()
            msg.header.stamp = _stamp(stamp_ns)
            msg.header.frame_id = self._mocap_frame
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in frame.position)
            (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
             msg.pose.orientation.w) = (float(v) for v in frame.quaternion)
            self._mocap_pub.publish(msg)

    def _release_mocap(self):
        """Send the rest of the tick's frames, each at its arrival: all arrive before the next
        tick (sim_mocap.ReleaseClock), so this thread is back in time for it."""
        while self._mocap_due:
            delay = self._mocap_due[0][0] - time.monotonic()
            if delay > 0 and self._stop_ticks.wait(delay):
                self._mocap_due.clear()
                return
            self._publish_due_mocap()

    # -- commands and status ---------------------------------------------------------------------
    def _on_command(self, msg):
        now = time.monotonic()
        sender = sender_of(msg.header)
        with self._lock:
            if self._core is None:
                return
            if sender is not None and sender not in self._core.endpoints:
                # A sender the last count did not know yet: look it up in the graph now.
                self._core.set_command_publishers(publisher_endpoints(self, self._command_topic))
            result = self._core.submit_command(msg.velocity, now, sender)
            if result.accepted:
                self._deadlines.command(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                                        self.get_clock().now().nanoseconds)
        if result.error == driver_core.NOT_FOLLOWED:
            return  # the core reports it once as an event; the tick logs it
        if not result.accepted:
            self.get_logger().error(f"refused motor_command ({result.error}): {result.message}; zero velocity",
                                    throttle_duration_sec=LOG_THROTTLE)
        elif result.correction > 1e-9:
            self.get_logger().warning(
                f"motor_command violated the constraint by {result.correction * 1e3:.4f} mm/s; constrained again",
                throttle_duration_sec=LOG_THROTTLE)

    def _on_liveliness(self, event):
        with self._lock:
            self._live_publishers = event.alive_count
            if self._core is not None:
                self._core.set_live_publishers(event.alive_count, time.monotonic())

    def _on_status_timer(self):
        endpoints = publisher_endpoints(self, self._command_topic)
        with self._lock:
            if self._core is not None:
                self._core.set_command_publishers(endpoints)
        self._command_publishers = sorted(endpoints.values())
        self._publish_status()

    @staticmethod
    def _status_key(core, output):
        return (core.enabled, output.stopped, output.stop_reason, tuple(core.command_publishers), core.followed,
                core.intruder, core.live_publishers)

    def _publish_status(self):
        with self._lock:
            core, output = self._core, self._last_output
            msg = DriverStatus()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.backend = self._backend.name if self._backend is not None else str(self.get_parameter("backend").value)
            now = time.monotonic()
            if core is None or output is None:
                msg.enabled, msg.stopped = False, True
                msg.stop_reason = driver_core.SHUTDOWN if self._finalized else driver_core.NOT_ENABLED
                msg.command_publishers = list(self._command_publishers)
                msg.command_age = math.inf
                msg.live_publishers = self._live_publishers
                key = (False, True, msg.stop_reason, tuple(msg.command_publishers), "", "", msg.live_publishers)
            else:
                msg.enabled, msg.stopped, msg.stop_reason = core.enabled, output.stopped, output.stop_reason
                if not core.enabled and output.stop_reason == driver_core.RUNNING:
                    msg.stopped, msg.stop_reason = True, driver_core.NOT_ENABLED
                msg.command_publishers = list(core.command_publishers)
                msg.command_age = core.command_age(now)
                msg.followed_publisher, msg.intruder = core.followed, core.intruder
                msg.live_publishers = core.live_publishers
                key = self._status_key(core, output)
            msg.deadline_misses = self._deadlines.misses
            msg.last_miss_stamp_ns = self._deadlines.last_miss_ns
            msg.command_delay, msg.command_delay_max = self._deadlines.delay, self._deadlines.delay_max
        with self._status_lock:
            self._published_status = key
            self._status_pub.publish(msg)
            if key != self._diagnostics_sent[0] or now - self._diagnostics_sent[1] >= DIAGNOSTICS_PERIOD:
                self._diagnostics_sent = (key, now)
                self._publish_diagnostics(msg)

    def _publish_diagnostics(self, status):
        """/diagnostics: the state and stop reason of a driver_status message."""
        state = "enabled" if status.enabled else "disabled"
        text = f"{state}, " + (f"stopped: {status.stop_reason}" if status.stopped else "running")
        values = {"backend": status.backend, "enabled": status.enabled, "stopped": status.stopped,
                  "stop_reason": status.stop_reason, "command_publishers": ", ".join(status.command_publishers),
                  "command_age_s": f"{status.command_age:.3f}"}
        self._diag_pub.publish(diagnostic_array(status.header.stamp, f"{self.get_name()}: motors",
                                                DIAGNOSTIC_LEVELS.get(status.stop_reason, ERROR), text,
                                                status.backend, values))

    def _publish_backbone(self):
        """Sim only: the plant's true backbone (link bases, then the tip) as a PoseArray in tdcr_base."""
        with self._lock:
            backend = self._backend
            if not isinstance(backend, SimBackend) or backend.plant is None:
                return
            points = backend.body_positions()
        msg = PoseArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = BASE_FRAME
        for x, y, z in points:
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = float(x), float(y), float(z)
            msg.poses.append(pose)
        self._backbone_pub.publish(msg)

    def _log_timing(self):
        stats = self._timing.summary()
        if stats:
            self.get_logger().info(
                f"tick timing over {stats['ticks']} ticks: start late by p50 {stats['lateness_p50'] * 1e3:.2f} ms, "
                f"p99 {stats['lateness_p99'] * 1e3:.2f} ms, max {stats['lateness_max'] * 1e3:.2f} ms; "
                f"period error p50 {stats['period_error_p50'] * 1e3:.2f} ms, "
                f"p99 {stats['period_error_p99'] * 1e3:.2f} ms, max {stats['period_error_max'] * 1e3:.2f} ms")


def _run_queue_wait(thread_id):
    """[s] the time thread `thread_id` of this process spent runnable but not running (Linux
    schedstat), None where the kernel does not report it."""
    try:
        with open(f"/proc/self/task/{thread_id}/schedstat") as stream:
            return int(stream.read().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return None


def _start():
    """The driver node, configured and activated at once where `autostart` is set."""
    node = DriverNode()
    if node.get_parameter("autostart").value and node.trigger_configure() == TransitionCallbackReturn.SUCCESS:
        node.trigger_activate()
    return node


def _shut_down(node):
    """The way out, by a signal or after an error: zero velocity, motors disabled, backend disconnected."""
    if not node.finalized:
        node.trigger_shutdown()


def main(args=None):
    """Run the driver node until SIGINT or SIGTERM; returns the exit status (1: a bad parameter,
    nothing was connected and the motors were never enabled)."""
    return run_node("driver", _start, args, final_action=_shut_down, linger=STATUS_DELIVERY)


if __name__ == "__main__":
    sys.exit(main())
