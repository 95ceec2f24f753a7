"""The dynamics models: shapes, residual/absolute outputs, feedback paths, window, loss."""

import numpy as np
import pytest
import torch

from tdcr_core.observation import TIP_POSITION, TIP_ROTVEC
from tdcr_training.models import (
    INPUT_DIM,
    LOSS_WEIGHTS,
    LOSS_WEIGHTS_MM,
    VARIANTS,
    DynamicsModel,
    Normalizer,
    build_model,
    matched_hidden,
    parameter_polynomial,
    pose_errors,
    prediction_loss,
)

N_I, N_R, B = 4, 6, 3


def window(seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, N_I + N_R + 1, 24, generator=g), torch.randn(B, N_I + N_R + 1, 9, generator=g)


def model(variant, dropout=0.0, hidden=16, layers=2):
    torch.manual_seed(0)
    return DynamicsModel(variant, hidden, layers, dropout, N_I)


def record_steps(m):
    """Wrap m.step to keep every (input o, output o_next) pair, with gradients retained."""
    calls = []
    step = m.step

    def recording(o, u, h):
        o_next, h_next = step(o, u, h)
        if o_next.requires_grad:
            o_next.retain_grad()
        calls.append((o, o_next))
        return o_next, h_next

    m.step = recording
    return calls


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_shapes(variant):
    m = model(variant)
    obs, cmd = window()
    assert m(obs, cmd).shape == (B, N_R, 24)
    expected = {"lstm": (4, 16), "mlp": (N_I, INPUT_DIM)}.get(VARIANTS[variant]["cell"], (2, 16))
    assert m.hidden_shape == expected
    h = m.initial_state(B)
    assert h.shape == (B, *expected) and not h.any()
    o_next, h_next = m.step(obs[:, 0], cmd[:, 0], h)
    assert o_next.shape == (B, 24) and h_next.shape == h.shape


def test_paper_preset_size():
    m = build_model({"variant": "MultiResGRU", "hidden": 1024, "layers": 3, "dropout": 0.3}, 50)
    assert 16.5e6 < m.describe()["parameters"] < 17.5e6  # "about 17 M" in the reference code


@pytest.mark.parametrize("variant", ["MultiResLSTM", "MultiResRNN", "ResMLP"])
def test_ablation_cells_are_matched_to_the_gru_in_parameters(variant):
    gru = DynamicsModel("MultiResGRU", 48, 2, 0.0, 10).describe()["parameters"]
    width = matched_hidden(variant, 48, 2, 10)
    matched = DynamicsModel(variant, width, 2, 0.0, 10).describe()["parameters"]
    assert abs(matched - gru) / gru < 0.02
    assert (width < 48) if variant == "MultiResLSTM" else (width > 48) if variant == "MultiResRNN" else True
    # the count polynomial is exact at widths it was not fitted on
    assert np.polyval(parameter_polynomial(variant, 2, 10), 37) == DynamicsModel(variant, 37, 2, 0.0, 10).describe()[
        "parameters"]
    assert matched_hidden("MultiResGRU", 48, 2, 10) == 48


def test_residual_adds_delta_and_absolute_predicts_observation():
    norm = Normalizer()
    norm.delta_mean.fill_(0.5)
    norm.obs_mean.fill_(-2.0)
    obs, cmd = window()
    for variant, expected in (("MultiResGRU", obs[:, 0] + 0.5), ("MultiGRU", torch.full((B, 24), -2.0))):
        m = DynamicsModel(variant, 16, 1, 0.0, N_I, norm)
        last = m.head.net[-1]
        torch.nn.init.zeros_(last.weight)
        torch.nn.init.zeros_(last.bias)  # normalised output 0: delta_mean (residual) or obs_mean (absolute)
        o_next, _ = m.step(obs[:, 0], cmd[:, 0], m.initial_state(B))
        torch.testing.assert_close(o_next, expected)


def test_fed_back_prediction_carries_gradient_only_for_multi_channel():
    obs, cmd = window()
    grads = {}
    for variant in ("MultiResGRU", "ResGRU"):
        m = model(variant)
        calls = record_steps(m)
        m(obs, cmd)[:, -1].sum().backward()
        # the model's own step-0 prediction gets a gradient only through the observation channel
        grads[variant] = calls[0][1].grad
        inputs = [o for o, _ in calls[-N_R + 1 :]]
        assert all(o.requires_grad for o in inputs) == (variant == "MultiResGRU")
    assert grads["MultiResGRU"] is not None and grads["MultiResGRU"].abs().sum() > 0
    assert grads["ResGRU"].abs().sum() == 0  # only the (unweighted) stacking reaches it


def test_hidden_path_carries_gradient_and_warm_up_does_not():
    for variant in ("MultiResGRU", "ResGRU", "ResGRU_TF"):
        obs, cmd = window()
        obs.requires_grad_(True)
        m = model(variant)
        m(obs, cmd)[:, -1, TIP_POSITION].sum().backward()
        assert obs.grad[:, :N_I].abs().sum() == 0  # warm-up runs without a graph
        assert obs.grad[:, N_I].abs().sum() > 0  # the step-0 input reaches the last step via h


