"""The driver node over a real ROS graph: lifecycle, rates, commands, watchdog, refusals,
arbitration, SIGINT, and the PLC backend end to end against the plc_simulator process."""

import math
import signal
import time

import numpy as np
import pytest

from tdcr_core.observation import DT
from tdcr_core.qos import create_command_publisher
from tdcr_core.topics import DRIVER_STATUS, MOCAP_POSE, MOTOR_COMMAND, MOTOR_STATE, NAMESPACE
from tdcr_testing.graph_helpers import REST_VELOCITY
from tdcr_testing.ros_fixtures import spin_until

pytestmark = [pytest.mark.ros]

U = np.array([5.0, -2.5, -2.5, 0.0, 0.0, 0.0, -2.0, 1.0, 1.0]) * 1e-3  # constrained [m/s]


class Probe:
    """An in-test node that plays controller and observer of the driver."""

    def __init__(self, context, name="driver_probe"):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from lifecycle_msgs.srv import ChangeState, GetState

        from tdcr_msgs.msg import DriverStatus, MotorCommand, MotorState

        self.context = context
        self.node = rclpy.create_node(name, namespace=NAMESPACE, context=context)
        self.states, self.statuses, self.poses = [], [], []
        self.node.create_subscription(MotorState, MOTOR_STATE,
                                      lambda m: self.states.append((time.monotonic(), m)), 10)
        self.node.create_subscription(DriverStatus, DRIVER_STATUS,
                                      lambda m: self.statuses.append((time.monotonic(), m)), 10)
        self.node.create_subscription(PoseStamped, MOCAP_POSE, lambda m: self.poses.append((time.monotonic(), m)), 50)
        self.command_pub, self.sender = create_command_publisher(self.node, MotorCommand)
        self.change_state = self.node.create_client(ChangeState, f"{NAMESPACE}/driver/change_state")
        self.get_state = self.node.create_client(GetState, f"{NAMESPACE}/driver/get_state")
        self.command = None  # velocity sent at 50 Hz while not None
        self.sent = []  # monotonic send times
        self.sent_commands = []
        self.node.create_timer(0.02, self._send)

    def _send(self):
        if self.command is None:
            return
        from tdcr_msgs.msg import MotorCommand

        msg = MotorCommand()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = self.sender
        msg.velocity = np.asarray(self.command, dtype=float)
        self.command_pub.publish(msg)
        self.sent.append(time.monotonic())
        self.sent_commands.append(msg.velocity)

    def spin(self, seconds):
        spin_until(self.context, self.node, lambda: False, seconds)

    def wait_for(self, condition, timeout, what, log=None):
        ok = spin_until(self.context, self.node, condition, timeout)
        assert ok, f"timed out waiting for {what}" + (f"; driver output:\n{log()}" if log else "")

    def transition(self, label, log):
        from lifecycle_msgs.srv import ChangeState

        assert self.change_state.wait_for_service(timeout_sec=0.0) or spin_until(
            self.context, self.node, lambda: self.change_state.service_is_ready(), 15.0), log()
        request = ChangeState.Request()
        request.transition.label = label
        future = self.change_state.call_async(request)
        self.wait_for(future.done, 15.0, f"{label} response", log)
        return future.result().success

    def lifecycle_state(self, log):
        from lifecycle_msgs.srv import GetState

        self.wait_for(self.get_state.service_is_ready, 15.0, "get_state service", log)
        future = self.get_state.call_async(GetState.Request())
        self.wait_for(future.done, 15.0, "get_state response", log)
        return future.result().current_state.label

    def wait_until_at_rest(self, log, timeout=3.0):
        """The motors come to rest (every |v| < 0.5 mm/s): the velocity ramps down with the
        motor lag, in plant time, which a loaded machine stretches."""
        since = time.monotonic()

        def at_rest():
            latest = self.states_since(since)
            return bool(latest) and np.abs(np.array(latest[-1].velocity)).max() < REST_VELOCITY

        self.wait_for(at_rest, timeout, "motors at rest", log)

    def last_status(self):
        return self.statuses[-1][1] if self.statuses else None

    def states_since(self, t):
        return [m for (r, m) in self.states if r >= t]

    def destroy(self):
        self.node.destroy_node()


