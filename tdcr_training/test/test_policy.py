"""The neural policy: it reads h, constrains inside the graph, learns through the frozen dynamics."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import DT, N_F, SECTIONS, TIP_POSE, TIP_POSITION, U_MAX
from tdcr_training import checkpoints
from tdcr_training.export import export_dynamics
from tdcr_training.loss_tradeoff import loss_tradeoff
from tdcr_training.models import DynamicsModel, Normalizer
from tdcr_training.policy import (
    ActuationConfig,
    LossConfig,
    Policy,
    PolicyConfig,
    SensingConfig,
    ShiftConfig,
    discount_weights,
    policy_loss,
    reference_offsets,
    rollout,
    shift_reference,
    sliding_windows,
)
from tdcr_training.train_policy import WindowSource, load_config, train

# A looser command-change tolerance than the presets' lets 8 updates of a tiny policy move the loss.
TINY = ["policy.hidden=16", "train.n_rollout=12", "train.batch_size=8", "train.batches_per_epoch=4",
        "train.epochs=2", "data.val_windows=8", "loss.command_change_tolerance=5.0e-4"]


def quiet(*_):
    pass


def frozen_dynamics(episodes, hidden=16, layers=2):
    torch.manual_seed(0)
    model = DynamicsModel("MultiResGRU", hidden, layers, 0.3, 5, Normalizer.from_episodes(episodes)).eval()
    for parameter in model.parameters():
        parameter.requires_grad_(False)
    return model


def make_policy(model, hidden_input="last", hidden=16):
    torch.manual_seed(1)
    norm = model.normalizer
    return Policy(PolicyConfig(hidden=hidden, hidden_input=hidden_input), model.hidden_shape,
                  norm.obs_mean.numpy(), norm.obs_std.numpy())


def start_batch(episodes, model, batch=4, n_rollout=10, t0=20):
    episode = episodes[0]
    obs = torch.tensor(episode.obs, dtype=torch.float32)
    cmd = torch.tensor(episode.cmd, dtype=torch.float32)
    h = model.warm_up(obs[None, t0 - 5 : t0].repeat(batch, 1, 1), cmd[None, t0 - 5 : t0].repeat(batch, 1, 1))
    o0 = obs[t0].repeat(batch, 1)
    u_prev = cmd[t0 - 1].repeat(batch, 1)
    target = obs[t0, TIP_POSE] + torch.tensor([0.02, -0.01, 0.0, 0.05, 0.0, 0.0])
    refs = target.expand(batch, n_rollout, N_F, 6).clone()
    return h, o0, u_prev, refs


def assert_constrained(u):
    """Both invariants, to float32 precision (training runs in float32)."""
    u = u.detach().double().reshape(-1, 9)
    for section in SECTIONS:
        assert float(u[:, list(section)].sum(-1).abs().max()) <= 1e-6 * U_MAX
    assert float(u.abs().max()) <= U_MAX * (1 + 1e-6)


@pytest.mark.parametrize("hidden_input", ["last", "all"])
def test_the_action_depends_on_the_dynamics_hidden_state(linear_splits, hidden_input):
    model = frozen_dynamics(linear_splits["train"])
    policy = make_policy(model, hidden_input)
    h, o0, u_prev, refs = start_batch(linear_splits["train"], model, batch=1)
    g = policy.initial_state(1)
    a, _ = policy(h, u_prev, o0, refs[:, 0], g)
    changed_last = h.clone()
    changed_last[:, -1] += 0.5
    a_last, _ = policy(changed_last, u_prev, o0, refs[:, 0], g)
    assert (a_last - a).abs().max() > 1e-9, "changing the top layer of h must change the action"
    changed_first = h.clone()
    changed_first[:, 0] += 0.5
    a_first, _ = policy(changed_first, u_prev, o0, refs[:, 0], g)
    if hidden_input == "all":
        assert (a_first - a).abs().max() > 1e-9
    else:
        torch.testing.assert_close(a_first, a, rtol=0, atol=0)


def test_the_policy_is_recurrent_and_residual(linear_splits):
    model = frozen_dynamics(linear_splits["train"])
    policy = make_policy(model)
    h, o0, u_prev, refs = start_batch(linear_splits["train"], model, batch=1)
    g0 = policy.initial_state(1)
    a, g1 = policy(h, u_prev, o0, refs[:, 0], g0)
    assert (g1 - g0).abs().max() > 0
    a_again, _ = policy(h, u_prev, o0, refs[:, 0], g1)
    assert (a_again - a).abs().max() > 1e-9, "the policy's own state must matter"
    assert (a - u_prev).abs().max() <= policy.max_delta * (1 + 1e-6), "delta_a is bounded"


def test_every_action_entering_the_dynamics_is_constrained(linear_splits):
    model = frozen_dynamics(linear_splits["train"])
    policy = make_policy(model)
    with torch.no_grad():  # large raw actions, so the constraint has work to do
        policy.head[-1].weight.mul_(1e3)
        policy.head[-1].bias.fill_(3.0)
    raw, entered = [], []

    def recording_policy(*args):
        a, g = policy(*args)
        raw.append(a.detach())
        return a, g

    recording_policy.u_max = policy.u_max
    recording_policy.initial_state = policy.initial_state

    def recording_dynamics(o, u, h):
        entered.append(u)
        return model.step(o, u, h)

    h, o0, u_prev, refs = start_batch(linear_splits["train"], model, batch=4, n_rollout=15)
    _, u = rollout(recording_policy, recording_dynamics, h, o0, u_prev, refs)
    assert len(entered) == 15
    raw = torch.stack(raw)
    sums = raw.double().reshape(-1, 3, 3).sum(-1)
    assert sums.abs().max() > 1e-4 or raw.abs().max() > U_MAX, "raw actions should violate the constraint"
    for command in entered:
        assert_constrained(command)
    torch.testing.assert_close(torch.stack(entered, 1), u)


def test_the_model_receives_the_commands_delayed_and_scaled_the_policy_its_own(linear_splits):
    model = frozen_dynamics(linear_splits["train"])
    policy = make_policy(model)
    with torch.no_grad():  # large deltas, so that scaled commands meet the limit
        policy.head[-1].bias.fill_(2.0)
    entered = []

    def recording_dynamics(o, u, h):
        entered.append(u)
        return model.step(o, u, h)

    h, o0, u_prev, refs = start_batch(linear_splits["train"], model, batch=4, n_rollout=12)
    gain = torch.tensor([[0.5], [1.0], [1.5], [3.0]])
    with torch.no_grad():
        _, u = rollout(policy, recording_dynamics, h, o0, u_prev, refs, gain=gain, delay=2)
    entered = torch.stack(entered, 1)
    for i in range(2):  # the commands in flight at t0: the one sent before it
        torch.testing.assert_close(entered[:, i], apply_constraint(gain * u_prev, u_max=U_MAX))
    torch.testing.assert_close(entered[:, 2:], apply_constraint(gain[:, None] * u[:, :-2], u_max=U_MAX))
    assert_constrained(entered)
    assert float(entered[3].abs().max()) == pytest.approx(U_MAX, rel=1e-5), "a gain of 3 meets the limit"


def test_actuation_draws_stay_in_their_ranges_and_are_off_by_default():
    generator = torch.Generator().manual_seed(0)
    assert ActuationConfig().draw(8, generator) == (None, 0)
    actuation = ActuationConfig(gain_min=0.8, gain_max=2.0, max_delay=2)
    draws = [actuation.draw(64, generator) for _ in range(60)]
    gains = torch.cat([gain for gain, _ in draws])
    assert gains.shape == (60 * 64, 1) and 0.8 <= float(gains.min()) < 0.85 and 1.95 < float(gains.max()) <= 2.0
    assert {delay for _, delay in draws} == {0, 1, 2}
    with pytest.raises(ValueError, match="gain_min <= gain_max"):
        ActuationConfig(gain_min=2.0, gain_max=1.0)


def test_gradients_reach_the_policy_through_the_frozen_dynamics(linear_splits):
    model = frozen_dynamics(linear_splits["train"])
    policy = make_policy(model)
    h, o0, u_prev, refs = start_batch(linear_splits["train"], model, n_rollout=10)
    o_hat, u = rollout(policy, model.step, h, o0, u_prev, refs)
    # tracking only: the loss depends on the policy solely through the dynamics model
    tracking = LossConfig(command_change_tolerance=1e9)
    loss, _ = policy_loss(o_hat, u, u_prev, refs[:, :, 0], tracking)
    loss.backward()
    for name, parameter in policy.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name
    assert all(parameter.grad is None for parameter in model.parameters()), "the dynamics model must stay frozen"


def test_discount_weights():
    w = discount_weights(250, 0.98)
    assert w.shape == (250,)
    assert float(w.sum()) == pytest.approx(1.0, abs=1e-6)
    torch.testing.assert_close(w[1:] / w[:-1], torch.full((249,), 0.98), rtol=1e-5, atol=0)
    assert float(w[0] / w[-1]) == pytest.approx(0.98 ** -249, rel=1e-4)
    torch.testing.assert_close(discount_weights(4, 1.0), torch.full((4,), 0.25))
    with pytest.raises(ValueError):
        discount_weights(5, 1.5)


def test_the_loss_discounts_later_errors_and_divides_by_the_tolerances():
    n = 20
    o_hat = torch.zeros(1, n, 24)
    targets = torch.zeros(1, n, 6)
    u = torch.zeros(1, n, 9)
    config = LossConfig()
    w = discount_weights(n, config.discount)
    for step in (0, 10):
        errs = o_hat.clone()
        errs[0, step, 18] = 0.0006  # 0.6 mm in x: three position tolerances
        loss, parts = policy_loss(errs, u, torch.zeros(1, 9), targets, config)
        # (e / tol)^2 on the mean over the three components, weighted by lambda^step
        assert float(loss) == pytest.approx(9.0 / 3.0 * float(w[step]), rel=1e-5)
    errs = o_hat.clone()
    errs[0, 0, 21] = 2 * config.rotation_tolerance
    loss, _ = policy_loss(errs, u, torch.zeros(1, 9), targets, config)
    assert float(loss) == pytest.approx(4.0 / 3.0 * float(w[0]), rel=1e-5)
    jerk = u.clone()
    jerk[0, 0, 0] = 2 * config.command_change_tolerance  # a step in motor 0, and back at the next step
    loss, parts = policy_loss(o_hat, jerk, torch.zeros(1, 9), targets, config)
    assert float(loss) == pytest.approx(4.0 / 9.0 * float(w[0] + w[1]), rel=1e-5)
    assert parts["du_mm_s"] > 0
    with pytest.raises(ValueError, match="position_tolerance"):
        LossConfig(position_tolerance=0.0)


def test_the_rate_terms_charge_a_ring_not_a_steady_offset():
    n = 50
    targets, u = torch.zeros(1, n, 6), torch.zeros(1, n, 9)
    steady = torch.zeros(1, n, 24)
    steady[..., 18] = 0.0004
    t = DT * torch.arange(n)
    ring = torch.zeros(1, n, 24)
    ring[0, :, 18] = 0.0004 * torch.sin(2 * np.pi * 2.0 * t)
    plain, rated = LossConfig(), LossConfig(position_rate_tolerance=2 * np.pi * 1.0 * 2e-4)
    assert float(policy_loss(steady, u, torch.zeros(1, 9), targets, rated)[0]) == pytest.approx(
        float(policy_loss(steady, u, torch.zeros(1, 9), targets, plain)[0]), rel=1e-6)
    # A 2 Hz ring against a tolerance set at 1 Hz: its rate costs about (2 / 1)^2 times its error.
    ring_error = float(policy_loss(ring, u, torch.zeros(1, 9), targets, plain)[0])
    ring_rate = float(policy_loss(ring, u, torch.zeros(1, 9), targets, rated)[0]) - ring_error
    assert 3.0 < ring_rate / ring_error < 4.5
    # The second derivative at a tolerance set at 1 Hz: (f / 1 Hz)^4, a ring at 2 Hz 16 times its error.
    accelerated = LossConfig(position_acceleration_tolerance=(2 * np.pi * 1.0) ** 2 * 2e-4)
    assert float(policy_loss(steady, u, torch.zeros(1, 9), targets, accelerated)[0]) == pytest.approx(
        float(policy_loss(steady, u, torch.zeros(1, 9), targets, plain)[0]), rel=1e-6)
    ring_acceleration = float(policy_loss(ring, u, torch.zeros(1, 9), targets, accelerated)[0]) - ring_error
    assert 12.0 < ring_acceleration / ring_error < 18.0
    for name in ("position_rate_tolerance", "position_acceleration_tolerance"):
        with pytest.raises(ValueError, match=name):
            LossConfig(**{name: 0.0})


def test_sensing_noise_reaches_the_policy_not_the_model(linear_splits):
    """The policy sees the prediction plus the noise on the tip pose only; the dynamics model is
    fed, and the loss scores, the prediction itself."""
    model = frozen_dynamics(linear_splits["train"])
    h, o0, u_prev, refs = start_batch(linear_splits["train"], model, batch=4, n_rollout=6)
    seen, fed = [], []

    class RecordingPolicy(torch.nn.Module):
        u_max = U_MAX

        def initial_state(self, batch):
            return torch.zeros(batch, 1)

        def forward(self, h_dyn, a_prev, o, r_window, g):
            seen.append(o.clone())
            return a_prev, g

    def recording_dynamics(o, u, h):
        fed.append(o.clone())
        return model.step(o, u, h)

    std = SensingConfig(tip_position_noise=2e-4, tip_rotation_noise=np.radians(0.2)).std()
    assert SensingConfig().std() is None
    generator = torch.Generator().manual_seed(3)
    o_hat, _ = rollout(RecordingPolicy(), recording_dynamics, h, o0, u_prev, refs, sensing_noise=(std, generator))
    noise = torch.stack(seen) - torch.stack(fed)
    assert float(noise[..., :18].abs().max()) == 0.0, "motor lengths and velocities come as predicted"
    assert 1.5e-4 < float(noise[..., TIP_POSITION].std()) < 2.5e-4
    torch.testing.assert_close(torch.stack(fed)[1:], o_hat.transpose(0, 1)[:-1])


def test_a_steady_offset_costs_more_than_the_pulse_that_removes_it():
    """0.3 mm held over the horizon against every motor stepping by 0.025 u_max and back."""
    n = 250
    config = LossConfig()
    targets = torch.zeros(1, n, 6)
    offset = torch.zeros(1, n, 24)
    offset[..., TIP_POSITION] = 0.0003
    steady, _ = policy_loss(offset, torch.zeros(1, n, 9), torch.zeros(1, 9), targets, config)
    pulse = torch.zeros(1, n, 9)
    pulse[0, 0] = 0.025 * U_MAX
    corrected, _ = policy_loss(torch.zeros(1, n, 24), pulse, torch.zeros(1, 9), targets, config)
    assert float(corrected) < float(steady)
    # the break-even pulse of loss_tradeoff is where the two costs meet
    (_, cost, du_star_mm_s, _), = loss_tradeoff(config, n, offsets_mm=(0.3,))
    pulse[0, 0] = du_star_mm_s * 1e-3
    at_break_even, _ = policy_loss(torch.zeros(1, n, 24), pulse, torch.zeros(1, 9), targets, config)
    assert float(at_break_even) == pytest.approx(float(steady), rel=1e-4) and cost == pytest.approx(float(steady))


def test_the_presets_take_their_tolerances_from_the_simulated_mocap():
    from tdcr_sim.plant import PlantConfig

    mocap = PlantConfig.load()["mocap"]
    for preset in ("cpu", "paper"):
        loss = load_config(preset)["loss"]
        assert loss["position_tolerance"] == pytest.approx(float(mocap["position_noise_std"]))
        # the rotation noise / sqrt(2): the noise floor itself lets rotation pay for position
        noise = np.radians(float(mocap["rotation_noise_std_deg"]))
        assert loss["rotation_tolerance"] == pytest.approx(noise / np.sqrt(2))
        assert loss["rotation_tolerance"] == pytest.approx(LossConfig().rotation_tolerance)
        assert loss["command_change_tolerance"] == pytest.approx(U_MAX / 250)


def test_reference_shift_moves_towards_the_current_pose_by_a_fraction():
    rng = np.random.default_rng(0)
    sequence = np.tile([0.05, 0.0, 0.76, 0.1, 0.0, 0.0], (80, 1))
    sequence[:, 0] += np.linspace(0.0, 0.02, 80)
    current = np.array([0.0, 0.03, 0.75, 0.0, 0.05, 0.02])
    no_offsets = ShiftConfig(position_bias=0.0, rotation_bias=0.0, sine_amplitude=0.0, jump_rate=0.0)
    fractions = []
    for _ in range(200):
        shifted = shift_reference(sequence, current, rng, no_offsets)
        move = shifted - sequence
        np.testing.assert_allclose(move, np.broadcast_to(move[0], move.shape), atol=1e-12)  # a constant shift
        fraction = move[0] / (current - sequence[0])
        np.testing.assert_allclose(fraction, fraction[0], atol=1e-9)  # along the line to the current pose
        fractions.append(fraction[0])
    assert 0.0 <= min(fractions) < 0.1 and 0.9 < max(fractions) <= 1.0


def test_reference_offsets_respect_their_bounds_and_jump_rarely():
    shift = ShiftConfig()
    rng = np.random.default_rng(1)
    n = 300
    jumps, total = 0, 0
    for _ in range(100):
        offset = reference_offsets(n, rng, shift)
        steps = np.abs(np.diff(offset[:, 0:3], axis=0))
        sine_step = 2 * np.pi * shift.sine_max_hz * shift.sine_amplitude * 0.02
        jumps += int((steps.max(-1) > sine_step * 1.01).sum())
        total += n - 1
        if not np.any(steps > sine_step * 1.01):  # no jump: bias plus sine only
            assert np.abs(offset[:, 0:3]).max() <= shift.position_bias + shift.sine_amplitude + 1e-12
            assert np.abs(offset[:, 3:6]).max() <= shift.rotation_bias + 1e-12
    assert 0 < jumps / total < 5 * shift.jump_rate


def test_bending_only_rotation_offsets_never_turn_the_tip_about_its_own_axis():
    rng = np.random.default_rng(3)
    current = np.array([0.04, -0.02, 0.7, 0.1, 0.25, 0.05])
    tip_axis = Rotation.from_rotvec(current[3:]).apply([0.0, 0.0, 1.0])
    sequence = np.tile(current, (300, 1))
    bending, every_axis = ShiftConfig(rotation_axes="bending"), ShiftConfig()
    for _ in range(50):
        offsets = shift_reference(sequence, current, rng, bending) - sequence
        assert np.abs(offsets[:, 3:] @ tip_axis).max() < 1e-12
        assert np.abs(offsets[:, 3:]).max() > 0.01  # the bending axes still get their offsets
    twists = [np.abs((shift_reference(sequence, current, rng, every_axis) - sequence)[:, 3:] @ tip_axis).max()
              for _ in range(20)]
    assert max(twists) > 0.02
    with pytest.raises(ValueError, match="rotation_axes"):
        ShiftConfig(rotation_axes="twist")


def test_shifted_windows_slide_consistently():
    rng = np.random.default_rng(2)
    sequence = np.cumsum(rng.normal(0, 1e-3, (40 + N_F - 1, 6)), axis=0)
    windows = sliding_windows(shift_reference(sequence, sequence[0], rng, ShiftConfig()), 40)
    assert windows.shape == (40, N_F, 6)
    np.testing.assert_array_equal(windows[1:, :-1], windows[:-1, 1:])
    with pytest.raises(ValueError, match="need"):
        sliding_windows(sequence[:10], 40)


def test_window_source_samples_feasible_starts(linear_splits):
    config = load_config("cpu", TINY)
    library = []  # no library paths: only the dataset's own references
    mix = {"recorded": 1.0, "measured": 1.0, "library": 0.0, "held": 0.0}
    source = WindowSource(linear_splits["train"], 5, 12, mix, ShiftConfig(**config["shift"]), library)
    batch = source.batch(np.random.default_rng(0), 6)
    assert batch["warm_obs"].shape == (6, 5, 24) and batch["warm_cmd"].shape == (6, 5, 9)
    assert batch["refs"].shape == (6, 12, N_F, 6)
    assert batch["o0"].shape == (6, 24) and batch["u_prev0"].shape == (6, 9)
    with pytest.raises(ValueError, match="no episode has"):
        WindowSource(linear_splits["train"], 5, 400, mix, ShiftConfig(), library)


def test_a_held_reference_is_one_reached_pose_of_the_span_held_unshifted(linear_splits):
    episodes = linear_splits["train"]
    mix = {"recorded": 0.0, "measured": 0.0, "library": 0.0, "held": 1.0}
    source = WindowSource(episodes, 5, 12, mix, ShiftConfig(), [])
    batch = source.assemble([(0, 5), (1, 7)], np.random.default_rng(0))
    for refs, (k, t0) in zip(batch["refs"].numpy(), [(0, 5), (1, 7)]):
        assert np.all(refs == refs[0, 0])  # every pose of every window: one set point
        reached = source.episodes[k].obs[t0 + 1 : t0 + 1 + source.span, TIP_POSE].astype(np.float32)
        assert np.any(np.all(reached == refs[0, 0], axis=1))  # a pose the robot reached in the span


def test_training_reduces_the_closed_loop_loss_and_resumes_exactly(linear_splits, tmp_path):
    export_dynamics(frozen_dynamics(linear_splits["train"]), tmp_path / "model")
    config = load_config("cpu", TINY + ["train.epochs=3", "train.lr=3e-3", "train.batches_per_epoch=8"])
    result = train(config, linear_splits, tmp_path / "model", tmp_path / "full", progress=False, log=quiet)
    history = result["history"]
    assert history[-1]["val_loss"] < history[0]["val_loss"]
    assert (tmp_path / "full" / "best.pt").exists() and (tmp_path / "full" / "history.jsonl").exists()

    short = load_config(config | {"train": {**config["train"], "epochs": 1}})
    train(short, linear_splits, tmp_path / "model", tmp_path / "split", progress=False, log=quiet)
    train(config, linear_splits, tmp_path / "model", tmp_path / "split", resume=True, progress=False, log=quiet)
    full, split = (checkpoints.load_checkpoint(tmp_path / run / "last.pt", checkpoints.POLICY_CHECKPOINT)
                   for run in ("full", "split"))
    assert split["epoch"] == full["epoch"] == 3
    for key, value in full["model"].items():
        assert torch.equal(value, split["model"][key]), key
    with pytest.raises(ValueError, match="differs from the checkpoint"):
        train(load_config("cpu", TINY + ["train.lr=1e-2"]), linear_splits, tmp_path / "model", tmp_path / "split",
              resume=True, progress=False, log=quiet)


def test_non_finite_batches_abort_with_a_clear_message(linear_splits, tmp_path):
    model = frozen_dynamics(linear_splits["train"])
    with torch.no_grad():
        model.head.net[-1].bias.fill_(float("nan"))
    export_dynamics(model, tmp_path / "model")
    config = load_config("cpu", TINY + ["train.max_bad_batches=2"])
    with pytest.raises(RuntimeError, match="training diverged: 2 consecutive batches"):
        train(config, linear_splits, tmp_path / "model", tmp_path / "run", progress=False, log=quiet)
