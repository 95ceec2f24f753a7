"""The one observation layout and the constants every package shares (SI units).

o = (l, v, p, phi) in R^24: motor rotation length l [m], motor velocity v [m/s], tip position
p [m] and tip rotation vector phi [rad] (axis * angle), all in the robot base frame tdcr_base.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

DT = 0.02  # control period [s] (50 Hz)
N_MOTORS = 9
SECTIONS = ((0, 1, 2), (3, 4, 5), (6, 7, 8))  # motor indices of each section, proximal first
U_MAX = 4.0 * np.pi * 1e-3  # motor velocity limit [m/s] (4*pi mm/s)
N_F = 50  # reference preview length [steps]
OBS_DIM = 24
POSE_DIM = 6  # (p, phi)
BASE_FRAME = "tdcr_base"

# Where each part lies in o.
LENGTHS = slice(0, 9)
VELOCITIES = slice(9, 18)
TIP_POSITION = slice(18, 21)
TIP_ROTVEC = slice(21, 24)
TIP_POSE = slice(18, 24)  # (p, phi)

OBS_NAMES = (
    [f"l{i}" for i in range(9)]
    + [f"v{i}" for i in range(9)]
    + ["px", "py", "pz", "phix", "phiy", "phiz"]
)
OBS_UNITS = ["m"] * 9 + ["m/s"] * 9 + ["m"] * 3 + ["rad"] * 3


def make_observation(position: np.ndarray, velocity: np.ndarray, tip_position: np.ndarray,
                     tip_rotvec: np.ndarray) -> np.ndarray:
    """Stack the four parts into one (24,) observation."""
    return np.concatenate(
        [np.asarray(position, float), np.asarray(velocity, float),
         np.asarray(tip_position, float), np.asarray(tip_rotvec, float)]
    )


def quat_to_rotvec(quat_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) (4,) or (n, 4) (x, y, z, w) to rotation vector(s) (3,) or (n, 3) [rad]."""
    return Rotation.from_quat(np.asarray(quat_xyzw, float)).as_rotvec()


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector(s) (3,) or (n, 3) [rad] to unit quaternion(s) (4,) or (n, 4) (x, y, z, w)."""
    return Rotation.from_rotvec(np.asarray(rotvec, float)).as_quat()


def rotation_error(phi_a: np.ndarray, phi_b: np.ndarray) -> np.ndarray:
    """Geodesic angles (n,) [rad] between rotations given as rotation vectors (3,) or (n, 3), broadcast over rows."""
    ra = Rotation.from_rotvec(np.atleast_2d(phi_a))
    rb = Rotation.from_rotvec(np.atleast_2d(phi_b))
    return (ra.inv() * rb).magnitude()
