"""The torque-curve representation the optimiser searches over: keys at shared times for both
shoulders, zero-slope cubic Hermite segments between them (:func:`eval_keys`, :class:`TorqueKeys`)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List

import numpy as np

from ..params import HANDS
from ..torque import SampledTorque


def eval_keys(times_s: np.ndarray, values: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Zero-slope cubic Hermite ("smoothstep") through keys, constant outside.

    ``times_s`` (m,) strictly increasing, ``values`` (..., m, 2), ``t_s`` (n,) -> (..., n, 2).
    """
    times_s = np.asarray(times_s, dtype=float)
    values = np.asarray(values, dtype=float)
    t = np.asarray(t_s, dtype=float)
    m = times_s.size
    if m == 1:
        return np.broadcast_to(values[..., :1, :], values.shape[:-2] + (t.size, 2)).copy()
    tc = np.clip(t, times_s[0], times_s[-1])
    i = np.clip(np.searchsorted(times_s, tc, side="right") - 1, 0, m - 2)
    s = (tc - times_s[i]) / (times_s[i + 1] - times_s[i])
    w = (s * s * (3.0 - 2.0 * s))[:, None]
    v0 = values[..., i, :]
    v1 = values[..., i + 1, :]
    return v0 + (v1 - v0) * w


@dataclass
class TorqueKeys:
    """Keys of both shoulders' torque curves at shared times.

    ``times_s`` (m,), ``values_nm`` (m, 2) = (L, R), ``states`` (m,) the state each key belongs
    to (the key ends that state's interval or lies inside it).
    """

    times_s: np.ndarray
    values_nm: np.ndarray
    states: List[str]

    @classmethod
    def single(cls, time_s: float, value_nm, state: str = "") -> "TorqueKeys":
        return cls(np.array([float(time_s)]), np.asarray(value_nm, dtype=float).reshape(1, 2), [state])

    def copy(self) -> "TorqueKeys":
        return TorqueKeys(self.times_s.copy(), self.values_nm.copy(), list(self.states))

    def __call__(self, t_s) -> np.ndarray:
        return eval_keys(self.times_s, self.values_nm, np.atleast_1d(np.asarray(t_s, dtype=float)))

    def truncated(self, t_end_s: float, state: str = "") -> "TorqueKeys":
        """Keys before ``t_end_s``, plus a key at ``t_end_s`` with the curve's value there (the
        curve up to the last kept key is unchanged; after it, it eases to that value)."""
        v_end = self(t_end_s)[0]
        keep = self.times_s < t_end_s - 1e-9
        times = np.append(self.times_s[keep], t_end_s)
        values = np.vstack([self.values_nm[keep], v_end])
        states = [s for s, k in zip(self.states, keep) if k] + [state]
        if times.size >= 2 and times[-1] - times[-2] < 1e-9:
            times, values, states = times[:-1], values[:-1], states[:-1]
        return TorqueKeys(times, values, states)

    def extended(self, times_s, values_nm, state: str) -> "TorqueKeys":
        times_s = np.asarray(times_s, dtype=float)
        return TorqueKeys(np.append(self.times_s, times_s), np.vstack([self.values_nm, values_nm]),
                          self.states + [state] * times_s.size)

    def sampled(self, t0_s: float, t1_s: float, dt_s: float) -> SampledTorque:
        """A :class:`SampledTorque` with a sample on every simulation step from t0 to t1."""
        n = int(round((t1_s - t0_s) / dt_s))
        t = t0_s + np.arange(n + 1) * dt_s
        return SampledTorque(t, self(t))

    def fcurve_keys(self, hand: str) -> List[Dict[str, object]]:
        """Blender F-curve keys for ``hand``'s torque that reproduce the curve exactly.

        Each key: ``time_s``, ``value_nm``, ``handle_left`` and ``handle_right`` as (time_s,
        value_nm) (flat, a third of the way to the neighbouring key; use handle type 'FREE' or
        'ALIGNED' and interpolation 'BEZIER'), and ``state``.  Extrapolation is constant.
        """
        j = HANDS.index(hand)
        out = []
        t, v = self.times_s, self.values_nm[:, j]
        for i in range(t.size):
            left = (t[i] - (t[i] - t[i - 1]) / 3.0) if i > 0 else t[i] - 0.05
            right = (t[i] + (t[i + 1] - t[i]) / 3.0) if i + 1 < t.size else t[i] + 0.05
            out.append({"time_s": float(t[i]), "value_nm": float(v[i]),
                        "handle_left": (float(left), float(v[i])),
                        "handle_right": (float(right), float(v[i])), "state": self.states[i]})
        return out

    def as_dict(self) -> Dict[str, object]:
        return {"times_s": self.times_s.tolist(), "values_nm": self.values_nm.tolist(), "states": list(self.states)}
