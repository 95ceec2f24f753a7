"""Message conversions refuse what cannot become an array of the contract."""

import numpy as np
import pytest
from geometry_msgs.msg import Pose

from tdcr_core.conversions import make_pose, make_reference, pose_to_arrays, reference_to_array


def _pose(position, orientation):
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in orientation)
    return pose


@pytest.mark.parametrize("orientation", [[np.nan, 0, 0, 1], [0, 0, np.inf, 1], [0, 0, 0, 0], [1e-12, 0, 0, 0]])
def test_unusable_quaternions_are_refused_naming_the_field(orientation):
    with pytest.raises(ValueError, match="pose.orientation"):
        pose_to_arrays(_pose([0, 0, 0.7], orientation))


@pytest.mark.parametrize("position", [[np.nan, 0, 0.7], [0, -np.inf, 0.7]])
def test_non_finite_positions_are_refused_naming_the_field(position):
    with pytest.raises(ValueError, match="pose.position"):
        pose_to_arrays(_pose(position, [0, 0, 0, 1]))


@pytest.mark.parametrize("scale", [1e-6, 1.0, 3.0, 1e300])
def test_any_finite_scale_of_a_quaternion_is_the_same_rotation(scale):
    q = np.array([0.1, -0.2, 0.3, 0.9])
    p, phi = pose_to_arrays(_pose([0.01, 0.02, 0.7], scale * q / np.linalg.norm(q)))
    _, expected = pose_to_arrays(make_pose([0.01, 0.02, 0.7], phi))
    np.testing.assert_allclose(phi, expected, atol=1e-12)
    assert np.all(np.isfinite(phi)) and np.linalg.norm(phi) <= np.pi


def test_a_reference_window_names_its_bad_pose():
    msg = make_reference(np.tile([0.0, 0.0, 0.7, 0.0, 0.0, 0.0], (5, 1)))
    msg.poses[3].orientation.w = np.nan
    with pytest.raises(ValueError, match=r"poses\[3\]: pose.orientation"):
        reference_to_array(msg)


def test_a_reference_window_filled_in_place_equals_a_new_one_and_keeps_its_poses():
    from builtin_interfaces.msg import Time

    rng = np.random.default_rng(3)
    msg = make_reference(np.zeros((4, 6)))
    for n in (4, 7, 2):
        window = np.hstack([rng.normal(size=(n, 3)), rng.normal(scale=0.5, size=(n, 3))])
        poses = [id(pose) for pose in msg.poses]
        filled = make_reference(window, Time(sec=n), 0.01, into=msg)
        assert filled is msg and filled == make_reference(window, Time(sec=n), 0.01)
        assert [id(pose) for pose in filled.poses][:min(n, len(poses))] == poses[:n]
        np.testing.assert_allclose(reference_to_array(filled), window, atol=1e-12)


def test_a_pose_converts_as_scipys_rotation_does():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    for q in rng.normal(size=(200, 4)) * 10.0 ** rng.uniform(-6, 6, size=(200, 1)):
        p, phi = pose_to_arrays(_pose([0.01, -0.02, 0.7], q))
        np.testing.assert_array_equal(p, [0.01, -0.02, 0.7])
        np.testing.assert_allclose(phi, Rotation.from_quat(q / np.abs(q).max()).as_rotvec(), atol=1e-12)
