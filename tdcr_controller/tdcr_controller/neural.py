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

No rclpy here: the node and the in-process runner use this class the same way.
"""

import numpy as np
import torch

from tdcr_controller.artifacts import load_controller_model
from tdcr_controller.constraint import apply_constraint
from tdcr_controller.observation import N_MOTORS, OBS_DIM, POSE, POSE_DIM


class NonFiniteOutputError(RuntimeError):
    """The policy or the dynamics model produced NaN or infinity; send zero velocity."""


class NeuralController:
    """NeuralController(model_dir): reset(), step(o, ref_window) -> u (9,) [m/s], hold(l, v)."""

    name = "neural"

    def __init__(self, model_dir, constraint_mode="rescale", expect=None):
        self.dynamics, self.policy, self.metadata = load_controller_model(model_dir, expect)
        self.model_dir = str(model_dir)
        self.u_max = float(self.metadata["u_max"])
        self.n_f = int(self.metadata["n_f"])
        self.n_warmup = int(self.metadata["policy"]["n_warmup"])
        self.constraint_mode = constraint_mode
        apply_constraint(np.zeros(N_MOTORS), self.u_max, constraint_mode)  # refuses an unknown mode now
        self.reset()

    def reset(self):
        """Forget everything: h = 0, g = 0, u_{t-1} = 0; the next N_i ticks warm up again."""
        self._h = self.dynamics.initial_state(1)
        self._g = self.policy.initial_state(1)
        self._u_prev = torch.zeros(1, N_MOTORS)
        self._predicted = None  # the model's o_hat for the coming tick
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
        o_t = self._tensor(np.asarray(o, float), (OBS_DIM,), "observation")
        ref = np.asarray(ref_window, float)
        if ref.ndim != 2 or ref.shape[1] != POSE_DIM or ref.shape[0] < self.n_f:
            raise ValueError(f"reference window must have shape (>= {self.n_f}, {POSE_DIM}), got {ref.shape}")
        r_t = self._tensor(ref[: self.n_f], (self.n_f, POSE_DIM), "reference window")
        if not self.ready:  # warm-up: the robot holds still while h takes in its state
            self._advance(o_t, torch.zeros(1, N_MOTORS), self._g)
            return np.zeros(N_MOTORS)
        with torch.inference_mode():
            a, g = self.policy(self._h, self._u_prev, o_t, r_t, self._g)
        self._check_finite(a, "policy output")
        self._check_finite(g, "policy state")
        u = apply_constraint(a.double().numpy()[0], self.u_max, self.constraint_mode)
        self._advance(o_t, torch.from_numpy(u).float().unsqueeze(0), g)
        return u

    def hold(self, position, velocity):
        """Take in a tick answered with zero velocity whose tip pose is unknown (see module doc)."""
        if self._predicted is None:  # nothing to predict from yet: start over
            self.reset()
            return
        o = self._predicted.clone()
        o[0, 0:9] = self._tensor(np.asarray(position, float), (N_MOTORS,), "motor position")[0]
        o[0, 9:18] = self._tensor(np.asarray(velocity, float), (N_MOTORS,), "motor velocity")[0]
        self._advance(o, torch.zeros(1, N_MOTORS), self._g)

    def _advance(self, o_t, u_t, g):
        with torch.inference_mode():
            o_hat, h = self.dynamics(o_t, u_t, self._h)
        self._check_finite(h, "dynamics hidden state")
        predicted = o_t.clone()
        predicted[:, POSE] = o_hat[:, POSE]
        self._h, self._g, self._u_prev, self._predicted = h, g, u_t, predicted
        self.ticks_observed += 1

    @staticmethod
    def _tensor(array, shape, what):
        if array.shape != shape:
            raise ValueError(f"{what} must have shape {shape}, got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{what} contains NaN or infinite values")
        return torch.from_numpy(array).float().unsqueeze(0)

    @staticmethod
    def _check_finite(tensor, what):
        if not bool(torch.isfinite(tensor).all()):
            raise NonFiniteOutputError(f"{what} is not finite; commanding zero velocity")
