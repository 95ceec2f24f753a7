"""Learned dynamics of the TDCR (paper, "Dynamics Model"), read top to bottom.

    h_{t+1} = f(h_t, o_t, u_t),    delta_t = g(h_{t+1}),    o_{t+1} = o_t + delta_t

Inputs (o, u) are standardised and the output delta de-standardised inside the model, so
`step(o, u, h) -> (o_next, h_next)` works in SI units (layout of tdcr_core.observation).

Training on a window of N_i + N_r + 1 steps:
- warm-up: from h = 0, the true (o, u) of the first N_i steps update the hidden state; no
  gradient flows through the warm-up (the reference code detaches the hidden state after
  every warm-up step, which is the same as running it without a graph);
- auto-regressive phase: step 0 starts from the true o_{N_i}; each later step is fed the
  previous prediction and the logged command. The loss is the per-group weighted MSE of the
  N_r predictions, averaged over the steps.

Variants of the paper's ablation differ in three choices:
| variant      | cell | residual | observation fed back in the auto-regressive phase |
|--------------|------|----------|----------------------------------------------------|
| MultiResGRU  | GRU  | yes      | prediction, gradients flow through it ("grad")     |
| ResGRU       | GRU  | yes      | prediction, detached ("detach")                    |
| ResGRU_TF    | GRU  | yes      | true observation, teacher forcing ("teacher")      |
| MultiGRU     | GRU  | no       | prediction, with gradients                         |
| GRU          | GRU  | no       | true observation (neither residual nor observation channel) |
| MultiResLSTM | LSTM | yes      | prediction, with gradients                         |
| MultiResRNN  | tanh | yes      | prediction, with gradients                         |
| ResMLP       | MLP over the last N_i (o, u) | yes | prediction, with gradients (the window is its only memory) |
The feedback choice only shapes training; evaluation runs every variant auto-regressively.

Architecture (paper preset): 3 stacked LayerNorm-GRU cells of width 1024 plus a head
(Linear, LayerNorm, ELU, dropout, Linear -> 24). The paper's "4-layer RNN" counts the 3
recurrent layers and the head's hidden layer, as the reference code builds it (~17 M
parameters). The hidden state per sample is (layers, width); the LSTM stacks its hidden and
cell states as (2 * layers, width); ResMLP's state is its input window (N_i, 33).
"""

import numpy as np
import torch
from torch import nn

from tdcr_core.observation import LENGTHS, N_MOTORS, OBS_DIM, TIP_POSITION, TIP_ROTVEC, VELOCITIES, rotation_error

INPUT_DIM = OBS_DIM + N_MOTORS
GROUPS = {"l": LENGTHS, "v": VELOCITIES, "p": TIP_POSITION, "phi": TIP_ROTVEC}

# Loss weights of the reference code in its units (1/mm^2, 1/(mm/s)^2, 1/rad^2) and in SI:
# an error of e metres is 1000 e millimetres, so a weight per mm^2 becomes 1e6 times larger per m^2.
LOSS_WEIGHTS_MM = {"l": 0.8, "v": 0.08, "p": 0.0015, "phi": 12.0}
LOSS_WEIGHTS = {"l": 0.8e6, "v": 0.08e6, "p": 0.0015e6, "phi": 12.0}

# Smallest standard deviation per group (m, m/s, m, rad): channels that barely move in the
# training data are not blown up to large normalised values by noise.
STD_FLOOR = {"l": 1e-6, "v": 1e-6, "p": 1e-6, "phi": 1e-5}


