"""TDCR driver: simulated robot (MuJoCo) and PLC (Modbus/TCP) backends, simulated mocap, PLC simulator."""
