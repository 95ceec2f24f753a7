"""The resampler core: accuracy against an analytic trajectory, gaps, rejections, the static transform."""

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tdcr_mocap_bridge.adapters import get_adapter
from tdcr_mocap_bridge.resampler import (
    PARAMETER_FIELDS,
    Resampler,
    ResamplerConfig,
    load_parameters,
)
from tdcr_testing.mocap_streams import errors, mocap_stream, replay, tip_pose, to_mocap

PERIOD = 1.0 / 120.0
TICKS = 0.1 + 0.02 * np.arange(200)  # 4 s of 50 Hz ticks inside a 4.4 s stream
TILTED = ResamplerConfig(
    mocap_to_base_translation=(0.3, -0.2, 0.05),
    mocap_to_base_rotation=Rotation.from_euler("xyz", [90, 0, 30], degrees=True).as_quat(),
    body_to_tip_translation=(0.0, 0.0, 0.015),
    body_to_tip_rotation=Rotation.from_euler("z", 45, degrees=True).as_quat(),
)


def _stream(config=TILTED, **kwargs):
    return mocap_stream(config, duration=4.4, **kwargs)


def _run(stamps, positions, quats, config=TILTED, ticks=TICKS):
    resampler = Resampler(config)
    return resampler, replay(resampler, stamps, positions, quats, ticks)


def test_noise_free_resampling_is_far_below_mocap_noise():
    resampler, answers = _run(*_stream(jitter=0.001))
    position_error, rotation_error = errors(answers)
    assert len(position_error) == len(TICKS)
    assert position_error.max() < 0.01e-3  # mocap noise is 0.1-0.3 mm
    assert np.degrees(rotation_error.max()) < 0.005  # mocap noise is about 0.1 deg
    assert resampler.counters.ticks_answered == len(TICKS)
    assert resampler.counters.stale_ticks == 0


def test_noisy_resampling_error_is_about_the_noise_level():
    noise, angle_noise = 0.2e-3, math.radians(0.1)
    stamps, positions, quats = _stream(position_noise=noise, rotation_noise=angle_noise, seed=3)
    _, answers = _run(stamps, positions, quats)
    position_error, rotation_error = errors(answers)
    sample_position_rms = noise * math.sqrt(3)
    sample_rotation_rms = angle_noise * math.sqrt(3)
    # Interpolating between two independent samples averages a little: about 0.82 of one sample's noise.
    assert 0.65 < np.sqrt(np.mean(position_error**2)) / sample_position_rms < 1.0
    assert 0.65 < np.sqrt(np.mean(rotation_error**2)) / sample_rotation_rms < 1.0


def test_single_dropouts_still_give_a_pose():
    stamps, positions, quats = _stream()
    keep = np.ones(len(stamps), bool)
    keep[::3] = False  # every third frame lost: brackets of about 17 ms
    resampler, answers = _run(stamps[keep], positions[keep], quats[keep])
    position_error, rotation_error = errors(answers)
    assert len(position_error) == len(TICKS)
    assert max(a.pose.span for a in answers.values()) > 1.5 * PERIOD
    assert position_error.max() < 0.03e-3
    assert np.degrees(rotation_error.max()) < 0.02


def test_long_gap_gives_no_pose_and_a_stale_reason():
    stamps, positions, quats = _stream()
    keep = (stamps < 0.99) | (stamps > 1.11)  # 120 ms without samples
    resampler, answers = _run(stamps[keep], positions[keep], quats[keep])
    in_gap = [t for t in TICKS if stamps[keep & (stamps < 1.0)][-1] < t < stamps[keep & (stamps > 1.0)][0]]
    assert len(in_gap) == 6
    for tick in in_gap:
        assert answers[tick].pose is None
        assert answers[tick].reason.startswith("stale")
    assert resampler.counters.stale_ticks == len(in_gap)
    assert resampler.counters.ticks_answered == len(TICKS) - len(in_gap)
    assert np.max(errors(answers)[0]) < 0.01e-3


