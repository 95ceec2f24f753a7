"""Excitation for data collection (paper, "Dataset"): control or reference noise that switches
at 1 Hz, at 5 Hz or at random (exponentially distributed) times.

The noise is piecewise constant in time: a new Gaussian value at every switch, held until the
next. Steps held for a second show the robot's step responses; short holds (5 Hz, or random
holds of tens of milliseconds) act like impulses. It is a function of time drawn from the
seed, so the same episode gets the same noise, and the reference previews upcoming steps.

- control noise: an offset (9,) [m/s] added to the controller's raw command; the caller applies
  the zero-net-extension constraint again (only the zero-sum part moves the robot).
- reference noise: a position offset (3,) [m] and a rotation (3,) [rad, rotation vector, base
  frame] applied to every reference pose: p + dp, exp(dphi) R.

    excitation = from_tags({"kind": "reference", "frequency": "5Hz", "position_amplitude": 0.005,
                            "rotation_amplitude": 0.03}, seed=7)
    u = apply_constraint(excitation.command(t, u))
    window = excitation.reference(t, window)
"""

import numpy as np
from scipy.spatial.transform import Rotation

from tdcr_core.observation import DT, N_MOTORS

KINDS = ("control", "reference")
FREQUENCIES = {"1Hz": 1.0, "5Hz": 5.0}
STOCHASTIC = "stochastic"


class Excitation:
    """Piecewise-constant Gaussian noise on the commands or on the reference (module docstring)."""

    def __init__(self, kind, frequency, amplitude=0.0, position_amplitude=0.0, rotation_amplitude=0.0,
                 mean_hold=0.2, seed=0, dt=DT):
        if kind not in KINDS:
            raise ValueError(f"excitation kind must be one of {KINDS}, got {kind!r}")
        if frequency != STOCHASTIC and frequency not in FREQUENCIES:
            raise ValueError(f"frequency must be one of {tuple(FREQUENCIES) + (STOCHASTIC,)}, got {frequency!r}")
        for name, value in (("amplitude", amplitude), ("position_amplitude", position_amplitude),
                            ("rotation_amplitude", rotation_amplitude), ("mean_hold", mean_hold)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        if frequency == STOCHASTIC and not mean_hold > 0:
            raise ValueError("stochastic excitation needs mean_hold > 0")
        self.kind = kind
        self.frequency = frequency
        self.scale = (np.full(N_MOTORS, float(amplitude)) if kind == "control" else
                      np.array([position_amplitude] * 3 + [rotation_amplitude] * 3, float))
        self.mean_hold = float(mean_hold)
        self.seed = seed
        self.dt = float(dt)
        self.reset()

    def reset(self):
        """Start the noise sequence over (the same sequence as after construction)."""
        self._rng = np.random.default_rng([int(self.seed), 2])
        self._switches = np.zeros(1)  # switch times [s], increasing; value k holds from switch k
        self._values = self._draw(1)

    def _draw(self, n):
        return self._rng.standard_normal((n, self.scale.size)) * self.scale

    def _extend(self, until):
        while self._switches[-1] <= until:
            if self.frequency == STOCHASTIC:
                holds = np.maximum(self._rng.exponential(self.mean_hold, 64), self.dt)
                self._switches = np.concatenate([self._switches, self._switches[-1] + np.cumsum(holds)])
            else:
                count = len(self._switches) + np.arange(64)
                self._switches = np.concatenate([self._switches, count / FREQUENCIES[self.frequency]])
            self._values = np.concatenate([self._values, self._draw(64)])

    def offset(self, t):
        """Noise value(s) at time(s) t: (..., 9) for control, (..., 6) [dp, dphi] for reference."""
        t = np.maximum(np.asarray(t, float), 0.0)
        self._extend(float(np.max(t)))
        if self.frequency == STOCHASTIC:
            index = np.searchsorted(self._switches, t, side="right") - 1
        else:  # counted, not summed, so switches fall exactly on multiples of the period
            index = np.floor(t * FREQUENCIES[self.frequency] + 1e-9).astype(int)
        return self._values[index]

    def command(self, t, u):
        """The raw command u (9,) plus control noise at time t (reference noise: u unchanged)."""
        if self.kind != "control":
            return np.asarray(u, float)
        return np.asarray(u, float) + self.offset(t)

    def reference(self, t, window):
        """The window (n, 6) published at time t with reference noise (control noise: unchanged)."""
        window = np.asarray(window, float)
        if self.kind != "reference":
            return window
        noise = self.offset(t + self.dt * np.arange(1, len(window) + 1))
        rotation = Rotation.from_rotvec(noise[:, 3:]) * Rotation.from_rotvec(window[:, 3:])
        return np.concatenate([window[:, :3] + noise[:, :3], rotation.as_rotvec()], -1)


def from_tags(noise, seed=0):
    """An Excitation from an episode's noise tags (campaign): kind, frequency and amplitudes;
    returns None for kind "none"."""
    noise = dict(noise)
    kind = noise.pop("kind", None)
    if kind == "none":
        return None
    if "frequency" not in noise:
        raise ValueError("noise tags need a frequency")
    known = {"frequency", "amplitude", "position_amplitude", "rotation_amplitude", "mean_hold"}
    unknown = set(noise) - known
    if unknown:
        raise ValueError(f"unknown noise tags {sorted(unknown)}")
    return Excitation(kind, seed=seed, **noise)
