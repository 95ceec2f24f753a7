"""Faults injected into the real graph on the simulated robot: crashed, restarted and swapped nodes,
a lost mocap stream, late and out-of-order tip poses. Each fault must end in zero velocity, soon,
with the reason on the status topics, and motion only after an explicit enable.

The reaction times are printed (run with -s to see them) and recorded (tdcr_testing.figures):
`python -m benchmarks.fault_reactions --doc docs/faults.md` writes them into the doc. What is
asserted does not depend on how busy the machine is: the driver applies zero at the first tick
that starts more than command_timeout after the last command (checked on the tick stamps and
DriverStatus.command_age, the driver's own clock), and no tick stamped after a fault is answered
with motion. Wall-clock reaction times only get a loose bound (REACTION_LIMIT) that a broken
mechanism would exceed.
"""

import heapq
import math
import signal
import time
from dataclasses import replace

import numpy as np
import pytest

from tdcr_bringup.graphs import load_graph
from tdcr_controller.controller_loop import STALE_FROM_BRIDGE, LoopConfig
from tdcr_core import pcc
from tdcr_core.conversions import make_pose_stamped
from tdcr_core.observation import DT, U_MAX
from tdcr_core.qos import REFERENCE_QOS, create_command_publisher
from tdcr_core.topics import COMMAND_LIVELINESS_LEASE, MOCAP_POSE, MOTOR_STATE, NAMESPACE, REFERENCE, TIP_POSE
from tdcr_testing.figures import report_figures
from tdcr_testing.graph_helpers import (
    REST_VELOCITY,
    Observer,
    command_violations,
    graph_spec,
    launch_graph,
    launch_spec,
    logs_of,
    stamp_ns,
)
from tdcr_testing.tiny_model import WATCH_OFF, copy_of_tiny_model, tiny_model_dir

pytestmark = [pytest.mark.ros]

COMMAND_TIMEOUT = 0.1  # [s] the driver's default (config/driver.yaml)
TICK_NS = 20_000_000
REACTION_LIMIT = 0.5  # [s] far above the design reaction times (0.05-0.12 s), far below "never"
OVERRIDES = {"driver_sim": {"autostart": True, "seed": 1}, "reference": {"trajectory": "O", "speed": 1.0}}
CONTROLLER = f"{NAMESPACE}/jacobian_controller"
# The visualizer only listens, and on a 2-core machine it takes CPU time the loop under test needs.
NO_VIEWER = ("visualizer",)
OLD_DECOY_TICKS = 50  # how many ticks before the current one an old decoy is stamped
INJECTOR_SLACK = 0.02  # [s] a tip pose sent at most this long after its planned time counts as sent on time
RAW_MOCAP = "mocap/raw"  # where the lost-mocap test sends the simulated mocap, to relay it or cut it
# 10x u_max, zero sum per section: constrained by the driver to u_max on motors 0, 3 and 6.
ROGUE_U = 10 * U_MAX * np.array([1.0, -0.5, -0.5, -1.0, 0.5, 0.5, 1.0, -0.5, -0.5])


def enabled_and_moving(observer, nodes, controller="jacobian_controller"):
    """Wait for the graph, enable the controller and wait until the driver moves the motors."""
    observer.wait_for(lambda: observer.statuses and observer.driver_status() is not None
                      and observer.driver_status().enabled, 90.0, "the graph", nodes)
    response = observer.enable(controller, nodes)
    assert response.success, response.message
    observer.wait_for(lambda: observer.driver_status().stop_reason == "" and observer.moving(), 30.0,
                      "motion after enable", nodes)
    observer.spin(1.0)  # mid-trajectory


def running_now(observer, logs):
    """Wait until the loop is running right now (a command with motion in the last 30 ms, status
    RUNNING), so that the fault injected next is the only one the reaction time measures."""
    def running():
        last = observer.commands[-1] if observer.commands else None
        return (last is not None and np.any(last[2]) and time.monotonic() - last[0] < 0.03
                and observer.statuses[-1][1].state == observer.statuses[-1][1].STATE_RUNNING)

    observer.wait_for(running, 20.0, "the loop running", logs)


def first_after(items, t, condition):
    return next(((r, m) for r, m in items if r > t and condition(m)), (None, None))


