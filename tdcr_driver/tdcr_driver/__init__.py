"""Driver node for the TDCR: simulated robot (MuJoCo) and PLC (Modbus/TCP) backends, simulated motion capture, PLC simulator."""
