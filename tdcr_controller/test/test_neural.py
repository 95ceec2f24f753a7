"""The neural controller core with a tiny exported model: tick order, warm-up, refusals, faults."""

import json

import numpy as np
import pytest
import torch

from tdcr_controller.controller_loop import STATE_FAULT, ControllerLoop
from tdcr_controller.neural import ModelMismatchError, NeuralController, NonFiniteOutputError
from tdcr_core.artifacts import load_controller_model, sha256_file, torchscript_calls
from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import LENGTHS, N_F, SECTIONS, TIP_POSE, TIP_POSITION, TIP_ROTVEC, U_MAX, VELOCITIES
from tdcr_core.resources import shipped_model_dir
from tdcr_core.trajectories import make_trajectory
from tdcr_testing.tiny_model import N_WARMUP, WATCH_OFF, copy_of_tiny_model, tiny_model_dir


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture
def model_dir(tmp_path_factory):
    return tiny_model_dir(tmp_path_factory)


def observation(k=0):
    o = np.zeros(24)
    o[LENGTHS] = 1e-4 * np.sin(0.1 * k + np.arange(9))
    o[TIP_POSITION] = (0.01 * np.cos(0.05 * k), 0.01 * np.sin(0.05 * k), 0.765)
    o[TIP_ROTVEC] = (0.0, 0.02, 0.0)
    return o


def window(k=0):
    return make_trajectory("O", speed=1.0).window(8.4 + k * 0.02)


def run_loop(core, ticks, tip_offset=lambda k: 0.0):
    """The Outputs of an enabled ControllerLoop over `core` for ticks of observation(k), each tip
    pose 5 ms after its motor_state, moved by tip_offset(k) [m]."""
    loop = ControllerLoop(core)
    loop.enable()
    outputs = []
    for k in range(ticks):
        stamp, now = 100.0 + 0.02 * k, 0.02 * k
        loop.on_reference(stamp, window(k))
        o = observation(k)
        o[TIP_POSITION] += tip_offset(k)
        loop.on_motor_state(stamp, o[LENGTHS], o[VELOCITIES], now)
        outputs += loop.on_tip_pose(stamp, o[TIP_POSITION], o[TIP_ROTVEC], now + 0.005)
    return outputs


def test_warm_up_then_policy_then_constraint_then_dynamics(model_dir):
    controller = NeuralController(model_dir, **WATCH_OFF)
    dynamics, policy, metadata = load_controller_model(model_dir)
    assert controller.n_warmup == N_WARMUP == metadata.policy.n_warmup
    h, g, u_prev = dynamics.initial_state(1), policy.initial_state(1), torch.zeros(1, 9)
    for k in range(N_WARMUP + 20):
        o, r = observation(k), window(k)
        u = controller.step(o, r)
        o_t = torch.tensor(o, dtype=torch.float32)[None]
        with torch.no_grad():
            if k < N_WARMUP:  # warm-up: zero command, h takes in the measured state
                expected = np.zeros(9)
            else:
                a, g = policy(h, u_prev, o_t, torch.tensor(r, dtype=torch.float32)[None], g)
                expected = apply_constraint(a.double().numpy()[0])
            _, h = dynamics(o_t, torch.tensor(expected, dtype=torch.float32)[None], h)
        u_prev = torch.tensor(expected, dtype=torch.float32)[None]
        np.testing.assert_allclose(u, expected, rtol=0, atol=1e-9)
        for section in SECTIONS:
            assert abs(u[list(section)].sum()) < 1e-15
        assert np.abs(u).max() <= U_MAX + 1e-15
    assert controller.ready and np.abs(u).max() > 0
    controller.reset()
    assert not controller.ready
    np.testing.assert_array_equal(controller.step(observation(), window()), np.zeros(9))


def test_malformed_input_is_refused(model_dir):
    controller = NeuralController(model_dir, **WATCH_OFF)
    with pytest.raises(ValueError, match="observation must have shape"):
        controller.step(np.zeros(23), window())
    with pytest.raises(ValueError, match="observation contains NaN"):
        controller.step(np.full(24, np.nan), window())
    with pytest.raises(ValueError, match=f"reference window must have shape \\(>= {N_F}, 6\\)"):
        controller.step(observation(), window()[:10])
    with pytest.raises(ValueError, match="unknown constraint mode"):
        NeuralController(model_dir, constraint_mode="squash")


