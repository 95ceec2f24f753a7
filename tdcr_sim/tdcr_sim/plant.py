"""The simulated tendon-driven continuum robot: MuJoCo physics behind the driver's interface.

``TDCRPlant.step(u)`` takes the 50 Hz motor velocity command and returns the next observation
o = (l, v, p, phi). What a real TDCR does between those two, and what this plant models:

- motors: velocity loops with a first-order command lag that grows with tendon tension, a
  stall force, and a finite loop stiffness (speed droops under load);
- transmission: a pull-only series spring per tendon with pretension and slow creep, so the
  motor length differs from the effective tendon length under load;
- routing friction: dry friction on the tendon sliding through the disks, updated every
  control step from the tension and the tendon's wrap angle (capstan law), which makes the
  hysteresis grow with bending and load;
- gravity on the upright backbone and any tip payload; day-to-day drift of the parameters.

l is the motor rotation length since the session's zeroing at reset (positive = tendon pulled
in); v the motor velocity; both carry encoder noise. p, phi are the TRUE tip pose in tdcr_base
(mocap noise, latency and dropouts are added by tdcr_sim.sim_mocap).
"""

from __future__ import annotations

import copy
from pathlib import Path

import mujoco
import numpy as np
import yaml

from tdcr_core import pcc
from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import DT, N_MOTORS, make_observation
from tdcr_core.resources import config_path
from tdcr_sim.mjcf import build_mjcf, layout

REQUIRED = {
    "geometry": ("section_lengths", "links_per_section", "routing_radius", "tendon_angles_deg",
                 "disk_radius", "backbone_mass", "base_to_motor"),
    "backbone": ("joint_stiffness", "joint_damping", "armature", "joint_range_deg"),
    "transmission": ("stiffness", "pretension", "creep_compliance_ratio",
                     "creep_time_constant"),
    "friction": ("base", "capstan_coefficient", "max", "solreffriction", "solimpfriction"),
    "motor": ("time_constant", "tension_lag_gain", "stall_force", "holding_stiffness", "reflected_mass"),
    "payload": ("mass", "radius", "offset"),
    "simulation": ("timestep", "integrator", "solver", "tendon_model", "settle_time", "gravity"),
    "encoder": ("length_noise_std", "velocity_noise_std", "length_resolution"),
    "mocap": ("rate", "position_noise_std", "rotation_noise_std_deg", "latency", "latency_jitter",
              "dropout_probability", "gap_probability", "gap_duration",
              "world_from_base_translation", "world_from_base_quaternion"),
    "drift": ("seed", "joint_stiffness_rel", "friction_rel", "motor_time_constant_rel",
              "transmission_stiffness_rel", "transmission_offset"),
}


def _merge(base, override):
    merged = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def read_overrides(path: str | Path) -> dict:
    """A YAML file of plant parameter groups that change some values, for PlantConfig.replace."""
    path = Path(path)
    with open(path, encoding="utf-8") as stream:
        try:
            overrides = yaml.safe_load(stream)
        except yaml.YAMLError as error:
            raise ValueError(f"{path}: not valid YAML ({' '.join(str(error).split())})") from None
    if not isinstance(overrides, dict) or not all(isinstance(v, dict) for v in overrides.values()):
        raise ValueError(f"{path}: expected a mapping of parameter groups to mappings of values")
    unknown = sorted(set(overrides) - set(REQUIRED))
    if unknown:
        raise ValueError(f"{path}: unknown parameter group(s) {', '.join(unknown)}")
    return overrides


