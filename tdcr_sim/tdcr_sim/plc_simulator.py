"""A motor PLC in software: a Modbus/TCP server (pymodbus) in front of the MuJoCo plant.

It serves the register map of tdcr_core's config/plc_registers.yaml and runs the PLC program every 20 ms
in real time: read the velocity setpoints, the heartbeat and the enable coil; step the plant;
write motor positions, velocities and the status word. Like the PLC of a real rig it
- moves the motors only while the drives are enabled (rising edge of the enable coil),
- zeroes and disables them when the heartbeat register stops changing for longer than
  heartbeat_timeout (its own watchdog, independent of the driver's), until the next
  rising edge of the enable coil,
- treats non-finite setpoints as zero.

It listens on 127.0.0.1 unless told otherwise: whoever reaches the port moves the motors.

    plc_simulator [--host 127.0.0.1] [--port 5020] [--registers FILE] [--plant-config FILE]
                  [--payload KG] [--day N] [--seed N] [--heartbeat-timeout S]
"""

import argparse
import asyncio
import ipaddress
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tdcr_core.observation import DT, LENGTHS, N_MOTORS, VELOCITIES
from tdcr_core.plc_registers import (
    REGISTERS_PER_VALUE,
    STATUS_DRIVES_ENABLED,
    STATUS_WATCHDOG_TRIPPED,
    PlcRegisterMap,
)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 5020

# Modbus function codes used to reach the server's own register image.
READ_COILS = 1
READ_HOLDING = 3
READ_INPUT = 4


class PlcProgram:
    """One PLC scan per call of `cycle`: enable edge, heartbeat watchdog, plant step."""

    def __init__(self, plant, heartbeat_timeout):
        self.plant = plant
        self.heartbeat_timeout = float(heartbeat_timeout)
        self.drives_enabled = False
        self.watchdog_tripped = False
        self._enable_coil = False
        self._heartbeat = None
        self._heartbeat_changed_at = 0.0
        self._observation = plant.reset()

    def cycle(self, setpoints, heartbeat, enable_coil, now):
        """One scan at monotonic time `now`; returns (position, velocity, status word)."""
        if enable_coil and not self._enable_coil:
            self.drives_enabled = True
            self.watchdog_tripped = False
            self._heartbeat_changed_at = now
        elif not enable_coil:
            self.drives_enabled = False
        self._enable_coil = enable_coil
        if heartbeat != self._heartbeat:
            self._heartbeat = heartbeat
            self._heartbeat_changed_at = now
        elif self.drives_enabled and now - self._heartbeat_changed_at > self.heartbeat_timeout:
            self.drives_enabled = False
            self.watchdog_tripped = True
            print(f"plc_simulator: heartbeat stale for {now - self._heartbeat_changed_at:.3f} s "
                  "> timeout; drives stopped until the next enable", flush=True)
        setpoints = np.asarray(setpoints, dtype=float)
        u = setpoints if self.drives_enabled and np.all(np.isfinite(setpoints)) else np.zeros(N_MOTORS)
        try:
            self._observation = self.plant.step(u)
        except RuntimeError as error:  # PlantDivergedError: a drive fault on a real rig
            print(f"plc_simulator: plant failed ({error}); drives stopped, robot reset", flush=True)
            self.drives_enabled = False
            self._observation = self.plant.reset()
        status = (STATUS_DRIVES_ENABLED if self.drives_enabled else 0) | (
            STATUS_WATCHDOG_TRIPPED if self.watchdog_tripped else 0)
        return self._observation[LENGTHS], self._observation[VELOCITIES], status


def register_image(register_map):
    """The pymodbus device holding the map's coils, holding and input registers."""
    from pymodbus.simulator import DataType, SimData, SimDevice

    size = N_MOTORS * REGISTERS_PER_VALUE
    first, _ = register_map.read_span
    coils = [SimData(register_map.enable_coil, values=False, datatype=DataType.BITS)]
    # pymodbus needs a discrete input block even though this PLC offers none.
    discrete_inputs = [SimData(0, values=False, datatype=DataType.BITS)]
    holding = [SimData(register_map.setpoint_address, count=size, values=0, datatype=DataType.REGISTERS),
               SimData(register_map.heartbeat_address, values=0, datatype=DataType.REGISTERS)]
    initial = register_map.state_block(np.zeros(N_MOTORS), np.zeros(N_MOTORS), 0)
    inputs = [SimData(first, values=initial, datatype=DataType.REGISTERS)]
    return SimDevice(register_map.unit_id, simdata=(coils, discrete_inputs, holding, inputs))


