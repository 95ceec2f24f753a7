"""PLC backend against the real plc_simulator process over Modbus/TCP on loopback."""

import dataclasses
import time

import numpy as np
import pytest
from pymodbus.client import ModbusTcpClient

from tdcr_core.plc_registers import STATUS_DRIVES_ENABLED, STATUS_WATCHDOG_TRIPPED, PlcRegisterMap, RegisterCodec
from tdcr_core.resources import config_path
from tdcr_driver.backends import BackendError, PlcBackend
from tdcr_sim.plc_simulator import PlcSimulatorProcess, free_loopback_port

pytestmark = pytest.mark.timeout(60)

U = np.array([5.0, -2.5, -2.5, 0.0, 0.0, 0.0, -2.0, 1.0, 1.0]) * 1e-3  # constrained [m/s]


# [m] a motor that moves less than this in 0.3-0.5 s after coming to rest is still (at its
# setpoint, motor 0 would move 1.5-2.5 mm; the lag's tail and encoder noise stay far below).
STILL = 1e-4
# Longer than the map's 0.2 s: on a shared CI machine this test process can stall for 0.2 s.
HEARTBEAT_TIMEOUT = 0.5


@pytest.fixture
def simulator(tmp_path):
    with PlcSimulatorProcess(tmp_path / "plc_simulator.log", "--heartbeat-timeout", str(HEARTBEAT_TIMEOUT)) as sim:
        yield sim


def register_map():
    # A shared CI machine can stall a process for longer than a real PLC's answer takes.
    return dataclasses.replace(PlcRegisterMap.load(), timeout=1.0)


@pytest.fixture
def backend(simulator):
    plc = PlcBackend(register_map(), port=simulator.port)
    plc.connect()
    yield plc
    plc.close()


def run_ticks(plc, u, seconds):
    """Drive the PLC like the driver does (write, read, every 20 ms); returns the last state."""
    state = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        plc.write_velocity(u)
        state = plc.read_state()
        time.sleep(0.02)
    return state


def wait_at_rest(plc, timeout=3.0):
    """Poll until every motor velocity is below 0.5 mm/s (the motor lag runs in plant time, which a
    loaded machine stretches); returns the state then."""
    deadline = time.monotonic() + timeout
    while True:
        position, velocity, status = raw_status(plc)
        if np.abs(velocity).max() < 5e-4 or time.monotonic() > deadline:
            return position, velocity, status
        time.sleep(0.02)


def raw_status(plc):
    first, count = plc.map.read_span
    block = plc._client.read_input_registers(first, count=count, device_id=plc.map.unit_id).registers
    return plc.map.parse_state_block(block)


def test_enabled_motors_follow_the_setpoints(backend):
    l0, _ = backend.read_state()
    backend.enable()
    l1, v1 = run_ticks(backend, U, 1.0)
    moved = l1 - l0
    # Motors with a setpoint moved the right way by most of u * t; the idle section barely moved.
    for i in (0, 1, 2, 6, 7, 8):
        assert np.sign(moved[i]) == np.sign(U[i]) and abs(moved[i]) > 0.5 * abs(U[i]) * 1.0
    assert np.all(np.abs(moved[3:6]) < 5e-4)
    np.testing.assert_allclose(v1[[0, 6]], U[[0, 6]], atol=1.5e-3)
    assert raw_status(backend)[2] & STATUS_DRIVES_ENABLED


def test_disabled_drives_ignore_setpoints(backend):
    l0, _ = backend.read_state()
    l1, v1 = run_ticks(backend, U, 0.5)
    assert np.all(np.abs(l1 - l0) < 2e-5) and np.all(np.abs(v1) < 1e-3)
    assert not raw_status(backend)[2] & STATUS_DRIVES_ENABLED
    backend.enable()
    run_ticks(backend, U, 0.5)
    backend.disable()
    wait_at_rest(backend)
    l2, _ = run_ticks(backend, U, 0.1)
    l3, v3 = run_ticks(backend, U, 0.5)
    assert np.all(np.abs(l3 - l2) < STILL) and np.all(np.abs(v3) < 1e-3)


