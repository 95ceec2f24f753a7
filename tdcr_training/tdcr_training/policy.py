"""The recurrent neural control policy and its training objective (paper, "Neural Control Policy").

Policy (paper eq. policy):
    delta_a_t = pi(h_t, a_{t-1}, o_t, r_t),    a_t = a_{t-1} + delta_a_t,    u_t = constraint(a_t)
with
- h_t: the frozen dynamics model's hidden state before it has seen (o_t, u_t), either its last
  layer or all layers flattened (config `hidden_input`);
- a_{t-1}: the previous command as it was actually sent, i.e. the constrained u_{t-1}. Feeding the
  constrained command back keeps the residual bounded and equal to what the dynamics model saw
  (a raw action could drift outside the constraint's range without any effect on the robot);
- o_t: the observation, standardised with the dynamics model's normaliser;
- r_t: the next N_f desired poses [p, rotvec], expressed relative to the current tip pose
  (r - [p_t, phi_t]) and divided by the dynamics normaliser's pose standard deviation;
- its own GRU state g_t (the policy is recurrent: it can act as an observer over time).
delta_a is bounded by max_delta_fraction * u_max with a tanh.

Rotations in the reference and in the loss are compared as rotation-vector differences, as the
paper's loss does; the TDCR's tip rotations stay far from pi, where that difference is a good
approximation of the geodesic error. Evaluation reports the geodesic error.

Objective over a rollout of N_r steps through the frozen dynamics, discount lambda (step i has
weight w_i = lambda^i, normalised to sum to one so the scale does not depend on N_r):
    L = sum_i w_i [ mean_c (e_p,c / tol_p)^2 + mean_c (e_phi,c / tol_phi)^2 + mean_m (du_m / tol_du)^2
                    + mean_c (de_p,c / (DT tol_dp))^2 + mean_c (d2e_p,c / (DT^2 tol_d2p))^2 ]
with de_p and d2e_p the first and second differences of the position error over the ticks (the
last two terms only where their tolerances are set).
Every term is dimensionless: an error in SI units divided by a stated tolerance in the same
units (LossConfig), so each weight is 1 / tolerance^2 and a term equals one when every
component sits at its tolerance. The presets take the position tolerance from the noise floor
of the motion capture, the rotation tolerance as its rotation noise / sqrt(2) (at the noise
floor itself the policy trades tip rotation for position) and the command-change
tolerance as a share of u_max per tick; tdcr_training.loss_tradeoff says what a steady offset
costs against the command change that corrects it.
"""

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import nn

from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import DT, N_F, N_MOTORS, OBS_DIM, POSE_DIM, TIP_POSE, TIP_POSITION, TIP_ROTVEC, U_MAX

HIDDEN_INPUTS = ("last", "all")
ROTATION_AXES = ("all", "bending")


@dataclass
class PolicyConfig:
    """The network's size and inputs (config section `policy`)."""

    hidden: int = 1024  # width of the encoder and of the policy's GRU
    hidden_input: str = "last"  # which part of the dynamics hidden state the policy sees
    max_delta_fraction: float = 0.25  # |delta_a_i| <= this * u_max per tick

    def __post_init__(self):
        if self.hidden_input not in HIDDEN_INPUTS:
            raise ValueError(f"hidden_input must be one of {HIDDEN_INPUTS}, got {self.hidden_input!r}")
        if self.hidden < 1:
            raise ValueError(f"hidden must be positive, got {self.hidden}")
        if not 0 < self.max_delta_fraction <= 2:
            raise ValueError(f"max_delta_fraction must be in (0, 2], got {self.max_delta_fraction}")