@pytest.mark.parametrize("variant", ["ResGRU_TF", "GRU", "MultiResGRU", "ResGRU", "MultiGRU"])
def test_teacher_forcing_feeds_true_observations(variant):
    obs, cmd = window()
    m = model(variant)
    calls = record_steps(m)
    m(obs, cmd)
    rollout = calls[-N_R:]
    torch.testing.assert_close(rollout[0][0], obs[:, N_I])  # step 0 always starts from the truth
    for j in range(1, N_R):
        fed = rollout[j][0]
        if VARIANTS[variant]["feedback"] == "teacher":
            torch.testing.assert_close(fed, obs[:, N_I + j])
        else:
            torch.testing.assert_close(fed, rollout[j - 1][1])
            assert not torch.allclose(fed, obs[:, N_I + j])


def test_resmlp_window_holds_the_last_inputs():
    m = model("ResMLP").eval()
    obs, cmd = window()
    h = m.warm_up(obs[:, :N_I], cmd[:, :N_I])
    torch.testing.assert_close(h, m.normalizer.inputs(obs[:, :N_I], cmd[:, :N_I]))
    o_next, h_next = m.step(obs[:, N_I], cmd[:, N_I], h)
    torch.testing.assert_close(h_next[:, :-1], h[:, 1:])
    torch.testing.assert_close(h_next[:, -1], m.normalizer.inputs(obs[:, N_I], cmd[:, N_I]))
    # inputs older than the window have no influence on the prediction
    older = torch.randn(B, N_I, INPUT_DIM)
    h_other = m.warm_up(obs[:, 1:N_I], cmd[:, 1:N_I], older)
    torch.testing.assert_close(m.step(obs[:, N_I], cmd[:, N_I], h_other)[0],
                               m.step(obs[:, N_I], cmd[:, N_I], m.warm_up(obs[:, 1:N_I], cmd[:, 1:N_I], h))[0])


def test_dropout_active_in_training_only():
    m = model("MultiResGRU", dropout=0.5)
    obs, cmd = window()
    torch.manual_seed(1)
    a = m(obs, cmd)
    torch.manual_seed(2)
    assert not torch.allclose(a, m(obs, cmd))
    m.eval()
    torch.testing.assert_close(m(obs, cmd), m(obs, cmd))


def test_loss_weights_are_the_reference_weights_in_si():
    target = torch.zeros(2, 5, 24)
    for group, cols, error_si, error_ref in (("p", TIP_POSITION, 1e-3, 1.0), ("phi", TIP_ROTVEC, 0.1, 0.1),
                                              ("l", slice(0, 9), 2e-3, 2.0), ("v", slice(9, 18), 5e-4, 0.5)):
        prediction = target.clone()
        prediction[..., cols] = error_si
        loss, terms = prediction_loss(prediction.double(), target.double())
        # the same error in the reference code's units (mm, mm/s, rad) with its weights
        assert loss.item() == pytest.approx(LOSS_WEIGHTS_MM[group] * error_ref**2, rel=1e-6)
        assert terms[group].item() == pytest.approx(loss.item())
    with pytest.raises(ValueError, match="loss weights"):
        prediction_loss(target, target, {"p": 1.0})
    assert LOSS_WEIGHTS["p"] == pytest.approx(LOSS_WEIGHTS_MM["p"] * 1e6)


def test_normalizer_standardises_the_training_split(linear_splits):
    episodes = linear_splits["train"]
    norm = Normalizer.from_episodes(episodes)
    obs = torch.from_numpy(np.concatenate([e.obs for e in episodes])).float()
    cmd = torch.from_numpy(np.concatenate([e.cmd for e in episodes])).float()
    x = norm.inputs(obs, cmd)
    moving = obs.std(0) > 1e-5  # constant channels (the linear system's fixed z offset) keep the floor
    assert x.mean(0).abs().max() < 1e-3
    assert (x.std(0)[:24][moving] - 1).abs().max() < 1e-2
    delta = torch.from_numpy(np.concatenate([np.diff(e.obs, axis=0) for e in episodes])).float()
    torch.testing.assert_close(norm.delta((delta - norm.delta_mean) / norm.delta_std), delta)
    with pytest.raises(ValueError, match="empty"):
        Normalizer.from_episodes([])


def test_pose_errors_in_metres_and_radians():
    a = torch.zeros(2, 24)
    b = a.clone()
    b[:, 18] = 0.003
    b[1, 21] = np.pi / 2
    position, rotation = pose_errors(a, b)
    np.testing.assert_allclose(position, [0.003, 0.003])
    np.testing.assert_allclose(rotation, [0.0, np.pi / 2], atol=1e-7)


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="unknown dynamics variant"):
        DynamicsModel("Transformer", 8, 1, 0.0, 3)
    with pytest.raises(ValueError, match="dropout"):
        DynamicsModel("GRU", 8, 1, 1.5, 3)
    with pytest.raises(ValueError, match="unknown model config keys"):
        build_model({"variant": "GRU", "hidden": 8, "layers": 1, "dropout": 0.0, "width": 3}, 3)
    with pytest.raises(ValueError, match="N_i"):
        model("GRU")(torch.zeros(1, N_I + 1, 24), torch.zeros(1, N_I + 1, 9))