def start_driver(launch_node, **params):
    from tdcr_core.resources import config_path

    return launch_node("tdcr_driver.driver_node", namespace=NAMESPACE,
                       params_file=config_path("tdcr_driver", "driver.yaml"), params={"seed": 3, **params})


def stamp_seconds(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def assert_period(stamps, period, what):
    """Messages `period` [s] apart by their stamps, as the median spacing (within 10 %). A loaded
    machine may skip a tick (a gap of whole periods, which the driver counts), which moves the
    median only when most are skipped; a wrong rate fails."""
    steps = np.diff(stamps) / period
    assert len(steps) > 10, f"{what}: only {len(steps) + 1} messages"
    assert 0.9 < np.median(steps) < 1.1, f"{what}: spacing / period {np.round(steps, 2)}"


@pytest.mark.timeout(90)
def test_lifecycle_rates_and_motion(ros_context, launch_node):
    driver = start_driver(launch_node)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.statuses, 30.0, "driver_status from the unconfigured node", driver.output)
    status = probe.last_status()
    assert status.stop_reason == "not_enabled" and not status.enabled and status.backend == "sim"
    assert math.isinf(status.command_age)
    assert probe.lifecycle_state(driver.output) == "unconfigured"
    assert not probe.states  # no ticks before configure

    assert probe.transition("configure", driver.output)
    assert probe.lifecycle_state(driver.output) == "inactive"
    t0 = time.monotonic()
    probe.command = U  # commands while inactive must not move anything
    probe.spin(1.6)
    states = probe.states_since(t0 + 0.3)
    poses = [m for (r, m) in probe.poses if r >= t0 + 0.3]
    # motor_state at 50 Hz, mocap frames at 120 Hz (less dropouts).
    assert_period([stamp_seconds(m) for m in states], DT, "motor_state")
    assert_period([stamp_seconds(m) for m in poses], 1.0 / 120.0, "mocap/pose")
    assert all(m.header.frame_id == "mocap" for m in poses)
    assert all(np.diff([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in poses]) > 0)  # in order
    assert 0.5 < poses[-1].pose.position.z < 0.8  # the upright tip, about 0.77 m up
    l_inactive = np.array([m.position for m in states])
    assert np.ptp(l_inactive, axis=0).max() < 5e-5, np.ptp(l_inactive, axis=0)
    assert probe.last_status().stop_reason == "not_enabled"

    assert probe.transition("activate", driver.output)
    t1 = time.monotonic()
    probe.wait_for(lambda: probe.last_status().stop_reason == "" and probe.last_status().enabled, 5.0,
                   "running status", driver.output)
    probe.spin(1.0)
    moving = probe.states_since(t1)
    dl = np.array(moving[-1].position) - np.array(moving[0].position)
    assert dl[0] > 2e-3 and dl[1] < -1e-3 and dl[6] < -0.8e-3, dl
    np.testing.assert_allclose(np.array(moving[-1].velocity)[[0, 6]], U[[0, 6]], atol=1.5e-3)
    assert probe.last_status().command_publishers == [f"{NAMESPACE}/driver_probe"]
    assert probe.last_status().followed_publisher == f"{NAMESPACE}/driver_probe"
    assert probe.last_status().live_publishers == 1
    # The driver talks to this default-configured process over UDP: a crashed peer's shared-memory
    # port cannot stall its tick (tdcr_core/config/fastdds_localhost_udp.xml).
    assert driver.dds_shared_memory() == []

    assert probe.transition("deactivate", driver.output)
    probe.wait_until_at_rest(driver.output)
    t2 = time.monotonic()
    probe.spin(0.5)
    rest = np.array([m.position for m in probe.states_since(t2)])
    # Stays still although commands keep coming (at U, motor 0 would move 2.5 mm in 0.5 s).
    assert np.ptp(rest, axis=0).max() < 1e-4, np.ptp(rest, axis=0)
    assert probe.last_status().stop_reason == "not_enabled" and not probe.last_status().enabled
    probe.command = None
    assert probe.transition("cleanup", driver.output)
    assert probe.lifecycle_state(driver.output) == "unconfigured"
    probe.destroy()