def _edit_metadata(directory, edit):
    path = directory / "metadata.json"
    metadata = json.loads(path.read_text())
    edit(metadata)
    path.write_text(json.dumps(metadata))


@pytest.mark.parametrize("field, edit", [
    ("dt", lambda m: m.update(dt=0.01)),
    ("n_f", lambda m: m.update(n_f=20)),
    ("u_max", lambda m: m.update(u_max=0.02)),
    ("observation.names", lambda m: m["observation"]["names"].reverse()),
    ("policy.dynamics_sha256", lambda m: m["policy"].update(dynamics_sha256="0" * 64)),
    ("policy.dynamics_hidden_shape", lambda m: m["policy"].update(dynamics_hidden_shape=[3, 1024])),
])
def test_metadata_mismatch_is_refused_naming_the_field(tmp_path_factory, tmp_path, field, edit):
    directory = copy_of_tiny_model(tmp_path_factory, tmp_path / "model")
    _edit_metadata(directory, edit)
    with pytest.raises(ValueError, match=f"field '{field}'"):
        NeuralController(directory, **WATCH_OFF)


@pytest.mark.parametrize("field, edit", [
    ("dynamics.hidden_shape", lambda m: m["dynamics"].pop("hidden_shape")),
    ("dynamics.n_warmup", lambda m: m["dynamics"].update(n_warmup="50")),
    ("dynamics.normalization.obs_std", lambda m: m["dynamics"]["normalization"].pop("obs_std")),
    ("dynamics.file", lambda m: m["dynamics"].update(file="../../dynamics.pt")),
    ("policy", lambda m: m.update(policy=[1, 2])),
    ("policy.state_shape", lambda m: m["policy"].update(state_shape=[0])),
    ("policy.n_warmup", lambda m: m["policy"].pop("n_warmup")),
    ("policy.sha256", lambda m: m["policy"].update(sha256=None)),
])
def test_missing_or_mistyped_metadata_fields_are_refused_in_one_line(tmp_path_factory, tmp_path, field, edit):
    directory = copy_of_tiny_model(tmp_path_factory, tmp_path / "model")
    _edit_metadata(directory, edit)
    with pytest.raises(ValueError, match=f"metadata.json: field '{field}' is") as refused:
        NeuralController(directory, **WATCH_OFF)
    assert "\n" not in str(refused.value)


def test_a_file_that_is_not_a_torchscript_archive_is_refused(tmp_path_factory, tmp_path):
    directory = copy_of_tiny_model(tmp_path_factory, tmp_path / "model")
    torch.save({"policy": torch.zeros(3)}, directory / "policy.pt")  # a torch.save pickle, also a zip
    assert (directory / "policy.pt").read_bytes()[:2] == b"PK"
    _edit_metadata(directory, lambda m: m["policy"].update(sha256=sha256_file(directory / "policy.pt")))
    with pytest.raises(ValueError, match=r"policy.pt: not a TorchScript archive \(no TorchScript code in the zip: "
                                         r"a torch.save file\?\)"):
        NeuralController(directory, **WATCH_OFF)


def test_changed_or_missing_files_are_refused(tmp_path_factory, tmp_path):
    directory = copy_of_tiny_model(tmp_path_factory, tmp_path / "model")
    with open(directory / "policy.pt", "ab") as f:
        f.write(b"\0")
    with pytest.raises(ValueError, match="policy.pt: sha256 .* does not match"):
        NeuralController(directory, **WATCH_OFF)
    (directory / "policy.pt").unlink()
    with pytest.raises(FileNotFoundError, match="policy.pt not found"):
        NeuralController(directory, **WATCH_OFF)
    _edit_metadata(directory, lambda m: m.pop("policy"))
    with pytest.raises(ValueError, match="no 'policy' section"):
        NeuralController(directory, **WATCH_OFF)
    with pytest.raises(FileNotFoundError, match="not a model directory"):
        NeuralController(tmp_path)


def test_expectations_of_the_caller_are_checked(model_dir):
    with pytest.raises(ValueError, match="field 'dynamics.kind' is 'MultiResGRU', expected 'ResGRU'"):
        NeuralController(model_dir, expect={"dynamics.kind": "ResGRU"})


