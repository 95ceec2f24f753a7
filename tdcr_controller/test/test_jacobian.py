"""Jacobian baseline controllers on the nominal PCC robot (a kinematic model, exact Jacobian)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr_controller.jacobian import JacobianController, pose_error, reference_now, reference_velocity
from tdcr_core import pcc
from tdcr_core.observation import DT, N_F, SECTIONS, TIP_POSITION, TIP_ROTVEC, U_MAX, make_observation, rotation_error
from tdcr_core.trajectories import Trajectory, make_trajectory


def _observe(lengths):
    p, phi = pcc.forward_kinematics(lengths)
    return make_observation(lengths, np.zeros(9), p, phi)


def _track(controller, trajectory, steps, l0=None):
    """Kinematic PCC robot: the motor lengths integrate the command; the pose is their PCC pose.
    As on the graph, the command answering tick k acts from tick k + 1 to k + 2."""
    controller.reset()
    lengths = np.zeros(9) if l0 is None else np.array(l0, float)
    acting = np.zeros(9)
    errors, commands = [], []
    for k in range(steps):
        window = trajectory.window(k * DT)
        u = controller.step(_observe(lengths), window)
        lengths = lengths + acting * DT
        acting = u
        reached = _observe(lengths)
        errors.append((np.linalg.norm(reached[TIP_POSITION] - window[0, :3]),
                       rotation_error(reached[TIP_ROTVEC], window[0, 3:])[0]))
        commands.append(u)
    return np.array(errors), np.array(commands)


@pytest.mark.parametrize("damping, position_bound, rotation_bound", [(0.05, 0.2e-3, 0.1), (2.0, 3e-3, 2.0)])
def test_hybrid_tracks_the_circle_on_the_nominal_robot(damping, position_bound, rotation_bound):
    # Damping trades accuracy in the weak (vertical) direction for robustness near the straight pose.
    trajectory = make_trajectory("O", speed=2.5)
    steps = int(trajectory.duration / DT)
    controller = JacobianController("hybrid", k_p=4.0, rotation_weight=0.057, damping=damping)
    errors, commands = _track(controller, trajectory, steps)
    path = slice(int(trajectory.tracking_start / DT), steps)
    assert errors[path, 0].max() < position_bound
    assert np.degrees(errors[path, 1]).max() < rotation_bound
    for section in SECTIONS:
        np.testing.assert_allclose(commands[:, list(section)].sum(1), 0.0, atol=1e-15)
    assert np.abs(commands).max() <= U_MAX * (1 + 1e-12)


def test_feedforward_drifts_and_hybrid_removes_the_drift():
    # The same robot started 5 mm of tendon off: feedforward keeps the offset, hybrid removes it.
    trajectory = make_trajectory("O", speed=2.5)
    steps = int(trajectory.duration / DT)
    offset = pcc.lengths_from_configuration(np.array([0.05, 0.0, 0.0, 0.05, 0.0, 0.0]))
    path = slice(int(trajectory.tracking_start / DT), steps)
    forward, _ = _track(JacobianController("feedforward", damping=0.05), trajectory, steps, l0=offset)
    hybrid, _ = _track(JacobianController("hybrid", k_p=4.0, rotation_weight=0.057, damping=0.05),
                       trajectory, steps, l0=offset)
    assert forward[path, 0].mean() > 10e-3
    assert hybrid[path, 0].max() < 0.2e-3


def test_feedback_converges_at_the_gain_rate():
    # A bent, fixed target: with a small step the error decays like exp(-k_p t) at first.
    target_l = pcc.lengths_from_configuration(np.array([0.1, 0.05, -0.1, 0.1, 0.15, 0.0]))
    p, phi = pcc.forward_kinematics(target_l)
    target = Trajectory([0.0], np.concatenate([p, phi])[None])
    start = target_l * 0.95
    controller = JacobianController("feedback", k_p=2.0, rotation_weight=0.057, damping=0.0)
    errors, _ = _track(controller, target, 50, l0=start)
    assert errors[-1, 0] < errors[0, 0] * 0.2
    initial = np.linalg.norm(_observe(start)[TIP_POSITION] - p)
    assert errors[24, 0] / initial == pytest.approx(np.exp(-2.0 * 25 * DT), rel=0.1)


def test_reference_velocity_and_pose_error():
    rotation = Rotation.from_rotvec([0.0, 0.1, 0.0])
    turn = Rotation.from_rotvec([0.0, 0.0, 0.02 * DT])
    window = np.array([[0.01, 0.0, 0.7, *rotation.as_rotvec()],
                       [0.012, 0.0, 0.7, *(turn * rotation).as_rotvec()]])
    np.testing.assert_allclose(reference_velocity(window), [0.1, 0.0, 0.0, 0.0, 0.0, 0.02], atol=1e-9)
    error = pose_error(window[1], window[0, :3], window[0, 3:])
    np.testing.assert_allclose(error, [0.002, 0.0, 0.0, 0.0, 0.0, 0.02 * DT], atol=1e-12)
    with pytest.raises(ValueError, match="at least two"):
        reference_velocity(window[:1])


def test_rotations_match_scipy():
    # The three rotation terms in plain floats against scipy Rotation, the law's definition:
    # angles from 1e-6 (the series) to near pi, where the rotation vector may flip.
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(60, 3, 3))
    angles = np.concatenate([np.full(20, 1e-6), rng.uniform(1e-4, 2e-3, 20), rng.uniform(2.0, np.pi, 20)])
    for rotvecs in axes / np.linalg.norm(axes, axis=-1, keepdims=True) * angles[:, None, None]:
        first, second, measured = Rotation.from_rotvec(rotvecs)
        window = np.concatenate([rng.normal(size=(2, 3)), rotvecs[:2]], -1)
        now = reference_now(window)
        np.testing.assert_allclose(now[3:], (first * second.inv() * first).as_rotvec(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(reference_velocity(window, 0.5)[3:], 2.0 * (second * first.inv()).as_rotvec(),
                                   rtol=0, atol=1e-12)
        expected = (Rotation.from_rotvec(now[3:]) * measured.inv()).as_rotvec()
        np.testing.assert_allclose(pose_error(now, np.zeros(3), rotvecs[2])[3:], expected, rtol=0, atol=1e-12)


def test_modes_select_their_terms():
    lengths = pcc.lengths_from_configuration(np.array([0.1, 0.0, 0.0, 0.1, 0.0, 0.05]))
    o = _observe(lengths)
    still = np.repeat(np.concatenate([o[TIP_POSITION] + [0.002, 0, 0], o[TIP_ROTVEC]])[None], N_F, 0)
    moving = still.copy()
    moving[:, 1] += 0.001 * np.arange(N_F)  # 50 mm/s along y, starting at the error-only target
    assert np.allclose(JacobianController("feedforward").step(o, still), 0.0)
    assert not np.allclose(JacobianController("feedforward").step(o, moving), 0.0)
    # Feedback sees only the reference at the tick (the window's first pose moved back one tick).
    now = np.repeat(reference_now(moving)[None], N_F, 0)
    np.testing.assert_allclose(now[0, :3], moving[0, :3] - [0.0, 0.001, 0.0], atol=1e-15)
    feedback = JacobianController("feedback", k_p=2.0)
    np.testing.assert_allclose(feedback.step(o, moving), feedback.step(o, now), atol=1e-15)
    hybrid = JacobianController("hybrid", k_p=2.0).step(o, moving)
    parts = JacobianController("feedforward").step(o, moving) + feedback.step(o, moving)
    np.testing.assert_allclose(hybrid, parts, atol=1e-15)  # the law is linear below u_max


def test_pd_derivative_term_and_reset():
    lengths = pcc.lengths_from_configuration(np.array([0.1, 0.0, 0.0, 0.1, 0.0, 0.05]))
    o = _observe(lengths)
    target = np.repeat(np.concatenate([o[TIP_POSITION] + [0.002, 0, 0], o[TIP_ROTVEC]])[None], N_F, 0)
    closer = target.copy()
    closer[:, 0] -= 0.001
    pd = JacobianController("pd", k_p=2.0, k_d=0.1, k_ff=0.0)
    plain = JacobianController("feedback", k_p=2.0)
    first = pd.step(o, target)
    np.testing.assert_allclose(first, plain.step(o, target))  # no derivative at the first step
    second = pd.step(o, closer)
    assert not np.allclose(second, plain.step(o, closer))
    pd.reset()
    np.testing.assert_allclose(pd.step(o, closer), plain.step(o, closer))


def test_position_only_ignores_the_rotation_reference():
    lengths = pcc.lengths_from_configuration(np.array([0.1, 0.0, 0.0, 0.1, 0.0, 0.05]))
    o = _observe(lengths)
    window = np.repeat(np.concatenate([o[TIP_POSITION] + [0.001, 0, 0], o[TIP_ROTVEC]])[None], N_F, 0)
    tilted = window.copy()
    tilted[:, 3:] += [0.1, -0.1, 0.0]
    controller = JacobianController("hybrid", k_p=2.0, rotation_weight=0.0)
    np.testing.assert_allclose(controller.step(o, window), controller.step(o, tilted))
    weighted = JacobianController("hybrid", k_p=2.0, rotation_weight=0.057)
    assert not np.allclose(weighted.step(o, window), weighted.step(o, tilted))


def test_large_errors_saturate_at_u_max():
    o = _observe(np.zeros(9))
    far = np.repeat(np.array([[0.1, 0.0, 0.75, 0.0, 0.0, 0.0]]), N_F, 0)
    u = JacobianController("feedback", k_p=10.0).step(o, far)
    assert np.abs(u).max() == pytest.approx(U_MAX)


def test_bad_input_is_an_error():
    controller = JacobianController()
    o = _observe(np.zeros(9))
    window = np.repeat(np.concatenate([o[TIP_POSITION], o[TIP_ROTVEC]])[None], N_F, 0)
    for bad_o, bad_window, message in [
        (o[:20], window, "shape"), (o, window[:, :5], "shape"),
        (np.where(np.arange(24) == 3, np.nan, o), window, "NaN"),
        (o, np.where(np.arange(6) == 0, np.inf, window), "NaN"),
    ]:
        with pytest.raises(ValueError, match=message):
            controller.step(bad_o, bad_window)
    with pytest.raises(ValueError, match="mode"):
        JacobianController("pid")
    with pytest.raises(ValueError, match="k_p"):
        JacobianController(k_p=-1.0)
    with pytest.raises(ValueError, match="constraint mode"):
        JacobianController(constraint_mode="squash")
