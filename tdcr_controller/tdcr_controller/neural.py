"""The neural controller core: the exported policy in closed loop with the learned dynamics.

Per tick (the order of the paper's training pipeline and of the reference code):
    measure o_t
    a_t, g = policy(h_t, u_{t-1}, o_t, r_t, g)        raw action (residual on the previous command)
    u_t = constraint(a_t)                             what is sent
    o_hat, h_{t+1} = dynamics(o_t, u_t, h_t)          the model's context, fed the command sent

h starts at zero and must see N_i real ticks (the warm-up the policy was trained after) before
the policy acts: until then `step` returns zero velocity and only advances h, with the policy's
own state g at zero and u_{t-1} = 0, exactly as a training rollout starts after its warm-up on
logged data.

A tick that had to be answered with zero velocity without running the policy (its tip pose
never came, say) is passed to `hold(l, v)`: h then takes in that tick with the measured motor
state, the tip pose the dynamics model predicted for it, and the zero command that was sent, so
the model's context stays consistent across short mocap dropouts instead of missing ticks.

A tick is one TorchScript call: `ControlStep` composes the two exported modules of a model
directory with the constraint when the directory is loaded (the files stay as exported), frozen
so that the weights are constants of one graph, and holds h, g, u_{t-1} and the prediction as
its own tensors; the tick's observation and window go in through two preallocated float32
buffers and u comes out as one float64 tensor. Any NaN or infinity, in the input or in the
networks, reaches h, so one finiteness check of h decides the tick; the other checks run only
when it fails, to name the culprit.

The model also watches the robot: every tick after the warm-up compares the measured tip
position with the position the dynamics model predicted for it. A robot that moves unlike the
one the data came from (a payload near buckling, a broken tendon, a loose marker) shows as a
prediction error far above the model's own: on the simulated robot the shipped model's one-step
error stays below the limit at every test shape and speed, and with a payload the policy cannot
carry it passes the limit seconds before the policy, acting on a model that no longer holds,
would run the robot away. mismatch_ticks ticks
in a row beyond mismatch_limit raise ModelMismatchError: the loop faults and sends zero
velocity until the operator enables it again.

No rclpy here: the node and the in-process runner use this class the same way.
"""

import warnings

import numpy as np
import torch

from tdcr_controller.controller_loop import MISMATCH_LIMIT, MISMATCH_TICKS
from tdcr_core.artifacts import load_controller_model, torchscript_calls
from tdcr_core.constraint import DEFAULT_MODE, MODES, apply_constraint
from tdcr_core.observation import N_MOTORS, OBS_DIM, POSE_DIM, TIP_POSE, TIP_POSITION

# ControlStep's verdicts: 0 all finite (the state advanced), then what was found non-finite, in the
# order it is checked. An input verdict is a refused input (ValueError), the others are network faults.
_INPUT = 1
_NON_FINITE = ("", "input", "policy output", "policy state", "dynamics hidden state")


class NonFiniteOutputError(RuntimeError):
    """The policy or the dynamics model produced NaN or infinity; send zero velocity."""


class ModelMismatchError(RuntimeError):
    """The robot does not move as the dynamics model predicts (module docstring); send zero velocity."""


class _Constraint(torch.nn.Module):
    """tdcr_core.constraint in float64 for one mode, as a module TorchScript can trace."""

    def __init__(self, u_max, mode):
        super().__init__()
        self.u_max, self.mode = u_max, mode

    def forward(self, a):
        """Constrained commands u (..., 9) [m/s] of raw commands a (..., 9)."""
        return apply_constraint(a, self.u_max, self.mode)


