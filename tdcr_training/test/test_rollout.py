"""In-process episode runner: the graph's timing, stale ticks, sink records, excitation, metrics."""

import numpy as np
import pytest

from tdcr_controller.excitation import Excitation
from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import DT, N_MOTORS, SECTIONS, TIP_POSE, TIP_POSITION, U_MAX
from tdcr_core.timing import COMMAND_DELAY_TICKS, applied_from
from tdcr_core.trajectories import Trajectory, make_trajectory
from tdcr_training.rollout import NOISE_FREE_MOCAP, RolloutResult, make_plant, oscillation, run_episode

STRAIGHT = np.array([0.0, 0.0, 0.768, 0.0, 0.0, 0.0])


class Scripted:
    """A controller core that replays fixed commands and remembers what it was given."""

    name = "scripted"

    def __init__(self, commands):
        self.commands = commands
        self.seen = []

    def reset(self):
        self.seen = []

    def step(self, o, window):
        self.seen.append((o.copy(), window.copy()))
        return apply_constraint(self.commands(len(self.seen) - 1))


def _hold_trajectory():
    return Trajectory([0.0], STRAIGHT[None], name="hold")


def test_a_command_acts_one_tick_after_the_tick_it_answers():
    pulse = np.array([1.0, -0.5, -0.5, 0, 0, 0, 0, 0, 0]) * U_MAX
    controller = Scripted(lambda k: pulse if k == 5 else np.zeros(N_MOTORS))
    result = run_episode(controller, _hold_trajectory(), duration=0.3)
    assert result.pose_valid[1:10].all()  # tick 0 has no mocap frame before it: stale
    tick = int(np.nonzero(result.pose_valid)[0][5])  # the tick the pulse answers
    np.testing.assert_array_equal(result.cmd[tick], pulse)
    start = applied_from(tick)
    assert start == tick + COMMAND_DELAY_TICKS == tick + 1
    # The motors run the pulse over [t_{k+1}, t_{k+2}] only: the next answer (zero) replaces it.
    np.testing.assert_array_equal(result.applied[start], pulse)
    assert not result.applied[:start].any() and not result.applied[start + 1:].any()
    moved = np.abs(result.obs[:, 0]) > 1.5e-5  # l_0 beyond the encoder noise (2 um std)
    # motor_state of tick k is the robot at t_k: o_{k+2} is the first observation the pulse moves.
    assert not moved[:start + 1].any() and moved[start + 1:].all()
    assert result.info["late_answers"] == 0


def test_applied_commands_follow_the_one_tick_rule_and_late_answers_wait_a_tick():
    controller = Scripted(lambda k: apply_constraint(np.sin(0.3 * k + np.arange(N_MOTORS)) * U_MAX))
    result = run_episode(controller, make_trajectory("line", speed=2.5), duration=20.0, seed=0)
    # A late answer: the frame right after a tick dropped out and the next one arrived after t_{k+1}.
    late = result.info["late_answers"]
    assert 1 <= late <= 5
    not_applied = [k for k in range(len(result) - 1) if not np.array_equal(result.applied[k + 1], result.cmd[k])]
    # Every other answer runs from the next tick on; a late one is replaced by the next answer.
    assert len(not_applied) == late
    for k in not_applied:
        np.testing.assert_array_equal(result.applied[k + 1], result.cmd[k - 1])
        np.testing.assert_array_equal(result.applied[k + 2], result.cmd[k + 1])


def test_rows_and_sink_records_agree():
    records = []
    controller = Scripted(lambda k: np.zeros(N_MOTORS))
    trajectory = make_trajectory("line", speed=2.5)
    result = run_episode(controller, trajectory, duration=1.0, sink=records.append, store_windows=True)
    assert len(result) == len(records) == 51
    for k, record in enumerate(records):
        assert record.index == k and record.stamp == pytest.approx(k * DT)
        np.testing.assert_array_equal(record.reference, trajectory.window(k * DT))
        np.testing.assert_array_equal(result.windows[k], record.reference)
        np.testing.assert_array_equal(result.cmd[k], record.command)
        np.testing.assert_array_equal(result.obs[k, :9], record.position)
        if record.tip_pose is None:
            assert not result.pose_valid[k] and np.isnan(result.obs[k, 18:]).all()
        else:
            np.testing.assert_array_equal(result.obs[k, 18:], record.tip_pose)
            # The measured pose is the true one plus mocap noise (0.2 mm, 0.2 deg per axis).
            assert np.linalg.norm(record.tip_pose[:3] - record.true_tip_pose[:3]) < 2e-3
    # The controller saw exactly the rows with a measured pose, in order.
    assert len(controller.seen) == result.pose_valid.sum()
    assert sum(len(r.mocap_samples) for r in records) > 100  # about 120 Hz


def test_stale_ticks_get_zero_commands():
    # Make the mocap lose most frames: many ticks have no pose and must not move the robot.
    from tdcr_training.rollout import make_plant

    plant = make_plant()
    plant.config = plant.config.replace({"mocap": {"dropout_probability": 0.7}})
    controller = Scripted(lambda k: np.array([1.0, -1.0, 0, 0, 0, 0, 0, 0, 0]) * U_MAX)
    result = run_episode(controller, _hold_trajectory(), duration=2.0, plant=plant)
    stale = ~result.pose_valid
    assert stale.sum() > 5
    np.testing.assert_array_equal(result.cmd[stale], 0.0)
    assert np.all(np.abs(result.cmd[~stale, 0] - U_MAX) < 1e-12)