def test_tick_waits_for_the_next_sample_and_times_out_without_one():
    stamps, positions, quats = _stream()
    resampler = Resampler(TILTED)
    for stamp, p, q in zip(stamps[:40], positions[:40], quats[:40]):
        resampler.add_sample(stamp, p, q)
    tick = stamps[39] + 0.004  # newer than the newest sample
    assert not resampler.decidable(tick)
    assert resampler.pose_at(tick) is None
    assert resampler.last_reason.startswith("pending")
    assert resampler.counters.stale_ticks == 0
    assert not resampler.decidable(tick, now=tick + 0.5 * TILTED.decision_timeout)
    assert resampler.pose_at(tick, now=tick + TILTED.decision_timeout) is None
    assert resampler.last_reason.startswith("stale")
    assert resampler.counters.stale_ticks == 1
    resampler.add_sample(stamps[40], positions[40], quats[40])
    assert resampler.decidable(tick)
    assert np.linalg.norm(resampler.pose_at(tick).p - tip_pose(tick)[0][0]) < 0.01e-3
    far_tick = stamps[40] + TILTED.max_gap + 0.001  # no later sample could close this gap
    assert resampler.decidable(far_tick)
    assert resampler.pose_at(far_tick) is None


def test_non_finite_samples_are_rejected():
    stamps, positions, quats = _stream()
    positions[50] = [np.nan, 0.0, 0.0]
    quats[80] = [0.0, np.inf, 0.0, 1.0]
    quats[140] *= 1.2  # not a unit quaternion
    resampler, answers = _run(stamps, positions, quats)
    assert resampler.counters.rejected_nan == 2
    assert resampler.counters.rejected_invalid == 1
    assert resampler.counters.accepted == len(stamps) - 3
    assert not resampler.add_sample(np.nan, positions[0], quats[0])
    assert resampler.counters.rejected_nan == 3
    position_error, _ = errors(answers)
    assert len(position_error) == len(TICKS)
    assert position_error.max() < 0.03e-3


def test_a_glitch_is_rejected_and_does_not_reach_the_ticks():
    stamps, positions, quats = _stream()
    positions[60] += [0.03, 0.0, 0.0]  # a marker swap: 30 mm in one frame
    glitch = Rotation.from_rotvec([0.0, 0.3, 0.0])  # 17 deg in one frame
    quats[90] = (glitch * Rotation.from_quat(quats[90])).as_quat()
    resampler, answers = _run(stamps, positions, quats)
    assert resampler.counters.rejected_jump == 2
    assert "jump" in resampler.last_rejection
    position_error, rotation_error = errors(answers)
    assert len(position_error) == len(TICKS)
    assert position_error.max() < 0.03e-3
    assert np.degrees(rotation_error.max()) < 0.02


def test_a_consistent_jump_is_reacquired_without_interpolating_across_it():
    stamps, positions, quats = _stream(config=ResamplerConfig())
    moved = stamps > 2.0
    positions[moved] += [0.0, 0.05, 0.0]  # the rigid body was bumped by 50 mm
    config = ResamplerConfig(reacquire_samples=4)
    resampler, answers = _run(stamps, positions, quats, config=config)
    assert resampler.counters.reacquired == 1
    assert resampler.counters.rejected_jump == 3
    first_new = stamps[moved][0]  # the new track starts with the first of the 4 consistent samples
    for tick, answer in answers.items():
        if answer.pose is None:  # only ticks between the old and the new track
            assert stamps[~moved][-1] < tick < first_new
            continue
        offset = np.array([0.0, 0.05, 0.0]) if tick >= first_new else 0.0
        assert np.linalg.norm(answer.pose.p - tip_pose(tick)[0][0] - offset) < 0.01e-3
    assert sum(a.pose is None for a in answers.values()) >= 1


def test_out_of_order_and_duplicate_samples_are_dropped_and_counted():
    stamps, positions, quats = _stream()
    resampler = Resampler(TILTED)
    assert resampler.add_sample(stamps[0], positions[0], quats[0])
    assert resampler.add_sample(stamps[2], positions[2], quats[2])
    assert not resampler.add_sample(stamps[1], positions[1], quats[1])
    assert not resampler.add_sample(stamps[2], positions[2], quats[2])
    assert resampler.counters.out_of_order == 2
    assert resampler.counters.accepted == 2
    tick = stamps[1]
    assert np.linalg.norm(resampler.pose_at(tick).p - tip_pose(tick)[0][0]) < 0.01e-3