@pytest.mark.timeout(60)
def test_watchdog_stops_the_motors(ros_context, launch_node):
    driver = start_driver(launch_node, autostart=True, mocap=False)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.last_status() is not None and probe.last_status().enabled, 30.0,
                   "active driver", driver.output)
    probe.command = U
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 5.0, "running driver", driver.output)
    probe.spin(0.6)
    assert np.array(probe.states[-1][1].velocity)[0] > 2.5e-3
    probe.command = None
    last_sent = probe.sent[-1]
    trips_before = driver.output().count("watchdog: no command")  # a starved machine may have tripped it
    probe.wait_for(lambda: probe.last_status().stop_reason == "watchdog", 2.0, "watchdog", driver.output)
    tripped = next(r for r, m in probe.statuses if r > last_sent and m.stop_reason == "watchdog")
    reaction = tripped - last_sent
    # Never before command_timeout (0.1 s after the receive time); benchmarks/driver_jitter.py measures it.
    assert 0.1 <= reaction < 1.0, f"watchdog reaction {reaction * 1e3:.0f} ms"
    probe.wait_until_at_rest(driver.output)
    probe.spin(0.3)
    assert driver.output().count("watchdog: no command") == trips_before + 1  # once, not every tick
    probe.command = U
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 2.0, "resumed", driver.output)
    # The tick logs its events after releasing the lock, so the 10 Hz status may go out first.
    probe.wait_for(lambda: "watchdog: commands resumed" in driver.output(), 2.0, "the resume logged", driver.output)
    probe.destroy()


@pytest.mark.timeout(60)
def test_bad_commands_are_refused(ros_context, launch_node):
    driver = start_driver(launch_node, autostart=True, mocap=False)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.last_status() is not None and probe.last_status().enabled, 30.0,
                   "active driver", driver.output)
    probe.command = U
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 5.0, "running driver", driver.output)
    probe.spin(0.5)
    for bad in (np.where(np.arange(9) == 4, np.nan, U), np.where(np.arange(9) == 0, np.inf, U)):
        probe.command = bad
        probe.wait_for(lambda: probe.last_status().stop_reason == "bad_command", 2.0, "bad_command", driver.output)
        probe.wait_until_at_rest(driver.output)
        probe.spin(1.0)  # keep sending it: every one is refused, the log line is throttled
        assert probe.last_status().stopped and probe.last_status().stop_reason == "bad_command"
        probe.command = U
        probe.wait_for(lambda: probe.last_status().stop_reason == "", 2.0, "valid again", driver.output)
    probe.command = None
    # Refusals are logged, but throttled (one line per second at most).
    refusals = driver.output().count("refused motor_command (not_finite)")
    bad_sent = sum(1 for command in probe.sent_commands if not np.all(np.isfinite(command)))
    assert bad_sent > 100 and 1 <= refusals <= bad_sent / 10, (refusals, bad_sent)
    probe.destroy()


@pytest.mark.timeout(60)
def test_two_command_publishers_stop_the_motors(ros_context, launch_node):
    import rclpy

    from tdcr_msgs.msg import MotorCommand

    driver = start_driver(launch_node, autostart=True, mocap=False)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.last_status() is not None and probe.last_status().enabled, 30.0,
                   "active driver", driver.output)
    probe.command = U
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 5.0, "running driver", driver.output)
    rogue = rclpy.create_node("rogue_controller", namespace=NAMESPACE, context=ros_context)
    create_command_publisher(rogue, MotorCommand)  # a second controller: same QoS, live, sends nothing
    probe.wait_for(lambda: probe.last_status().stop_reason == "multiple_publishers", 5.0,
                   "multiple_publishers", driver.output)
    probe.wait_for(lambda: sorted(probe.last_status().command_publishers)
                   == [f"{NAMESPACE}/driver_probe", f"{NAMESPACE}/rogue_controller"], 5.0, "both named", driver.output)
    assert probe.last_status().live_publishers == 2
    probe.wait_until_at_rest(driver.output)
    assert probe.last_status().stop_reason == "multiple_publishers"
    # The driver logs its events after the tick that found them, so the status may go out first.
    probe.wait_for(lambda: "rogue_controller" in driver.output(), 5.0, "the log naming the rogue", driver.output)
    rogue.destroy_node()
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 5.0, "single publisher again", driver.output)
    probe.command = None
    probe.destroy()


