"""Sparse Bezier key sets for torque curves, exactly as Blender's F-curves evaluate them.

The bake writes a controller's shoulder torques as F-curves the animator can edit (the paper's
low-level control, section 4.1, edits "the control points of a B-spline curve approximating the
trajectories of the joint torques").  Blender's F-curve is a chain of cubic Bezier segments: the
segment from key ``k`` to key ``k+1`` has control points ``P0 = key_k``, ``P1 = right handle of
key_k``, ``P2 = left handle of key_k+1``, ``P3 = key_k+1`` in (time, value), and Blender
evaluates it at time ``t`` by solving ``x(u) = t`` for the curve parameter ``u`` (its
``findzero``/``solve_cubic``) and returning ``y(u)``, after clamping handles that reach past the
neighbouring key (``BKE_fcurve_correct_bezpart``).  :func:`evaluate_bezier` does the same in
numpy (any x-monotone handles).

:func:`fit_bezier` fits keys placed at sample times with handles one third of the way to the
neighbouring key in time, ``handle = key +- (h/3, slope * h/3)``.  With those handles ``x(u)`` is
linear in ``u``, so Blender's curve is exactly the cubic Hermite spline with the keys' values and
slopes, and the least-squares problem is linear.  Keys are inserted greedily at the worst-error
sample of every segment that exceeds the tolerance (at its middle sample when the worst one lies
within a quarter of the segment from its end), the values and slopes refitted (sparse
least squares, one slope on each side of a key, with a small penalty on their difference),
until every sample is within ``tolerance_nm``.  The
handles are written with ``handle_left_type = handle_right_type = 'FREE'`` so Blender keeps
them as given.

Keys are at sample times in seconds; the Blender side converts to frames (``frame = t * fps``,
scaling handle times by the same factor, values unchanged).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional, Tuple

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla


#: Default torque tolerance (N m) for baked torque F-curves: over the first swing of the demo row
#: the open-loop replay of keys fitted at this tolerance stays within 0.001 cm of the controller's
#: palm paths (bench/bench_ml_replay.py), with about 42 keys per second per shoulder.
DEFAULT_TORQUE_TOLERANCE_NM = 0.05


@dataclass(frozen=True)
class BezierKeys:
    """One F-curve: ``times_s`` (k,), ``values`` (k,), ``left_handles`` and ``right_handles``
    (k, 2) as (time_s, value); ``tolerance`` and the ``max_error`` reached on the fitted samples
    (same units as the values)."""

    times_s: np.ndarray
    values: np.ndarray
    left_handles: np.ndarray
    right_handles: np.ndarray
    tolerance: float = 0.0
    max_error: float = 0.0

    def __len__(self) -> int:
        return int(self.times_s.size)

    def evaluate(self, t) -> np.ndarray:
        return evaluate_bezier(self.times_s, self.values, self.left_handles, self.right_handles, t)

    def with_key_value(self, index: int, value: float) -> "BezierKeys":
        """The curve with key ``index`` moved to ``value``, its handles moving with it (what
        grabbing a key in Blender's Graph Editor does)."""
        dv = float(value) - float(self.values[index])
        values = self.values.copy(); values[index] = value
        left = self.left_handles.copy(); left[index, 1] += dv
        right = self.right_handles.copy(); right[index, 1] += dv
        return replace(self, values=values, left_handles=left, right_handles=right)

    def as_dict(self):
        return {"times_s": self.times_s.tolist(), "values": self.values.tolist(),
                "left_handles": self.left_handles.tolist(), "right_handles": self.right_handles.tolist(),
                "tolerance": self.tolerance, "max_error": self.max_error}

    @classmethod
    def from_dict(cls, d) -> "BezierKeys":
        return cls(np.asarray(d["times_s"], float), np.asarray(d["values"], float),
                   np.asarray(d["left_handles"], float).reshape(-1, 2),
                   np.asarray(d["right_handles"], float).reshape(-1, 2),
                   float(d.get("tolerance", 0.0)), float(d.get("max_error", 0.0)))


# -- evaluation (Blender's algorithm) -----------------------------------------------------------
def _correct_bezpart(x0, x1, x2, x3, y0, y1, y2, y3):
    """BKE_fcurve_correct_bezpart: shorten handles whose time extent overlaps (vectorised)."""
    h1x, h1y = x0 - x1, y0 - y1
    h2x, h2y = x3 - x2, y3 - y2
    length = x3 - x0
    len1 = np.abs(h1x)
    len2 = np.abs(h2x)
    bad = (len1 + len2 > length) & (len1 + len2 > 0)
    if np.any(bad):
        fac = np.where(bad, length / np.where(bad, len1 + len2, 1.0), 1.0)
        x1 = np.where(bad, x0 - fac * h1x, x1)
        y1 = np.where(bad, y0 - fac * h1y, y1)
        x2 = np.where(bad, x3 - fac * h2x, x2)
        y2 = np.where(bad, y3 - fac * h2y, y2)
    return x1, x2, y1, y2


def _bezier(p0, p1, p2, p3, u):
    v = 1.0 - u
    return v * v * v * p0 + 3.0 * v * v * u * p1 + 3.0 * v * u * u * p2 + u * u * u * p3


def evaluate_bezier(key_times, key_values, left_handles, right_handles, t) -> np.ndarray:
    """Evaluate a Bezier F-curve at times ``t`` like Blender: constant extrapolation, handles
    corrected, ``x(u) = t`` solved for ``u`` in [0, 1] (bracketed Newton, to 1e-13 of the
    segment), value ``y(u)``."""
    kt = np.asarray(key_times, dtype=float)
    kv = np.asarray(key_values, dtype=float)
    lh = np.asarray(left_handles, dtype=float).reshape(-1, 2)
    rh = np.asarray(right_handles, dtype=float).reshape(-1, 2)
    t = np.asarray(t, dtype=float)
    flat = np.atleast_1d(t).ravel()
    out = np.empty(flat.shape)
    if kt.size == 1:
        out[:] = kv[0]
        return out.reshape(t.shape)
    before = flat <= kt[0]
    after = flat >= kt[-1]
    out[before] = kv[0]
    out[after] = kv[-1]
    inside = ~(before | after)
    tq = flat[inside]
    seg = np.clip(np.searchsorted(kt, tq, side="right") - 1, 0, kt.size - 2)
    x0, x3 = kt[seg], kt[seg + 1]
    y0, y3 = kv[seg], kv[seg + 1]
    x1, y1 = rh[seg, 0], rh[seg, 1]
    x2, y2 = lh[seg + 1, 0], lh[seg + 1, 1]
    x1, x2, y1, y2 = _correct_bezpart(x0, x1, x2, x3, y0, y1, y2, y3)
    # solve x(u) = tq: x is monotone on [0, 1] after the correction
    lo = np.zeros_like(tq)
    hi = np.ones_like(tq)
    h = x3 - x0
    u = (tq - x0) / h
    for _ in range(60):
        xu = _bezier(x0, x1, x2, x3, u) - tq
        lo = np.where(xu < 0, u, lo)
        hi = np.where(xu >= 0, u, hi)
        v = 1.0 - u
        dx = 3.0 * (v * v * (x1 - x0) + 2.0 * v * u * (x2 - x1) + u * u * (x3 - x2))
        with np.errstate(divide="ignore", invalid="ignore"):
            un = u - xu / dx
        bad = ~np.isfinite(un) | (un <= lo) | (un >= hi)
        un = np.where(bad, 0.5 * (lo + hi), un)
        done = np.abs(un - u) < 1e-14
        u = un
        if np.all(done):
            break
    out[inside] = _bezier(y0, y1, y2, y3, u)
    return out.reshape(t.shape)


# -- fitting ------------------------------------------------------------------------------------
def _hermite_design(t, key_t):
    """Sparse design matrix (n, 3k) of the cubic Hermite spline with knots ``key_t`` and a
    slope on each side of every key: unknowns (v_0, mL_0, mR_0, v_1, mL_1, mR_1, ...).  The
    segment from key j to j+1 uses v_j, mR_j, v_j+1, mL_j+1."""
    k = key_t.size
    seg = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, k - 2)
    h = key_t[seg + 1] - key_t[seg]
    u = (t - key_t[seg]) / h
    u2, u3 = u * u, u * u * u
    cols = np.stack([3 * seg, 3 * seg + 2, 3 * seg + 3, 3 * seg + 4], axis=1)
    vals = np.stack([2 * u3 - 3 * u2 + 1, (u3 - 2 * u2 + u) * h, -2 * u3 + 3 * u2, (u3 - u2) * h], axis=1)
    rows = np.repeat(np.arange(t.size), 4)
    return sps.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(t.size, 3 * k)), seg