def test_ticks_must_be_queued_in_order():
    resampler = Resampler()
    resampler.add_tick(1.0)
    with pytest.raises(ValueError, match="not newer"):
        resampler.add_tick(1.0)


def _matrix(translation, quat):
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_quat(quat).as_matrix()
    matrix[:3, 3] = translation
    return matrix


_quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(lambda q: np.array(q) / np.linalg.norm(q))
_translations = st.lists(st.floats(-2, 2), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(_translations, _quaternions, _translations, _quaternions, _translations, _quaternions,
       st.floats(0.0, 1.0))
# A body at a half turn (w = 0): its rotation vector takes scipy's sign.
@example([0.0] * 3, np.array([0.0, 0.0, 0.0, 1.0]), [0.0] * 3, np.array([0.0, 0.0, 0.0, 1.0]), [0.0] * 3,
         np.array([0.0, 0.0, -1.0, 0.0]), 0.0)
def test_static_transforms_are_applied_as_homogeneous_matrices(
        mocap_t, mocap_q, tip_t, tip_q, body_p, body_q, fraction):
    config = ResamplerConfig(mocap_to_base_translation=mocap_t, mocap_to_base_rotation=mocap_q,
                             body_to_tip_translation=tip_t, body_to_tip_rotation=tip_q)
    resampler = Resampler(replace(config, max_speed=1e6, max_angular_speed=1e6))  # large steps here
    step = Rotation.from_rotvec([0.0, 0.0, 0.2])
    later_q = (Rotation.from_quat(body_q) * step).as_quat()
    later_p = np.array(body_p) + [0.004, 0.0, 0.0]
    resampler.add_sample(1.0, body_p, body_q)
    resampler.add_sample(1.0 + PERIOD, later_p, later_q)
    pose = resampler.pose_at(1.0 + fraction * PERIOD)
    # Expected: interpolate the body in the mocap frame, then map T_base_tip = T_mb T_world_body T_bt.
    body = Rotation.from_quat(body_q) * Rotation.from_rotvec(fraction * step.as_rotvec())
    body_position = (1 - fraction) * np.array(body_p) + fraction * later_p
    expected = _matrix(mocap_t, mocap_q) @ _matrix(body_position, body.as_quat()) @ _matrix(tip_t, tip_q)
    # Linear interpolation of the tip point differs from the rotating lever arm by at most
    # |arm| * (1 - cos(0.1)) for this 0.2 rad step.
    lever = np.linalg.norm(tip_t) * (1 - math.cos(0.1)) + 1e-9
    assert np.linalg.norm(pose.p - expected[:3, 3]) <= lever
    rotation_error = (Rotation.from_matrix(expected[:3, :3]).inv() * Rotation.from_rotvec(pose.rotvec)).magnitude()
    assert rotation_error < 1e-9
    assert np.allclose(Rotation.from_quat(pose.quat).as_rotvec(), pose.rotvec)


def test_trajectory_helper_inverts_the_transform():
    # Guards the helper the accuracy tests rely on: to_mocap then the resampler gives the truth back.
    positions, rotations = tip_pose([0.3])
    body_p, body_q = to_mocap(TILTED, positions, rotations)
    resampler = Resampler(TILTED)
    resampler.add_sample(0.3, body_p[0], body_q[0])
    pose = resampler.pose_at(0.3)
    assert pose.span == 0.0
    assert np.allclose(pose.p, positions[0], atol=1e-12)
    assert (rotations[0].inv() * Rotation.from_rotvec(pose.rotvec)).magnitude() < 1e-9


@pytest.mark.parametrize("changes, message", [
    ({"mocap_to_base_rotation": (0.0, 0.0, 0.5, 0.5)}, "unit quaternion"),
    ({"mocap_to_base_translation": (0.0, 0.0)}, "3 finite numbers"),
    ({"max_gap": -0.01}, "max_gap"),
    ({"decision_timeout": float("nan")}, "decision_timeout"),
    ({"reacquire_samples": 0}, "reacquire_samples"),
])
def test_bad_configuration_is_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        ResamplerConfig(**changes)


def test_shipped_parameter_file_loads_and_names_only_known_parameters():
    parameters = load_parameters()
    node_only = {"input_adapter", "rigid_body_name", "diagnostics_period"}
    assert set(parameters) == set(PARAMETER_FIELDS) | node_only
    config = ResamplerConfig.load()
    assert config.parameters() == ResamplerConfig().parameters()
    get_adapter(parameters["input_adapter"], parameters["rigid_body_name"])


def test_pose_stamped_adapter_reads_a_real_message():
    from geometry_msgs.msg import PoseStamped

    message = PoseStamped()
    message.header.stamp.sec, message.header.stamp.nanosec = 1700000000, 250_000_000
    message.pose.position.x, message.pose.position.y, message.pose.position.z = 0.1, 0.2, 0.3
    message.pose.orientation.z, message.pose.orientation.w = math.sin(0.25), math.cos(0.25)
    [(stamp, p, quat)] = get_adapter("pose_stamped").samples(message)
    assert stamp == pytest.approx(1700000000.25, abs=1e-6)
    assert np.allclose(p, [0.1, 0.2, 0.3])
    assert np.allclose(quat, [0.0, 0.0, math.sin(0.25), math.cos(0.25)])


def test_rigid_bodies_adapter_needs_and_selects_a_body_name():
    from types import SimpleNamespace

    from geometry_msgs.msg import Pose

    with pytest.raises(ValueError, match="rigid_body_name"):
        get_adapter("rigid_bodies")
    with pytest.raises(ValueError, match="unknown input_adapter"):
        get_adapter("vicon")
    tip, other = Pose(), Pose()
    tip.position.x, other.position.x = 0.5, -0.5
    # mocap4r2_msgs is not installed here; the message is built with its field layout.
    message = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=3, nanosec=0)),
                              rigidbodies=[SimpleNamespace(rigid_body_name="base", pose=other),
                                           SimpleNamespace(rigid_body_name="tip", pose=tip)])
    [(stamp, p, quat)] = get_adapter("rigid_bodies", "tip").samples(message, "tip")
    assert stamp == 3.0 and p[0] == 0.5 and quat[3] == 1.0
    assert get_adapter("rigid_bodies", "gone").samples(message, "gone") == []


