"""PCC kinematics: straight pose, tendon routing, analytic Jacobian against finite differences."""

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from tdcr_core import pcc
from tdcr_core.observation import SECTIONS

GEOMETRY = pcc.PCCGeometry(
    section_lengths=(0.256, 0.256, 0.256),
    routing_radius=0.018,
    tendon_angles=tuple(tuple(np.radians(120.0 * i + 40.0 * k) for i in range(3)) for k in range(3)),
)


def _numeric_jacobian(lengths, h=1e-7):
    numeric = np.zeros((6, 9))
    for i in range(9):
        step = np.zeros(9)
        step[i] = h
        p_plus, phi_plus = pcc.forward_kinematics(lengths + step, GEOMETRY)
        p_minus, phi_minus = pcc.forward_kinematics(lengths - step, GEOMETRY)
        numeric[0:3, i] = (p_plus - p_minus) / (2 * h)
        # Angular velocity rows: rotation from the minus to the plus pose, in the base frame.
        turn = Rotation.from_rotvec(phi_plus) * Rotation.from_rotvec(phi_minus).inv()
        numeric[3:6, i] = turn.as_rotvec() / (2 * h)
    return numeric


def test_straight_pose():
    p, phi = pcc.forward_kinematics(np.zeros(9), GEOMETRY)
    np.testing.assert_allclose(p, [0.0, 0.0, 0.768], atol=1e-15)
    np.testing.assert_allclose(phi, 0.0, atol=1e-15)
    jac = pcc.jacobian(np.zeros(9), GEOMETRY)
    # Straight: the tip cannot move along the backbone nor twist to first order.
    np.testing.assert_allclose(jac[2], 0.0, atol=1e-12)
    np.testing.assert_allclose(jac[5], 0.0, atol=1e-12)
    np.testing.assert_allclose(jac, _numeric_jacobian(np.zeros(9)), atol=1e-6)


def test_single_section_bends_towards_the_pulled_tendon():
    # Pull tendon 0 of section 0 (angle 0, +x) and hold the distal tendons at the lengths that
    # keep sections 1 and 2 straight: one arc of angle beta in the xz-plane.
    beta = 0.3
    q = np.array([beta, 0.0, 0.0, 0.0, 0.0, 0.0])
    lengths = pcc.lengths_from_configuration(q, GEOMETRY)
    assert lengths[0] == pytest.approx(GEOMETRY.routing_radius * beta)
    distal_angles = np.array(GEOMETRY.tendon_angles[1:]).ravel()
    np.testing.assert_allclose(lengths[3:], GEOMETRY.routing_radius * beta * np.cos(distal_angles))
    p, phi = pcc.forward_kinematics(lengths, GEOMETRY)
    length = 0.256
    arc_end = length / beta * np.array([1 - np.cos(beta), 0.0, np.sin(beta)])
    straight = 2 * length * np.array([np.sin(beta), 0.0, np.cos(beta)])
    np.testing.assert_allclose(p, arc_end + straight, atol=1e-12)
    np.testing.assert_allclose(phi, [0.0, beta, 0.0], atol=1e-12)


def test_tendon_lengths_sum_to_zero_per_section_and_round_trip():
    rng = np.random.default_rng(1)
    q = rng.normal(0.0, 0.4, (20, 6))
    lengths = pcc.lengths_from_configuration(q, GEOMETRY)
    for section in SECTIONS:
        np.testing.assert_allclose(lengths[:, list(section)].sum(-1), 0.0, atol=1e-15)
    np.testing.assert_allclose(pcc.configuration_from_lengths(lengths, GEOMETRY), q, atol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    scale = [1e-5, 1e-3, 4e-3, 8e-3, 1.2e-2, 2e-2][seed]  # from nearly straight to strongly bent
    lengths = rng.normal(0.0, scale, 9)
    analytic = pcc.jacobian(lengths, GEOMETRY)
    np.testing.assert_allclose(analytic, _numeric_jacobian(lengths), atol=1e-5 * np.abs(analytic).max())


def test_even_function_series_and_closed_form_agree_at_the_switch():
    below = pcc._even_functions(np.array([(pcc._SERIES_BELOW * (1 - 1e-9)) ** 2]))
    above = pcc._even_functions(np.array([(pcc._SERIES_BELOW * (1 + 1e-9)) ** 2]))
    np.testing.assert_allclose(np.ravel(below), np.ravel(above), rtol=1e-9)


def test_batched_forward_kinematics_matches_single_calls():
    rng = np.random.default_rng(3)
    lengths = rng.normal(0.0, 5e-3, (4, 9))
    p, phi = pcc.forward_kinematics(lengths, GEOMETRY)
    for i in range(4):
        p_i, phi_i = pcc.forward_kinematics(lengths[i], GEOMETRY)
        np.testing.assert_allclose(p[i], p_i, atol=1e-15)
        np.testing.assert_allclose(phi[i], phi_i, atol=1e-15)


def test_damped_pinv():
    jac = pcc.jacobian(np.full(9, 1e-3) * [1, -1, 0, 2, -1, -1, 0, 1, -1], GEOMETRY)
    np.testing.assert_allclose(pcc.damped_pinv(jac, 0.0), np.linalg.pinv(jac))
    damped = pcc.damped_pinv(jac, 2.0)
    np.testing.assert_allclose(damped, jac.T @ np.linalg.inv(jac @ jac.T + 4.0 * np.eye(6)), rtol=1e-9, atol=1e-12)
    # Damping only shrinks the gain along each singular direction.
    assert np.linalg.norm(damped, 2) <= np.linalg.norm(np.linalg.pinv(jac), 2)
    with pytest.raises(ValueError, match="damping"):
        pcc.damped_pinv(jac, -1.0)


def test_nominal_geometry_is_the_robot_of_the_paper():
    g = pcc.nominal_geometry()
    assert g.total_length == pytest.approx(0.768)
    assert g.routing_radius == pytest.approx(0.018)
    np.testing.assert_allclose(np.degrees(g.tendon_angles), [[120 * i + 40 * k for i in range(3)] for k in range(3)])


def test_load_geometry_errors(tmp_path):
    path = tmp_path / "plant.yaml"
    path.write_text(yaml.safe_dump({"backbone": {}}))
    with pytest.raises(ValueError, match="no 'geometry' section"):
        pcc.load_geometry(path)
    path.write_text(yaml.safe_dump({"geometry": {"section_lengths": [0.2, 0.2], "routing_radius": 0.01,
                                                 "tendon_angles_deg": [[0, 120, 240]] * 3}}))
    with pytest.raises(ValueError, match="section_lengths"):
        pcc.load_geometry(path)
    path.write_text(yaml.safe_dump({"geometry": {"section_lengths": [0.2] * 3, "routing_radius": 0.01}}))
    with pytest.raises(ValueError, match="tendon_angles"):
        pcc.load_geometry(path)