def _solve(t, y, key_idx, ridge, smooth):
    """Least-squares key values and slopes.  Least squares (rather than keys interpolating the
    samples) keeps the residual orthogonal to every key's basis functions, so the fit's error
    averages out locally: what an open-loop replay integrates twice."""
    key_t = t[key_idx]
    A, seg = _hermite_design(t, key_t)
    k = key_t.size
    h_mean = (t[-1] - t[0]) / max(k - 1, 1)
    # penalties (weights relative to one sample): ``smooth`` on the slope jump at each key
    # (prefers aligned handles where the data allows), ``ridge`` on the slopes (keeps segments
    # without interior samples well posed)
    j = np.arange(k)
    D = sps.csr_matrix((np.tile([1.0, -1.0], k), (np.repeat(j, 2), np.stack([3 * j + 1, 3 * j + 2], 1).ravel())),
                       shape=(k, 3 * k)) * (smooth * h_mean)
    R = sps.diags(np.tile([0.0, 1.0, 1.0], k)) * (ridge * h_mean)
    AtA = (A.T @ A + D.T @ D + R.T @ R).tocsc()
    x = spla.spsolve(AtA, A.T @ y)
    if not np.all(np.isfinite(x)):  # pragma: no cover
        x = spla.lsqr(sps.vstack([A, D, R]), np.concatenate([y, np.zeros(D.shape[0] + R.shape[0])]))[0]
    return x[0::3], x[1::3], x[2::3], A @ x, seg