@pytest.mark.timeout(150)
def test_killed_controller_stops_the_motors_and_its_restart_waits_for_enable(ros_context, launch_node):
    nodes = launch_graph(launch_node, "sim_jacobian", OVERRIDES, skip=NO_VIEWER)
    observer = Observer(ros_context)
    logs = nodes.values()
    enabled_and_moving(observer, logs)

    running_now(observer, logs)
    nodes["jacobian_controller"].kill()
    killed, killed_ns = time.monotonic(), time.time_ns()
    observer.wait_for(lambda: first_after(observer.driver_statuses, killed, lambda m: m.stop_reason == "watchdog")[0],
                      5.0, "the watchdog", logs)
    observer.spin(0.2)  # the tripping tick's motor_state may still wait in this node's queue
    tripped, _ = first_after(observer.driver_statuses, killed, lambda m: m.stop_reason == "watchdog")
    # The tripping status is the first in the driver's own order that still knows the last command:
    # once the killed publisher's lease lapses the driver forgets it (command_age inf).
    trips = sorted(((stamp_ns(m.header), m) for r, m in observer.driver_statuses
                    if r > killed and m.stop_reason == "watchdog" and math.isfinite(m.command_age)),
                   key=lambda item: item[0])
    if not trips:
        # Only when the driver's tick thread did not run for a whole lease after the kill, which it
        # logs; the simulated robot did not move meanwhile (the tick steps it), and it is stopped now.
        assert "tick thread stalled" in nodes["driver_sim"].output(), logs_of(logs)
        assert observer.driver_status().stopped
        print("\ncontroller killed: the driver's tick thread stalled past the liveliness lease; stopped after it")
    else:
        status = trips[0][1]
        last_command = max(r for r, _, _ in observer.commands if r < tripped)
        # The status goes out right after the tick that tripped; the last command's receive time in
        # the driver is the status stamp less its command_age.
        received = stamp_ns(status.header) - status.command_age * 1e9
        trip_tick = max(t for t in observer.ticks if t <= stamp_ns(status.header))
        report_figures(f"\ncontroller killed: last motor_command -> driver zero velocity (watchdog) "
                       f"{(trip_tick - received) * 1e-6:.0f} ms at the tripping tick, status "
                       f"{status.command_age * 1e3:.0f} ms in the driver, {(tripped - last_command) * 1e3:.0f} ms "
                       "as seen here",
                       {"controller_killed.tick_ms": (trip_tick - received) * 1e-6,
                        "controller_killed.status_ms": status.command_age * 1e3})
        assert status.stopped
        assert trip_tick - received > COMMAND_TIMEOUT * 1e9  # never before the timeout ...
        # 10 ms: a tick's stamp (ROS clock) and the watchdog's monotonic time are read one after the
        # other, and on a loaded machine the thread can be descheduled between the two reads.
        skipped = [t for t in observer.ticks if received + (COMMAND_TIMEOUT + 0.01) * 1e9 < t < trip_tick]
        assert not skipped, "a tick after the timeout still applied the last command"  # ... and at the first one
        assert status.command_age < REACTION_LIMIT
    observer.wait_for(lambda: observer.at_rest(tripped), 5.0, "motors at rest", logs)
    rest = time.monotonic()

    # The killed process's publisher stops counting once its liveliness lease lapses; the restart
    # waits for that, so what follows does not depend on when DDS forgets the process (~20 s).
    observer.wait_for(lambda: first_after(observer.driver_statuses, killed, lambda m: m.live_publishers == 0)[0],
                      COMMAND_LIVELINESS_LEASE + 5.0, "the killed publisher's lease to lapse", logs)
    _, status = first_after(observer.driver_statuses, killed, lambda m: m.live_publishers == 0)
    lapsed = (stamp_ns(status.header) - killed_ns) * 1e-9  # when the driver said so, not when this process took it
    report_figures(f"killed publisher not live after {lapsed * 1e3:.0f} ms (lease {COMMAND_LIVELINESS_LEASE} s)",
                   {"controller_killed.lease_ms": lapsed * 1e3})
    assert status.followed_publisher == "" and lapsed < COMMAND_LIVELINESS_LEASE + REACTION_LIMIT

    # The restarted controller publishes zero velocity until it is enabled; the driver follows it
    # although the dead endpoint is still listed under the same name.
    restarted = time.monotonic()
    controller = launch_spec(launch_node, graph_spec("sim_jacobian", "jacobian_controller"))
    logs = [*nodes.values(), controller]
    observer.wait_for(lambda: len(observer.commands_since(restarted)) >= 25, 60.0,
                      "commands of the restarted controller", logs)
    observer.wait_for(lambda: observer.driver_status().followed_publisher == CONTROLLER
                      and observer.driver_status().stop_reason == "", 10.0,
                      "the driver to follow the restarted controller", logs)
    assert not [m for r, m in observer.driver_statuses if r > restarted and m.stop_reason == "multiple_publishers"]
    observer.spin(1.0)  # the driver accepts the restarted controller's (zero) commands
    enabling = time.monotonic()
    idle = observer.commands_since(restarted)
    assert idle and not any(np.any(u) for _, _, u in idle), "the restarted controller moved before enable"
    assert all(m.state == m.STATE_IDLE for m in observer.statuses_since(restarted + 0.5))
    still = [v for r, _, v in observer.states if rest <= r <= enabling]
    assert len(still) > 50 and np.abs(still).max() < REST_VELOCITY, "the motors moved before enable"
    assert observer.driver_status().stop_reason == ""  # the driver follows it: zero

    assert observer.enable("jacobian_controller", logs).success
    observer.wait_for(lambda: observer.moving(enabling), 20.0, "motion after the explicit enable", logs)
    assert not command_violations(u for _, _, u in observer.commands)
    observer.destroy()