def _poison_policy(directory):
    """Re-save policy.pt with NaN weights in its output layer (and its checksum, as an export would)."""
    with torchscript_calls():
        module = torch.jit.load(str(directory / "policy.pt"))
        with torch.no_grad():
            for name, parameter in module.named_parameters():
                if name.startswith("head"):
                    parameter.fill_(float("nan"))
        torch.jit.save(module, str(directory / "policy.pt"))
    _edit_metadata(directory, lambda m: m["policy"].update(sha256=sha256_file(directory / "policy.pt")))


def test_non_finite_output_raises_and_the_loop_faults_to_zero(tmp_path_factory, tmp_path):
    directory = copy_of_tiny_model(tmp_path_factory, tmp_path / "model")
    _poison_policy(directory)
    controller = NeuralController(directory, **WATCH_OFF)
    for k in range(N_WARMUP):
        controller.step(observation(k), window(k))
    with pytest.raises(NonFiniteOutputError, match="policy output is not finite"):
        controller.step(observation(), window())

    outputs = run_loop(NeuralController(directory, **WATCH_OFF), N_WARMUP + 2)
    assert len(outputs) == N_WARMUP + 2
    assert all(np.array_equal(out.command, np.zeros(9)) for out in outputs)
    assert outputs[-1].state == STATE_FAULT and "policy output is not finite" in outputs[-1].reason


def test_hold_takes_in_a_tick_with_the_predicted_pose_and_zero_command(model_dir):
    controller = NeuralController(model_dir, **WATCH_OFF)
    dynamics, policy, _ = load_controller_model(model_dir)
    controller.hold(np.zeros(9), np.zeros(9))  # nothing predicted yet: a fresh start
    assert controller.ticks_observed == 0
    h, g, u_prev = dynamics.initial_state(1), policy.initial_state(1), torch.zeros(1, 9)
    as_tensor = lambda x: torch.tensor(x, dtype=torch.float32)[None]  # noqa: E731
    with torch.no_grad():
        for k in range(N_WARMUP + 3):
            u = controller.step(observation(k), window(k))
            if k >= N_WARMUP:
                _, g = policy(h, u_prev, as_tensor(observation(k)), as_tensor(window(k)), g)
            u_prev = as_tensor(u)
            o_hat, h = dynamics(as_tensor(observation(k)), u_prev, h)
        # the held tick: measured motor state, the tip pose the model predicted, zero command
        l_k, v_k = observation(50)[LENGTHS], observation(50)[VELOCITIES]
        held_o = torch.cat([as_tensor(np.concatenate([l_k, v_k])), o_hat[:, TIP_POSE]], dim=1)
        _, h = dynamics(held_o, torch.zeros(1, 9), h)
        controller.hold(l_k, v_k)
        assert controller.ready
        # the next tick continues the policy from u_prev = 0 with that hidden state
        a, _ = policy(h, torch.zeros(1, 9), as_tensor(observation(51)), as_tensor(window(51)), g)
    expected = apply_constraint(a.double().numpy()[0])
    np.testing.assert_allclose(controller.step(observation(51), window(51)), expected, rtol=0, atol=1e-7)
    assert np.any(expected), "the policy continues without a new warm-up"


def test_a_stale_tick_does_not_restart_the_warm_up_on_the_graph_loop(model_dir):
    loop = ControllerLoop(NeuralController(model_dir, **WATCH_OFF))
    loop.enable()

    def tick(k, pose=True):
        stamp = 100.0 + 0.02 * k
        loop.on_reference(stamp, window(k))
        o = observation(k)
        out = loop.on_motor_state(stamp, o[LENGTHS], o[VELOCITIES], 0.02 * k)
        if pose:
            out += loop.on_tip_pose(stamp, o[TIP_POSITION], o[TIP_ROTVEC], 0.02 * k + 0.005)
        else:
            out += loop.check(0.02 * k + 0.06)
        return out

    for k in range(N_WARMUP + 2):
        (out,) = tick(k)
    assert np.any(out.command)
    (held,) = tick(N_WARMUP + 2, pose=False)
    assert held.state == 2 and "tip_pose stale" in held.reason and not np.any(held.command)
    (back,) = tick(N_WARMUP + 3)
    assert back.state == 1 and np.any(back.command), "the policy answers the next tick at once"


