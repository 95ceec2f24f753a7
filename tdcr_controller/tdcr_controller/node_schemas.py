"""Parameter schemas of the tdcr_controller nodes (tdcr_core.parameters): the reference
node, the controller loop both controllers share, the Jacobian and the neural controller. The
defaults are defined here or taken from the plain cores (LoopConfig, Workspace, jacobian,
trajectories); the shipped config/*.yaml files list the same values (a test checks them).

The reference window's spacing and length are no parameters: the reference node publishes N_F
poses DT apart (tdcr_core.observation), the values the controllers and the exported models use.
"""

from tdcr_controller import jacobian
from tdcr_controller.controller_loop import MISMATCH_LIMIT, MISMATCH_TICKS, WORKSPACE_SHAPES, LoopConfig, Workspace
from tdcr_core import trajectories
from tdcr_core.constraint import DEFAULT_MODE, MODES
from tdcr_core.observation import DT
from tdcr_core.parameters import Param

MAX_TIMEOUT = 1.0  # [s] a safety timeout longer than this is no watch at all
TRAJECTORY_NAMES = trajectories.TEST_SHAPES + trajectories.STRUCTURED_FAMILIES + ("structured", "random")

REFERENCE = {
    "trajectory": Param("O", "the path: a test shape, a structured family, structured or random",
                        choices=TRAJECTORY_NAMES),
    "csv_file": Param("", "a user trajectory (t,x,y,z,rx,ry,rz, SI); overrides trajectory when set"),
    "speed": Param(1.0, f"path speed factor (1.0: {trajectories.BASE_SPEED * 1e3:g} mm/s)", low=0.0, high=10.0,
                   low_open=True),
    "seed": Param(0, "seed of the structured and random paths", low=0),
    "duration": Param(60.0, "[s] path duration of the structured and random paths", low=0.0,
                      high=trajectories.MAX_DURATION, low_open=True),
    "height": Param(trajectories.DEFAULT_HEIGHT, "[m] plane of the test shapes in tdcr_base", low=0.0, high=1.0,
                    low_open=True),
    "center": Param(list(trajectories.DEFAULT_CENTER), "[m] centre (x, y) of the test shapes in that plane",
                    low=-1.0, high=1.0, length=2),
    "size": Param(trajectories.DEFAULT_SIZE, "[m] letter height, circle diameter, line length", low=0.0, high=0.5,
                  low_open=True),
    "start_on": Param("controller", "controller: start when a controller is enabled; immediately: at the first tick",
                      choices=trajectories.START_MODES),
    "approach_from_tip": Param(True, "approach the path from the measured tip pose (else from the straight pose)"),
}

_TIMEOUT = dict(low=0.0, high=MAX_TIMEOUT, low_open=True)
LOOP = {
    "pose_timeout": Param(LoopConfig.pose_timeout, "[s] a tick's tip_pose must arrive this soon, else hold",
                          **_TIMEOUT),
    "input_timeout": Param(LoopConfig.input_timeout, "[s] motor_state older than this: hold", **_TIMEOUT),
    "reference_timeout": Param(LoopConfig.reference_timeout, "[s] reference window older than this (by stamp): hold",
                               **_TIMEOUT),
    "check_period": Param(DT, "[s] how often the timeouts are checked (one control period DT)", **_TIMEOUT),
    "workspace.shape": Param(Workspace.shape, "the tip must stay inside, else fault", choices=WORKSPACE_SHAPES),
    "workspace.center": Param(list(Workspace.center), "[m] cylinder axis (x, y) in tdcr_base", length=2),
    "workspace.radius": Param(Workspace.radius, "[m] cylinder radius", low=0.0, low_open=True),
    "workspace.z_min": Param(Workspace.z_min, "[m] lowest tip z"),
    "workspace.z_max": Param(Workspace.z_max, "[m] highest tip z"),
    "workspace.box_min": Param(list(Workspace.box_min), "[m] box corner (shape box)", length=3),
    "workspace.box_max": Param(list(Workspace.box_max), "[m] opposite box corner (shape box)", length=3),
}

_CONSTRAINT_MODE = Param(DEFAULT_MODE, "zero-net-extension constraint mode", choices=MODES)
_GAIN = dict(low=0.0, high=100.0)
JACOBIAN = {
    "mode": Param("hybrid", "control law (pd: the data-collection law)", choices=jacobian.MODES),
    "k_p": Param(jacobian.DEFAULT_K_P, "[1/s] feedback gain on the pose error", **_GAIN),
    "k_ff": Param(jacobian.DEFAULT_K_FF, "[-] feedforward gain on the reference velocity", **_GAIN),
    "k_d": Param(jacobian.DEFAULT_K_D, "[-] derivative gain on the error rate (pd only)", **_GAIN),
    "rotation_weight": Param(jacobian.DEFAULT_ROTATION_WEIGHT,
                             "[m/rad] weight of rotation against position (0: position only)", low=0.0, high=1.0),
    "damping": Param(jacobian.DEFAULT_DAMPING, "[-] damped least-squares inverse of the PCC Jacobian", **_GAIN),
    "constraint_mode": _CONSTRAINT_MODE,
    "geometry_file": Param("", "YAML with a geometry section for the PCC model "
                                "(empty: tdcr_core's config/robot_geometry.yaml)"),
}

NEURAL = {
    "model_dir": Param("", "exported model directory (dynamics.pt, policy.pt, metadata.json); required"),
    "constraint_mode": _CONSTRAINT_MODE,
    "threads": Param(1, "torch CPU threads for the per-tick forward passes", low=1, high=64),
    "mismatch_limit": Param(MISMATCH_LIMIT, "[m] the tip this far from the model's one-step prediction ...",
                            low=0.0, low_open=True, high=1.0),
    "mismatch_ticks": Param(MISMATCH_TICKS, "... on this many ticks in a row faults the loop (the robot is "
                            "not the model's)", low=1, high=1000),
}