@pytest.mark.timeout(180)
def test_a_second_publisher_never_moves_the_motors(ros_context, launch_node):
    """One-shot and 60 ms bursts of 10x u_max from a second, short-lived publisher (with its own
    claim and with none), the controller disabled and then enabled: the driver applies none of
    them, stops, names the intruder and follows the controller again once it is gone."""
    import rclpy

    from tdcr_msgs.msg import MotorCommand

    nodes = launch_graph(launch_node, "sim_jacobian", OVERRIDES, skip=NO_VIEWER)
    driver = nodes["driver_sim"]
    observer = Observer(ros_context)
    logs = nodes.values()
    rogue = rclpy.create_node("rogue", namespace=NAMESPACE, context=ros_context)

    def following():
        status = observer.driver_status()
        return (status is not None and status.enabled and status.followed_publisher == CONTROLLER
                and status.stop_reason == "" and status.live_publishers == 1)

    def inject(messages, claim):
        publisher, sender = create_command_publisher(rogue, MotorCommand)
        # Readiness: the driver's subscription matched it (it counts two live publishers), so the
        # rogue's first message reaches the driver; and the driver lists it by name.
        observer.wait_for(lambda: observer.driver_status().live_publishers == 2
                          and f"{NAMESPACE}/rogue" in observer.driver_status().command_publishers, 10.0,
                          "the rogue publisher matched by the driver", logs)
        refused = driver.output().count("refused motor_command from")
        sent = time.monotonic()
        sent_ns = rogue.get_clock().now().nanoseconds  # on the clock of the driver's tick stamps
        for _ in range(messages):
            msg = MotorCommand(velocity=list(ROGUE_U))
            msg.header.stamp = rogue.get_clock().now().to_msg()
            msg.header.frame_id = sender if claim else ""
            publisher.publish(msg)
            observer.spin(0.02)
        rogue.destroy_publisher(publisher)
        observer.wait_for(lambda: driver.output().count("refused motor_command from") > refused, 5.0,
                          "the driver to refuse the rogue", logs)
        observer.wait_for(lambda: first_after(observer.driver_statuses, sent,
                                              lambda m: f"{NAMESPACE}/rogue" in m.intruder)[0],
                          5.0, "driver_status naming the intruder", logs)
        observer.wait_for(following, 10.0, "the driver to follow the controller again", logs)
        observer.wait_for(lambda: observer.states and observer.states[-1][1] > sent_ns + 0.6e9, 10.0,
                          "motor_state of the ticks 0.6 s after the rogue's first command", logs)
        return sent, sent_ns

    cases = [(1, False), (1, True), (3, False), (3, True)]  # one-shot and 60 ms bursts, with and without a claim
    observer.wait_for(following, 90.0, "the driver following the idle controller", logs)
    for messages, claim in cases:
        _, sent_ns = inject(messages, claim)
        window = [v for _, t, v in observer.states if sent_ns <= t <= sent_ns + 0.5e9]  # by tick stamp
        peak = np.abs(window).max()
        report_figures(f"\ncontroller disabled, {messages} rogue message(s), claim {claim}: peak motor velocity "
                       f"{peak * 1e3:.3f} mm/s", {"second_publisher.disabled_peak_mm_s": peak * 1e3})
        assert len(window) > 10 and peak < REST_VELOCITY

    assert observer.enable("jacobian_controller", logs).success
    observer.wait_for(lambda: following() and observer.moving(), 30.0, "motion after enable", logs)
    observer.spin(1.0)
    for messages, claim in cases:
        running_now(observer, logs)
        sent, sent_ns = inject(messages, claim)
        window = [v for _, t, v in observer.states if sent_ns - 0.1e9 <= t <= sent_ns + 0.5e9]
        own = [u for r, _, u in observer.commands if sent - 0.3 <= r <= sent + 0.5 and np.abs(u).max() <= U_MAX]
        peak, commanded = np.abs(window).max(), np.abs(own).max()
        report_figures(f"controller enabled, {messages} rogue message(s), claim {claim}: peak motor velocity "
                       f"{peak * 1e3:.3f} mm/s, controller's peak command {commanded * 1e3:.3f} mm/s",
                       {"second_publisher.enabled_peak_mm_s": peak * 1e3,
                        "second_publisher.enabled_own_peak_mm_s": commanded * 1e3})
        assert len(window) > 10 and peak < commanded + REST_VELOCITY
    rogue.destroy_node()
    observer.destroy()