@dataclass
class LossConfig:
    """The objective's discount and tolerances (config section `loss`; module docstring)."""

    discount: float = 0.98  # lambda
    position_tolerance: float = 2.0e-4  # [m] per axis: the simulated mocap's position noise (0.2 mm)
    # [rad] per axis: its rotation noise / sqrt(2) (0.141 deg), twice the weight at the noise floor,
    # where the policy trades tip rotation for position (docs/neural_policy.md)
    rotation_tolerance: float = float(np.radians(0.2) / np.sqrt(2))
    command_change_tolerance: float = U_MAX / 250  # [m/s per tick] per motor: full range in 5 s
    # [m/s] per axis: how fast the position error may change; a ring of amplitude A at f Hz costs
    # (2 pi f A / tol)^2 here against (A / tol_p)^2 as an error, so tol = 2 pi f_c tol_p charges
    # the rings above f_c more than the offsets. None: off.
    position_rate_tolerance: float | None = None
    # [m/s^2] per axis: the same for the error's second derivative, which charges a ring at f Hz
    # (2 pi f)^4 A^2: tol = (2 pi f_c)^2 tol_p charges the rings above f_c, and much less the
    # slower corrections of a settling error. None: off.
    position_acceleration_tolerance: float | None = None

    def __post_init__(self):
        for name in ("position_tolerance", "rotation_tolerance", "command_change_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"loss.{name} must be positive, got {getattr(self, name)}")
        for name in ("position_rate_tolerance", "position_acceleration_tolerance"):
            if getattr(self, name) is not None and not getattr(self, name) > 0:
                raise ValueError(f"loss.{name} must be positive or None, got {getattr(self, name)}")


class Policy(nn.Module):
    """pi(h, a_prev, o, r, g) -> (a, g_next) in physical units; the caller applies the constraint.

    Stateless in the TorchScript sense: the caller holds g. The normalisation is built in as
    buffers, so the scripted module takes and returns SI values.
    """

    def __init__(self, config: PolicyConfig, dynamics_hidden_shape, obs_mean, obs_std, u_max=U_MAX):
        super().__init__()
        shape = tuple(int(s) for s in dynamics_hidden_shape)
        if len(shape) != 2:
            raise ValueError(f"dynamics hidden state must be (layers, width) per sample, got {shape}")
        self.use_all_layers = config.hidden_input == "all"
        self.hidden_size = config.hidden
        self.u_max = float(u_max)
        self.pose_start, self.pose_stop = TIP_POSE.start, TIP_POSE.stop  # TorchScript takes ints, not slices
        self.max_delta = float(config.max_delta_fraction * u_max)
        h_features = shape[0] * shape[1] if self.use_all_layers else shape[1]
        obs_mean = torch.as_tensor(np.asarray(obs_mean, np.float32)).reshape(OBS_DIM)
        obs_std = torch.as_tensor(np.asarray(obs_std, np.float32)).reshape(OBS_DIM)
        if not bool(torch.all(obs_std > 0)):
            raise ValueError("observation standard deviations must be positive")
        self.register_buffer("obs_mean", obs_mean)
        self.register_buffer("obs_std", obs_std)
        self.register_buffer("pose_std", obs_std[TIP_POSE].clone())
        in_features = h_features + N_MOTORS + OBS_DIM + N_F * POSE_DIM
        width = config.hidden
        self.encoder = nn.Sequential(nn.Linear(in_features, width), nn.LayerNorm(width), nn.ELU())
        self.cell = nn.GRUCell(width, width)
        self.head = nn.Sequential(nn.LayerNorm(width), nn.Linear(width, width), nn.ELU(), nn.Linear(width, N_MOTORS))
        # Start close to "keep the previous command": small initial deltas.
        with torch.no_grad():
            self.head[-1].weight.mul_(0.01)
            self.head[-1].bias.zero_()

    @torch.jit.export
    def initial_state(self, batch: int = 1) -> torch.Tensor:
        """g_0 = 0 for a batch: (batch, hidden)."""
        return torch.zeros(batch, self.hidden_size, dtype=self.obs_mean.dtype, device=self.obs_mean.device)

    def forward(self, h_dyn: torch.Tensor, a_prev: torch.Tensor, o: torch.Tensor, r_window: torch.Tensor,
                g: torch.Tensor):
        """h_dyn (B, layers, width), a_prev (B, 9) [m/s], o (B, 24) SI, r_window (B, n_f, 6) [m, rad],
        g (B, hidden) -> raw action a (B, 9) [m/s] (unconstrained), g_next (B, hidden)."""
        if self.use_all_layers:
            h_feat = h_dyn.flatten(1)
        else:
            h_feat = h_dyn[:, -1]
        o_n = (o - self.obs_mean) / self.obs_std
        r_rel = (r_window - o[:, self.pose_start:self.pose_stop].unsqueeze(1)) / self.pose_std
        x = torch.cat([h_feat, a_prev / self.u_max, o_n, r_rel.flatten(1)], dim=1)
        g_next = self.cell(self.encoder(x), g)
        delta = self.max_delta * torch.tanh(self.head(g_next))
        return a_prev + delta, g_next


def rollout(policy: Policy, dynamics_step, h: torch.Tensor, o: torch.Tensor, u_prev: torch.Tensor,
            ref_windows: torch.Tensor, constraint_mode: str = "rescale", gain: torch.Tensor | None = None,
            delay: int = 0, sensing_noise: tuple[torch.Tensor, torch.Generator] | None = None
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the policy in closed loop with a differentiable dynamics model for N_r steps.

    dynamics_step(o, u, h) -> (o_next, h_next) in SI units (the frozen dynamics model).
    h (B, layers, width) warm hidden state, o (B, 24) the true observation o_t0, u_prev (B, 9)
    the command sent at t0 - 1, ref_windows (B, N_r, n_f, 6): window i is r_{t0+i}, whose first
    pose is the target for o_{t0+i+1}.
    Every action is constrained before it enters the dynamics, inside the graph. u_i is paired
    with o_i as in the dataset rows and in the neural controller; on the robot it acts from the
    next tick on (tdcr_core.timing), which the dynamics model learnt from the data.
    A robot that is not the model (ActuationConfig): `gain` (B, 1) scales every command as the
    dynamics model receives it (constrained again), and the model receives the command sent
    `delay` ticks earlier (u_prev before t0); the policy still sees, and is charged for, its own.
    `sensing_noise` (std (24,), generator): the policy sees each predicted observation with this
    Gaussian noise added (SensingConfig), the dynamics model and the loss the prediction itself.
    Returns predicted observations o_hat (B, N_r, 24) (o_hat[:, i] = o_{t0+i+1}) and the
    constrained commands u (B, N_r, 9).
    """
    g = policy.initial_state(o.shape[0])
    predictions, commands = [], []
    in_flight = [u_prev] * delay
    for i in range(ref_windows.shape[1]):
        seen = o
        if sensing_noise is not None:
            std, generator = sensing_noise
            seen = o + std.to(o) * torch.randn(o.shape, generator=generator).to(o)
        a, g = policy(h, u_prev, seen, ref_windows[:, i], g)
        u = apply_constraint(a, u_max=policy.u_max, mode=constraint_mode)
        in_flight.append(u)
        applied = in_flight.pop(0)
        if gain is not None:
            applied = apply_constraint(gain * applied, u_max=policy.u_max, mode=constraint_mode)
        o, h = dynamics_step(o, applied, h)
        predictions.append(o)
        commands.append(u)
        u_prev = u
    return torch.stack(predictions, 1), torch.stack(commands, 1)


def discount_weights(n_steps: int, discount: float) -> torch.Tensor:
    """lambda^i for i = 0 .. n_steps-1, normalised to sum to one."""
    if not 0 < discount <= 1:
        raise ValueError(f"discount must be in (0, 1], got {discount}")
    w = discount ** torch.arange(n_steps, dtype=torch.float64)
    return (w / w.sum()).float()


def policy_loss(o_hat: torch.Tensor, u: torch.Tensor, u_prev0: torch.Tensor, targets: torch.Tensor,
                loss: LossConfig) -> tuple[torch.Tensor, dict]:
    """Discounted tracking + command-change loss. o_hat (B, N, 24), u (B, N, 9), u_prev0 (B, 9),
    targets (B, N, 6) = desired pose for o_hat[:, i]. Returns (total, parts) with parts in
    reporting units for logging (mean position error mm, rotation error deg, rms du mm/s)."""
    weights = discount_weights(o_hat.shape[1], loss.discount).to(o_hat)
    pos_err = o_hat[..., TIP_POSITION] - targets[..., 0:3]
    rot_err = o_hat[..., TIP_ROTVEC] - targets[..., 3:6]
    du = u - torch.cat([u_prev0.unsqueeze(1), u[:, :-1]], dim=1)
    per_step = ((pos_err / loss.position_tolerance).pow(2).mean(-1)
                + (rot_err / loss.rotation_tolerance).pow(2).mean(-1)
                + (du / loss.command_change_tolerance).pow(2).mean(-1))
    if loss.position_rate_tolerance is not None or loss.position_acceleration_tolerance is not None:
        # The first predictions have no errors before them in the rollout: their differences are not charged.
        rate = torch.diff(pos_err, dim=1, prepend=pos_err[:, :1]) / DT
    if loss.position_rate_tolerance is not None:
        per_step = per_step + (rate / loss.position_rate_tolerance).pow(2).mean(-1)
    if loss.position_acceleration_tolerance is not None:
        acceleration = torch.diff(rate, dim=1, prepend=rate[:, 1:2]) / DT
        acceleration[:, :2] = 0.0
        per_step = per_step + (acceleration / loss.position_acceleration_tolerance).pow(2).mean(-1)
    total = (per_step * weights).sum(1).mean()
    with torch.no_grad():
        parts = {
            "pos_mm": float(pos_err.norm(dim=-1).mean()) * 1e3,
            "rot_deg": float(np.degrees(float(rot_err.norm(dim=-1).mean()))),
            "du_mm_s": float(du.pow(2).mean().sqrt()) * 1e3,
        }
    return total, parts


@dataclass
class ShiftConfig:
    """Random shifts of the reference during training (the paper's augmentation).

    Each sample's reference is moved towards the current tip pose by a random fraction in
    [0, 1] of the initial error, then given a constant bias (uniform in +-bias), a slow sine
    (amplitude up to sine_amplitude, frequency up to sine_max_hz, random phase and direction)
    and, with probability jump_rate per step, a random-walk jump of up to jump_size.
    """

    position_bias: float = 0.020  # m
    rotation_bias: float = 0.1  # rad
    sine_amplitude: float = 0.025  # m
    sine_max_hz: float = 0.25
    jump_rate: float = 0.002  # per step
    jump_size: float = 0.010  # m (rotation: jump_size * rotation_bias / position_bias)
    rotation_axes: str = "all"  # "bending": no rotation offset about the tip's own axis

    def __post_init__(self):
        if self.rotation_axes not in ROTATION_AXES:
            raise ValueError(f"rotation_axes must be one of {ROTATION_AXES}, got {self.rotation_axes!r}")


@dataclass
class ActuationConfig:
    """A robot that responds unlike the dynamics model, drawn per training sample (config section
    `actuation`): the model receives every command scaled by a gain uniform in [gain_min, gain_max]
    and sent 0 .. max_delay ticks earlier (uniform, per batch). A softer robot (a tip payload
    near buckling) moves more per tendon motion and rings at a lower frequency; a policy that
    tracks every draw keeps gain and delay margins the nominal model alone does not ask for.
    """

    gain_min: float = 1.0
    gain_max: float = 1.0
    max_delay: int = 0  # [ticks]

    def __post_init__(self):
        if not 0 < self.gain_min <= self.gain_max:
            raise ValueError(f"actuation needs 0 < gain_min <= gain_max, got {self.gain_min}, {self.gain_max}")
        if self.max_delay < 0:
            raise ValueError(f"actuation.max_delay must be >= 0, got {self.max_delay}")

    def draw(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor | None, int]:
        """Per-sample gains (batch, 1), or None when fixed at one, and the batch's delay [ticks]."""
        delay = int(torch.randint(self.max_delay + 1, (), generator=generator)) if self.max_delay else 0
        if self.gain_min == self.gain_max == 1.0:
            return None, delay
        gain = self.gain_min + (self.gain_max - self.gain_min) * torch.rand(batch, 1, generator=generator)
        return gain, delay


@dataclass
class SensingConfig:
    """What the policy sees of the dynamics model's predictions in training (config section
    `sensing`): the tip pose with the robot's measurement noise, drawn anew every step. On the
    robot the policy acts on measured poses; trained on noise-free predictions only, it may learn
    a feedback that only a noise-free pose would allow. 0: off."""

    tip_position_noise: float = 0.0  # [m] per axis
    tip_rotation_noise: float = 0.0  # [rad] per axis

    def __post_init__(self):
        for name in ("tip_position_noise", "tip_rotation_noise"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"sensing.{name} must be >= 0, got {getattr(self, name)}")

    def std(self) -> torch.Tensor | None:
        """Noise std (24,) per observation component, or None when off."""
        if self.tip_position_noise == self.tip_rotation_noise == 0.0:
            return None
        std = torch.zeros(OBS_DIM)
        std[TIP_POSITION] = self.tip_position_noise
        std[TIP_ROTVEC] = self.tip_rotation_noise
        return std


def reference_offsets(n_steps: int, rng: np.random.Generator, shift: ShiftConfig, dt: float = DT,
                      tip_axis: np.ndarray | None = None) -> np.ndarray:
    """Additive pose offsets (n_steps, 6) [m, rad] of one sample: bias + slow sine + jumps.

    With tip_axis (3,) (unit, base frame) the rotation offsets lose their component about it:
    tendons bend the sections but cannot twist the tip, so a twist offset is a target no
    command reaches, and chasing it costs position."""
    rot_per_m = shift.rotation_bias / shift.position_bias if shift.position_bias > 0 else 0.0
    t = np.arange(n_steps) * dt
    offset = np.empty((n_steps, POSE_DIM))
    offset[:, 0:3] = rng.uniform(-shift.position_bias, shift.position_bias, 3)
    offset[:, 3:6] = rng.uniform(-shift.rotation_bias, shift.rotation_bias, 3)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    freq = rng.uniform(0.0, shift.sine_max_hz)
    amplitude = rng.uniform(0.0, shift.sine_amplitude)
    offset[:, 0:3] += np.outer(amplitude * np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi)), direction)
    jumps = rng.random(n_steps) < shift.jump_rate
    if jumps.any():
        steps = np.zeros((n_steps, POSE_DIM))
        steps[jumps, 0:3] = rng.uniform(-shift.jump_size, shift.jump_size, (int(jumps.sum()), 3))
        steps[jumps, 3:6] = rot_per_m * rng.uniform(-shift.jump_size, shift.jump_size, (int(jumps.sum()), 3))
        offset += np.cumsum(steps, axis=0)
    if tip_axis is not None:
        offset[:, 3:6] -= np.outer(offset[:, 3:6] @ tip_axis, tip_axis)
    return offset


def shift_reference(sequence: np.ndarray, current_pose: np.ndarray, rng: np.random.Generator,
                    shift: ShiftConfig) -> np.ndarray:
    """Randomly shift one sample's reference sequence (n, 6); element k is the target for t0 + k + 1.

    The whole sequence first moves towards the tip pose at t0 (current_pose, (6,)) by a random
    fraction of the initial error, then gets the time-varying offsets of reference_offsets
    (with rotation_axes "bending", none about the tip's axis at t0).
    """
    sequence = np.asarray(sequence, float)
    current_pose = np.asarray(current_pose, float)
    towards = rng.uniform(0.0, 1.0) * (current_pose - sequence[0])
    tip_axis = None
    if shift.rotation_axes == "bending":
        tip_axis = Rotation.from_rotvec(current_pose[3:6]).apply([0.0, 0.0, 1.0])
    return sequence + towards + reference_offsets(len(sequence), rng, shift, tip_axis=tip_axis)


def sliding_windows(sequence: np.ndarray, n_windows: int, n_f: int = N_F) -> np.ndarray:
    """Windows (n_windows, n_f, 6) of a pose sequence: window i = sequence[i : i + n_f]."""
    sequence = np.asarray(sequence)
    if len(sequence) < n_windows + n_f - 1:
        raise ValueError(f"need {n_windows + n_f - 1} poses for {n_windows} windows, got {len(sequence)}")
    index = np.arange(n_windows)[:, None] + np.arange(n_f)[None, :]
    return sequence[index]
