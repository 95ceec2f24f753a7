"""Driver backends: where the motor velocities go and where the motor state comes from.

A backend is driven by the driver's tick, in this order: `read_state()` (the robot at the
tick), `write_velocity(u)` (the velocity of the coming period), `step(dt)`. `SimBackend` steps
the MuJoCo plant over the coming period (and samples the simulated motion capture) in `step`;
`PlcBackend` talks Modbus/TCP to the motor PLC, whose motors move in real time, so its `step`
does nothing. Every failure of the hardware path raises `BackendError`.

The PLC register map and its value codec are tdcr_core.plc_registers, shared with the PLC
simulator.
"""

import time
from abc import ABC, abstractmethod

import numpy as np

from tdcr_core.observation import DT, LENGTHS, N_MOTORS, VELOCITIES
from tdcr_core.plc_registers import STATUS_DRIVES_ENABLED, STATUS_WATCHDOG_TRIPPED


class BackendError(RuntimeError):
    """The backend failed; the motors must be considered uncontrolled by this driver."""


class Backend(ABC):
    """What the driver node needs from a robot."""

    name = ""

    @abstractmethod
    def connect(self):
        """Open the connection; the motors stay disabled at zero velocity."""

    @abstractmethod
    def enable(self):
        """Allow the motors to move (starting from zero velocity)."""

    @abstractmethod
    def disable(self):
        """Zero velocity and stop the motors from moving."""

    @abstractmethod
    def write_velocity(self, u):
        """Send the motor velocity u (9,) [m/s] for this tick."""

    @abstractmethod
    def step(self, dt, between_substeps=None):
        """Let dt [s] pass for a simulated robot, calling `between_substeps()` now and then while it
        computes; a real one moves on its own."""

    @abstractmethod
    def read_state(self):
        """Motor rotation lengths l (9,) [m] and velocities v (9,) [m/s]."""

    @abstractmethod
    def close(self):
        """Zero velocity, disable and disconnect; safe to call more than once."""


# -- simulated robot -----------------------------------------------------------------------


