"""Parameter schema of the driver node (tdcr_core.parameters); config/driver.yaml holds the
same values (a test checks them against it)."""

from tdcr_core.constraint import DEFAULT_MODE, MODES
from tdcr_core.observation import DT, U_MAX
from tdcr_core.parameters import Param
from tdcr_driver import driver_core

BACKENDS = ("sim", "plc")
MAX_RATE = 1000.0  # [Hz]

DRIVER = {
    "backend": Param("sim", "sim (MuJoCo robot in this process) or plc (Modbus/TCP motor PLC)", choices=BACKENDS),
    "rate": Param(1.0 / DT, "[Hz] tick rate; the simulated robot runs at 1/DT = 50 Hz only", low=0.0, high=MAX_RATE,
                  low_open=True),
    "command_timeout": Param(driver_core.DEFAULT_COMMAND_TIMEOUT,
                             "[s] without a fresh motor_command the motors get zero velocity (watchdog)",
                             low=0.0, high=1.0, low_open=True),
    # The contract's U_MAX, which the controllers and the exported models use; a robot whose
    # motors must run slower sets a lower limit here, never a higher one.
    "u_max": Param(U_MAX, "[m/s] motor velocity limit of the constraint applied again here (at most U_MAX)",
                   low=0.0, high=U_MAX, low_open=True),
    "constraint_mode": Param(DEFAULT_MODE, "zero-net-extension constraint mode", choices=MODES),
    "plc_registers": Param("", "PLC register map YAML (empty: tdcr_core's config/plc_registers.yaml)"),
    "plc_host": Param("", "PLC address (empty: the register map's connection.host)"),
    "plc_port": Param(0, "PLC TCP port (0: the register map's connection.port)", low=0, high=65535),
    "plant_config": Param("", "plant YAML of the simulated robot (empty: the package's config/plant.yaml)"),
    "payload": Param(0.0, "[kg] tip payload of the simulated robot", low=0.0, high=1.0),
    "day": Param(0, "day of the simulated robot's parameter drift (0 = nominal)", low=0),
    "seed": Param(0, "seed of the simulated robot's and mocap's noise", low=0),
    "mocap": Param(True, "sim only: publish the simulated motion capture on mocap/pose"),
    "mocap_rate": Param(0.0, "[Hz] frame rate of the simulated motion capture (0: mocap.rate of the plant YAML)",
                        low=0.0, high=MAX_RATE),
    "mocap_frame": Param("mocap", "frame_id of mocap/pose (the mocap world frame)"),
    "autostart": Param(False, "configure and activate on start (demos); otherwise wait for lifecycle requests"),
}