def test_tick_poses_are_the_scipy_slerp_of_the_mapped_samples():
    """The per-sample and per-tick rotation arithmetic equals scipy's Rotation within 1e-12."""
    stamps, positions, quats = _stream(position_noise=0.2e-3, rotation_noise=0.003, seed=4)
    quats[::3] *= -1  # the same rotations with the other sign
    resampler = Resampler(TILTED)
    mocap_to_base, body_to_tip = (Rotation.from_quat(q) for q in (TILTED.mocap_to_base_rotation,
                                                                   TILTED.body_to_tip_rotation))
    mapped = []
    for stamp, p, q in zip(stamps, positions, quats):
        assert resampler.add_sample(stamp, p, q)
        body = mocap_to_base * Rotation.from_quat(q)
        mapped.append((mocap_to_base.apply(p) + TILTED.mocap_to_base_translation
                       + body.apply(TILTED.body_to_tip_translation), body * body_to_tip))
    for i in range(len(stamps) - 60, len(stamps) - 1):
        tick = 0.3 * stamps[i] + 0.7 * stamps[i + 1]
        pose = resampler.pose_at(tick)
        weight = (tick - stamps[i]) / (stamps[i + 1] - stamps[i])
        (p0, r0), (p1, r1) = mapped[i], mapped[i + 1]
        rotation = r0 * Rotation.from_rotvec(weight * (r0.inv() * r1).as_rotvec())
        np.testing.assert_allclose(pose.p, (1 - weight) * p0 + weight * p1, atol=1e-12)
        np.testing.assert_allclose(pose.quat, rotation.as_quat(), atol=1e-12)
        np.testing.assert_allclose(pose.rotvec, rotation.as_rotvec(), atol=1e-12)
