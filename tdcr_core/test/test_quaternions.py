"""The plain-float quaternions (tdcr_core.quaternions) give scipy Rotation's results (within 1e-12), signs included."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from tdcr_core import quaternions

ROTATIONS = Rotation.random(200, random_state=1).as_quat() * np.where(np.arange(200) % 2, 1.0, -1.0)[:, None]
# Angles around the series threshold, tiny ones and pi.
ANGLES = [0.0, 1e-9, 5e-4, quaternions.SMALL_ANGLE, 1.0001e-3, 0.3, 2.0, 3.1, np.pi]


def test_multiply_and_rotate_are_scipys():
    vectors = np.random.default_rng(1).normal(size=(200, 3))
    for a, b, v in zip(ROTATIONS, ROTATIONS[::-1], vectors):
        product = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
        np.testing.assert_allclose(quaternions.multiply(a, b), product, atol=1e-12)
        np.testing.assert_allclose(quaternions.rotate(a, v), Rotation.from_quat(a).apply(v), atol=1e-12)


@pytest.mark.parametrize("angle", ANGLES)
def test_rotation_vectors_are_scipys(angle):
    axes = np.random.default_rng(2).normal(size=(50, 3))
    for rotvec in angle * axes / np.linalg.norm(axes, axis=1, keepdims=True):
        quat = Rotation.from_rotvec(rotvec).as_quat()
        np.testing.assert_allclose(quaternions.from_rotvec(rotvec), quat, atol=1e-12)
        np.testing.assert_allclose(quaternions.to_rotvec(quat), Rotation.from_quat(quat).as_rotvec(), atol=1e-12)
        np.testing.assert_allclose(quaternions.to_rotvec(-quat), Rotation.from_quat(-quat).as_rotvec(), atol=1e-12)
    for quat in ROTATIONS:
        np.testing.assert_allclose(quaternions.to_rotvec(quat), Rotation.from_quat(quat).as_rotvec(), atol=1e-12)


@pytest.mark.parametrize("quat", [(0.0, 0.0, -1.0, 0.0), (0.0, 0.0, 1.0, -0.0), (-1.0, 0.0, 0.0, 0.0),
                                  (0.0, -0.6, 0.8, 0.0), (0.6, -0.8, 0.0, -0.0), (-0.0, -0.0, -1.0, 0.0)])
def test_half_turns_take_scipys_sign(quat):
    # w = 0 exactly: +pi and -pi about the axis are the same rotation; scipy picks one by the signs of x, y, z.
    np.testing.assert_allclose(quaternions.to_rotvec(quat), Rotation.from_quat(quat).as_rotvec(), atol=1e-12)


def test_normalized_and_slerp_are_scipys():
    weights = np.random.default_rng(3).uniform(0.0, 1.0, 200)
    for a, b, weight in zip(ROTATIONS, ROTATIONS[::-1], weights):
        np.testing.assert_allclose(quaternions.normalized(3.0 * a), Rotation.from_quat(3.0 * a).as_quat(), atol=1e-12)
        for w in (0.0, weight, 1.0):
            expected = Slerp([0.0, 1.0], Rotation.from_quat([a, b]))(w).as_quat()
            np.testing.assert_allclose(quaternions.slerp(a, b, w), expected, atol=1e-12)