@pytest.mark.timeout(150)
def test_a_second_reference_publisher_holds_the_controller_until_it_is_gone(ros_context, launch_node):
    """A second node publishing reference windows 10 cm off: the controller holds with the reason
    (it cannot know which publisher to follow) and answers with zero, and runs again by itself
    once the stranger's liveliness lease has run out."""
    import rclpy

    from tdcr_core.conversions import make_reference
    from tdcr_core.observation import N_F
    from tdcr_core.trajectories import straight_pose
    from tdcr_msgs.msg import ReferenceWindow

    nodes = launch_graph(launch_node, "sim_jacobian", OVERRIDES, skip=NO_VIEWER)
    observer = Observer(ros_context)
    logs = nodes.values()
    enabled_and_moving(observer, logs)
    running_now(observer, logs)

    stranger = rclpy.create_node("stranger", namespace=NAMESPACE, context=ros_context)
    publisher = stranger.create_publisher(ReferenceWindow, REFERENCE, REFERENCE_QOS)
    target = straight_pose() + np.array([0.1, 0.0, -0.02, 0.0, 0.0, 0.0])
    stranger.create_timer(DT, lambda: publisher.publish(
        make_reference(np.repeat(target[None], N_F, axis=0), stranger.get_clock().now().to_msg())))
    started = time.monotonic()

    def conflict_reported():
        return any("reference has 2 live publishers" in m.reason for m in observer.statuses_since(started))

    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(stranger)
    executor.add_node(observer.node)
    deadline = time.monotonic() + 10.0
    while not conflict_reported() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    assert conflict_reported(), "no hold naming the second reference publisher\n" + logs_of(logs)
    held_from = next(r for r, m in observer.statuses if r > started and "reference has 2 live" in m.reason)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
    held = [u for r, _, u in observer.commands if r > held_from + 0.1]
    assert len(held) > 10 and not any(np.any(u) for u in held), "motion while two reference publishers were live"
    executor.remove_node(observer.node)
    stranger.destroy_node()
    gone = time.monotonic()
    observer.wait_for(lambda: observer.moving(gone + COMMAND_LIVELINESS_LEASE), 20.0,
                      "motion again once the stranger's lease ran out", logs)
    assert observer.statuses[-1][1].state == observer.statuses[-1][1].STATE_RUNNING
    observer.destroy()