class ControlStep(torch.nn.Module):
    """The policy, the constraint and the dynamics update of one tick, with the loop's state.

    forward(o (1, 24), r (1, n_f, 6) float32) -> (u_t (1, 9) float64, verdict); warm(o, r): h takes
    in o_t with a zero command (the warm-up); hold(o): h takes in the tick with o[:, :18] = (l, v)
    measured, the predicted pose and a zero command; reset(): all state zero.
    A verdict other than 0 names the non-finite value (_NON_FINITE); the state then stays as it was.
    """

    __constants__ = ["p0", "p1"]

    def __init__(self, dynamics, policy, constraint):
        super().__init__()
        self.dynamics, self.policy, self.constraint = dynamics, policy, constraint
        self.p0, self.p1 = TIP_POSE.start, TIP_POSE.stop  # the tip pose within o
        self.h = dynamics.initial_state(1)
        self.g = policy.initial_state(1)
        self.u_prev = torch.zeros(1, N_MOTORS)
        self.predicted = torch.zeros(1, OBS_DIM)  # o_hat of the last tick taken in: its pose predicts this tick's
        self.zero = torch.zeros(1, N_MOTORS)

    def forward(self, o: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, int]:
        """One tick: u_t (1, 9) [m/s] float64 and the verdict (0: all finite, the state advanced)."""
        a, g = self.policy(self.h, self.u_prev, o, r, self.g)
        u = self.constraint(a.double())
        u_sent = u.float()
        o_hat, h = self.dynamics(o, u_sent, self.h)
        # A non-finite o or r reaches a, a non-finite a or g reaches h through u: one check on the good path.
        if bool(torch.isfinite(h).all()):
            self.h, self.g, self.u_prev, self.predicted = h, g, u_sent, o_hat
            return u, 0
        if not (bool(torch.isfinite(o).all()) and bool(torch.isfinite(r).all())):
            return u, 1
        return u, 2 if not bool(torch.isfinite(a).all()) else 3 if not bool(torch.isfinite(g).all()) else 4

    @torch.jit.export
    def warm(self, o: torch.Tensor, r: torch.Tensor) -> int:
        """Take in o_t with a zero command (warm-up); returns the verdict (r is only checked)."""
        if not bool(torch.isfinite(r).all()):
            return 1
        return self._advance(o)

    @torch.jit.export
    def hold(self, o: torch.Tensor) -> int:
        """Take in the measured (l, v) of o with the predicted tip pose and a zero command; returns the verdict."""
        pose = self.predicted[:, self.p0:self.p1]
        return self._advance(torch.cat([o[:, :self.p0], pose, o[:, self.p1:]], 1))

    @torch.jit.export
    def reset(self):
        """Zero every state: h, g, the previous command and the prediction."""
        self.h = torch.zeros_like(self.h)
        self.g = torch.zeros_like(self.g)
        self.u_prev = torch.zeros_like(self.u_prev)
        self.predicted = torch.zeros_like(self.predicted)

    def _advance(self, o: torch.Tensor) -> int:
        o_hat, h = self.dynamics(o, self.zero, self.h)
        if bool(torch.isfinite(h).all()):
            self.h, self.u_prev, self.predicted = h, self.zero, o_hat
            return 0
        return 1 if not bool(torch.isfinite(o).all()) else 4