def test_clip_mode_and_refused_input_leave_the_state_as_an_unbroken_run(model_dir):
    """A refused tick (NaN in the window) changes nothing: the run continues exactly as one
    without it; the clip mode constrains the policy output as tdcr_core.constraint does."""
    clean, interrupted = (NeuralController(model_dir, "clip", **WATCH_OFF) for _ in range(2))
    dynamics, policy, _ = load_controller_model(model_dir)
    h, g, u_prev = dynamics.initial_state(1), policy.initial_state(1), torch.zeros(1, 9)
    as_tensor = lambda x: torch.tensor(x, dtype=torch.float32)[None]  # noqa: E731
    outputs = []
    for k in range(N_WARMUP + 6):
        if k == N_WARMUP + 2:
            bad = window(k).copy()
            bad[7, 4] = np.nan
            with pytest.raises(ValueError, match="reference window contains NaN"):
                interrupted.step(observation(k), bad)
        u = clean.step(observation(k), window(k))
        np.testing.assert_array_equal(interrupted.step(observation(k), window(k)), u)
        with torch.no_grad():
            if k >= N_WARMUP:
                a, g = policy(h, u_prev, as_tensor(observation(k)), as_tensor(window(k)), g)
                np.testing.assert_allclose(u, apply_constraint(a.double().numpy()[0], mode="clip"), rtol=0, atol=1e-9)
            u_prev = as_tensor(u)
            _, h = dynamics(as_tensor(observation(k)), u_prev, h)
        outputs.append(u)
    assert np.any(outputs[-1])
    # Each command is its own array: a later tick does not overwrite an earlier answer.
    assert len({u.tobytes() for u in outputs[N_WARMUP:]}) == len(outputs) - N_WARMUP


@pytest.mark.parametrize("directory", ["tiny", "shipped"])
def test_the_fast_step_gives_the_plain_composition_of_the_two_modules(directory, model_dir):
    """The frozen, trimmed step answers a 300-tick closed loop, warm-ups, held ticks and a reset
    included, as the two loaded modules composed in plain torch do, within 1e-6 m/s."""
    path = model_dir if directory == "tiny" else shipped_model_dir()
    if directory == "shipped" and not (path / "metadata.json").exists():
        pytest.skip("no shipped model in this checkout")
    controller = NeuralController(path, **WATCH_OFF)
    assert not hasattr(controller._step, "dynamics")  # the weights are folded into the graph
    dynamics, policy, metadata = load_controller_model(path)
    as_tensor = lambda x: torch.tensor(x, dtype=torch.float32)[None]  # noqa: E731
    moved, o_hat = 0.0, None
    with torch.no_grad():
        for k in range(300):
            if k in (0, 180):  # the start and a reset
                if k:
                    controller.reset()
                h, g, u_prev, ticks = dynamics.initial_state(1), policy.initial_state(1), torch.zeros(1, 9), 0
            o = observation(k)
            if k % 97 == 96:  # a held tick: measured motor state, the predicted tip pose, zero command
                controller.hold(o[LENGTHS], o[VELOCITIES])
                held = torch.cat([as_tensor(o[:18]), o_hat[:, TIP_POSE]], dim=1)
                u_prev = torch.zeros(1, 9)
                o_hat, h = dynamics(held, u_prev, h)
                ticks += 1
                continue
            u = controller.step(o, window(k))
            if ticks < metadata.policy.n_warmup:
                expected = torch.zeros(1, 9, dtype=torch.float64)
            else:
                a, g = policy(h, u_prev, as_tensor(o), as_tensor(window(k)[:N_F]), g)
                expected = apply_constraint(a.double())
            u_prev = expected.float()
            o_hat, h = dynamics(as_tensor(o), u_prev, h)
            ticks += 1
            np.testing.assert_allclose(u, expected.numpy()[0], rtol=0, atol=1e-6)
            moved = max(moved, np.abs(u).max())
    assert moved > 1e-4  # the policy acted