@pytest.mark.timeout(120)
def test_lost_mocap_stream_and_killed_bridge_give_zero_velocity_with_a_reason(ros_context, launch_node):
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import qos_profile_sensor_data

    # The driver's simulated mocap goes to mocap/raw; the test relays it to mocap/pose and can cut it.
    specs = {spec.key: spec for spec in load_graph("sim_jacobian") if spec.key not in NO_VIEWER}
    specs["driver_sim"] = replace(specs["driver_sim"], remappings={MOCAP_POSE: RAW_MOCAP})
    nodes = {key: launch_spec(launch_node, spec, OVERRIDES.get(key)) for key, spec in specs.items()}
    logs = nodes.values()
    observer = Observer(ros_context)
    relay = {"on": True}
    relay_pub = observer.node.create_publisher(PoseStamped, MOCAP_POSE, qos_profile_sensor_data)

    def forward(msg):
        if relay["on"]:
            relay_pub.publish(msg)

    observer.node.create_subscription(PoseStamped, RAW_MOCAP, forward, 50)
    enabled_and_moving(observer, logs)

    def zero_with_reason(what, reason):
        cut, cut_ns = time.monotonic(), time.time_ns()

        def first_zero():
            # The first zero answering a tick after the cut (a frame relayed just before it still
            # decides the tick it follows); a tick before the cut may have been held for a late
            # pose, and the next one answered with motion.
            return next(((r, s) for r, s, u in observer.commands
                         if r > cut and s > cut_ns + TICK_NS and not np.any(u)), None)

        observer.wait_for(first_zero, 5.0, f"zero velocity after {what}", logs)
        zero, zero_ns = first_zero()
        observer.spin(0.5)
        later = [u for _, s, u in observer.commands if s >= zero_ns]
        statuses = observer.statuses_since(zero)
        report_figures(f"\n{what}: controller's first zero command after {(zero - cut) * 1e3:.0f} ms "
                       f"({statuses[0].reason})", {f"{what.replace(' ', '_')}.zero_ms": (zero - cut) * 1e3})
        assert zero - cut < REACTION_LIMIT
        # No tick after the last mocap frame gets motion (its frames are stamped before they are sent).
        assert not [s for _, s, u in observer.commands if s > cut_ns + TICK_NS and np.any(u)]
        assert len(later) >= 15 and not any(np.any(u) for u in later)
        # HOLD all along; a loaded machine may also delay motor_state past input_timeout now and then.
        assert all(m.state == m.STATE_HOLD and not m.active for m in statuses)
        assert any(reason in m.reason for m in statuses), sorted({m.reason for m in statuses})
        observer.wait_for(lambda: observer.at_rest(zero), 5.0, f"motors at rest after {what}", logs)

    running_now(observer, logs)
    relay["on"] = False
    zero_with_reason("mocap stream stopped", STALE_FROM_BRIDGE)  # the bridge says so: no wait for pose_timeout
    # A stale tip pose is a hold, not a fault: the controller goes on once poses come back.
    relay["on"] = True
    back = time.monotonic()
    observer.wait_for(lambda: any(np.any(u) for _, _, u in observer.commands_since(back)), 10.0,
                      "commands once the mocap stream is back", logs)
    observer.spin(0.5)
    running_now(observer, logs)
    nodes["mocap_bridge"].kill()
    zero_with_reason("mocap bridge killed", "no pose within")  # nobody says so: the controller's own timeout
    assert nodes["jacobian_controller"].alive() and nodes["driver_sim"].alive()
    assert not command_violations(u for _, _, u in observer.commands)
    observer.destroy()