def fit_bezier(times_s, values, tolerance: float, max_keys: Optional[int] = None,
               ridge: float = 1e-4, smooth: float = 1e-2) -> BezierKeys:
    """Fit a sparse Bezier key set to samples ``values`` at ``times_s`` so that every sample is
    within ``tolerance`` (same units as ``values``).  Keys sit at sample times; see the module
    docstring for the handles.  ``max_keys`` caps the key count (the tolerance may then be
    missed; ``max_error`` says by how much)."""
    t = np.asarray(times_s, dtype=float).ravel()
    y = np.asarray(values, dtype=float).ravel()
    if t.size != y.size:
        raise ValueError(f"times_s ({t.size}) and values ({y.size}) differ in length")
    if t.size == 0:
        raise ValueError("fit_bezier needs at least one sample")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError("fit_bezier: samples must be finite")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("fit_bezier: times_s must be strictly increasing")
    if not (tolerance > 0 and np.isfinite(tolerance)):
        raise ValueError(f"tolerance must be positive, got {tolerance!r}")
    n = t.size
    if n == 1:
        v = np.array([y[0]])
        hnd = np.array([[t[0], y[0]]])
        return BezierKeys(t.copy(), v, hnd.copy(), hnd.copy(), float(tolerance), 0.0)
    cap = n if max_keys is None else max(2, min(int(max_keys), n))
    key_idx = np.array([0, n - 1])
    while True:
        v, m_l, m_r, fit, seg = _solve(t, y, key_idx, ridge, smooth)
        err = np.abs(fit - y)
        worst = float(err.max())
        if worst <= tolerance or key_idx.size >= cap:
            break
        # the worst sample of every violating segment becomes a key
        # segments with a sample (their own keys included) beyond the tolerance
        bad_seg = np.zeros(key_idx.size - 1, dtype=bool)
        over = err > tolerance
        bad_seg[np.unique(seg[over])] = True
        over_keys = np.flatnonzero(over[key_idx])
        bad_seg[np.clip(over_keys - 1, 0, key_idx.size - 2)] = True
        bad_seg[np.clip(over_keys, 0, key_idx.size - 2)] = True
        err_c = err.copy()
        err_c[key_idx] = -1.0  # a key sample cannot become a new key
        order = np.lexsort((-err_c, seg))  # by segment, worst first
        seg_sorted = seg[order]
        first = np.ones(order.size, dtype=bool)
        first[1:] = seg_sorted[1:] != seg_sorted[:-1]
        cand = order[first & bad_seg[seg[order]] & (err_c[order] >= 0)]
        # a worst sample close to the segment's end (the misfit is then spread over the
        # segment) is replaced by the segment's middle sample: bisection, not clustering
        s_of = seg[cand]
        a, b = key_idx[s_of], key_idx[s_of + 1]
        near_end = np.minimum(cand - a, b - cand) < 0.25 * (b - a)
        cand = np.where(near_end & (b - a >= 2), (a + b) // 2, cand)
        cand = np.setdiff1d(cand, key_idx)
        if cand.size == 0:
            break
        room = cap - key_idx.size
        if cand.size > room:
            cand = cand[np.argsort(-err_c[cand])[:room]]
        key_idx = np.union1d(key_idx, cand)
    key_t = t[key_idx]
    h_prev = np.diff(key_t, prepend=key_t[0])
    h_next = np.diff(key_t, append=key_t[-1])
    left = np.stack([key_t - h_prev / 3.0, v - m_l * h_prev / 3.0], axis=1)
    right = np.stack([key_t + h_next / 3.0, v + m_r * h_next / 3.0], axis=1)
    return BezierKeys(key_t, v, left, right, float(tolerance), worst)


def fit_torques(times_s, torques_nm, tolerance_nm: float = DEFAULT_TORQUE_TOLERANCE_NM,
                max_keys: Optional[int] = None) -> Tuple[BezierKeys, BezierKeys]:
    """Fit both shoulders' torques (n, 2) = (L, R): one :class:`BezierKeys` per shoulder."""
    u = np.asarray(torques_nm, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise ValueError(f"torques_nm must have shape (n, 2), got {u.shape}")
    return tuple(fit_bezier(times_s, u[:, j], tolerance_nm, max_keys) for j in range(2))


def keys_to_sampled_torque(curves, times_s):
    """An open-loop :class:`physics.SampledTorque` evaluating the curves (L, R) at ``times_s``
    (use the physics step grid so that the simulator reads the curves' exact values)."""
    from .torque import SampledTorque
    t = np.asarray(times_s, dtype=float)
    return SampledTorque(t, np.stack([c.evaluate(t) for c in curves], axis=1))