@pytest.mark.timeout(60)
def test_a_default_qos_publisher_never_reaches_the_driver(ros_context, launch_node):
    """A plain publisher (what `ros2 topic pub` creates) offers no liveliness lease: incompatible
    with the driver's motor_command subscription, so none of its messages is delivered."""
    import rclpy

    from tdcr_msgs.msg import MotorCommand

    driver = start_driver(launch_node, autostart=True, mocap=False)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.last_status() is not None and probe.last_status().enabled, 30.0,
                   "active driver", driver.output)
    rogue = rclpy.create_node("plain_publisher", namespace=NAMESPACE, context=ros_context)
    plain = rogue.create_publisher(MotorCommand, MOTOR_COMMAND, 10)
    probe.wait_for(lambda: f"{NAMESPACE}/plain_publisher" in probe.last_status().command_publishers, 10.0,
                   "the plain publisher in the graph", driver.output)
    probe.wait_for(lambda: "incompatible QoS" in driver.output(), 10.0, "the driver's QoS warning", driver.output)
    sent = time.monotonic()
    for _ in range(25):
        plain.publish(MotorCommand(velocity=list(10 * U)))
        probe.spin(0.02)
    probe.spin(0.3)
    states = probe.states_since(sent)
    assert len(states) > 10 and np.abs([m.velocity for m in states]).max() < REST_VELOCITY
    assert probe.last_status().live_publishers == 1 and probe.last_status().intruder == ""  # the probe's
    rogue.destroy_node()
    probe.destroy()


@pytest.mark.timeout(60)
def test_sigint_stops_the_motors_and_reports_shutdown(ros_context, launch_node):
    driver = start_driver(launch_node, autostart=True, mocap=False)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.last_status() is not None and probe.last_status().enabled, 30.0,
                   "active driver", driver.output)
    probe.command = U
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 5.0, "running driver", driver.output)
    probe.spin(0.3)
    driver.proc.send_signal(signal.SIGINT)
    probe.wait_for(lambda: probe.last_status().stop_reason == "shutdown", 5.0, "shutdown status", driver.output)
    assert not probe.last_status().enabled and probe.last_status().stopped
    assert driver.proc.wait(10.0) == 0
    assert "zero velocity written" in driver.output()
    probe.command = None
    probe.destroy()


# -- PLC backend end to end -------------------------------------------------------------------


@pytest.fixture
def plc_simulator(tmp_path):
    from tdcr_sim.plc_simulator import PlcSimulatorProcess

    # A heartbeat timeout above the map's 0.2 s: a shared CI machine can stall the driver that long.
    with PlcSimulatorProcess(tmp_path / "plc_simulator.log", "--heartbeat-timeout", "0.5") as sim:
        yield sim


def tolerant_registers(tmp_path):
    """The package's register map with a long request timeout: a shared CI machine can stall a
    process for longer than a real PLC takes to answer."""
    from tdcr_core.plc_registers import PlcRegisterMap
    from tdcr_core.resources import config_path

    registers = tmp_path / "plc_registers.yaml"
    registers.write_text(config_path("tdcr_core", "plc_registers.yaml").read_text()
                         .replace("timeout: 0.1 ", "timeout: 1.0 "))
    assert PlcRegisterMap.load(registers).timeout == 1.0
    return registers


def read_plc(port, registers):
    """(setpoints (9,), enable coil, motor velocities (9,), status word) straight from the PLC."""
    from pymodbus.client import ModbusTcpClient

    from tdcr_core.plc_registers import PlcRegisterMap

    m = PlcRegisterMap.load(registers)
    with ModbusTcpClient("127.0.0.1", port=port, timeout=2.0) as plc:
        setpoints = plc.read_holding_registers(m.setpoint_address, count=18, device_id=m.unit_id).registers
        enable = plc.read_coils(m.enable_coil, count=1, device_id=m.unit_id).bits[0]
        first, count = m.read_span
        _, velocity, status = m.parse_state_block(
            plc.read_input_registers(first, count=count, device_id=m.unit_id).registers)
    return m.codec.decode(setpoints), enable, velocity, status


def start_plc_driver(ros_context, launch_node, port, registers, **params):
    driver = start_driver(launch_node, backend="plc", plc_registers=str(registers), plc_port=port, autostart=True,
                          **params)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.last_status() is not None and probe.last_status().enabled, 30.0,
                   "active driver", driver.output)
    probe.command = U
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 5.0, "running driver", driver.output)
    return driver, probe