async def serve(register_map, plant, host, port, heartbeat_timeout, ready=None):
    """Run server and PLC program until cancelled."""
    from pymodbus.server import ModbusTcpServer

    server = ModbusTcpServer(register_image(register_map), address=(host, port))
    await server.serve_forever(background=True)
    program = PlcProgram(plant, heartbeat_timeout)
    unit = register_map.unit_id
    size = N_MOTORS * REGISTERS_PER_VALUE
    first, _ = register_map.read_span
    if ready is not None:
        ready()
    loop = asyncio.get_running_loop()
    deadline = loop.time()
    try:
        while True:
            raw = await server.async_getValues(unit, READ_HOLDING, register_map.setpoint_address, size)
            heartbeat = (await server.async_getValues(unit, READ_HOLDING, register_map.heartbeat_address, 1))[0]
            enable = bool((await server.async_getValues(unit, READ_COILS, register_map.enable_coil, 1))[0])
            position, velocity, status = program.cycle(
                register_map.codec.decode(raw), heartbeat, enable, time.monotonic())
            await server.async_setValues(unit, READ_INPUT, first,
                                         register_map.state_block(position, velocity, status))
            deadline += DT
            delay = deadline - loop.time()
            if delay < -DT:  # fell behind by more than a scan: restart the grid instead of bunching
                deadline = loop.time()
            await asyncio.sleep(max(delay, 0.0))
    finally:
        await server.shutdown()


class PlcSimulatorProcess:
    """This simulator as a child process on loopback, for tests, benchmarks and demos.

    `with PlcSimulatorProcess(log_path) as plc:` starts it on a free port (plc.port) and
    returns once it serves; leaving the block stops it with SIGINT.
    """

    READY = "serving Modbus/TCP"

    def __init__(self, log_path, *args, port=None, env=None):
        self.port = port or free_loopback_port()
        self.log_path = log_path
        self._args = ["--host", DEFAULT_HOST, "--port", str(self.port), *args]
        self._env = env
        self.proc = None

    def start(self, timeout=30.0):
        """Start the simulator and wait until it serves (at most `timeout` [s]); returns self.
        RuntimeError with its output when it exits or does not come up in time."""
        self._log = open(self.log_path, "w+")
        self.proc = subprocess.Popen([sys.executable, "-m", "tdcr_sim.plc_simulator", *self._args],
                                     stdout=self._log, stderr=subprocess.STDOUT, text=True, env=self._env)
        deadline = time.monotonic() + timeout
        while self.READY not in self.output():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"plc_simulator did not start:\n{self.output()}")
            time.sleep(0.05)
        return self

    def output(self):
        """Everything the simulator printed so far ("" before start)."""
        return Path(self.log_path).read_text() if self.proc is not None else ""

    def stop(self, timeout=5.0):
        """SIGINT, then kill after `timeout` [s]; safe to call more than once."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        if self.proc is not None:
            self._log.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def free_loopback_port():
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket() as sock:
        sock.bind((DEFAULT_HOST, 0))
        return sock.getsockname()[1]


def _check_host(host):
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback:
        print(f"plc_simulator: WARNING: serving on {host}, not loopback: anyone who reaches this port "
              "can move the simulated motors", file=sys.stderr, flush=True)


def main(argv=None):
    """Serve the simulated motor PLC (the plant behind the register map) over Modbus/TCP until SIGINT or SIGTERM."""
    parser = argparse.ArgumentParser(prog="plc_simulator", description=__doc__.split("\n\n")[0])
    parser.add_argument("--host", default=DEFAULT_HOST, help="address to listen on (default %(default)s)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="TCP port (default %(default)s)")
    parser.add_argument("--registers", default=None, help="register map YAML (default: the package's)")
    parser.add_argument("--plant-config", default=None, help="plant YAML (default: the package's)")
    parser.add_argument("--payload", type=float, default=0.0, help="tip payload [kg]")
    parser.add_argument("--day", type=int, default=0, help="day of the parameter drift (0 = nominal)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the plant's noise")
    parser.add_argument("--heartbeat-timeout", type=float, default=None,
                        help="PLC watchdog [s] (default: plc_program.heartbeat_timeout of the register map)")
    args = parser.parse_args(argv)

    from tdcr_sim.plant import PlantConfig, TDCRPlant

    register_map = PlcRegisterMap.load(args.registers)
    timeout = args.heartbeat_timeout if args.heartbeat_timeout is not None else register_map.heartbeat_timeout
    if not timeout > 0:
        parser.error("--heartbeat-timeout must be positive")
    _check_host(args.host)
    plant = TDCRPlant(PlantConfig.load(args.plant_config), seed=args.seed, payload=args.payload, day=args.day)

    def ready():
        print(f"plc_simulator: serving Modbus/TCP on {args.host}:{args.port} (unit {register_map.unit_id}, "
              f"{register_map.codec.kind}, heartbeat timeout {timeout:.3f} s)", flush=True)

    async def run():
        task = asyncio.ensure_future(serve(register_map, plant, args.host, args.port, timeout, ready))
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)
        try:
            await task
        except asyncio.CancelledError:
            pass

    asyncio.run(run())
    print("plc_simulator: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