# ----------------------------------------------------------------------------- normalisation
class Normalizer(nn.Module):
    """Mean and standard deviation of o, u and of the one-step delta o_{t+1} - o_t."""

    def __init__(self):
        super().__init__()
        for name, dim in (("obs", OBS_DIM), ("cmd", N_MOTORS), ("delta", OBS_DIM)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))

    @classmethod
    def from_episodes(cls, episodes: list) -> "Normalizer":
        """Statistics of a training split (a list of Episode), in float64, stored as float32."""
        if not episodes:
            raise ValueError("cannot compute normalisation statistics from an empty training split")
        obs = np.concatenate([e.obs for e in episodes])
        delta = np.concatenate([np.diff(e.obs, axis=0) for e in episodes])
        cmd = np.concatenate([e.cmd for e in episodes])
        norm = cls()
        commands = {"v": slice(0, N_MOTORS)}  # velocity units, floored like v
        for name, data, groups in (("obs", obs, GROUPS), ("delta", delta, GROUPS), ("cmd", cmd, commands)):
            getattr(norm, f"{name}_mean").copy_(torch.from_numpy(data.mean(axis=0)))
            getattr(norm, f"{name}_std").copy_(torch.from_numpy(_floored_std(data, groups)))
        return norm

    def inputs(self, o: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The standardised (o, u) side by side: the cells' input (B, 33)."""
        return torch.cat([(o - self.obs_mean) / self.obs_std, (u - self.cmd_mean) / self.cmd_std], dim=-1)

    def delta(self, normalised: torch.Tensor) -> torch.Tensor:
        """A one-step delta o_{t+1} - o_t in SI from the head's standardised output."""
        return normalised * self.delta_std + self.delta_mean

    def obs(self, normalised: torch.Tensor) -> torch.Tensor:
        """An observation in SI from the head's standardised output (the non-residual variants)."""
        return normalised * self.obs_std + self.obs_mean


def _floored_std(data, groups):
    """Per-channel std, at least 1% of its group's mean std and at least STD_FLOOR (velocity units for u)."""
    std = data.std(axis=0)
    for group, cols in groups.items():
        std[cols] = np.maximum(std[cols], max(0.01 * std[cols].mean(), STD_FLOOR[group]))
    return std


# ----------------------------------------------------------------------------- recurrent cells
def _init_linear_pair(x_net, h_net, blocks):
    """Xavier for input weights, orthogonal per gate block for recurrent weights, zero biases."""
    nn.init.xavier_uniform_(x_net.weight)
    nn.init.zeros_(x_net.bias)
    for block in h_net.weight.chunk(blocks, dim=0):
        nn.init.orthogonal_(block)
    nn.init.zeros_(h_net.bias)


class LayerNormGRUCell(nn.Module):
    """GRU cell with LayerNorm on the z, r and candidate pre-activations, dropout on the candidate."""

    def __init__(self, input_size: int, hidden: int, dropout: float):
        super().__init__()
        self.x_net = nn.Linear(input_size, 3 * hidden)
        self.h_net = nn.Linear(hidden, 3 * hidden)
        self.ln_z = nn.LayerNorm(hidden)
        self.ln_r = nn.LayerNorm(hidden)
        self.ln_n = nn.LayerNorm(hidden)
        self.dropout = nn.Dropout(dropout)
        _init_linear_pair(self.x_net, self.h_net, 3)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The next hidden state (B, hidden) from the input x (B, in) and h (B, hidden)."""
        x_z, x_r, x_n = self.x_net(x).chunk(3, dim=-1)
        h_z, h_r, h_n = self.h_net(h).chunk(3, dim=-1)
        z = torch.sigmoid(self.ln_z(x_z + h_z))
        r = torch.sigmoid(self.ln_r(x_r + h_r))
        n = self.dropout(torch.tanh(self.ln_n(x_n + r * h_n)))
        return (1.0 - z) * n + z * h


class LayerNormLSTMCell(nn.Module):
    """LSTM cell with LayerNorm on every gate pre-activation, dropout on the candidate."""

    def __init__(self, input_size: int, hidden: int, dropout: float):
        super().__init__()
        self.x_net = nn.Linear(input_size, 4 * hidden)
        self.h_net = nn.Linear(hidden, 4 * hidden)
        self.ln = nn.ModuleList([nn.LayerNorm(hidden) for _ in range(4)])
        self.dropout = nn.Dropout(dropout)
        _init_linear_pair(self.x_net, self.h_net, 4)
        with torch.no_grad():
            self.x_net.bias[hidden : 2 * hidden].fill_(1.0)  # forget gate starts open

    def forward(self, x: torch.Tensor, h: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The next (h, c), each (B, hidden)."""
        pre = (self.x_net(x) + self.h_net(h)).chunk(4, dim=-1)
        i = torch.sigmoid(self.ln[0](pre[0]))
        f = torch.sigmoid(self.ln[1](pre[1]))
        o = torch.sigmoid(self.ln[2](pre[2]))
        g = self.dropout(torch.tanh(self.ln[3](pre[3])))
        c_next = f * c + i * g
        return o * torch.tanh(c_next), c_next


class LayerNormRNNCell(nn.Module):
    """Elman cell h' = dropout(tanh(LayerNorm(W x + U h)))."""

    def __init__(self, input_size: int, hidden: int, dropout: float):
        super().__init__()
        self.x_net = nn.Linear(input_size, hidden)
        self.h_net = nn.Linear(hidden, hidden)
        self.ln = nn.LayerNorm(hidden)
        self.dropout = nn.Dropout(dropout)
        _init_linear_pair(self.x_net, self.h_net, 1)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The next hidden state (B, hidden)."""
        return self.dropout(torch.tanh(self.ln(self.x_net(x) + self.h_net(h))))


# ----------------------------------------------------------------------------- backbones
# A backbone maps the normalised input x_t (B, 33) and its state (B, *state_shape) to features
# (B, hidden) for the head and the next state. `advance` only updates the state (warm-up).
class StackedCells(nn.Module):
    """Stacked GRU or Elman cells; state (layers, hidden), features = the top layer's state."""

    def __init__(self, cell: type, hidden: int, layers: int, dropout: float):
        super().__init__()
        self.state_shape = (layers, hidden)
        self.cells = nn.ModuleList([cell(INPUT_DIM if k == 0 else hidden, hidden, dropout) for k in range(layers)])

    def forward(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(features for the head, next state)."""
        layers = []
        for k, cell in enumerate(self.cells):
            x = cell(x, state[:, k])
            layers.append(x)
        return x, torch.stack(layers, dim=1)

    def advance(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The next state only (warm-up)."""
        return self.forward(x, state)[1]


class StackedLSTM(nn.Module):
    """State (2 * layers, hidden): rows [0, layers) hold h, rows [layers, 2 * layers) hold c."""

    def __init__(self, hidden: int, layers: int, dropout: float):
        super().__init__()
        self.layers = layers
        self.state_shape = (2 * layers, hidden)
        self.cells = nn.ModuleList(
            [LayerNormLSTMCell(INPUT_DIM if k == 0 else hidden, hidden, dropout) for k in range(layers)]
        )

    def forward(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(features for the head, next state)."""
        hs = []
        cs = []
        for k, cell in enumerate(self.cells):
            x, c = cell(x, state[:, k], state[:, self.layers + k])
            hs.append(x)
            cs.append(c)
        return x, torch.stack(hs + cs, dim=1)

    def advance(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The next state only (warm-up)."""
        return self.forward(x, state)[1]


class WindowMLP(nn.Module):
    """MLP over the last `window` normalised inputs; the state is that window (oldest first)."""

    def __init__(self, hidden: int, layers: int, dropout: float, window: int):
        super().__init__()
        self.state_shape = (window, INPUT_DIM)
        blocks = []
        width = window * INPUT_DIM
        for _ in range(layers):
            blocks += [nn.Linear(width, hidden), nn.LayerNorm(hidden), nn.ELU(), nn.Dropout(dropout)]
            width = hidden
        self.net = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(features for the head, next state)."""
        window = self.advance(x, state)
        return self.net(window.flatten(1)), window

    def advance(self, x: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """The next state only (warm-up)."""
        return torch.cat([state[:, 1:], x.unsqueeze(1)], dim=1)


class Head(nn.Module):
    """Linear, LayerNorm, ELU, dropout, Linear -> 24: the backbone's features to a standardised output."""

    def __init__(self, hidden: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.ELU(), nn.Dropout(dropout), nn.Linear(hidden, OBS_DIM)
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """The standardised output (B, 24)."""
        return self.net(features)


# ----------------------------------------------------------------------------- the model
FEEDBACKS = ("grad", "detach", "teacher")
VARIANTS = {
    "MultiResGRU": dict(cell="gru", residual=True, feedback="grad"),
    "ResGRU": dict(cell="gru", residual=True, feedback="detach"),
    "ResGRU_TF": dict(cell="gru", residual=True, feedback="teacher"),
    "MultiGRU": dict(cell="gru", residual=False, feedback="grad"),
    "GRU": dict(cell="gru", residual=False, feedback="teacher"),
    "MultiResLSTM": dict(cell="lstm", residual=True, feedback="grad"),
    "MultiResRNN": dict(cell="rnn", residual=True, feedback="grad"),
    "ResMLP": dict(cell="mlp", residual=True, feedback="grad"),
}


class DynamicsModel(nn.Module):
    """One variant of the dynamics model (module docstring): normaliser, backbone and head."""

    def __init__(self, variant: str, hidden: int, layers: int, dropout: float, n_warmup: int,
                 normalizer: Normalizer | None = None):
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"unknown dynamics variant {variant!r}; expected one of {sorted(VARIANTS)}")
        if hidden < 1 or layers < 1 or n_warmup < 1 or not 0.0 <= dropout < 1.0:
            raise ValueError(
                f"need hidden >= 1, layers >= 1, n_warmup >= 1 and 0 <= dropout < 1; "
                f"got {hidden}, {layers}, {n_warmup}, {dropout}"
            )
        spec = VARIANTS[variant]
        self.variant = variant
        self.cell = spec["cell"]
        self.residual = spec["residual"]
        self.feedback = spec["feedback"]
        self.n_warmup = n_warmup
        self.normalizer = normalizer if normalizer is not None else Normalizer()
        if self.cell == "mlp":
            self.backbone = WindowMLP(hidden, layers, dropout, window=n_warmup)
        elif self.cell == "lstm":
            self.backbone = StackedLSTM(hidden, layers, dropout)
        else:
            cell = LayerNormGRUCell if self.cell == "gru" else LayerNormRNNCell
            self.backbone = StackedCells(cell, hidden, layers, dropout)
        self.head = Head(hidden, dropout)
        self.hidden_shape = tuple(self.backbone.state_shape)

    def initial_state(self, batch: int) -> torch.Tensor:
        """h_0 = 0 for a batch: (batch, *hidden_shape)."""
        ref = self.normalizer.obs_mean
        return torch.zeros((batch,) + self.hidden_shape, dtype=ref.dtype, device=ref.device)

    def step(self, o: torch.Tensor, u: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One tick in SI units: o (B, 24), u (B, 9), h (B, *hidden_shape) -> (o_next, h_next)."""
        features, h_next = self.backbone(self.normalizer.inputs(o, u), h)
        out = self.head(features)
        if self.residual:
            return o + self.normalizer.delta(out), h_next
        return self.normalizer.obs(out), h_next

    def warm_up(self, obs: torch.Tensor, cmd: torch.Tensor, h: torch.Tensor | None = None) -> torch.Tensor:
        """Hidden state after feeding the true (o_k, u_k), k < obs.shape[1], without a graph."""
        with torch.no_grad():
            if h is None:
                h = self.initial_state(obs.shape[0])
            for k in range(obs.shape[1]):
                h = self.backbone.advance(self.normalizer.inputs(obs[:, k], cmd[:, k]), h)
        return h

    def rollout(self, obs: torch.Tensor, cmd: torch.Tensor, feedback: str) -> torch.Tensor:
        """Warm up on the first N_i steps of a window, then predict the remaining ones.

        obs (B, W, 24), cmd (B, W, 9) with W = N_i + N_r + 1. Returns the predictions of
        obs[:, N_i + 1:], shape (B, N_r, 24).
        """
        if feedback not in FEEDBACKS:
            raise ValueError(f"unknown feedback {feedback!r}; expected one of {FEEDBACKS}")
        n_i = self.n_warmup
        n_r = obs.shape[1] - n_i - 1
        if n_r < 1:
            raise ValueError(f"a window needs more than N_i + 1 = {n_i + 1} steps, got {obs.shape[1]}")
        h = self.warm_up(obs[:, :n_i], cmd[:, :n_i])
        o = obs[:, n_i]
        predictions = []
        for j in range(n_r):
            o_next, h = self.step(o, cmd[:, n_i + j], h)
            predictions.append(o_next)
            if feedback == "grad":
                o = o_next
            elif feedback == "detach":
                o = o_next.detach()
            else:
                o = obs[:, n_i + j + 1]
        return torch.stack(predictions, dim=1)

    @torch.jit.unused
    def forward(self, obs: torch.Tensor, cmd: torch.Tensor) -> torch.Tensor:
        """The training rollout of this variant (see `rollout`)."""
        return self.rollout(obs, cmd, self.feedback)

    def describe(self) -> dict:
        """Variant, cell, residual, feedback, N_i, hidden shape and parameter count."""
        return {
            "variant": self.variant,
            "cell": self.cell,
            "residual": self.residual,
            "feedback": self.feedback,
            "n_warmup": self.n_warmup,
            "hidden_shape": list(self.hidden_shape),
            "parameters": sum(parameter.numel() for parameter in self.parameters()),
        }


def build_model(model_config: dict, n_warmup: int, normalizer: Normalizer | None = None) -> DynamicsModel:
    """The model a config's `model` section describes (keys variant, hidden, layers, dropout)."""
    known = {"variant", "hidden", "layers", "dropout"}
    unknown = set(model_config) - known
    if unknown:
        raise ValueError(f"unknown model config keys {sorted(unknown)}; expected {sorted(known)}")
    return DynamicsModel(
        model_config["variant"], int(model_config["hidden"]), int(model_config["layers"]),
        float(model_config["dropout"]), int(n_warmup), normalizer,
    )


def parameter_polynomial(variant: str, layers: int, n_warmup: int) -> np.ndarray:
    """Coefficients (a, b, c): a variant has a w^2 + b w + c trainable parameters at width w.
    Every layer's count is a quadratic in the width, so three narrow models give it exactly."""
    widths = (2, 3, 4)
    counts = [DynamicsModel(variant, w, layers, 0.0, n_warmup).describe()["parameters"] for w in widths]
    return np.rint(np.polyfit(widths, counts, 2)).astype(np.int64)


def matched_hidden(variant: str, hidden: int, layers: int, n_warmup: int, reference: str = "MultiResGRU") -> int:
    """The width at which `variant` has about as many parameters as `reference` at `hidden`.

    An ablation compares cells, not sizes: at one width an LSTM has 4/3 and a tanh RNN 1/3 of
    the GRU's recurrent parameters."""
    target = np.polyval(parameter_polynomial(reference, layers, n_warmup), hidden)
    widths = np.arange(1, 8 * hidden + 1)
    counts = np.polyval(parameter_polynomial(variant, layers, n_warmup), widths)
    return int(widths[np.argmin(np.abs(counts - target))])


def model_from_checkpoint(checkpoint: dict, device: str | torch.device = "cpu") -> DynamicsModel:
    """The trained model of a train_dynamics checkpoint (tdcr_training.checkpoints.load_checkpoint), in eval mode."""
    model = build_model(checkpoint["config"]["model"], checkpoint["config"]["train"]["n_warmup"])
    model.load_state_dict(checkpoint["model"])
    return model.to(device).eval()


# ----------------------------------------------------------------------------- loss and metrics
def prediction_loss(prediction: torch.Tensor, target: torch.Tensor,
                    weights: dict | None = None) -> tuple[torch.Tensor, dict]:
    """sum_g w_g * mean((pred_g - target_g)^2) over steps, batch and the group's channels (SI).

    Returns the scalar loss and the per-group weighted terms (detached) for logging.
    """
    weights = LOSS_WEIGHTS if weights is None else weights
    if set(weights) != set(GROUPS):
        raise ValueError(f"loss weights must name exactly the groups {sorted(GROUPS)}, got {sorted(weights)}")
    terms = {g: float(weights[g]) * (prediction[..., s] - target[..., s]).square().mean() for g, s in GROUPS.items()}
    total = sum(terms.values())
    return total, {g: t.detach() for g, t in terms.items()}


def pose_errors(prediction, target) -> tuple[np.ndarray, np.ndarray]:
    """Tip position error [m] (Euclidean) and geodesic rotation error [rad] per row (numpy or torch)."""
    prediction = _as_numpy(prediction).reshape(-1, OBS_DIM)
    target = _as_numpy(target).reshape(-1, OBS_DIM)
    position = np.linalg.norm(prediction[:, TIP_POSITION] - target[:, TIP_POSITION], axis=-1)
    return position, rotation_error(prediction[:, TIP_ROTVEC], target[:, TIP_ROTVEC])


def _as_numpy(x):
    return x.detach().cpu().double().numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype=float)
