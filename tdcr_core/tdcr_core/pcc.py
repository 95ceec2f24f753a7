"""Piecewise constant curvature (PCC) kinematics of the 3-section TDCR, from tendon lengths.

Model. Section k (0 = proximal) has length L_k and bends as one circular arc without
torsion. Its configuration is the bending vector b_k = (bx_k, by_k) = beta_k (cos d_k, sin d_k):
bending angle beta_k towards direction d_k (measured in the section's base frame about z).
The section's rotation is exp([w_k]x) with w_k = (-by_k, bx_k, 0), and its tip offset is
L_k ((1 - cos beta)/beta^2 bx, (1 - cos beta)/beta^2 by, sin(beta)/beta), smooth through the
straight pose. The configuration q = (b_0, b_1, b_2) in R^6.

Tendons. Tendon i of section k runs at radius r and angle theta_ki in every disk from the base
to the end of section k, so it also passes through the proximal sections. The motor length
l (tendon wound in, as in MotorState.position) of that tendon is
    l_ki = r * sum_{j <= k} (bx_j cos theta_ki + by_j sin theta_ki),
i.e. l = A q with a constant block lower-triangular A (9 x 6). Every column of A sums to zero
within each section, so A's range is exactly the zero-net-extension subspace; a configuration
is estimated from measured lengths by least squares, q = A^+ l.

Jacobian. `jacobian(l)` is 6 x 9: rows 0-2 are d p / d l (dimensionless), rows 3-5 the tip's
angular velocity in the base frame per unit tendon speed [rad/m] (the geometric Jacobian, NOT
the derivative of the rotation vector). With u = dl/dt: (p_dot, omega) = J u.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr_core.observation import N_MOTORS, SECTIONS

N_SECTIONS = len(SECTIONS)
N_CONFIG = 2 * N_SECTIONS

# Below this bending angle [rad] the even functions of beta use their Taylor series.
_SERIES_BELOW = 0.1
_EYE = np.eye(3)
# d w_k / d (bx, by): the section's rotation axis w = (-by, bx, 0) per unit bending.
_D_OMEGA_LOCAL = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 0.0]])


@dataclass(frozen=True)
class PCCGeometry:
    """Nominal geometry: section lengths [m], tendon routing radius [m], tendon angles [rad]."""

    section_lengths: tuple
    routing_radius: float
    tendon_angles: tuple  # tendon_angles[k][i]: angle of tendon i of section k (motor 3k + i)

    def __post_init__(self):
        lengths = np.asarray(self.section_lengths, float)
        angles = np.asarray(self.tendon_angles, float)
        if lengths.shape != (N_SECTIONS,) or not np.all(lengths > 0):
            raise ValueError(f"section_lengths must be {N_SECTIONS} positive lengths, got {self.section_lengths}")
        if not self.routing_radius > 0:
            raise ValueError(f"routing_radius must be positive, got {self.routing_radius}")
        if angles.shape != (N_SECTIONS, len(SECTIONS[0])):
            raise ValueError(f"tendon_angles must be {N_SECTIONS} x {len(SECTIONS[0])}, got shape {angles.shape}")

    @property
    def total_length(self) -> float:
        """Length of the whole backbone, the sum of the section lengths [m]."""
        return float(sum(self.section_lengths))

    @classmethod
    def from_mapping(cls, geometry: dict) -> PCCGeometry:
        """Build from a mapping with section_lengths [m], routing_radius [m] and either
        tendon_angles [rad] (3 x 3) or tendon_angles_deg (3 x 3)."""
        missing = {"section_lengths", "routing_radius"} - set(geometry)
        if missing:
            raise ValueError(f"geometry is missing {sorted(missing)}")
        if "tendon_angles" in geometry:
            angles = np.asarray(geometry["tendon_angles"], float)
        elif "tendon_angles_deg" in geometry:
            angles = np.radians(np.asarray(geometry["tendon_angles_deg"], float))
        else:
            raise ValueError("geometry needs tendon_angles [rad] or tendon_angles_deg")
        return cls(
            section_lengths=tuple(float(x) for x in geometry["section_lengths"]),
            routing_radius=float(geometry["routing_radius"]),
            tendon_angles=tuple(tuple(float(a) for a in row) for row in angles),
        )


GEOMETRY_KEYS = ("section_lengths", "routing_radius", "tendon_angles_deg")  # what robot_geometry.yaml holds


def geometry_section(path: str | Path | None = None) -> dict:
    """The `geometry` mapping of a YAML file; without a path, the robot's nominal geometry
    (tdcr_core's config/robot_geometry.yaml), which the simulated robot uses too."""
    import yaml

    from tdcr_core.resources import config_path

    path = Path(path) if path is not None else config_path("tdcr_core", "robot_geometry.yaml")
    with open(path) as stream:
        document = yaml.safe_load(stream) or {}
    if not isinstance(document, dict) or not isinstance(document.get("geometry"), dict):
        raise ValueError(f"{path} has no 'geometry' section")
    return document["geometry"]


def load_geometry(path: str | Path | None = None) -> PCCGeometry:
    """The PCC geometry of a YAML file's `geometry` section (a plant configuration or a robot's
    own file); without a path, the nominal geometry of config/robot_geometry.yaml."""
    return PCCGeometry.from_mapping(geometry_section(path))


@lru_cache(maxsize=1)
def nominal_geometry() -> PCCGeometry:
    """The robot's nominal geometry (load_geometry()), read once."""
    return load_geometry()


def _geometry(geometry):
    return nominal_geometry() if geometry is None else geometry


def tendon_matrix(geometry: PCCGeometry | None = None) -> np.ndarray:
    """A (9, 6) [m/rad] with l = A q (None: the nominal geometry)."""
    g = _geometry(geometry)
    a = np.zeros((N_MOTORS, N_CONFIG))
    for k, motors in enumerate(SECTIONS):
        for motor, theta in zip(motors, g.tendon_angles[k], strict=True):
            for j in range(k + 1):
                a[motor, 2 * j] = g.routing_radius * np.cos(theta)
                a[motor, 2 * j + 1] = g.routing_radius * np.sin(theta)
    return a


@lru_cache(maxsize=8)
def _matrices(geometry):
    a = tendon_matrix(geometry)
    return a, np.linalg.pinv(a)


def configuration_from_lengths(lengths: np.ndarray, geometry: PCCGeometry | None = None) -> np.ndarray:
    """Least-squares configuration q (..., 6) [rad] from motor lengths l (..., 9) [m]."""
    _, a_pinv = _matrices(_geometry(geometry))
    return np.asarray(lengths, float) @ a_pinv.T


def lengths_from_configuration(q: np.ndarray, geometry: PCCGeometry | None = None) -> np.ndarray:
    """Motor lengths l (..., 9) [m] that realise configuration q (..., 6) [rad]."""
    a, _ = _matrices(_geometry(geometry))
    return np.asarray(q, float) @ a.T


# Taylor coefficients of f1, f2, f3, g1, g2 (rows) in powers x^0 .. x^3 of x = beta^2.
_SERIES = np.array([[1 / 2, -1 / 24, 1 / 720, -1 / 40320],
                    [1.0, -1 / 6, 1 / 120, -1 / 5040],
                    [1 / 6, -1 / 120, 1 / 5040, -1 / 362880],
                    [-1 / 12, 1 / 180, -1 / 6720, 1 / 453600],
                    [-1 / 3, 1 / 30, -1 / 840, 1 / 45360]])


def _even_functions(beta2):
    """(5, ...) f1 = (1-cos b)/b^2, f2 = sin(b)/b, f3 = (b - sin b)/b^3, g1 = f1'/b, g2 = f2'/b at b^2.
    All five in one array each way (closed form, series), as one configuration's three sections
    cost numpy's per-call time, not arithmetic."""
    x = np.asarray(beta2, float)
    small = x < _SERIES_BELOW**2
    b2 = np.where(small, 1.0, x)  # any value: the closed form is discarded there
    b = np.sqrt(b2)
    s, c, b3 = np.sin(b), np.cos(b), b2 * b
    closed = np.stack([(1 - c) / b2, s / b, (b - s) / b3, s / b3 - 2 * (1 - c) / (b2 * b2), c / b2 - s / b3])
    k = _SERIES.reshape((5, 4) + (1,) * x.ndim)
    series = k[:, 0] + x * (k[:, 1] + x * (k[:, 2] + x * k[:, 3]))  # Horner
    return np.where(small, series, closed)


def _sections(q, geometry):
    """Per-section rotation R_k (..., 3, 3, 3), offset p_k (..., 3, 3), left Jacobian of SO(3)
    (..., 3, 3, 3) and d p_k / d b_k (..., 3, 3, 2); the section axis comes before the matrix axes."""
    b = np.asarray(q, float).reshape(np.shape(q)[:-1] + (N_SECTIONS, 2))
    bx, by = b[..., 0], b[..., 1]
    f1, f2, f3, g1, g2 = _even_functions(bx**2 + by**2)
    wx = np.zeros(bx.shape + (3, 3))  # [w]x for w = (-by, bx, 0)
    wx[..., 0, 2], wx[..., 1, 2], wx[..., 2, 0], wx[..., 2, 1] = bx, by, -bx, -by
    wx2 = wx @ wx
    rot = _EYE + f2[..., None, None] * wx + f1[..., None, None] * wx2
    left_jac = _EYE + f1[..., None, None] * wx + f3[..., None, None] * wx2
    lengths = np.asarray(geometry.section_lengths, float)
    offset = np.empty(bx.shape + (3,))
    offset[..., 0], offset[..., 1], offset[..., 2] = f1 * bx, f1 * by, f2
    offset *= lengths[:, None]
    g1_bx, g1_by = g1 * bx, g1 * by
    d_offset = np.empty(bx.shape + (3, 2))  # column j: d / d (bx, by)[j]
    d_offset[..., 0, 0], d_offset[..., 1, 0], d_offset[..., 2, 0] = g1_bx * bx + f1, g1_bx * by, g2 * bx
    d_offset[..., 0, 1], d_offset[..., 1, 1], d_offset[..., 2, 1] = g1_by * bx, g1_by * by + f1, g2 * by
    d_offset *= lengths[:, None, None]
    return rot, offset, left_jac, d_offset


def forward_kinematics_configuration(q: np.ndarray,
                                     geometry: PCCGeometry | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tip position p (..., 3) [m] and rotation matrix R (..., 3, 3) of configuration q (..., 6) [rad]."""
    rot_k, offset_k, _, _ = _sections(q, _geometry(geometry))
    rot = rot_k[..., 0, :, :]
    pos = offset_k[..., 0, :]
    for k in range(1, N_SECTIONS):
        pos = pos + np.einsum("...ij,...j->...i", rot, offset_k[..., k, :])
        rot = rot @ rot_k[..., k, :, :]
    return pos, rot


def forward_kinematics(lengths: np.ndarray,
                       geometry: PCCGeometry | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tip position p (..., 3) [m] and rotation vector phi (..., 3) [rad] from motor lengths l (..., 9)."""
    pos, rot = forward_kinematics_configuration(configuration_from_lengths(lengths, geometry), geometry)
    return pos, Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(pos.shape)


def configuration_jacobian(q: np.ndarray, geometry: PCCGeometry | None = None) -> np.ndarray:
    """J_q (6, 6): (p_dot [m/s], omega [rad/s]) per dq [rad/s] for one configuration q (6,) [rad]."""
    rot_k, offset_k, left_jac, d_offset = _sections(np.asarray(q, float), _geometry(geometry))
    omega_local = left_jac @ _D_OMEGA_LOCAL  # (3, 3, 2) angular velocity in each section's base frame
    prefix = [_EYE]  # orientation of each section's base
    ends = [np.zeros(3)]  # position of each section's end
    for k in range(N_SECTIONS):
        ends.append(ends[-1] + prefix[-1] @ offset_k[k])
        prefix.append(prefix[-1] @ rot_k[k])
    jac = np.empty((6, N_CONFIG))
    for k in range(N_SECTIONS):
        omega = prefix[k] @ omega_local[k]  # (3, 2) spatial angular velocity
        x, y, z = (ends[-1] - ends[k + 1]).tolist()  # lever from the section's end to the tip
        lever_cross = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
        jac[0:3, 2 * k:2 * k + 2] = prefix[k] @ d_offset[k] - lever_cross @ omega  # + omega x lever
        jac[3:6, 2 * k:2 * k + 2] = omega
    return jac


def jacobian(lengths: np.ndarray, geometry: PCCGeometry | None = None) -> np.ndarray:
    """Analytic (6, 9) Jacobian at motor lengths l (9,) [m]: rows (p_dot [m/s], omega [rad/s]) per u [m/s]."""
    g = _geometry(geometry)
    _, a_pinv = _matrices(g)
    return configuration_jacobian(configuration_from_lengths(lengths, g), g) @ a_pinv


def damped_pinv(jac: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares inverse (n, m) J^T (J J^T + damping^2 I)^-1 of J (m, n); damping = 0: the pseudo-inverse."""
    jac = np.asarray(jac, float)
    if damping < 0:
        raise ValueError(f"damping must be non-negative, got {damping}")
    if damping == 0:
        return np.linalg.pinv(jac)
    gram = jac @ jac.T + damping**2 * np.eye(jac.shape[0])
    return np.linalg.solve(gram, jac).T
