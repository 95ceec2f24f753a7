"""Jacobian baseline controllers (paper, "Neural Control Policy"): feedback, feedforward, hybrid,
and the feedforward-feedback PD law that collects the training data.

All four are one law on the task velocity v (6,) = (linear [m/s], angular [rad/s], base frame):

    feedback     v = k_p e
    feedforward  v = k_ff r_dot
    hybrid       v = k_ff r_dot + k_p e
    pd           v = k_ff r_dot + k_p e + k_d e_dot

    a = (W J)^+ W v,   u = apply_constraint(a)

- e = (r_p - p, log(R_r R^T)): position error and rotation error (rotation vector of the
  rotation from the tip to the target, base frame) between the pose measured at tick t and
  the reference at the same time t. The window starts one tick later (r_t[0] is the target of
  o_{t+1}), so r(t) is its first pose moved back one tick along the window's velocity; it is
  exact on straight and constant-turn stretches and needs no memory of earlier windows.
- r_dot = (r_t[1] - r_t[0]) / dt (angular part log(R_1 R_0^T) / dt): the reference velocity
  from t + dt to t + 2 dt, the interval in which a command answering tick t acts (the driver
  applies it from the next tick on).
- e_dot = (e_t - e_{t-1}) / dt (zero at the first step after reset).
- J (6 x 9): the analytic PCC Jacobian (tdcr_core.pcc.jacobian: rows p_dot and angular
  velocity) at the configuration estimated from the measured motor lengths l.
- W = diag(1, 1, 1, w, w, w): w = rotation_weight [m/rad] says how many metres of position
  error one radian of rotation error is worth (0: position only, 0.057: 1 deg ~ 1 mm).
- (.)^+: damped least-squares inverse with damping lambda (same units as W J: metres of tip
  per metre of tendon), needed at the straight pose where the tip cannot move vertically.
"""

import numpy as np

from tdcr_core import pcc, quaternions
from tdcr_core.constraint import DEFAULT_MODE, apply_constraint
from tdcr_core.observation import DT, LENGTHS, N_MOTORS, OBS_DIM, POSE_DIM, TIP_POSITION, TIP_ROTVEC, U_MAX

MODES = ("feedback", "feedforward", "hybrid", "pd")
# Gains tuned on the simulated robot (docs/baselines.md).
DEFAULT_K_P = 4.0  # [1/s]
DEFAULT_K_FF = 1.0  # [-]
DEFAULT_K_D = 0.0  # [-] (pd mode only)
DEFAULT_ROTATION_WEIGHT = 0.057  # [m/rad]: 1 deg of rotation error weighs like 1 mm
DEFAULT_DAMPING = 1.0  # [-]


def pose_error(target, position, rotvec):
    """(6,) error from the measured pose to the target pose (6,): (dp [m], rotation vector [rad], base frame)."""
    target = np.asarray(target, float)
    rotation = quaternions.multiply(quaternions.from_rotvec(target[3:]),
                                    quaternions.inverse(quaternions.from_rotvec(rotvec)))
    return np.array([*(target[:3] - np.asarray(position, float)), *quaternions.to_rotvec(rotation)])


def reference_velocity(window, dt=DT):
    """(6,) task velocity of the reference between its first two poses: (p_dot, omega)."""
    window = np.asarray(window, float)
    if window.shape[0] < 2:
        raise ValueError("a feedforward term needs a reference window of at least two poses")
    rotation = quaternions.multiply(quaternions.from_rotvec(window[1, 3:]),
                                    quaternions.inverse(quaternions.from_rotvec(window[0, 3:])))
    return np.array([*(window[1, :3] - window[0, :3]), *quaternions.to_rotvec(rotation)]) / dt


def reference_now(window):
    """(6,) reference at the tick the window answers: its first pose moved back by one tick."""
    window = np.asarray(window, float)
    if window.shape[0] < 2:
        return window[0]
    first, second = quaternions.from_rotvec(window[0, 3:]), quaternions.from_rotvec(window[1, 3:])
    rotation = quaternions.multiply(quaternions.multiply(first, quaternions.inverse(second)), first)
    return np.array([*(2.0 * window[0, :3] - window[1, :3]), *quaternions.to_rotvec(rotation)])


class JacobianController:
    """Jacobian baseline controller core: reset(), step(o, ref_window) -> u (9,) constrained [m/s]."""

    def __init__(self, mode="hybrid", k_p=DEFAULT_K_P, k_ff=DEFAULT_K_FF, k_d=DEFAULT_K_D,
                 rotation_weight=DEFAULT_ROTATION_WEIGHT, damping=DEFAULT_DAMPING, geometry=None,
                 u_max=U_MAX, constraint_mode=DEFAULT_MODE, dt=DT):
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        for label, value in (("k_p", k_p), ("k_ff", k_ff), ("k_d", k_d), ("rotation_weight", rotation_weight),
                             ("damping", damping)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{label} must be a finite number >= 0, got {value}")
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        self.mode = mode
        self.k_p = float(k_p) if mode != "feedforward" else 0.0
        self.k_ff = float(k_ff) if mode != "feedback" else 0.0
        self.k_d = float(k_d) if mode == "pd" else 0.0
        self.rotation_weight = float(rotation_weight)
        self.damping = float(damping)
        self.geometry = geometry if geometry is not None else pcc.nominal_geometry()
        self.u_max = float(u_max)
        self.constraint_mode = constraint_mode
        self.dt = float(dt)
        self._weights = np.array([1.0, 1.0, 1.0] + [self.rotation_weight] * 3)
        apply_constraint(np.zeros(N_MOTORS), self.u_max, constraint_mode)  # validates u_max and mode
        self.reset()

    @property
    def name(self):
        """Controller name for diagnostics and tags, e.g. "jacobian_hybrid"."""
        return f"jacobian_{self.mode}"

    def reset(self):
        """Forget the previous error (pd's derivative term)."""
        self._previous_error = None

    def step(self, o, ref_window):
        """Constrained motor velocity command u (9,) [m/s] for observation o (24,) and the window (n, 6)."""
        o = np.asarray(o, float)
        window = np.asarray(ref_window, float)
        if o.shape != (OBS_DIM,):
            raise ValueError(f"observation must have shape ({OBS_DIM},), got {o.shape}")
        if window.ndim != 2 or window.shape[1] != POSE_DIM or window.shape[0] < 1:
            raise ValueError(f"reference window must have shape (n, {POSE_DIM}), got {window.shape}")
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(window))):
            raise ValueError("observation or reference contains NaN or infinite values")
        error = pose_error(reference_now(window), o[TIP_POSITION], o[TIP_ROTVEC])
        velocity = self.k_p * error
        if self.k_ff > 0:
            velocity = velocity + self.k_ff * reference_velocity(window, self.dt)
        if self.k_d > 0 and self._previous_error is not None:
            velocity = velocity + self.k_d * (error - self._previous_error) / self.dt
        self._previous_error = error
        weighted = self._weights[:, None] * pcc.jacobian(o[LENGTHS], self.geometry)
        raw = pcc.damped_pinv(weighted, self.damping) @ (self._weights * velocity)
        return apply_constraint(raw, self.u_max, self.constraint_mode)