class PlantConfig:
    """All plant parameters (nested mapping, SI units), as in config/plant.yaml."""

    def __init__(self, params):
        missing = [f"{group}.{key}" for group, keys in REQUIRED.items() for key in keys
                   if key not in params.get(group, {})]
        if missing:
            raise ValueError(f"plant config lacks {', '.join(missing)}")
        timestep = float(params["simulation"]["timestep"])
        substeps = DT / timestep
        if timestep <= 0 or abs(substeps - round(substeps)) > 1e-9:
            raise ValueError(f"simulation.timestep must divide the control period {DT} s, got {timestep}")
        if float(params["friction"]["solreffriction"][0]) < 2 * timestep:
            raise ValueError("friction.solreffriction[0] must be >= 2 * simulation.timestep "
                             "(MuJoCo would silently soften the friction constraint)")
        motor = params["motor"]
        damping = float(motor["holding_stiffness"]) * float(motor["time_constant"]) * (
            1 + float(motor["tension_lag_gain"]))
        # Euler integrates the actuator's damping explicitly; implicitfast does not need the bound.
        explicit = params["simulation"]["integrator"] == "Euler"
        if explicit and damping * timestep / float(motor["reflected_mass"]) > 1.0:
            raise ValueError("motor loop damping too stiff for the timestep: need holding_stiffness * "
                             "time_constant * (1 + tension_lag_gain) * timestep / reflected_mass <= 1")
        self.params = copy.deepcopy(params)

    @classmethod
    def load(cls, path: str | Path | None = None) -> PlantConfig:
        """Read a YAML file; without a path, the package's config/plant.yaml. The robot's nominal
        geometry (tdcr_core.pcc.geometry_section) fills in what its geometry group leaves out."""
        path = Path(path) if path is not None else config_path("tdcr_sim", "plant.yaml")
        with open(path, encoding="utf-8") as stream:
            params = yaml.safe_load(stream)
        if not isinstance(params, dict) or not isinstance(params.get("geometry", {}), dict):
            raise ValueError(f"{path}: expected a mapping of parameter groups")
        nominal = {key: pcc.geometry_section()[key] for key in pcc.GEOMETRY_KEYS}
        return cls({**params, "geometry": {**nominal, **params.get("geometry", {})}})

    def replace(self, overrides: dict) -> PlantConfig:
        """A copy with some parameters changed, e.g. replace({"friction": {"base": 0.0}})."""
        return PlantConfig(_merge(self.params, overrides))

    def __getitem__(self, group):
        return self.params[group]

    @property
    def substeps(self) -> int:
        """Physics steps per control period DT."""
        return int(round(DT / float(self.params["simulation"]["timestep"])))


class PlantDivergedError(RuntimeError):
    """The physics became unstable (non-finite or runaway accelerations)."""