class SimBackend(Backend):
    """The MuJoCo plant stepped once per tick, plus the simulated motion capture.

    At a tick the plant is at the tick's time: `read_state()` gives the robot there, and `step`
    then computes the coming period with the velocity just written, ahead of the wall clock.
    The mocap frames that arrive during that period come out as sim_mocap.MocapSample, stamped
    with their arrival in plant time (seconds since reset, the clock of `plant.time`), in the
    mocap world frame: those measured before the tick through `take_mocap_in_flight()` (before
    `step`), the others through `take_mocap_samples()` (after it). The driver releases each one
    when the wall clock reaches its arrival (sim_mocap.ReleaseClock), those due while the plant
    computes from `step`'s `between_substeps`.
    """

    name = "sim"

    def __init__(self, plant_config=None, payload=0.0, day=0, seed=0, mocap=True, mocap_rate=None):
        self._plant_config = plant_config
        self._payload = payload
        self._day = day
        self._seed = seed
        self._mocap_enabled = mocap
        self._mocap_rate = mocap_rate
        self.plant = None
        self.mocap = None
        self._velocity = np.zeros(N_MOTORS)
        self._observation = None
        self._enabled = False
        self._mocap_samples = []

    def connect(self):
        """Build the MuJoCo plant (and the simulated mocap) at rest; the motors start disabled at zero velocity."""
        from tdcr_sim.plant import PlantConfig, TDCRPlant
        from tdcr_sim.sim_mocap import SimulatedMocap

        config = self._plant_config if isinstance(self._plant_config, PlantConfig) else \
            PlantConfig.load(self._plant_config or None)
        if self._mocap_rate is not None:
            config = config.replace({"mocap": {"rate": float(self._mocap_rate)}})
        self.plant = TDCRPlant(config, seed=self._seed, payload=self._payload, day=self._day)
        self._observation = self.plant.reset()
        if self._mocap_enabled:
            # Its own stream of the seed, so camera noise is not a copy of the encoder noise.
            self.mocap = SimulatedMocap(config, seed=[self._seed, 1])
        self._velocity = np.zeros(N_MOTORS)
        self._enabled = False

    def enable(self):
        """Let the simulated motors follow write_velocity, starting from zero velocity."""
        self._velocity = np.zeros(N_MOTORS)
        self._enabled = True

    def disable(self):
        """Zero velocity; the simulated motors hold still whatever they are sent next."""
        self._velocity = np.zeros(N_MOTORS)
        self._enabled = False

    def write_velocity(self, u):
        """Velocity u (9,) [m/s] for the coming step (zero while disabled); BackendError for a bad u."""
        u = np.asarray(u, dtype=float)
        if u.shape != (N_MOTORS,) or not np.all(np.isfinite(u)):
            raise BackendError(f"refusing velocity {u!r}: need {N_MOTORS} finite values")
        # Disabled drives hold still whatever they are sent.
        self._velocity = u.copy() if self._enabled else np.zeros(N_MOTORS)

    def step(self, dt, between_substeps=None):
        """Advance the plant one tick (dt must be DT) [s], calling `between_substeps()` between its
        physics steps, and collect the mocap samples of the period."""
        if abs(dt - DT) > 1e-9:
            raise BackendError(f"the simulated robot steps {DT} s per tick, asked for {dt} s")
        if self.plant is None:
            raise BackendError("simulated robot not connected")
        try:
            self._observation = self.plant.step(self._velocity, between_substeps)
        except RuntimeError as error:  # PlantDivergedError
            raise BackendError(f"simulation failed: {error}") from error
        if self.mocap is not None:
            self._mocap_samples.extend(self.mocap.update(*self.plant.tip_samples()))

    def read_state(self):
        """Motor lengths l (9,) [m] and velocities v (9,) [m/s] of the plant after the last step."""
        if self._observation is None:
            raise BackendError("simulated robot not connected")
        return self._observation[LENGTHS].copy(), self._observation[VELOCITIES].copy()

    def take_mocap_in_flight(self):
        """Mocap samples measured before now that arrive during the coming step (oldest first)."""
        if self.mocap is None or self.plant is None:
            return []
        return self.mocap.take_in_flight(self.plant.time + DT)

    def take_mocap_samples(self):
        """Mocap samples that arrive during the steps since the last call (oldest first), but those
        already taken in flight."""
        samples, self._mocap_samples = self._mocap_samples, []
        return samples

    def body_positions(self):
        """True backbone of the simulated robot in tdcr_base: (n_links + 1, 3) [m], the base of
        every link (base disk first), then the tip."""
        import mujoco

        if self.plant is None:
            raise BackendError("simulated robot not connected")
        model, data = self.plant.model, self.plant.data
        links = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"link_{j}")
                 for j in range(1, self.plant.layout.n_links + 1)]
        tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tip")
        return np.vstack([data.xpos[links], data.site_xpos[tip][None]])

    def close(self):
        """Zero velocity, disable and drop the plant; safe to call more than once."""
        self._velocity = np.zeros(N_MOTORS)
        self._enabled = False
        self.plant = None
        self.mocap = None
        self._observation = None


# -- PLC over Modbus/TCP -------------------------------------------------------------------

ENABLE_CONFIRM_TIMEOUT = 0.5  # [s] for the PLC to report the drives enabled after the enable edge


