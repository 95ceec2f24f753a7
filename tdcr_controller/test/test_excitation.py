"""Excitation noise: switching rates, reproducibility, what it perturbs."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr_controller.excitation import Excitation, from_tags
from tdcr_core.observation import DT, U_MAX


def _switch_times(excitation, duration):
    t = np.arange(0.0, duration, DT)
    values = excitation.offset(t)
    return t[1:][np.any(values[1:] != values[:-1], axis=1)]


@pytest.mark.parametrize("frequency, period", [("1Hz", 1.0), ("5Hz", 0.2)])
def test_fixed_rates_switch_on_time(frequency, period):
    switches = _switch_times(Excitation("control", frequency, amplitude=0.3 * U_MAX, seed=1), 10.0)
    np.testing.assert_allclose(np.diff(switches), period, atol=1e-9)


def test_stochastic_holds_have_the_mean_hold():
    excitation = Excitation("control", "stochastic", amplitude=0.3 * U_MAX, mean_hold=0.3, seed=2)
    holds = np.diff(_switch_times(excitation, 600.0))
    assert holds.min() >= DT - 1e-9
    assert holds.mean() == pytest.approx(0.3 + DT / 2, rel=0.15)  # sampled on the 20 ms tick grid


def test_same_seed_same_noise_and_reset_restarts():
    a = Excitation("reference", "5Hz", position_amplitude=0.005, rotation_amplitude=0.03, seed=3)
    b = Excitation("reference", "5Hz", position_amplitude=0.005, rotation_amplitude=0.03, seed=3)
    t = np.arange(0.0, 5.0, DT)
    first = a.offset(t)
    np.testing.assert_array_equal(first, b.offset(t))
    a.reset()
    np.testing.assert_array_equal(a.offset(t), first)
    c = Excitation("reference", "5Hz", position_amplitude=0.005, rotation_amplitude=0.03, seed=4)
    assert not np.allclose(c.offset(t), first)


def test_amplitudes():
    excitation = Excitation("control", "5Hz", amplitude=0.2 * U_MAX, seed=5)
    values = excitation.offset(np.arange(0.0, 400.0, 0.2) + 0.1)
    assert values.shape[1] == 9
    np.testing.assert_allclose(values.std(axis=0), 0.2 * U_MAX, rtol=0.15)


def test_control_noise_only_changes_commands():
    excitation = from_tags({"kind": "control", "frequency": "1Hz", "amplitude": 0.004}, seed=6)
    window = np.tile([0.05, 0.0, 0.76, 0.0, 0.1, 0.0], (50, 1))
    u = np.zeros(9)
    np.testing.assert_array_equal(excitation.reference(1.0, window), window)
    np.testing.assert_allclose(excitation.command(1.5, u), excitation.offset(1.5))


def test_reference_noise_shifts_each_previewed_pose_by_its_own_time():
    excitation = from_tags({"kind": "reference", "frequency": "1Hz", "position_amplitude": 0.005,
                            "rotation_amplitude": 0.03}, seed=7)
    window = np.tile([0.05, 0.0, 0.76, 0.0, 0.1, 0.0], (50, 1))
    t = 0.5
    noisy = excitation.reference(t, window)
    offsets = excitation.offset(t + DT * np.arange(1, 51))
    np.testing.assert_allclose(noisy[:, :3], window[:, :3] + offsets[:, :3])
    expected = Rotation.from_rotvec(offsets[:, 3:]) * Rotation.from_rotvec(window[:, 3:])
    np.testing.assert_allclose(noisy[:, 3:], expected.as_rotvec())
    assert len(np.unique(noisy[:, 0])) == 2  # the window crosses the switch at 1 s
    np.testing.assert_array_equal(excitation.command(t, np.ones(9)), np.ones(9))


def test_bad_tags():
    assert from_tags({"kind": "none"}) is None
    with pytest.raises(ValueError, match="kind"):
        from_tags({"kind": "torque", "frequency": "1Hz"})
    with pytest.raises(ValueError, match="frequency"):
        from_tags({"kind": "control", "frequency": "2Hz"})
    with pytest.raises(ValueError, match="unknown noise tags"):
        from_tags({"kind": "control", "frequency": "1Hz", "gain": 1.0})
    with pytest.raises(ValueError, match="amplitude"):
        from_tags({"kind": "control", "frequency": "1Hz", "amplitude": -1.0})