def test_excitation_perturbs_what_is_recorded():
    excitation = Excitation("control", "5Hz", amplitude=0.3 * U_MAX, seed=3)
    controller = Scripted(lambda k: np.zeros(N_MOTORS))
    result = run_episode(controller, _hold_trajectory(), duration=1.0, excitation=excitation)
    valid = result.pose_valid
    expected = apply_constraint(excitation.offset(result.time[valid]))
    np.testing.assert_allclose(result.cmd[valid], expected)
    for section in SECTIONS:
        np.testing.assert_allclose(result.cmd[:, list(section)].sum(1), 0.0, atol=1e-15)

    reference_noise = Excitation("reference", "1Hz", position_amplitude=0.004, seed=4)
    controller = Scripted(lambda k: np.zeros(N_MOTORS))
    result = run_episode(controller, _hold_trajectory(), duration=1.0, excitation=reference_noise)
    np.testing.assert_allclose(result.ref[:, :3], STRAIGHT[:3] + reference_noise.offset(result.time + DT)[:, :3])


def _synthetic(error, tracking_start=0.0):
    n = len(error)
    ref = np.zeros((n, 6))
    true = np.zeros((n, 6))
    true[1:, :3] = error[:-1]
    return RolloutResult(np.arange(n) * DT, np.zeros((n, 24)), np.zeros((n, 9)), ref, true,
                         np.ones(n, bool), None, tracking_start, {})


def test_oscillation_measure_finds_amplitude_and_frequency():
    t = np.arange(1500) * DT
    amplitude, frequency = 2e-3, 1.5
    error = np.stack([amplitude * np.sin(2 * np.pi * frequency * t), np.zeros_like(t),
                      1e-3 + 5e-4 * t], -1)  # offset and slow drift do not count
    rms, peak = oscillation(_synthetic(error))
    assert rms == pytest.approx(amplitude / np.sqrt(2), rel=0.05)
    assert peak == pytest.approx(frequency, abs=0.05)
    slow = np.stack([amplitude * np.sin(2 * np.pi * 0.2 * t), 0 * t, 0 * t], -1)
    assert oscillation(_synthetic(slow))[0] < 0.05 * amplitude


def test_tracking_errors_compare_the_next_tick_with_the_target():
    error = np.zeros((100, 3))
    error[:, 0] = 1e-3
    result = _synthetic(error, tracking_start=0.5)
    t, e_p, e_r = result.tracking_errors()
    assert t[0] == pytest.approx(0.5) and len(t) == 100 - 25 - 1
    np.testing.assert_allclose(e_p, 1e-3)
    np.testing.assert_allclose(e_r, 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="no rows"):
        result.tracking_errors(start=10.0)


def test_the_operators_stop_ends_an_episode_that_lost_the_robot():
    bend = np.array([1.0, -0.5, -0.5, 0, 0, 0, 0, 0, 0]) * U_MAX  # bends away from the held target
    records = []
    result = run_episode(Scripted(lambda k: bend), _hold_trajectory(), duration=6.0, sink=records.append,
                         stop_error=0.03)
    assert "mm from its target" in result.info["stopped"]
    assert 10 < len(result) == len(records) < 301  # the ticks up to the one that stopped it, recorded
    last = len(result) - 1
    assert f"tick {last} " in result.info["stopped"] and result.pose_valid[last]
    error = np.linalg.norm(result.obs[1:, 18:21] - result.ref[:-1, :3], axis=1)
    assert error[-1] > 0.03 and np.nanmax(error[:-1]) <= 0.03
    full = run_episode(Scripted(lambda k: bend), _hold_trajectory(), duration=6.0)
    assert len(full) == 301 and full.info["stopped"] is None


def test_the_noise_free_measurement_leaves_the_episode_unchanged_and_lacks_only_the_noise():
    def sine(k):
        return apply_constraint(np.sin(0.2 * k + np.arange(N_MOTORS)) * 0.5 * U_MAX)

    plain = run_episode(Scripted(sine), _hold_trajectory(), duration=3.0, seed=4)
    both = run_episode(Scripted(sine), _hold_trajectory(), duration=3.0, seed=4, noise_free=True)
    np.testing.assert_array_equal(both.obs, plain.obs)
    np.testing.assert_array_equal(both.true_pose, plain.true_pose)
    assert plain.noise_free_pose is None
    clean = np.isfinite(both.noise_free_pose).all(axis=1)
    assert clean[both.pose_valid].all()
    # What is left between the two measurements is the noise: 0.2 mm per axis, thinned by the
    # bridge's interpolation between frames.
    noise = both.obs[clean, TIP_POSITION] - both.noise_free_pose[clean, :3]
    assert 0.1e-3 < noise.std() < 0.2e-3 and abs(noise.mean()) < 0.05e-3

    quiet = make_plant(seed=4).config.replace(NOISE_FREE_MOCAP)
    silent = run_episode(Scripted(sine), _hold_trajectory(), duration=3.0, seed=4, plant_config=quiet,
                         noise_free=True)
    np.testing.assert_array_equal(silent.noise_free_pose[silent.pose_valid], silent.obs[silent.pose_valid, TIP_POSE])