class PlcBackend(Backend):
    """Motor PLC over Modbus/TCP (pymodbus client), with the register map of PlcRegisterMap.

    Every tick writes the 9 setpoints and the heartbeat in one request and reads positions,
    velocities and the status word in another. Any Modbus failure, a PLC watchdog trip or
    drives that drop out while enabled raise BackendError, after one attempt to write zero.
    """

    name = "plc"

    def __init__(self, register_map, host=None, port=None):
        self.map = register_map
        self.host = host or register_map.host
        self.port = int(port or register_map.port)
        self._client = None
        self._heartbeat = 0
        self._enabled = False
        self._drives_on = False  # the PLC has confirmed the enable since the last enable()
        self._enabled_at = 0.0

    def connect(self):
        """Connect to the PLC, clear the enable coil, write zero setpoints and read the state once."""
        from pymodbus.client import ModbusTcpClient

        self._client = ModbusTcpClient(
            self.host, port=self.port, timeout=self.map.timeout, retries=self.map.retries,
            reconnect_delay=0.0,
        )
        if not self._client.connect():
            self._client = None
            raise BackendError(f"cannot connect to the PLC at {self.host}:{self.port}")
        self._enabled = False
        self._write_coil(False)
        self._write_setpoints(np.zeros(N_MOTORS))
        self.read_state()

    def enable(self):
        """Zero setpoints, then a rising edge on the enable coil (which also clears a watchdog trip)."""
        self._write_setpoints(np.zeros(N_MOTORS))
        # The PLC enables on a rising edge (which also clears its watchdog trip) that it must
        # see in one of its scans.
        self._write_coil(False)
        time.sleep(self.map.enable_low_time)
        self._write_setpoints(np.zeros(N_MOTORS))
        self._write_coil(True)
        self._enabled = True
        self._enabled_at = time.monotonic()
        self._drives_on = False

    def disable(self):
        """Zero setpoints, then clear the enable coil so the drives stop."""
        self._enabled = False
        self._write_setpoints(np.zeros(N_MOTORS))
        self._write_coil(False)

    def write_velocity(self, u):
        """Write the setpoints u (9,) [m/s] with the next heartbeat; BackendError for a bad u or a Modbus failure."""
        self._write_setpoints(u)

    def step(self, dt, between_substeps=None):
        """Nothing to do: the real motors move in real time."""

    def read_state(self):
        """Motor lengths l (9,) [m] and velocities v (9,) [m/s] from the PLC; BackendError for a watchdog
        trip, drives that dropped out while enabled, or non-finite values."""
        first, count = self.map.read_span
        response = self._call("read state", lambda c: c.read_input_registers(
            first, count=count, device_id=self.map.unit_id))
        position, velocity, status = self.map.parse_state_block(response.registers)
        if self._enabled:
            self._check_drives(status)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
            self._fail("the PLC reports non-finite motor states")
        return position, velocity

    def close(self):
        """Zero setpoints, clear the enable coil and disconnect; safe to call more than once."""
        if self._client is None:
            return
        try:
            self.disable()
        except BackendError:
            pass
        finally:
            self._client.close()
            self._client = None

    # internals ------------------------------------------------------------------------------------
    def _check_drives(self, status):
        # The PLC takes the enable edge at its next scan: until it confirms the drives, the
        # status may still show the previous state (a watchdog trip included).
        if self._drives_on:
            if status & STATUS_WATCHDOG_TRIPPED:
                self._fail("the PLC watchdog tripped (heartbeat stale); drives stopped")
            if not status & STATUS_DRIVES_ENABLED:
                self._fail("the PLC dropped the drive enable")
        elif status & STATUS_DRIVES_ENABLED:
            self._drives_on = True
        elif time.monotonic() - self._enabled_at > ENABLE_CONFIRM_TIMEOUT:
            self._fail(f"the PLC did not enable the drives within {ENABLE_CONFIRM_TIMEOUT} s (status {status:#06x})")

    def _write_setpoints(self, u):
        u = np.asarray(u, dtype=float)
        if u.shape != (N_MOTORS,) or not np.all(np.isfinite(u)):
            self._fail(f"refusing velocity {u!r}: need {N_MOTORS} finite values")
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        for address, registers in self.map.setpoint_writes(u, self._heartbeat):
            self._call("write setpoints", lambda c, a=address, r=registers: c.write_registers(
                a, r, device_id=self.map.unit_id))

    def _write_coil(self, value):
        self._call("write enable", lambda c: c.write_coil(self.map.enable_coil, value, device_id=self.map.unit_id))

    def _call(self, what, request):
        from pymodbus.exceptions import ModbusException

        if self._client is None:
            raise BackendError("PLC not connected")
        try:
            response = request(self._client)
        except (ModbusException, OSError) as error:
            self._fail(f"{what} failed: {error}")
        if response.isError():
            self._fail(f"{what} refused by the PLC: {response}")
        return response

    def _fail(self, message):
        self._write_zero_best_effort()
        raise BackendError(message)

    def _write_zero_best_effort(self):
        from pymodbus.exceptions import ModbusException

        if self._client is None:
            return
        self._heartbeat = (self._heartbeat + 1) & 0xFFFF
        try:
            for address, registers in self.map.setpoint_writes(np.zeros(N_MOTORS), self._heartbeat):
                self._client.write_registers(address, registers, device_id=self.map.unit_id)
        except (ModbusException, OSError):
            pass