@pytest.mark.parametrize("part", ["observation", "reference window"])
def test_a_non_finite_input_on_the_policy_path_is_refused_and_changes_nothing(model_dir, part):
    """Found by the one finiteness check of h: the input is named, the state stays as it was;
    a float64 value beyond float32's range counts as infinite."""
    refused, clean = NeuralController(model_dir, **WATCH_OFF), NeuralController(model_dir, **WATCH_OFF)
    for k in range(N_WARMUP + 2):
        np.testing.assert_array_equal(refused.step(observation(k), window(k)), clean.step(observation(k), window(k)))
    for bad_value in (np.nan, 1e39):
        o, r = observation(50), window(50).copy()
        if part == "observation":
            o[20] = bad_value
        else:
            r[49, 0] = bad_value
        with pytest.raises(ValueError, match=f"{part} contains NaN or infinite values"):
            refused.step(o, r)
    np.testing.assert_array_equal(refused.step(observation(50), window(50)), clean.step(observation(50), window(50)))


def test_the_first_ticks_run_an_optimised_graph(model_dir):
    """TorchScript profiles a method at its first call and optimises it at the second, milliseconds
    each: the controller makes those calls when it is built, so its first warm-up tick, first
    policy tick and first held tick already run optimised graphs (no profiling nodes), and leaves
    no trace of them in the state (the other tests compare its ticks with the plain modules)."""
    controller = NeuralController(model_dir, **WATCH_OFF)

    def ran_profiling_graph():
        return "prim::profile" in str(torch.jit.last_executed_optimized_graph())

    controller.step(observation(0), window(0))
    assert not ran_profiling_graph()
    for k in range(1, N_WARMUP + 1):
        controller.step(observation(k), window(k))
    assert controller.ready and not ran_profiling_graph()
    controller.hold(observation()[LENGTHS], observation()[VELOCITIES])
    assert not ran_profiling_graph()


def test_one_scripted_call_per_tick_holds_the_state(model_dir):
    """The tick's work is one TorchScript module (policy, constraint and dynamics update) that
    holds h, g and u_prev itself: the Python side keeps no tensors of the loop state."""
    controller = NeuralController(model_dir, **WATCH_OFF)
    assert isinstance(controller._step, torch.jit.ScriptModule)
    for k in range(N_WARMUP + 2):
        controller.step(observation(k), window(k))
    step = controller._step
    assert np.any(step.u_prev.numpy()) and np.any(step.h.numpy())
    tensors = [name for name, value in vars(controller).items() if isinstance(value, torch.Tensor)]
    assert tensors == ["_o_t", "_r_t"], tensors  # the input buffers
    controller.reset()
    assert not np.any(step.u_prev.numpy()) and not np.any(step.h.numpy()) and not np.any(step.g.numpy())


def test_a_robot_unlike_the_model_faults_the_loop_after_mismatch_ticks(model_dir):
    """The model watch: the tip far from the one-step prediction on mismatch_ticks ticks in a row."""
    limit = 0.003
    controller = NeuralController(model_dir, mismatch_limit=limit, mismatch_ticks=3)
    for k in range(N_WARMUP):  # the warm-up is not watched: h is still taking in the robot
        controller.step(observation(k), window(k))

    def predicted_plus(offset):
        o = observation(N_WARMUP)
        o[TIP_POSITION] = controller._step.predicted.numpy()[0, TIP_POSITION] + offset
        return o

    for _ in range(4):  # far off twice, then where the model said: the count starts again
        controller.step(predicted_plus([0.01, 0.0, 0.0]), window())
        controller.step(predicted_plus([0.0, -0.01, 0.0]), window())
        controller.step(predicted_plus([0.5 * limit, 0.0, 0.0]), window())
    controller.step(predicted_plus([0.0, 0.0, 0.01]), window())
    controller.step(predicted_plus([0.01, 0.0, 0.0]), window())
    with pytest.raises(ModelMismatchError, match=r"3 ticks in a row beyond 3.0 mm"):
        controller.step(predicted_plus([0.0, 0.01, 0.0]), window())

    # After the warm-up the tip jumps 2 cm a tick: never where the model, going on from the last tick, predicts.
    jumping = lambda k: [0.01 * (-1) ** k, 0.0, 0.0] if k >= N_WARMUP else 0.0  # noqa: E731
    outputs = run_loop(NeuralController(model_dir, mismatch_limit=limit, mismatch_ticks=3), N_WARMUP + 4, jumping)
    assert outputs[-1].state == STATE_FAULT and "does not move as the model predicts" in outputs[-1].reason
    assert np.array_equal(outputs[-1].command, np.zeros(9))
    with pytest.raises(ValueError, match="mismatch_limit"):
        NeuralController(model_dir, mismatch_limit=0.0)
