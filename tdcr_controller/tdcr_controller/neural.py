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
its own tensors; the tick's observation and window go in through one preallocated float32
buffer and u comes out as one float64 tensor.

No rclpy here: the node and the in-process runner use this class the same way.
"""

import warnings

import numpy as np
import torch

from tdcr_core.artifacts import load_controller_model
from tdcr_core.constraint import DEFAULT_MODE, MODES, apply_constraint
from tdcr_core.observation import N_MOTORS, OBS_DIM, POSE_DIM, TIP_POSE

# ControlStep's finiteness verdicts, in the order they are checked.
_NON_FINITE = ("", "policy output", "policy state", "dynamics hidden state")


class NonFiniteOutputError(RuntimeError):
    """The policy or the dynamics model produced NaN or infinity; send zero velocity."""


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

    forward(x (1, 24 + n_f * 6) float32: o_t then r_t flattened) -> (u_t (1, 9) float64, verdict);
    warm(x): h takes in o_t with a zero command (the warm-up); hold(x): h takes in the tick with
    x[:, :18] = (l, v) measured, the predicted pose and a zero command; reset(): all state zero.
    A verdict other than 0 names the non-finite value (_NON_FINITE); the state then stays as it was.
    """

    __constants__ = ["n_f", "obs_dim", "pose_dim", "p0", "p1"]

    def __init__(self, dynamics, policy, constraint, n_f: int):
        super().__init__()
        self.dynamics, self.policy, self.constraint = dynamics, policy, constraint
        self.n_f, self.obs_dim, self.pose_dim = n_f, OBS_DIM, POSE_DIM
        self.p0, self.p1 = TIP_POSE.start, TIP_POSE.stop  # the tip pose within o
        self.h = dynamics.initial_state(1)
        self.g = policy.initial_state(1)
        self.u_prev = torch.zeros(1, N_MOTORS)
        self.predicted = torch.zeros(1, OBS_DIM)  # o_hat of the last tick taken in: its pose predicts this tick's
        self.zero = torch.zeros(1, N_MOTORS)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, int]:
        """One tick: u_t (1, 9) [m/s] float64 and the verdict (0: all finite, the state advanced)."""
        o = x[:, :self.obs_dim]
        a, g = self.policy(self.h, self.u_prev, o, x[:, self.obs_dim:].reshape(1, self.n_f, self.pose_dim), self.g)
        u = self.constraint(a.double())
        u_sent = u.float()
        o_hat, h = self.dynamics(o, u_sent, self.h)
        # A non-finite a or g reaches h through u (and g through a): one check on the good path.
        if not bool(torch.isfinite(h).all()):
            return u, 1 if not bool(torch.isfinite(a).all()) else 2 if not bool(torch.isfinite(g).all()) else 3
        self.h, self.g, self.u_prev, self.predicted = h, g, u_sent, o_hat
        return u, 0

    @torch.jit.export
    def warm(self, x: torch.Tensor) -> int:
        """Take in o_t of x with a zero command (warm-up); returns the verdict."""
        return self._advance(x[:, :self.obs_dim])

    @torch.jit.export
    def hold(self, x: torch.Tensor) -> int:
        """Take in the measured (l, v) of x with the predicted tip pose and a zero command; returns the verdict."""
        pose = self.predicted[:, self.p0:self.p1]
        return self._advance(torch.cat([x[:, :self.p0], pose, x[:, self.p1:self.obs_dim]], 1))

    @torch.jit.export
    def reset(self):
        """Zero every state: h, g, the previous command and the prediction."""
        self.h = torch.zeros_like(self.h)
        self.g = torch.zeros_like(self.g)
        self.u_prev = torch.zeros_like(self.u_prev)
        self.predicted = torch.zeros_like(self.predicted)

    def _advance(self, o: torch.Tensor) -> int:
        o_hat, h = self.dynamics(o, self.zero, self.h)
        if not bool(torch.isfinite(h).all()):
            return 3
        self.h, self.u_prev, self.predicted = h, self.zero, o_hat
        return 0


def script_control_step(dynamics, policy, u_max, constraint_mode, n_f, freeze=True):
    """TorchScript of ControlStep over two loaded (scripted) modules, for inference mode.

    freeze (the default) folds the weights and every attribute the step never changes into the
    graph (torch.jit.freeze): fewer attribute reads and no module calls per tick, and bit-identical
    results. optimize_for_inference is left out: its weight transposes change the order of the
    sums, and the closed loop drifts from the unfrozen output (1.7e-4 m/s within 500 ticks of the
    cpu preset, `benchmarks/control_latency.py --levers`) for a few percent.
    """
    if constraint_mode not in MODES:
        raise ValueError(f"unknown constraint mode {constraint_mode!r}; expected one of {MODES}")
    with warnings.catch_warnings():
        # TorchScript is the artifact format; recent torch flags torch.jit as deprecated at every call.
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.\w+` is deprecated", category=DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # the shape check is constant for (1, 9)
        constraint = torch.jit.trace(_Constraint(u_max, constraint_mode), torch.zeros(1, N_MOTORS, dtype=torch.float64),
                                     check_trace=False)  # the check imports torch.distributed: seconds
        step = torch.jit.script(ControlStep(dynamics, policy, constraint, n_f).eval())
        return torch.jit.freeze(step, preserved_attrs=["warm", "hold", "reset"]) if freeze else step


class NeuralController:
    """NeuralController(model_dir): reset(), step(o, ref_window) -> u (9,) [m/s], hold(l, v).

    `metadata` is the model directory's tdcr_core.artifacts.ModelMetadata, checked at load.
    """

    name = "neural"

    def __init__(self, model_dir, constraint_mode=DEFAULT_MODE, expect=None):
        dynamics, policy, self.metadata = load_controller_model(model_dir, expect)
        self.model_dir = str(model_dir)
        self.u_max = self.metadata.u_max
        self.n_f = self.metadata.n_f
        self.n_warmup = self.metadata.policy.n_warmup
        self.constraint_mode = constraint_mode
        self._step = script_control_step(dynamics, policy, self.u_max, constraint_mode, self.n_f)
        self._x = np.zeros((1, OBS_DIM + self.n_f * POSE_DIM), np.float32)  # the one input, shared with torch
        self._x_t = torch.from_numpy(self._x)
        self.reset()

    def reset(self):
        """Forget everything: h = 0, g = 0, u_{t-1} = 0; the next N_i ticks warm up again."""
        self._step.reset()
        self._predicted = False  # whether the model has predicted the coming tick
        self.ticks_observed = 0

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
        self._x[0, :OBS_DIM] = o
        self._x[0, OBS_DIM:] = ref[: self.n_f].reshape(-1)
        if not np.isfinite(self._x).all():
            what = "observation" if not np.isfinite(o).all() else "reference window"
            raise ValueError(f"{what} contains NaN or infinite values")
        with torch.inference_mode():
            if not self.ready:  # warm-up: the robot holds still while h takes in its state
                self._advanced(self._step.warm(self._x_t))
                return np.zeros(N_MOTORS)
            u, verdict = self._step(self._x_t)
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
            self._x[0, part] = value
        with torch.inference_mode():
            self._advanced(self._step.hold(self._x_t))

    def _advanced(self, verdict):
        if verdict:
            raise NonFiniteOutputError(f"{_NON_FINITE[verdict]} is not finite; commanding zero velocity")
        self._predicted = True
        self.ticks_observed += 1
