"""The motor PLC's Modbus/TCP register map (config/plc_registers.yaml) and its value codec: the
contract between the driver's PLC backend and the PLC program, which tdcr_sim's PLC simulator
implements, so both sides read the same map.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from tdcr_core.observation import N_MOTORS
from tdcr_core.resources import config_path

STATUS_DRIVES_ENABLED = 0x1
STATUS_WATCHDOG_TRIPPED = 0x2
REGISTERS_PER_VALUE = 2
MAX_READ_REGISTERS = 125  # Modbus limit of one read request


class RegisterCodec:
    """SI floats <-> 16-bit registers, two registers per value (float32 or scaled int32)."""

    def __init__(self, kind="float32", word_order="big", scale=1.0e6):
        from pymodbus.client import ModbusTcpClient

        if kind not in ("float32", "int32"):
            raise ValueError(f"encoding.type must be float32 or int32, got {kind!r}")
        if word_order not in ("big", "little"):
            raise ValueError(f"encoding.word_order must be big or little, got {word_order!r}")
        if kind == "int32" and not scale > 0:
            raise ValueError(f"encoding.scale must be positive, got {scale}")
        self.kind = kind
        self.word_order = word_order
        self.scale = float(scale)
        self._client = ModbusTcpClient
        self._datatype = ModbusTcpClient.DATATYPE.FLOAT32 if kind == "float32" else ModbusTcpClient.DATATYPE.INT32

    def encode(self, values):
        """Holding-register words (2 per value) of the values in this encoding; ValueError for non-finite
        values or an int32 overflow."""
        values = np.asarray(values, dtype=float).reshape(-1)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"cannot encode non-finite values {values}")
        if self.kind == "int32":
            counts = np.round(values * self.scale)
            if np.any(np.abs(counts) > 2**31 - 1):
                raise ValueError(f"values {values} overflow int32 at scale {self.scale}")
            payload = [int(c) for c in counts]
        else:
            payload = [float(v) for v in values]
        return self._client.convert_to_registers(payload, self._datatype, word_order=self.word_order)

    def decode(self, registers):
        """Values (n,) of 2n register words in this encoding (int32 counts divided by the scale)."""
        registers = list(registers)
        if len(registers) % REGISTERS_PER_VALUE:
            raise ValueError(f"need an even number of registers, got {len(registers)}")
        values = np.array(
            self._client.convert_from_registers(registers, self._datatype, word_order=self.word_order),
            dtype=float,
        ).reshape(-1)
        return values / self.scale if self.kind == "int32" else values


@dataclass(frozen=True)
class PlcRegisterMap:
    """The content of config/plc_registers.yaml, checked."""

    host: str
    port: int
    unit_id: int
    timeout: float
    retries: int
    codec: RegisterCodec
    setpoint_address: int
    heartbeat_address: int
    position_address: int
    velocity_address: int
    status_address: int
    enable_coil: int
    heartbeat_timeout: float
    enable_low_time: float

    @classmethod
    def load(cls, path=None):
        """Read and check a register file; without a path, the package's plc_registers.yaml."""
        path = Path(path) if path else config_path("tdcr_core", "plc_registers.yaml")
        with open(path, encoding="utf-8") as stream:
            doc = yaml.safe_load(stream)
        try:
            connection, encoding = doc["connection"], doc["encoding"]
            holding, inputs = doc["holding_registers"], doc["input_registers"]
            register_map = cls(
                host=str(connection["host"]),
                port=int(connection["port"]),
                unit_id=int(connection["unit_id"]),
                timeout=float(connection["timeout"]),
                retries=int(connection["retries"]),
                codec=RegisterCodec(str(encoding["type"]), str(encoding["word_order"]),
                                    float(encoding.get("scale", 1.0e6))),
                setpoint_address=int(holding["velocity_setpoint"]),
                heartbeat_address=int(holding["heartbeat"]),
                position_address=int(inputs["position"]),
                velocity_address=int(inputs["velocity"]),
                status_address=int(inputs["status"]),
                enable_coil=int(doc["coils"]["enable"]),
                heartbeat_timeout=float(doc["plc_program"]["heartbeat_timeout"]),
                enable_low_time=float(doc["plc_program"]["enable_low_time"]),
            )
        except (KeyError, TypeError) as error:
            raise ValueError(f"{path}: incomplete PLC register map ({error!r} missing or malformed)") from error
        register_map.check(path)
        return register_map

    def check(self, source="register map"):
        """ValueError naming `source` for an out-of-range port, unit id or timing, overlapping register
        blocks, or state registers that do not fit in one read."""
        if not 0 < self.port < 65536:
            raise ValueError(f"{source}: port {self.port} out of range")
        if not 0 <= self.unit_id <= 255:
            raise ValueError(f"{source}: unit_id {self.unit_id} out of range 0..255")
        if not (self.timeout > 0 and self.heartbeat_timeout > 0 and self.enable_low_time >= 0 and self.retries >= 0):
            raise ValueError(f"{source}: timeout and heartbeat_timeout must be positive, "
                             "enable_low_time and retries >= 0")
        block = N_MOTORS * REGISTERS_PER_VALUE
        _check_disjoint(source, "holding", {"velocity_setpoint": (self.setpoint_address, block),
                                            "heartbeat": (self.heartbeat_address, 1)})
        _check_disjoint(source, "input", {"position": (self.position_address, block),
                                          "velocity": (self.velocity_address, block),
                                          "status": (self.status_address, 1)})
        if self.read_span[1] > MAX_READ_REGISTERS:
            raise ValueError(f"{source}: position, velocity and status must lie within {MAX_READ_REGISTERS} registers")

    def setpoint_writes(self, velocity, heartbeat):
        """[(address, registers)] that write `velocity` and `heartbeat`: one request when the
        heartbeat register adjoins the setpoints, two otherwise (registers between them are
        never touched)."""
        setpoints = self.codec.encode(velocity)
        beat = [int(heartbeat) & 0xFFFF]
        if self.heartbeat_address == self.setpoint_address + len(setpoints):
            return [(self.setpoint_address, setpoints + beat)]
        if self.heartbeat_address + 1 == self.setpoint_address:
            return [(self.heartbeat_address, beat + setpoints)]
        return [(self.setpoint_address, setpoints), (self.heartbeat_address, beat)]

    @property
    def read_span(self):
        """(first address, count) of the input registers read each tick."""
        block = N_MOTORS * REGISTERS_PER_VALUE
        first = min(self.position_address, self.velocity_address, self.status_address)
        last = max(self.position_address + block, self.velocity_address + block, self.status_address + 1)
        return first, last - first

    def state_block(self, position, velocity, status):
        """Registers of the read span holding position, velocity and the status word."""
        first, count = self.read_span
        block = [0] * count
        size = N_MOTORS * REGISTERS_PER_VALUE
        block[self.position_address - first:self.position_address - first + size] = self.codec.encode(position)
        block[self.velocity_address - first:self.velocity_address - first + size] = self.codec.encode(velocity)
        block[self.status_address - first] = int(status) & 0xFFFF
        return block

    def parse_state_block(self, block):
        """(position (9,), velocity (9,), status word) from the registers of the read span."""
        first, _ = self.read_span
        size = N_MOTORS * REGISTERS_PER_VALUE
        position = self.codec.decode(block[self.position_address - first:self.position_address - first + size])
        velocity = self.codec.decode(block[self.velocity_address - first:self.velocity_address - first + size])
        return position, velocity, int(block[self.status_address - first])


def _check_disjoint(source, table, ranges):
    spans = sorted((start, start + count, name) for name, (start, count) in ranges.items())
    for start, _, name in spans:
        if start < 0:
            raise ValueError(f"{source}: {table} register {name} has a negative address")
    for (_, end, name), (start, _, other) in zip(spans, spans[1:]):
        if start < end:
            raise ValueError(f"{source}: {table} registers {name} and {other} overlap")