class TipPoseInjector:
    """Plays the mocap bridge: answers each motor_state tick with the PCC tip pose of its motor
    lengths, delivered after `delay`, optionally swapped with the next tick's, plus decoys: poses
    outside the workspace stamped with an old tick or far in the future, which a controller that
    used them would fault on."""

    def __init__(self, observer):
        from geometry_msgs.msg import PoseStamped

        from tdcr_msgs.msg import MotorState

        self.node = observer.node
        self.publisher = self.node.create_publisher(PoseStamped, TIP_POSE, 10)
        self.delay, self.swap, self.decoys = 0.0, False, None
        self.queue = []  # (due, order, message)
        self.sent = {}  # stamp ns -> monotonic send time of its true pose
        self.due = {}  # stamp ns -> when its true pose was to be sent (the tick's arrival here + delay)
        self.phase_of = {}  # stamp ns -> phase name at its tick
        self.phase = "start"  # until the test sets the first phase
        self.held = None
        self.held_ticks = []
        self.ticks = []
        self._order = 0
        self.node.create_subscription(MotorState, MOTOR_STATE, self._on_tick, 10)
        self.node.create_timer(0.005, self._flush)  # delays are 30 ms and more: 5 ms resolution is plenty

    def _push(self, due, msg):
        self._order += 1
        heapq.heappush(self.queue, (due, self._order, msg))

    def _on_tick(self, msg):
        stamp = stamp_ns(msg.header)
        self.ticks.append(stamp)
        self.phase_of[stamp] = self.phase
        p, phi = pcc.forward_kinematics(np.array(msg.position))
        pose = make_pose_stamped(p, phi, msg.header.stamp)
        now = time.monotonic()
        self.due[stamp] = now + self.delay
        if self.swap and self.held is None:
            self.held = pose  # this tick's pose goes out after the next tick's
            self.held_ticks.append(stamp)
        elif self.swap:
            self._push(now + self.delay, pose)
            self._push(now + self.delay, self.held)
            self.held = None
        else:
            self._push(now + self.delay, pose)
        if self.decoys == "old" and len(self.ticks) > OLD_DECOY_TICKS:
            # A tick one second old: answered long ago (its pose or pose_timeout), even by a
            # controller that a loaded machine kept from running for a while.
            self._push(now, self._decoy(self.ticks[-1 - OLD_DECOY_TICKS]))
        elif self.decoys == "future":
            self._push(now, self._decoy(stamp + 1000 * 10**9 + len(self.ticks)))

    @staticmethod
    def _decoy(stamp):
        from tdcr_core.conversions import seconds_to_stamp

        return make_pose_stamped(np.array([0.6, 0.0, 2.0]), np.zeros(3), seconds_to_stamp(stamp * 1e-9))

    def _flush(self):
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            _, _, msg = heapq.heappop(self.queue)
            stamp = stamp_ns(msg.header)
            if msg.pose.position.z < 1.0:
                self.sent[stamp] = now
            self.publisher.publish(msg)

    def set_phase(self, name, delay=0.0, swap=False, decoys=None):
        self.phase, self.delay, self.swap, self.decoys, self.held = name, delay, swap, decoys, None


@pytest.mark.timeout(120)
def test_late_out_of_order_and_stale_tip_poses_never_drive_the_motors(ros_context, launch_node):
    # A pose_timeout well above the late phase's delay: that phase checks that a pose coming after
    # the next tick is still used, and on a loaded machine the test process itself adds delay.
    pose_timeout = 0.1
    nodes = launch_graph(launch_node, "sim_jacobian",
                         {**OVERRIDES, "driver_sim": {"autostart": True, "mocap": False},
                          "jacobian_controller": {"pose_timeout": pose_timeout}},
                         skip=("mocap_bridge", *NO_VIEWER))
    logs = nodes.values()
    observer = Observer(ros_context)
    injector = TipPoseInjector(observer)
    observer.wait_for(lambda: observer.statuses and observer.driver_status() is not None
                      and observer.driver_status().enabled, 90.0, "the graph", logs)
    assert observer.enable("jacobian_controller", logs).success
    observer.wait_for(lambda: any(np.any(u) for _, _, u in observer.commands), 30.0, "motion", logs)
    phases = [("on time", {}), ("late 30 ms", {"delay": 0.03}),
              ("too late", {"delay": pose_timeout + 0.1}), ("on time again", {}),
              ("out of order", {"swap": True}), ("old decoys", {"decoys": "old"}),
              ("future decoys", {"decoys": "future"}), ("after decoys", {})]
    for name, options in phases:
        injector.set_phase(name, **options)
        observer.spin(1.5)
    injector.set_phase("end")
    observer.spin(0.3)
    assert nodes["jacobian_controller"].alive(), logs_of(logs)

    answered = {}
    for received, stamp, u in observer.commands:
        assert stamp not in answered, "a tick was answered twice"
        answered[stamp] = (received, u)
    ticks = [t for t in injector.ticks if t in answered]
    assert len(ticks) > 0.8 * len(injector.ticks)

    def moving_share(phase, punctual=False):
        chosen = [t for t in injector.ticks if injector.phase_of[t] == phase and t in answered][5:]  # the
        if punctual:  # first ticks may predate the switch; this process, not the controller, was late
            chosen = [t for t in chosen if injector.sent.get(t, np.inf) - injector.due[t] <= INJECTOR_SLACK]
        return np.mean([np.any(answered[t][1]) for t in chosen]) if chosen else np.nan, len(chosen)

    shares = {name: moving_share(name) for name, _ in phases}
    report_figures("\nshare of ticks answered with motion: "
                   + ", ".join(f"{k} {v:.2f} ({n})" for k, (v, n) in shares.items()),
                   {f"tip_pose.moving_share.{k.replace(' ', '_')}": v for k, (v, _) in shares.items()})
    # A pose this process sent on time (within INJECTOR_SLACK of its plan, 30 ms late included) is
    # used; on a loaded machine the test process itself is late at times, and those ticks say nothing
    # about the controller.
    for name in ("on time", "late 30 ms", "on time again", "old decoys", "after decoys"):
        share, count = moving_share(name, punctual=True)
        reasons = sorted({m.reason for _, m in observer.statuses if m.reason})
        assert count > 20 and share > 0.6, f"{name}: {share:.2f} of {count} ticks sent on time; reasons {reasons}"
    # Poses later than pose_timeout: every such tick is answered with zero, never from the late pose.
    assert shares["too late"][1] > 30 and shares["too late"][0] == 0.0
    # Every command with motion came after the pose of its own tick was sent.
    for stamp, (received, u) in answered.items():
        if np.any(u):
            assert stamp in injector.sent and injector.sent[stamp] < received
    # Out of order: a tick whose pose comes after the next tick's is answered with zero, unless that
    # next tick's motor_state had not reached the controller yet (then the pose still came in time).
    swapped = [t for t in injector.held_ticks if t in answered][3:]
    assert len(swapped) > 15 and not all(np.any(answered[t][1]) for t in swapped)
    statuses = [m for _, m in observer.statuses]
    assert any(m.state == m.STATE_HOLD and "no pose within" in m.reason for m in statuses)
    assert any(m.state == m.STATE_HOLD and "no pose for a tick" in m.reason for m in statuses)
    assert not any(m.state == m.STATE_FAULT for m in statuses), "a decoy pose was used"
    assert not command_violations(u for _, _, u in observer.commands)
    observer.destroy()