class TDCRPlant:
    """MuJoCo TDCR stepped at the control rate. See the module docstring."""

    def __init__(self, config=None, seed=0, payload=0.0, day=0):
        self.config = config if config is not None else PlantConfig.load()
        if not np.isfinite(payload) or payload < 0:
            raise ValueError(f"payload must be a finite mass >= 0 [kg], got {payload}")
        self.payload = float(payload)
        self.day = int(day)
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        self.layout = layout(self.config)
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(self.config, self.payload))
        self.data = mujoco.MjData(self.model)
        self._ids()
        self._apply_drift()
        self._constants()
        self._substeps = self.config.substeps
        self._times = np.zeros(self._substeps)
        self._substep_ends = self.model.opt.timestep * np.arange(1, self._substeps + 1)
        self._tip_pos = np.zeros((self._substeps, 3))
        self._tip_quat = np.zeros((self._substeps, 4))  # w, x, y, z as MuJoCo stores it
        self._rotvec = np.zeros(3)
        # Views into MjData that follow every step without a new array per access. The tip
        # site is not rotated against its body (build_mjcf), so the body's quaternion is the tip's.
        self._tip_xpos = self.data.site_xpos[self._tip]
        self._tip_xquat = self.data.xquat[self.model.site_bodyid[self._tip]]
        # MuJoCo counts a non-finite or huge qpos, qvel or qacc in these and resets the state.
        self._instability = [self.data.warning[int(w)] for w in (
            mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)]
        self._settled = None
        self._zero = np.zeros(N_MOTORS)
        self._t0 = 0.0
        self._steps_taken = 0

    # -- construction ---------------------------------------------------------------
    def _ids(self):
        m = self.model
        name = mujoco.mj_name2id
        obj = mujoco.mjtObj
        self._cable = np.array([name(m, obj.mjOBJ_TENDON, f"cable_{t}") for t in range(9)])
        self._route = np.array([name(m, obj.mjOBJ_TENDON, f"route_{t}") for t in range(9)])
        motor_joints = [name(m, obj.mjOBJ_JOINT, f"motor_{t}") for t in range(9)]
        self._motor_qpos = np.array([m.jnt_qposadr[j] for j in motor_joints])
        self._motor_dof = np.array([m.jnt_dofadr[j] for j in motor_joints])
        self._tip = name(m, obj.mjOBJ_SITE, "tip")
        self._bend_qpos = np.array([
            [m.jnt_qposadr[name(m, obj.mjOBJ_JOINT, f"bend_{axis}_{j}")] for axis in "xy"]
            for j in range(1, self.layout.n_links + 1)])
        self._last_link = np.array([self.layout.last_link(t) for t in range(9)])

    def _apply_drift(self):
        """Day-specific parameters: day 0 nominal, other days a deterministic draw."""
        cfg = self.config
        drift = cfg["drift"]
        if self.day == 0:
            draw = np.zeros(4 + 9)
        else:
            draw = np.random.default_rng([int(drift["seed"]), self.day]).standard_normal(4 + 9)
        scale = lambda rel, z: max(0.2, 1.0 + float(rel) * z)  # noqa: E731
        m = self.model
        backbone = m.jnt_stiffness > 0
        m.jnt_stiffness[backbone] *= scale(drift["joint_stiffness_rel"], draw[0])
        self._friction_scale = scale(drift["friction_rel"], draw[1])
        self._tau = float(cfg["motor"]["time_constant"]) * scale(drift["motor_time_constant_rel"], draw[2])
        self._k_tendon = float(cfg["transmission"]["stiffness"]) * scale(drift["transmission_stiffness_rel"], draw[3])
        m.tendon_stiffness[self._cable] = self._k_tendon
        pretension = float(cfg["transmission"]["pretension"])
        rest = np.array(self.layout.cable_rest_length)
        # The spool yields to the pretension by T0 / holding_stiffness before the session zeroes l.
        compliance = 1.0 / self._k_tendon + 1.0 / float(cfg["motor"]["holding_stiffness"])
        self._slack0 = rest - pretension * compliance + float(drift["transmission_offset"]) * draw[4:]
        m.tendon_lengthspring[self._cable, 1] = self._slack0
        self._creep = np.zeros(9)

    def _constants(self):
        """Numbers the per-step update uses, read from the config once."""
        cfg = self.config
        fric, motor, trans, enc = cfg["friction"], cfg["motor"], cfg["transmission"], cfg["encoder"]
        self._capstan = float(fric["capstan_coefficient"])
        self._fric_base, self._fric_max = float(fric["base"]), float(fric["max"])
        self._stall = float(motor["stall_force"])
        self._kp = float(motor["holding_stiffness"])
        self._lag_gain = float(motor["tension_lag_gain"])
        self._pretension = float(trans["pretension"])
        self._creep_ratio = float(trans["creep_compliance_ratio"])
        self._creep_decay = 1.0 - np.exp(-DT / float(trans["creep_time_constant"]))
        self._noise_std = np.repeat([float(enc["length_noise_std"]), float(enc["velocity_noise_std"])], N_MOTORS)
        self._resolution = float(enc["length_resolution"])

    # -- session --------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        """Start a session: robot at rest under zero command, motor lengths re-zeroed; returns o_0 (24,)."""
        if self._settled is None:
            self._restore(None)
            settle_steps = int(round(float(self.config["simulation"]["settle_time"]) / DT))
            for _ in range(settle_steps):
                self._advance(np.zeros(N_MOTORS))
            self._settled = self._snapshot()
        self._restore(self._settled)
        self._zero = self.data.qpos[self._motor_qpos].copy()
        self._t0 = self.data.time
        self._steps_taken = 0
        mujoco.mj_kinematics(self.model, self.data)
        self._times[:] = 0.0
        self._tip_pos[:] = self._tip_xpos
        self._tip_quat[:] = self._tip_xquat
        return self._observe()

    def step(self, u: np.ndarray, after_substep=None) -> np.ndarray:
        """Apply motor velocity command u (9,) [m/s] (constrained again) for one period; return o_{t+1} (24,).

        `after_substep()`, if given, is called after each physics step but the last: a caller
        paced by the wall clock (the driver) uses it to send what falls due during the step."""
        u = np.asarray(u, dtype=float)
        if u.shape != (N_MOTORS,):
            raise ValueError(f"command must have shape ({N_MOTORS},), got {u.shape}")
        if self._settled is None:
            raise RuntimeError("call reset() before step()")
        u = apply_constraint(u)
        self._advance(u, record=True, after_substep=after_substep)
        self._steps_taken += 1
        return self._observe()

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._steps_taken * DT

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current true tip pose in tdcr_base: position (3,) [m], quaternion (4,) xyzw."""
        return self._tip_pos[-1].copy(), self._tip_quat[-1, [1, 2, 3, 0]]

    def tip_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True tip poses at every physics substep of the last step in tdcr_base: times (n,) [s] since reset,
        positions (n, 3) [m], quaternions (n, 4) xyzw."""
        return self._times.copy(), self._tip_pos.copy(), self._tip_quat[:, [1, 2, 3, 0]]

    def tendon_tensions(self) -> np.ndarray:
        """Current tension (9,) of each cable's series spring [N] (0 when slack)."""
        stretch = self.data.ten_length[self._cable] - self.model.tendon_lengthspring[self._cable, 1]
        return self._k_tendon * np.maximum(stretch, 0.0)

    def motor_lengths(self) -> np.ndarray:
        """Noise-free motor lengths (9,) since zeroing [m]."""
        return self.data.qpos[self._motor_qpos] - self._zero

    def motor_velocities(self) -> np.ndarray:
        """Noise-free motor velocities (9,) [m/s]."""
        return self.data.qvel[self._motor_dof].copy()

    # -- internals ------------------------------------------------------------------
    def _advance(self, u, record=False, after_substep=None):
        self._update_tension_dependent()
        m, d = self.model, self.data
        d.ctrl[:] = u
        warnings_before = sum(w.number for w in self._instability)
        if record:
            start = d.time - self._t0
            pos, quat, xpos, xquat = self._tip_pos, self._tip_quat, self._tip_xpos, self._tip_xquat
            mujoco.mj_step(m, d)
            for k in range(self._substeps - 1):
                if after_substep is not None:
                    after_substep()
                mujoco.mj_step(m, d)
                # After mj_step the kinematics still describe the state before integration.
                pos[k] = xpos
                quat[k] = xquat
            np.add(start, self._substep_ends, out=self._times)
        else:
            mujoco.mj_step(m, d, self._substeps)
        mujoco.mj_kinematics(m, d)
        if record:
            pos[-1] = xpos
            quat[-1] = xquat
        if sum(w.number for w in self._instability) > warnings_before or not np.isfinite(d.qpos).all():
            raise PlantDivergedError("simulation became unstable; reduce the command or the payload")

    def _update_tension_dependent(self):
        """Once per control step: capstan friction, tension-dependent motor lag, creep, lost steps."""
        m, d = self.model, self.data
        qpos = d.qpos
        tension = self.tendon_tensions()
        # The tendon turns by each joint's bending angle where it passes that joint's disk.
        bend = np.hypot(qpos[self._bend_qpos[:, 0]], qpos[self._bend_qpos[:, 1]])
        wrap = np.cumsum(bend)[self._last_link - 1]
        capstan = tension * (1.0 - np.exp(-self._capstan * wrap))
        m.tendon_frictionloss[self._route] = self._friction_scale * np.minimum(self._fric_base + capstan,
                                                                               self._fric_max)
        stall, kp = self._stall, self._kp
        load = np.minimum(np.maximum(tension - self._pretension, 0.0) / stall, 1.0)
        damping = kp * self._tau * (1.0 + self._lag_gain * load)
        m.actuator_biasprm[:, 2] = -damping
        # A drive's set point cannot run further ahead than its stall force allows; beyond that
        # the motor loses the steps (the encoder length l reports where the spool really is).
        ahead = qpos[self._motor_qpos] + damping * d.qvel[self._motor_dof] / kp
        act = d.act
        np.minimum(np.maximum(act, ahead - stall / kp, out=act), ahead + stall / kp, out=act)
        self._creep += (self._creep_ratio * tension / self._k_tendon - self._creep) * self._creep_decay
        m.tendon_lengthspring[self._cable, 1] = self._slack0 + self._creep

    def _observe(self):
        d = self.data
        # Length noise, then velocity noise: the draws of normal(0, std) in the same order.
        noise = self._rng.standard_normal(2 * N_MOTORS) * self._noise_std
        length = d.qpos[self._motor_qpos] - self._zero + noise[:N_MOTORS]
        if self._resolution > 0:
            length = np.round(length / self._resolution) * self._resolution
        velocity = d.qvel[self._motor_dof] + noise[N_MOTORS:]
        # MuJoCo's conversion gives the rotation vector of observation.quat_to_rotvec (to rounding)
        # in a twentieth of its time.
        mujoco.mju_quat2Vel(self._rotvec, self._tip_quat[-1], 1.0)
        return make_observation(length, velocity, self._tip_pos[-1], self._rotvec)

    def _snapshot(self):
        d = self.data
        return (d.time, d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.qacc_warmstart.copy(),
                self._creep.copy(), self.model.tendon_frictionloss.copy(),
                self.model.actuator_biasprm.copy(), self.model.tendon_lengthspring.copy())

    def _restore(self, snapshot):
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        if snapshot is None:
            self._creep[:] = 0.0
            m.tendon_lengthspring[self._cable, 1] = self._slack0
        else:
            (d.time, d.qpos[:], d.qvel[:], d.act[:], d.qacc_warmstart[:], self._creep[:],
             m.tendon_frictionloss[:], m.actuator_biasprm[:], m.tendon_lengthspring[:]) = snapshot
        mujoco.mj_forward(m, d)
