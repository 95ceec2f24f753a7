# Modbus/TCP interface of the motor PLC: what the driver's PLC backend writes and reads, and
# what tdcr_driver's plc_simulator serves. Adapt it to your PLC program; the driver checks the
# map when it loads it (no overlaps, spans a single request can carry).
#
# Addresses are 0-based protocol addresses (the PDU address; "40001" style manuals add 1).
# Motor i in 0..8 belongs to section i // 3 (0 = proximal). All values are SI (m, m/s).

connection:
  host: 127.0.0.1      # the PLC; loopback by default (the simulator). Motors obey whoever can reach this port.
  port: 5020           # 502 is the Modbus standard port; 5020 needs no privileges
  unit_id: 1           # Modbus unit identifier (slave id / device id)
  timeout: 0.1         # [s] per request (5 ticks at 50 Hz); a later answer is a backend error
  retries: 0           # a failed request is not retried inside a tick

# Encoding of every value (setpoints, positions, velocities): two 16-bit registers per value.
#   float32: IEEE 754 single precision. Resolution at 0.1 m is about 7 nm, at u_max about 1 nm/s.
#   int32:   signed integer = round(value * scale), e.g. scale 1.0e6 gives um and um/s,
#            for PLCs that work in DINT.
encoding:
  type: float32
  word_order: big      # big: high word in the lower register address (Modbus convention); little: swapped
  scale: 1.0e6         # int32 only: register counts per SI unit

# Holding registers (function codes 3/16), written by the driver every tick in one request.
holding_registers:
  velocity_setpoint: 0   # u [m/s] of motors 0..8: registers 0..17 (2 per motor)
  heartbeat: 18          # uint16 counter, incremented (mod 65536) with every setpoint write

# Input registers (function code 4), read by the driver every tick in one request.
input_registers:
  position: 0            # motor rotation length l [m] of motors 0..8: registers 0..17
  velocity: 18           # motor velocity v [m/s] of motors 0..8: registers 18..35
  status: 36             # status word: bit 0 drives enabled, bit 1 PLC watchdog tripped

# Coils (function codes 1/5).
coils:
  enable: 0              # a rising edge enables the drives (and clears a watchdog trip); false disables them

# The PLC program (the simulator enforces the same; a real PLC program must too).
plc_program:
  # With the drives enabled, if the heartbeat register does not change for longer than this,
  # the PLC zeroes every motor, drops the drives and sets status bit 1 until the next rising
  # edge of the enable coil.
  heartbeat_timeout: 0.2 # [s]
  # The PLC samples the enable coil once per scan, so the driver holds it false this long
  # (longer than a scan) before setting it, or the PLC could miss the rising edge.
  enable_low_time: 0.06  # [s]