@pytest.mark.timeout(120)
def test_driver_restart_is_noticed_by_the_controller(ros_context, launch_node):
    nodes = launch_graph(launch_node, "sim_jacobian", OVERRIDES, skip=NO_VIEWER)
    observer = Observer(ros_context)
    enabled_and_moving(observer, nodes.values())
    input_timeout, check_period = LoopConfig().input_timeout, 0.02

    running_now(observer, nodes.values())
    nodes["driver_sim"].kill()
    killed, killed_ns = time.monotonic(), time.time_ns()
    observer.wait_for(lambda: any("motor_state stale" in m.reason for m in observer.statuses_since(killed)), 5.0,
                      "the controller to notice", nodes.values())
    # Without a driver no tick comes: the controller's own zero answers none (stamped after the newest
    # tick). A zero that answered the newest tick instead (its mocap frame lost) came by chance.
    newest = max(s for s in observer.ticks if s <= killed_ns)
    zero = next((r for r, s, u in observer.commands if r > killed and s > newest and not np.any(u)), None)
    assert zero is not None, "no zero command of the controller's own after the driver was killed"
    received, noticed = next((r, m) for r, m in observer.statuses if r > killed and "motor_state stale" in m.reason)
    # The status is stamped when the controller decides it: that, not when this process got round
    # to taking it (a loaded test process can take a backlog late, all at once), is its reaction.
    reaction = (stamp_ns(noticed.header) - killed_ns) * 1e-9
    report_figures(f"\ndriver killed: 'motor_state stale' decided after {reaction * 1e3:.0f} ms; this process "
                   f"received the first zero command after {(zero - killed) * 1e3:.0f} ms, the status after "
                   f"{(received - killed) * 1e3:.0f} ms",
                   {"driver_killed.zero_ms": (zero - killed) * 1e3, "driver_killed.status_ms": reaction * 1e3})
    # By design within pose_timeout (the pending tick) and input_timeout + check_period (the status).
    design = input_timeout + check_period
    assert reaction < REACTION_LIMIT, f"{reaction * 1e3:.0f} ms (design: {design * 1e3:.0f} ms)"
    observer.spin(0.5)
    outage = observer.commands_since(zero)
    assert len(outage) >= 15 and not any(np.any(u) for _, _, u in outage)
    status = observer.statuses[-1][1]
    assert status.state == status.STATE_HOLD and not status.active

    restarted, restarted_ns = time.monotonic(), time.time_ns()
    driver = launch_spec(launch_node, graph_spec("sim_jacobian", "driver_sim"), OVERRIDES["driver_sim"])
    logs = [*nodes.values(), driver]
    observer.wait_for(lambda: first_after(observer.driver_statuses, restarted, lambda m: m.enabled)[0], 60.0,
                      "the restarted driver", logs)
    # A driver restart is a hold, not a fault: commands answer the new driver's ticks once its tip
    # pose flows, and every command answering anything before them was zero.
    observer.wait_for(lambda: observer.moving(restarted), 30.0, "motion on the restarted driver", logs)
    between = [u for r, s, u in observer.commands if r > zero and s < restarted_ns]
    assert between and not any(np.any(u) for u in between)
    assert not command_violations(u for _, _, u in observer.commands)
    observer.destroy()