@pytest.mark.timeout(90)
def test_plc_backend_end_to_end(ros_context, launch_node, plc_simulator, tmp_path):
    port, plc_output = plc_simulator.port, plc_simulator.output
    registers = tolerant_registers(tmp_path)
    driver = start_driver(launch_node, backend="plc", plc_registers=str(registers), plc_port=port)
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.statuses, 30.0, "driver_status", driver.output)
    assert probe.transition("configure", driver.output)
    probe.wait_for(lambda: len(probe.states) > 10, 5.0, "motor_state from the PLC", driver.output)
    assert probe.last_status().backend == "plc"
    assert probe.transition("activate", driver.output)
    probe.command = U
    probe.wait_for(lambda: probe.last_status().stop_reason == "", 5.0, "running driver", driver.output)
    t0 = time.monotonic()
    probe.spin(1.0)
    moving = probe.states_since(t0)
    assert_period([stamp_seconds(m) for m in moving], DT, "motor_state from the PLC")
    dl = np.array(moving[-1].position) - np.array(moving[0].position)
    assert dl[0] > 2e-3 and dl[6] < -0.8e-3, dl
    assert "heartbeat stale" not in plc_output()  # the driver's heartbeat kept the PLC watchdog quiet

    driver.proc.send_signal(signal.SIGINT)
    assert driver.proc.wait(10.0) == 0, driver.output()
    probe.command = None
    setpoints, enable, _, _ = read_plc(port, registers)
    assert not np.any(setpoints) and enable is False  # the last thing the driver wrote
    probe.destroy()


@pytest.mark.timeout(90)
def test_plc_watchdog_stops_the_motors_when_the_driver_dies(ros_context, launch_node, plc_simulator, tmp_path):
    from tdcr_core.plc_registers import STATUS_WATCHDOG_TRIPPED

    port, plc_output = plc_simulator.port, plc_simulator.output
    registers = tolerant_registers(tmp_path)
    # The longest command timeout the driver takes: the probe stops spinning (and commanding) before
    # the PLC is read and the driver killed, and the driver must still be commanding motion then,
    # however long a loaded machine takes between the two.
    driver, probe = start_plc_driver(ros_context, launch_node, port, registers, command_timeout=1.0)
    probe.spin(0.5)
    setpoints, enable, velocity, _ = read_plc(port, registers)
    assert enable and np.abs(velocity[0]) > 2e-3  # moving
    driver.kill()  # no shutdown sequence: the setpoints stay where they were
    probe.command = None
    deadline = time.monotonic() + 4.0
    while time.monotonic() < deadline:
        setpoints, enable, velocity, status = read_plc(port, registers)
        if status & STATUS_WATCHDOG_TRIPPED and np.abs(velocity).max() < REST_VELOCITY:
            break
        time.sleep(0.05)
    assert np.any(setpoints) and enable  # what the dead driver left behind ...
    assert status & STATUS_WATCHDOG_TRIPPED and np.abs(velocity).max() < REST_VELOCITY  # ... the PLC ignores
    assert "heartbeat stale" in plc_output()
    probe.destroy()


@pytest.mark.timeout(90)
def test_lost_plc_is_a_backend_error(ros_context, launch_node, plc_simulator, tmp_path):
    port = plc_simulator.port
    registers = tolerant_registers(tmp_path)
    driver, probe = start_plc_driver(ros_context, launch_node, port, registers)
    probe.spin(0.3)
    plc_simulator.stop()
    probe.wait_for(lambda: probe.last_status().stop_reason == "backend_error", 10.0, "backend_error",
                   driver.output)
    assert probe.last_status().stopped
    probe.wait_for(lambda: "backend error" in driver.output(), 2.0, "the backend error logged", driver.output)
    probe.command = None
    probe.destroy()


@pytest.mark.timeout(60)
def test_configure_fails_cleanly_without_a_plc(ros_context, launch_node, tmp_path):
    from tdcr_sim.plc_simulator import free_loopback_port

    driver = start_driver(launch_node, backend="plc", plc_port=free_loopback_port())
    probe = Probe(ros_context)
    probe.wait_for(lambda: probe.statuses, 30.0, "driver_status", driver.output)
    assert not probe.transition("configure", driver.output)
    assert probe.lifecycle_state(driver.output) == "unconfigured"
    assert "cannot connect to the PLC" in driver.output()
    assert probe.last_status().stop_reason == "not_enabled" and not probe.states
    probe.destroy()
