"""One recorded episode as arrays: the unit that datasets, training and evaluation exchange.

Row t holds o_t (observation at tick t, layout of tdcr_core.observation, SI units),
u_t (the constrained command sent after observing o_t, m/s) and r_t (the desired tip pose
[p, rotvec] that is the target for o_{t+1}). Tags describe where the episode came from
(for example day, trajectory, noise, source file) and must be JSON-serialisable.
"""

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from tdcr_core.observation import DT, N_MOTORS, OBS_DIM, POSE_DIM


@dataclass(frozen=True)
class Episode:
    """One episode's rows (module docstring), checked at construction: shapes, lengths, finite values."""

    obs: np.ndarray  # (T, 24) o_t
    cmd: np.ndarray  # (T, 9) u_t, applied after observing o_t
    ref: np.ndarray  # (T, 6) desired [p, rotvec], the target for o_{t+1}
    tags: dict = field(default_factory=dict)

    def __post_init__(self):
        name = self.tags.get("name", "episode") if isinstance(self.tags, dict) else "episode"
        if not isinstance(self.tags, dict) or not all(isinstance(k, str) for k in self.tags):
            raise TypeError(f"{name}: tags must be a dict with string keys")
        try:
            json.dumps(self.tags)
        except TypeError as error:
            raise TypeError(f"{name}: tags must be JSON-serialisable ({error})") from None
        length = None
        for label, width in (("obs", OBS_DIM), ("cmd", N_MOTORS), ("ref", POSE_DIM)):
            array = np.asarray(getattr(self, label))
            if not np.issubdtype(array.dtype, np.number):
                raise TypeError(f"{name}: {label} must be numeric, got dtype {array.dtype}")
            array = np.ascontiguousarray(array, dtype=np.float64)
            if array.ndim != 2 or array.shape[1] != width:
                raise ValueError(f"{name}: {label} must have shape (T, {width}), got {array.shape}")
            if length is None:
                length = array.shape[0]
            elif array.shape[0] != length:
                raise ValueError(
                    f"{name}: obs, cmd and ref must have the same length; obs has {length} rows, "
                    f"{label} has {array.shape[0]}"
                )
            bad = ~np.isfinite(array)
            if bad.any():
                row, col = np.argwhere(bad)[0]
                raise ValueError(
                    f"{name}: {label} has {int(bad.sum())} non-finite values (first at row {row}, column {col})"
                )
            object.__setattr__(self, label, array)
        if length < 2:
            raise ValueError(f"{name}: an episode needs at least 2 steps, got {length}")

    def __len__(self) -> int:
        return self.obs.shape[0]

    @property
    def duration(self) -> float:
        """Duration [s] covered by the rows (T * DT)."""
        return len(self) * DT


def content_hash(episodes: list[Episode]) -> str:
    """sha256 over the arrays and tags of a sequence of episodes, in order."""
    digest = hashlib.sha256()
    for episode in episodes:
        for array in (episode.obs, episode.cmd, episode.ref):
            digest.update(np.ascontiguousarray(array, dtype="<f8").tobytes())
        digest.update(json.dumps(episode.tags, sort_keys=True).encode())
    return digest.hexdigest()


def summarize(episodes: list[Episode]) -> dict:
    """A JSON-ready description of a sequence of episodes (counts, duration, tag values, hash)."""
    steps = sum(len(e) for e in episodes)
    tag_values = {}
    for episode in episodes:
        for key, value in episode.tags.items():
            if isinstance(value, (str, int, bool)):
                tag_values.setdefault(key, set()).add(value)
    return {
        "episodes": len(episodes),
        "steps": steps,
        "duration_s": round(steps * DT, 3),
        "tags": {k: sorted(v, key=str) for k, v in tag_values.items() if len(v) <= 50},
        "sha256": content_hash(episodes),
    }
