"""The zero-net-extension constraint (paper eq. 1), one implementation for numpy and torch.

u = a - mean over each section of a, then limited to |u_i| <= u_max. The default mode
"rescale" scales the whole vector by min(1, u_max / max|u|), which keeps both invariants
exactly: every section sums to zero and every |u_i| <= u_max. The literal per-element clip
of the paper ("clip") breaks the zero sum when it saturates and is kept only as an option.
"""

from __future__ import annotations

import numpy as np

from tdcr_core.observation import N_MOTORS, U_MAX

MODES = ("rescale", "clip")
DEFAULT_MODE = "rescale"


def _is_torch(x):
    return type(x).__module__.startswith("torch")


def apply_constraint(a, u_max: float = U_MAX, mode: str = DEFAULT_MODE):
    """Constrain raw commands a (..., 9) [m/s] into actual commands u (same type and shape) [m/s].

    Works on numpy arrays and on torch tensors (differentiable). Raises ValueError for a
    wrong last dimension, a non-finite numpy input or an unknown mode; torch inputs are not
    checked for finiteness here, so training graphs stay free of host synchronisation.
    """
    if mode not in MODES:
        raise ValueError(f"unknown constraint mode {mode!r}; expected one of {MODES}")
    if not u_max > 0:
        raise ValueError(f"u_max must be positive, got {u_max}")
    if _is_torch(a):
        ops = _torch_ops(a)  # checks the shape before the reshape below
        return _constrain(a, u_max, mode, a.reshape(*a.shape[:-1], 3, 3), ops)
    a = np.asarray(a, dtype=float)
    if a.shape[-1:] != (N_MOTORS,):
        raise ValueError(f"command must have {N_MOTORS} elements in its last axis, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("command contains NaN or infinite values")
    if a.shape == (N_MOTORS,) and mode == "rescale":  # one command per control tick
        values = a.tolist()
        if max(map(abs, values)) <= _OVERFLOW_SAFE:
            return _rescale_one(values, u_max)
    peak = np.max(np.abs(a), axis=-1, keepdims=True)
    if np.any(peak > _OVERFLOW_SAFE):
        u = _constrain_huge(a, u_max, mode, peak)
    else:
        u = _constrain(a, u_max, mode, a.reshape(*a.shape[:-1], 3, 3), _NUMPY_OPS)
    return _exact_zero_sum(u, u_max) if mode == "rescale" else u


def _exact_zero_sum(u, u_max):
    """Centre a rescaled command once more, and bound it again. The first centring rounds to
    eps * |a|; when |a| is far above the centred values (a command of huge, nearly equal entries),
    the rescaling magnifies that rounding up to u_max and the section sums are no longer zero."""
    sections = u.reshape(*u.shape[:-1], 3, 3)
    u = (sections - sections.mean(-1, keepdims=True)).reshape(u.shape)
    return u * (u_max / np.maximum(np.max(np.abs(u), axis=-1, keepdims=True), u_max))


def _centre(values):
    """Each section's values minus their mean, summed and divided as numpy's mean does."""
    out = []
    for i in range(0, N_MOTORS, 3):
        a, b, c = values[i:i + 3]
        mean = (a + b + c) / 3.0
        out += (a - mean, b - mean, c - mean)
    return out


def _rescale_one(values, u_max):
    """The "rescale" mode of one finite command (9 floats, none huge): the array path's operations
    in the same order, so the same bits, in plain floats (numpy's per-call cost is most of a
    (9,) vector's)."""
    centred = _centre(values)
    scale = u_max / max(max(map(abs, centred)), u_max)
    u = _centre([v * scale for v in centred])
    scale = u_max / max(max(map(abs, u)), u_max)
    return np.array([v * scale for v in u])


# Above this magnitude the section mean of a finite command can overflow to inf (and then NaN).
_OVERFLOW_SAFE = 1e100


def _constrain_huge(a, u_max, mode, peak):
    """The constraint of a command with absurdly large entries, computed on a copy scaled by s:
    centring is linear, so centred(a) = centred(s a) / s, and both modes saturate there."""
    s = np.where(peak > _OVERFLOW_SAFE, 1.0 / peak, 1.0)
    scaled = a * s
    sections = scaled.reshape(*a.shape[:-1], 3, 3)
    centred = (sections - sections.mean(-1, keepdims=True)).reshape(a.shape)
    if mode == "clip":
        with np.errstate(over="ignore"):  # an overflow to +-inf is clipped to +-u_max
            return np.clip(centred / s, -u_max, u_max)
    return centred * (u_max / np.maximum(np.max(np.abs(centred), axis=-1, keepdims=True), u_max * s))


class _NUMPY_OPS:
    clip = staticmethod(np.clip)

    @staticmethod
    def amax_abs(u):
        """Largest |u_i| over the last axis, shape (..., 1)."""
        return np.max(np.abs(u), axis=-1, keepdims=True)

    @staticmethod
    def at_least(x, bound):
        """Elementwise max(x, bound)."""
        return np.maximum(x, bound)


def _torch_ops(a):
    import torch

    class _Ops:
        clip = staticmethod(torch.clamp)

        @staticmethod
        def amax_abs(u):
            return u.abs().amax(dim=-1, keepdim=True)

        @staticmethod
        def at_least(x, bound):
            return torch.clamp(x, min=bound)

    if a.shape[-1] != N_MOTORS:
        raise ValueError(f"command must have {N_MOTORS} elements in its last axis, got shape {tuple(a.shape)}")
    return _Ops


def _constrain(a, u_max, mode, sections, ops):
    centred = (sections - sections.mean(-1, keepdims=True)).reshape(a.shape)
    if mode == "clip":
        return ops.clip(centred, -u_max, u_max)
    # scale = min(1, u_max / peak), written so that an all-zero command has a finite gradient.
    scale = u_max / ops.at_least(ops.amax_abs(centred), u_max)
    return centred * scale