def script_control_step(dynamics, policy, u_max, constraint_mode, freeze=True):
    """TorchScript of ControlStep over two loaded (scripted) modules, for inference mode and float32 inputs.

    freeze (the default) folds the weights and every attribute the step never changes into the
    graph (torch.jit.freeze) and then trims the graphs of the three tick methods (`_trim`): at
    batch 1 a tick's time is the dispatch of its ~130 small ops, so each op left out counts. Both
    keep every value bit for bit. Rewrites that change the order of the sums (optimize_for_inference,
    linear layers on transposed weights) are left out: a few percent faster, but a closed loop of
    random weights drifts from the plain composition by 1e-4 m/s within 500 ticks
    (`benchmarks/control_latency.py --levers`).
    """
    if constraint_mode not in MODES:
        raise ValueError(f"unknown constraint mode {constraint_mode!r}; expected one of {MODES}")
    with torchscript_calls(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # the shape check is constant for (1, 9)
        constraint = torch.jit.trace(_Constraint(u_max, constraint_mode), torch.zeros(1, N_MOTORS, dtype=torch.float64),
                                     check_trace=False)  # the check imports torch.distributed: seconds
        step = torch.jit.script(ControlStep(dynamics, policy, constraint).eval())
        if not freeze:
            return step
        step = torch.jit.freeze(step, preserved_attrs=["warm", "hold", "reset"])
    for method in (step.forward, step.warm, step.hold):  # before the first call builds their executors
        _trim(method.graph, step)
    return step


def optimise_tick_methods(step, o, r):
    """Call each tick method of a scripted ControlStep on o and r until TorchScript has optimised
    it, then reset the step.

    The executor profiles a method on its first call and optimises it on the second, each a few
    milliseconds: the first policy tick and the first held tick of a loop would otherwise miss
    their deadline. The executor is chosen at these calls, under the settings then in force.
    """
    with torch.inference_mode():
        for _ in range(3):
            step.warm(o, r)
            step.forward(o, r)
            step.hold(o)
        step.reset()


# Ops that return a view of their first input, in its dtype.
_VIEWS = ("aten::slice", "aten::select", "aten::reshape", "aten::view", "aten::unsqueeze", "aten::flatten",
          "aten::narrow", "aten::squeeze")
_FLOAT32 = 6  # torch.float32 as TorchScript graphs hold a dtype (c10::ScalarType::Float)


def _trim(graph, step):
    """Rewrite a graph of the frozen ControlStep `step` into fewer ops with the same values: no
    full slices (x[:, ...] slices dimension 0 whole), no float32 -> float32 casts (the exported
    dynamics casts its inputs; the step's inputs and state are float32 already), and then one op
    for what two ops computed alike (the policy and the dynamics standardise o_t the same way).
    """
    float32 = {value for value in graph.inputs() if value.type().kind() == "TensorType"}
    for node in list(graph.nodes()):
        kind, inputs = node.kind(), list(node.inputs())
        if kind == "prim::GetAttr" and getattr(step, node.s("name")).dtype == torch.float32:
            float32.add(node.output())  # the state: h, g, u_prev, the prediction, the zero command
        elif kind == "aten::slice" and [_constant(v) for v in inputs[2:]] == [None, None, 1]:
            node.output().replaceAllUsesWith(inputs[0])
            float32.discard(node.output())
            node.destroy()
        elif kind == "aten::to" and len(inputs) == 5 and [_constant(v) for v in inputs[1:]] == [_FLOAT32, False, False,
                                                                                             None]:
            if inputs[0] in float32:
                node.output().replaceAllUsesWith(inputs[0])
                node.destroy()
            else:
                float32.add(node.output())
        elif kind in _VIEWS and inputs[0] in float32:
            float32.add(node.output())
    torch._C._jit_pass_cse(graph)
    torch._C._jit_pass_dce(graph)


def _constant(value):
    """The value of a graph constant, or a marker that it is not one."""
    return value.toIValue() if value.node().kind() == "prim::Constant" else _NOT_CONSTANT


_NOT_CONSTANT = object()


class NeuralController:
    """NeuralController(model_dir): reset(), step(o, ref_window) -> u (9,) [m/s], hold(l, v).

    `metadata` is the model directory's tdcr_core.artifacts.ModelMetadata, checked at load.
    One thread steps a controller at a time.
    """

    name = "neural"

    def __init__(self, model_dir, constraint_mode=DEFAULT_MODE, expect=None, mismatch_limit=MISMATCH_LIMIT,
                 mismatch_ticks=MISMATCH_TICKS):
        if not mismatch_limit > 0 or mismatch_ticks < 1:
            raise ValueError(f"mismatch_limit must be > 0 and mismatch_ticks >= 1, got {mismatch_limit}, "
                             f"{mismatch_ticks}")
        self.mismatch_limit, self.mismatch_ticks = float(mismatch_limit), int(mismatch_ticks)
        dynamics, policy, self.metadata = load_controller_model(model_dir, expect)
        self.model_dir = str(model_dir)
        self.u_max = self.metadata.u_max
        self.n_f = self.metadata.n_f
        self.n_warmup = self.metadata.policy.n_warmup
        self.constraint_mode = constraint_mode
        self._step = script_control_step(dynamics, policy, self.u_max, constraint_mode)
        # The tick's inputs, each a numpy array and a torch tensor over the same memory.
        self._o = np.zeros((1, OBS_DIM), np.float32)
        self._r = np.zeros((1, self.n_f, POSE_DIM), np.float32)
        self._o_t, self._r_t = torch.from_numpy(self._o), torch.from_numpy(self._r)
        self._inference_mode = torch.inference_mode()  # entered once per tick: one object, not one per call
        optimise_tick_methods(self._step, self._o_t, self._r_t)  # the first ticks then run at full speed
        self.reset()

    def reset(self):
        """Forget everything: h = 0, g = 0, u_{t-1} = 0; the next N_i ticks warm up again."""
        self._step.reset()
        self._predicted = False  # whether the model has predicted the coming tick
        self.ticks_observed = 0
        self.mismatched = 0  # ticks in a row whose tip was beyond mismatch_limit from the prediction

    @property
    def ready(self):
        """True once h has seen the N_i ticks of warm-up the policy expects."""
        return self.ticks_observed >= self.n_warmup

    def step(self, o, ref_window):
        """Constrained command u_t (9,) [m/s] for observation o_t (24,) and the next N_f poses (N_f, 6).

        Raises ValueError for malformed input and NonFiniteOutputError when the networks produce
        non-finite values (the state is then left as it was; send zero and `reset`).
        """
        o = np.asarray(o, float)
        if o.shape != (OBS_DIM,):
            raise ValueError(f"observation must have shape ({OBS_DIM},), got {o.shape}")
        ref = np.asarray(ref_window, float)
        if ref.ndim != 2 or ref.shape[1] != POSE_DIM or ref.shape[0] < self.n_f:
            raise ValueError(f"reference window must have shape (>= {self.n_f}, {POSE_DIM}), got {ref.shape}")
        with np.errstate(over="ignore"):  # beyond float32 becomes inf, which the step refuses by name
            self._o[0] = o
            self._r[0] = ref[: self.n_f]
        with self._inference_mode:
            if self.ticks_observed < self.n_warmup:  # warm-up: the robot holds still while h takes in its state
                self._advanced(self._step.warm(self._o_t, self._r_t))
                return np.zeros(N_MOTORS)
            self._watch(o)
            u, verdict = self._step.forward(self._o_t, self._r_t)
        self._advanced(verdict)
        return u.numpy()[0]

    def hold(self, position, velocity):
        """Take in a tick answered with zero velocity whose tip pose is unknown (see module doc)."""
        if not self._predicted:  # nothing to predict from yet: start over
            self.reset()
            return
        for value, part, what in ((position, slice(0, N_MOTORS), "motor position"),
                                  (velocity, slice(N_MOTORS, 2 * N_MOTORS), "motor velocity")):
            value = np.asarray(value, float)
            if value.shape != (N_MOTORS,):
                raise ValueError(f"{what} must have shape ({N_MOTORS},), got {value.shape}")
            if not np.isfinite(value).all():
                raise ValueError(f"{what} contains NaN or infinite values")
            self._o[0, part] = value
        with self._inference_mode:
            self._advanced(self._step.hold(self._o_t))

    def _watch(self, o):
        """Count the ticks in a row whose tip is beyond mismatch_limit from the model's prediction."""
        off = float(np.linalg.norm(self._step.predicted.numpy()[0, TIP_POSITION] - o[TIP_POSITION]))
        self.mismatched = self.mismatched + 1 if off > self.mismatch_limit else 0
        if self.mismatched >= self.mismatch_ticks:
            raise ModelMismatchError(
                f"the robot does not move as the model predicts: tip {1e3 * off:.1f} mm from the prediction, "
                f"{self.mismatched} ticks in a row beyond {1e3 * self.mismatch_limit:.1f} mm (a load, or a robot "
                "unlike the one its data came from); commanding zero velocity")

    def _advanced(self, verdict):
        if verdict == _INPUT:
            what = "observation" if not np.isfinite(self._o).all() else "reference window"
            raise ValueError(f"{what} contains NaN or infinite values")
        if verdict:
            raise NonFiniteOutputError(f"{_NON_FINITE[verdict]} is not finite; commanding zero velocity")
        self._predicted = True
        self.ticks_observed += 1
