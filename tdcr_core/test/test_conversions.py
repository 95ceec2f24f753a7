"""Message conversions refuse what cannot become an array of the contract."""

import numpy as np
import pytest
from geometry_msgs.msg import Pose

from tdcr_core.conversions import make_pose, make_reference, pose_to_arrays, read_reference, reference_bytes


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
    from rclpy.serialization import serialize_message

    msg = make_reference(np.tile([0.0, 0.0, 0.7, 0.0, 0.0, 0.0], (5, 1)))
    msg.poses[3].orientation.w = np.nan
    with pytest.raises(ValueError, match=r"poses\[3\]: pose.orientation"):
        read_reference(serialize_message(msg))


@pytest.mark.parametrize("raw", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 40, b"\x07" * 64])
def test_bytes_that_are_no_reference_window_are_refused(raw):
    with pytest.raises(ValueError):
        read_reference(raw)


@pytest.mark.parametrize("n", [0, 1, 7, 50])
def test_reference_bytes_are_what_rclpy_serializes_and_read_back_as_rclpys_message(n):
    from builtin_interfaces.msg import Time
    from rclpy.serialization import deserialize_message, serialize_message

    from tdcr_msgs.msg import ReferenceWindow

    rng = np.random.default_rng(n)
    window = np.hstack([rng.normal(size=(n, 3)), rng.normal(scale=0.5, size=(n, 3))])
    stamp = Time(sec=1_766_000_000 + n, nanosec=20_000_003)
    typed = make_reference(window, stamp, 0.01)
    assert deserialize_message(reference_bytes(window, stamp, 0.01), ReferenceWindow) == typed
    read_stamp, dt, read_window = read_reference(serialize_message(typed))
    assert (read_stamp, dt) == (stamp, 0.01)
    np.testing.assert_allclose(read_window, window, atol=1e-12)


def test_a_pose_converts_as_scipys_rotation_does():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    for q in rng.normal(size=(200, 4)) * 10.0 ** rng.uniform(-6, 6, size=(200, 1)):
        p, phi = pose_to_arrays(_pose([0.01, -0.02, 0.7], q))
        np.testing.assert_array_equal(p, [0.01, -0.02, 0.7])
        np.testing.assert_allclose(phi, Rotation.from_quat(q / np.abs(q).max()).as_rotvec(), atol=1e-12)
