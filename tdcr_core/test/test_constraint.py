"""Property tests of the zero-net-extension constraint (numpy and torch, both modes)."""

from fractions import Fraction

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import N_MOTORS, SECTIONS, U_MAX

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
commands = arrays(np.float64, st.tuples(st.integers(1, 4), st.just(N_MOTORS)), elements=finite)
limits = st.floats(min_value=1e-4, max_value=1.0)


def _section_sums(u):
    return np.stack([u[..., list(s)].sum(-1) for s in SECTIONS], -1)


def _exact_centred(a):
    """a minus its section means, in exact rational arithmetic, rounded once."""
    rows = []
    for row in a.reshape(-1, 3, 3):
        values = [[Fraction(float(x)) for x in section] for section in row]
        rows.append([float(x - sum(section) / 3) for section in values for x in section])
    return np.array(rows).reshape(a.shape)


def _tolerance(a):
    return 1e-12 * max(1.0, float(np.max(np.abs(a))))


@settings(max_examples=80, deadline=None)
@given(commands, limits)
def test_rescale_keeps_both_invariants_numpy(a, u_max):
    u = apply_constraint(a, u_max)
    assert u.shape == a.shape
    assert np.all(np.abs(_section_sums(u)) <= _tolerance(a) + 1e-15)
    assert np.all(np.abs(u) <= u_max * (1 + 1e-12))


@settings(max_examples=80, deadline=None)
@given(commands, limits)
def test_rescale_keeps_direction_and_leaves_small_commands_alone(a, u_max):
    u = apply_constraint(a, u_max)
    centred = _exact_centred(a)
    scale = np.max(np.abs(centred), axis=-1, keepdims=True)
    expected = np.where(scale > u_max, centred * u_max / np.maximum(scale, 1e-300), centred)
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12 * u_max)


@settings(max_examples=80, deadline=None)
@given(commands, limits)
def test_clip_mode_bounds_each_motor_and_matches_the_paper(a, u_max):
    u = apply_constraint(a, u_max, mode="clip")
    centred = a - np.repeat(a.reshape(-1, 3, 3).mean(-1), 3, axis=-1).reshape(a.shape)
    np.testing.assert_allclose(u, np.clip(centred, -u_max, u_max), rtol=0, atol=0)
    assert np.all(np.abs(u) <= u_max)


any_finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=80, deadline=None)
@given(arrays(np.float64, (N_MOTORS,), elements=any_finite), st.sampled_from(["rescale", "clip"]))
def test_the_whole_float_range_gives_finite_bounded_commands(a, mode):
    u = apply_constraint(a, U_MAX, mode)
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= U_MAX * (1 + 1e-12))
    if mode == "rescale":
        assert np.all(np.abs(_section_sums(u)) <= 1e-12 * U_MAX)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, N_MOTORS, elements=st.one_of(finite, any_finite)), limits)
def test_one_command_gives_the_bits_of_a_batch(a, u_max):
    # A single (9,) command takes a plain-float path; it must equal the array path to the bit.
    np.testing.assert_array_equal(apply_constraint(a, u_max), apply_constraint(a[None], u_max)[0])


def test_huge_commands_keep_the_direction_of_their_scaled_copy():
    a = np.array([3.0, -1.0, -2.0, 1.0, 1.0, -2.0, 0.5, 0.0, 0.0])
    for factor in (1e200, 1e307):
        np.testing.assert_allclose(apply_constraint(a * factor), apply_constraint(a), rtol=1e-12, atol=1e-18)
        np.testing.assert_array_equal(apply_constraint(a * factor, mode="clip"),
                                      np.clip(np.sign(apply_constraint(a)) * np.inf, -U_MAX, U_MAX))


def test_clip_mode_breaks_the_zero_sum_when_it_saturates():
    a = np.array([3.0, -1.0, -2.0, 0, 0, 0, 0, 0, 0]) * U_MAX
    assert abs(apply_constraint(a, mode="clip")[:3].sum()) > 0.1 * U_MAX
    assert abs(apply_constraint(a)[:3].sum()) < 1e-15


@settings(max_examples=50, deadline=None)
@given(commands, limits, st.sampled_from(["rescale", "clip"]))
def test_torch_matches_numpy_and_keeps_invariants(a, u_max, mode):
    expected = apply_constraint(a, u_max, mode)
    tensor = torch.tensor(a, dtype=torch.float64)
    u = apply_constraint(tensor, u_max, mode)
    assert isinstance(u, torch.Tensor)
    # Centring inputs of magnitude |a| leaves rounding of about eps * |a| in either implementation.
    np.testing.assert_allclose(u.numpy(), expected, rtol=1e-12, atol=1e-12 * u_max + _tolerance(a))
    if mode == "rescale":
        assert np.all(np.abs(_section_sums(u.numpy())) <= _tolerance(a) + 1e-15)
    assert torch.all(u.abs() <= u_max * (1 + 1e-12))


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, (N_MOTORS,), elements=st.floats(-0.05, 0.05)), st.sampled_from(["rescale", "clip"]))
def test_torch_gradients_match_finite_differences(a, mode):
    x = torch.tensor(a, dtype=torch.float64, requires_grad=True)
    weights = torch.linspace(-1.0, 1.0, N_MOTORS, dtype=torch.float64)
    (apply_constraint(x, U_MAX, mode) * weights).sum().backward()
    assert torch.all(torch.isfinite(x.grad))
    h = 1e-9
    for i in range(N_MOTORS):
        step = np.zeros(N_MOTORS)
        step[i] = h
        plus = (apply_constraint(a + step, U_MAX, mode) * weights.numpy()).sum()
        minus = (apply_constraint(a - step, U_MAX, mode) * weights.numpy()).sum()
        numeric = (plus - minus) / (2 * h)
        # Where the rescale factor or a clip switches, or two motors tie for the largest speed,
        # the one-sided slopes differ: no derivative to compare there.
        magnitudes = np.sort(np.abs(apply_constraint(a, 1e9, mode)))
        kink = np.min(np.abs(magnitudes - U_MAX)) < 10 * h or magnitudes[-1] - magnitudes[-2] < 10 * h
        if not kink:
            assert x.grad[i].item() == pytest.approx(numeric, rel=1e-5, abs=1e-6)


def test_zero_command_is_zero_with_finite_gradient():
    x = torch.zeros(N_MOTORS, dtype=torch.float64, requires_grad=True)
    u = apply_constraint(x)
    u.sum().backward()
    assert torch.all(u == 0) and torch.all(torch.isfinite(x.grad))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_numpy_command_is_an_error(bad):
    a = np.zeros(N_MOTORS)
    a[4] = bad
    with pytest.raises(ValueError, match="NaN or infinite"):
        apply_constraint(a)


@pytest.mark.parametrize("shape", [(8,), (10,), (2, 3)])
def test_wrong_width_is_an_error(shape):
    with pytest.raises(ValueError, match="9 elements"):
        apply_constraint(np.zeros(shape))
    with pytest.raises(ValueError, match="9 elements"):
        apply_constraint(torch.zeros(shape))


def test_bad_mode_and_limit_are_errors():
    with pytest.raises(ValueError, match="unknown constraint mode"):
        apply_constraint(np.zeros(N_MOTORS), mode="squash")
    with pytest.raises(ValueError, match="u_max"):
        apply_constraint(np.zeros(N_MOTORS), u_max=0.0)