def test_stale_heartbeat_trips_the_plc_watchdog(backend, simulator):
    backend.enable()
    run_ticks(backend, U, 0.5)
    # The driver stops writing (hung process): only reads go on, so the heartbeat is stale.
    tripped_after = None
    start = time.monotonic()
    while time.monotonic() - start < HEARTBEAT_TIMEOUT + 1.5:
        status = raw_status(backend)[2]
        if status & STATUS_WATCHDOG_TRIPPED:
            tripped_after = time.monotonic() - start
            break
        time.sleep(0.01)
    assert tripped_after is not None and HEARTBEAT_TIMEOUT - 0.05 < tripped_after < HEARTBEAT_TIMEOUT + 1.5
    assert not status & STATUS_DRIVES_ENABLED
    l1, v1, _ = wait_at_rest(backend)
    time.sleep(0.3)
    l2, v2, _ = raw_status(backend)
    assert np.all(np.abs(v1) < 5e-4) and np.all(np.abs(v2) < 1e-3) and np.all(np.abs(l2 - l1) < STILL)
    with pytest.raises(BackendError, match="watchdog"):
        backend.read_state()
    assert "heartbeat stale" in simulator.output()
    # A fresh heartbeat alone does not restart the motors; a new enable edge does.
    for _ in range(15):
        backend.write_velocity(U)
        time.sleep(0.02)
    _, v3, status = raw_status(backend)
    assert status & STATUS_WATCHDOG_TRIPPED and np.all(np.abs(v3) < 1e-3)
    backend.enable()
    l4, _ = run_ticks(backend, U, 0.5)
    assert l4[0] - l2[0] > 1e-3 and not raw_status(backend)[2] & STATUS_WATCHDOG_TRIPPED


def test_writes_keep_the_watchdog_quiet(backend):
    backend.enable()
    run_ticks(backend, U, 1.0)
    assert raw_status(backend)[2] == STATUS_DRIVES_ENABLED


def test_close_leaves_zero_setpoints_and_enable_off(simulator):
    plc = PlcBackend(register_map(), port=simulator.port)
    plc.connect()
    plc.enable()
    run_ticks(plc, U, 0.2)
    plc.close()
    m = plc.map
    with ModbusTcpClient("127.0.0.1", port=simulator.port) as observer:
        regs = observer.read_holding_registers(m.setpoint_address, count=18, device_id=m.unit_id).registers
        coil = observer.read_coils(m.enable_coil, count=1, device_id=m.unit_id).bits[0]
    assert not np.any(m.codec.decode(regs)) and coil is False


def test_lost_plc_is_a_backend_error(simulator):
    plc = PlcBackend(register_map(), port=simulator.port)
    plc.connect()
    plc.enable()
    run_ticks(plc, U, 0.1)
    simulator.stop()
    with pytest.raises(BackendError):
        for _ in range(3):
            plc.write_velocity(U)
            plc.read_state()
    plc.close()  # must not raise with the PLC gone


def test_no_plc_listening_is_a_backend_error():
    plc = PlcBackend(PlcRegisterMap.load(), port=free_loopback_port())
    with pytest.raises(BackendError, match="cannot connect"):
        plc.connect()


def test_nonfinite_velocity_is_refused_before_the_wire(backend):
    backend.enable()
    with pytest.raises(BackendError, match="finite"):
        backend.write_velocity(np.full(9, np.nan))


@pytest.mark.parametrize("kind, order", [("float32", "big"), ("float32", "little"), ("int32", "big")])
def test_codec_round_trip(kind, order):
    codec = RegisterCodec(kind, order, scale=1e6)
    values = np.array([0.0, 1e-6, -1e-6, 0.012566, -0.012566, 0.1234567, -0.05, 3e-5, 1.0])
    registers = codec.encode(values)
    assert len(registers) == 18 and all(0 <= r <= 0xFFFF for r in registers)
    tolerance = 5e-7 if kind == "int32" else 1e-7 * np.abs(values) + 1e-12
    np.testing.assert_allclose(codec.decode(registers), values, atol=np.max(tolerance))
    with pytest.raises(ValueError):
        codec.encode([np.inf])


def test_word_order_is_what_the_plc_sees():
    big = RegisterCodec("float32", "big").encode([1.0])
    little = RegisterCodec("float32", "little").encode([1.0])
    assert big == [0x3F80, 0x0000] and little == [0x0000, 0x3F80]
    assert RegisterCodec("int32", "big", scale=1e6).encode([-1e-6]) == [0xFFFF, 0xFFFF]


def test_int32_overflow_is_refused():
    with pytest.raises(ValueError, match="overflow"):
        RegisterCodec("int32", scale=1e9).encode([10.0])


def test_overlapping_register_map_is_refused(tmp_path):
    text = config_path("tdcr_core", "plc_registers.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("velocity: 18", "velocity: 10"))
    with pytest.raises(ValueError, match="overlap"):
        PlcRegisterMap.load(bad)
    incomplete = tmp_path / "incomplete.yaml"
    incomplete.write_text(text.replace("  heartbeat: 18", ""))
    with pytest.raises(ValueError, match="incomplete"):
        PlcRegisterMap.load(incomplete)


def test_split_setpoint_and_heartbeat_registers_take_two_writes():
    register_map = PlcRegisterMap.load()
    assert len(register_map.setpoint_writes(np.zeros(9), 7)) == 1
    apart = PlcRegisterMap(**{**register_map.__dict__, "heartbeat_address": 40})
    writes = apart.setpoint_writes(np.zeros(9), 7)
    assert [(a, len(r)) for a, r in writes] == [(0, 18), (40, 1)] and writes[1][1] == [7]