@pytest.mark.timeout(180)
def test_two_controllers_stop_the_driver_and_a_swap_is_stop_start_enable(ros_context, launch_node,
                                                                        tmp_path_factory, tmp_path):
    nodes = launch_graph(launch_node, "sim_jacobian", OVERRIDES, skip=NO_VIEWER)
    model_dir = tiny_model_dir(tmp_path_factory)
    observer = Observer(ros_context)
    enabled_and_moving(observer, nodes.values())
    neural_spec = graph_spec("sim_neural", "neural_controller")

    # A model whose file does not match its metadata checksum is refused at start.
    tampered = copy_of_tiny_model(tmp_path_factory, tmp_path / "tampered")
    with open(tampered / "policy.pt", "ab") as f:
        f.write(b"\0")
    refused = launch_spec(launch_node, neural_spec, {"model_dir": str(tampered)})
    assert refused.proc.wait(60.0) == 1
    assert "policy.pt: sha256" in refused.output() and "does not match" in refused.output()

    started = time.monotonic()
    neural = launch_spec(launch_node, neural_spec, {"model_dir": str(model_dir), **WATCH_OFF})
    logs = [*nodes.values(), neural]
    both = [CONTROLLER, f"{NAMESPACE}/neural_controller"]

    def named_conflict():
        return first_after(observer.driver_statuses, started,
                           lambda m: m.stop_reason == "multiple_publishers" and sorted(m.command_publishers) == both)

    observer.wait_for(lambda: named_conflict()[0], 60.0, "multiple_publishers naming both controllers", logs)
    conflict, status = named_conflict()
    refusing = first_after(observer.driver_statuses, started, lambda m: m.stop_reason == "multiple_publishers")[0]
    report_figures(f"\nsecond controller: driver refuses {(refusing - started):.1f} s after its process started",
                   {"second_controller.refused_s": refusing - started})
    assert status.stopped and refusing <= conflict
    observer.wait_for(lambda: observer.at_rest(conflict), 5.0, "motors at rest", logs)
    # The Jacobian controller goes on commanding motion (on a loaded machine it may hold a few ticks
    # first, while the neural controller loads), and the driver goes on refusing it.
    observer.wait_for(lambda: any(np.any(u) for _, _, u in observer.commands_since(conflict)), 20.0,
                      "the Jacobian controller commanding motion after the conflict", logs)
    observer.spin(0.5)
    assert observer.driver_status().stop_reason == "multiple_publishers" and observer.at_rest()

    assert nodes["jacobian_controller"].stop(signal.SIGINT) == 0
    observer.wait_for(lambda: list(observer.driver_status().command_publishers) == [f"{NAMESPACE}/neural_controller"],
                      10.0, "a single publisher", logs)
    single = time.monotonic()
    # The driver follows the idle neural controller, whose commands are zero: as soon as one of them
    # is accepted (on a loaded machine the neural process may take a while to answer its ticks).
    observer.wait_for(lambda: observer.driver_status().stop_reason == "" and observer.at_rest(), 20.0,
                      "the driver to follow the idle neural controller", logs)
    assert observer.enable("neural_controller", logs).success
    observer.wait_for(lambda: observer.moving(single) and observer.driver_status().stop_reason == "", 30.0,
                      "the driver to follow the neural controller", logs)
    assert not command_violations(u for _, _, u in observer.commands)
    observer.destroy()
