"""Open-loop torque sources: sampled torque curves (low-level control, paper section 4.1)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SampledTorque:
    """Shoulder torques sampled at ``times_s`` (n,), values ``torques_nm`` (n, 2) = (L, R).

    Between samples the torque is interpolated linearly; outside, the end values hold.  The
    simulator evaluates it once, vectorised, on its own step grid.
    """

    times_s: np.ndarray
    torques_nm: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=float)
        u = np.asarray(self.torques_nm, dtype=float)
        if t.ndim != 1 or u.shape != (t.size, 2):
            raise ValueError(f"torques_nm must have shape ({t.size}, 2) for {t.size} times, got {u.shape}")
        if t.size == 0:
            raise ValueError("SampledTorque needs at least one sample")
        if not np.all(np.isfinite(t)):
            raise ValueError("SampledTorque times_s contain NaN or infinity")
        bad = ~np.isfinite(u)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(
                f"torque for shoulder {'LR'[j]} at t={t[i]:.4f} s is {u[i, j]!r} (not a finite number)")
        if np.any(np.diff(t) <= 0):
            raise ValueError("SampledTorque times_s must be strictly increasing")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "torques_nm", u)

    def at(self, times_s) -> np.ndarray:
        """Torques (len(times_s), 2) at the given times."""
        times_s = np.asarray(times_s, dtype=float)
        return np.stack([np.interp(times_s, self.times_s, self.torques_nm[:, j]) for j in range(2)], axis=-1)
