"""Windows of recorded episodes as tensors: what the dynamics model trains and is evaluated on.

    sampler = WindowSampler(episodes, window=n_warmup + n_rollout + 1, stride=1, device="cpu")
    obs, cmd = sampler.batch(sampler.starts[:64])      # (64, window, 24), (64, window, 9)

A window is `window` consecutive rows of one episode (see tdcr_training.models: N_i warm-up
rows, then N_r predicted ones and the row they start from); windows never cross episode
boundaries, and episodes shorter than a window are left out (`skipped_episodes` counts them).
"""

import numpy as np
import torch

from tdcr_training.episode import Episode


class WindowSampler:
    """All episodes of a split in one tensor; a window is addressed by its first row."""

    def __init__(self, episodes: list[Episode], window: int, stride: int = 1, device: str | torch.device = "cpu"):
        usable = [e for e in episodes if len(e) >= window]
        if not usable:
            longest = max((len(e) for e in episodes), default=0)
            raise ValueError(
                f"no episode has the {window} steps a window needs (N_i + N_r + 1); longest has {longest}"
            )
        self.window = window
        self.skipped_episodes = len(episodes) - len(usable)
        offsets = np.cumsum([0] + [len(e) for e in usable])
        self.starts = np.concatenate(
            [np.arange(offset, offset + len(e) - window + 1, stride) for offset, e in zip(offsets, usable)]
        )
        self.obs = torch.from_numpy(np.concatenate([e.obs for e in usable])).float().to(device)
        self.cmd = torch.from_numpy(np.concatenate([e.cmd for e in usable])).float().to(device)
        self._steps = torch.arange(window, device=device)

    def __len__(self) -> int:
        return len(self.starts)

    def batch(self, starts: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(obs (B, W, 24), cmd (B, W, 9)) for window starts (array of row indices)."""
        rows = torch.as_tensor(starts, device=self.obs.device).unsqueeze(1) + self._steps
        return self.obs[rows], self.cmd[rows]

    def evenly_spaced(self, count: int) -> np.ndarray:
        """`count` window starts spread evenly over all of them (all of them if there are fewer)."""
        if count >= len(self.starts):
            return self.starts
        return self.starts[np.linspace(0, len(self.starts) - 1, count).round().astype(int)]
