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

:func:`fit_bezier` puts keys at sample times, holding the samples' values, and gives every
segment its own handle lengths: the right handle of key ``k`` is ``(t_k + a h, v_k + a h m0)``
and the left handle of key ``k+1`` is ``(t_k+1 - b h, v_k+1 - b h m1)`` (``h`` the segment's
duration), with ``a`` and ``b`` from a fixed set of fractions (0.02 ... 0.98, 1/3 among them)
and ``a + b <= 1``, so ``x(u)`` is monotone and Blender's handle correction leaves the handles
alone.  For each pair (a, b), tabulated ``u(t)``, the slopes m0, m1 make the residual's zeroth
and first moments over the segment vanish (a closed-form 2x2 system, vectorised over the
pairs), and the pair with the smallest error wins.  On a uniform sample grid (a bake's physics
steps) everything in that fit that does not depend on the samples' values is tabulated once per
segment length (:class:`_UniformBasis`), so a segment's error over all pairs is one small
matrix product (2.4x faster on a mid-level bake, the same slopes and errors to rounding), and
a probe of the search, which only asks whether some pair fits, first screens every pair on
every 8th row of the residual integrated twice (the bound most pairs miss) and evaluates in
full only the pairs the screen leaves (the same keys to the bit).  The
keys are placed greedily from the
first sample: each segment as long as it can be (exponential probe, then bisection) with every
sample within the tolerance and the residual integrated twice within ``drift`` (what an
open-loop replay of a torque curve integrates; because of the vanishing moments it is back at
zero at every key).  Finally the curve is evaluated as Blender does (:func:`evaluate_bezier`)
and any segment with a sample beyond the tolerance is split at its worst sample (a segment
over one sample step is exact, so this ends).  The slopes on the two sides of a key are
independent (broken handles).  The previous method (handles at thirds, i.e. a cubic Hermite
spline; values and slopes by sparse least squares; keys inserted greedily at the worst
samples) is kept for ``max_keys``.  The handles are written with
``handle_left_type = handle_right_type = 'FREE'`` so Blender keeps them as given.

Keys are at sample times in seconds; the Blender side converts to frames (``frame = t * fps``,
scaling handle times by the same factor, values unchanged).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional, Tuple

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla

from .torque import SampledTorque


#: Default torque tolerance (N m) for baked torque F-curves: over the first swing of the bench's
#: 6-holder row (bench/bench_ml_replay.py) the open-loop replay of keys fitted at this tolerance
#: stays within 0.3 cm of the controller's palm paths, with about 14 keys per second per shoulder.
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


def _solve_u(x0, x1, x2, x3, tq):
    """``u`` in [0, 1] with ``x(u) = tq``, per element (bracketed Newton to 1e-14).  Each time
    converges on its own (a converged time stops moving), so that a value does not depend on
    which other times are evaluated with it: a curve evaluated segment by segment and all at
    once agrees to the last bit; the converged times leave the arrays (the same arithmetic on
    fewer elements, the same bits)."""
    lo = np.zeros_like(tq)
    hi = np.ones_like(tq)
    u = (tq - x0) / (x3 - x0)
    out = u.copy()
    idx = np.arange(tq.size)
    for _ in range(60):
        xu = _bezier(x0, x1, x2, x3, u) - tq
        lo = np.where(xu < 0, u, lo)
        hi = np.where(xu >= 0, u, hi)
        v = 1.0 - u
        dx = 3.0 * (v * v * (x1 - x0) + 2.0 * v * u * (x2 - x1) + u * u * (x3 - x2))
        with np.errstate(divide="ignore", invalid="ignore"):
            un = u - xu / dx
        # (a Newton step that no longer moves u is converged, not out of the bracket: taken for
        # a bisection it threw a converged time back by half its bracket, and 40 % of the times
        # of a mid-level bake's torque curve then took 20-55 iterations instead of at most 11;
        # the residual |x(u) - t| / h is now at most 1.6e-13 instead of 5.1e-13)
        bad = ~np.isfinite(un) | (((un <= lo) | (un >= hi)) & (un != u))
        un = np.where(bad, 0.5 * (lo + hi), un)
        done = np.abs(un - u) < 1e-14
        u = un
        if done.any():
            out[idx[done]] = un[done]
            keep = ~done
            if not keep.any():
                return out
            idx, u, lo, hi, x0, x1, x2, x3, tq = (a[keep] for a in (idx, u, lo, hi, x0, x1, x2, x3, tq))
    out[idx] = u
    return out


def _segments(kt, tq):
    """The segment index of each time strictly inside the keys."""
    return np.clip(np.searchsorted(kt, tq, side="right") - 1, 0, kt.size - 2)


def evaluate_bezier(key_times, key_values, left_handles, right_handles, t) -> np.ndarray:
    """Evaluate a Bezier F-curve at times ``t`` like Blender: constant extrapolation, handles
    corrected, ``x(u) = t`` solved for ``u`` in [0, 1] (bracketed Newton, to 1e-13 of the
    segment), value ``y(u)``."""
    kv = np.asarray(key_values, dtype=float)
    return evaluate_beziers(key_times, kv[:, None], np.asarray(left_handles, dtype=float).reshape(-1, 1, 2),
                            np.asarray(right_handles, dtype=float).reshape(-1, 1, 2), t)[..., 0]


def evaluate_beziers(key_times, key_values, left_handles, right_handles, t) -> np.ndarray:
    """:func:`evaluate_bezier` of ``m`` curves with the same key times and the same handle
    times (values ``(k, m)``, handles ``(k, m, 2)``; other handle times are allowed and solved
    alike): the time equation is solved once for the curves whose handle times are the first
    curve's; ``(t.shape) + (m,)``, each curve's column the bits :func:`evaluate_bezier` gives
    it."""
    kt = np.asarray(key_times, dtype=float)
    kv = np.asarray(key_values, dtype=float).reshape(kt.size, -1)
    lh = np.asarray(left_handles, dtype=float).reshape(kt.size, -1, 2)
    rh = np.asarray(right_handles, dtype=float).reshape(kt.size, -1, 2)
    t = np.asarray(t, dtype=float)
    flat = np.atleast_1d(t).ravel()
    out = np.empty((flat.size, kv.shape[1]))
    if kt.size == 1:
        out[:] = kv[0]
        return out.reshape(t.shape + (kv.shape[1],))
    before = flat <= kt[0]
    after = flat >= kt[-1]
    out[before] = kv[0]
    out[after] = kv[-1]
    inside = ~(before | after)
    tq = flat[inside]
    seg = _segments(kt, tq)
    x0, x3 = kt[seg], kt[seg + 1]
    u = ux = None
    for j in range(kv.shape[1]):
        y0, y3 = kv[seg, j], kv[seg + 1, j]
        x1, y1 = rh[seg, j, 0], rh[seg, j, 1]
        x2, y2 = lh[seg + 1, j, 0], lh[seg + 1, j, 1]
        # (the correction's times depend on the times only: the same for every curve)
        x1, x2, y1, y2 = _correct_bezpart(x0, x1, x2, x3, y0, y1, y2, y3)
        if u is None or not (np.array_equal(x1, ux[0]) and np.array_equal(x2, ux[1])):
            u, ux = _solve_u(x0, x1, x2, x3, tq), (x1, x2)
        out[inside, j] = _bezier(y0, y1, y2, y3, u)
    return out.reshape(t.shape + (kv.shape[1],))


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


def _fit_hermite_greedy(t, y, tolerance: float, max_keys: Optional[int], ridge: float,
                        smooth: float) -> BezierKeys:
    """The previous fit, kept for ``max_keys``: handles at thirds (Hermite), values and slopes
    by least squares, keys inserted greedily at the worst samples (see the module docstring)."""
    n = t.size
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


# -- fitting with free handle lengths -----------------------------------------------------------
#: Handle lengths tried per segment side, as fractions of the segment's duration (1/3: Hermite).
_HANDLE_FRACTIONS = np.array([0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 1.0 / 3.0, 0.4, 0.5, 0.6, 0.7,
                              0.8, 0.9, 0.98])
#: Resolution of the tabulated u(s) (normalised time -> curve parameter) per handle pair.
_TABLE_SIZE = 4097
#: The search accepts a segment at this fraction of the tolerance (the table is interpolated;
#: the keys are then checked with :func:`evaluate_bezier`).
_SEARCH_MARGIN = 0.98
_TABLE = None


def _solve_param(a, b, s, u0=None):
    """u in [0, 1] with x(u) = s for the normalised segment x(u) of handle fractions a (right
    handle of the first key) and b (left handle of the second); a, b >= 0, a + b <= 1 keeps
    x(u) monotone (bracketed Newton from ``u0``, default s)."""
    a, b, s = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float), np.asarray(s, float))
    lo = np.zeros(s.shape)
    hi = np.ones(s.shape)
    u = s.copy() if u0 is None else np.array(np.broadcast_to(u0, s.shape), dtype=float)
    for _ in range(80):
        v = 1.0 - u
        xu = 3.0 * a * u * v * v + 3.0 * (1.0 - b) * u * u * v + u * u * u - s
        lo = np.where(xu < 0, u, lo)
        hi = np.where(xu >= 0, u, hi)
        dx = 3.0 * (v * v * a + 2.0 * v * u * (1.0 - b - a) + u * u * b)
        with np.errstate(divide="ignore", invalid="ignore"):
            un = u - xu / dx
        bad = ~np.isfinite(un) | (un < lo) | (un > hi)
        un = np.where(bad, 0.5 * (lo + hi), un)
        done = np.all(np.abs(un - u) < 1e-14)
        u = un
        if done:
            break
    return u


def _handle_table():
    """(a, b, table): every handle-fraction pair with a + b <= 1 and its u(s) on a uniform s
    grid (computed once)."""
    global _TABLE
    if _TABLE is None:
        fa, fb = np.meshgrid(_HANDLE_FRACTIONS, _HANDLE_FRACTIONS, indexing="ij")
        ok = fa + fb <= 1.0 + 1e-12
        a, b = fa[ok], fb[ok]
        s = np.linspace(0.0, 1.0, _TABLE_SIZE)
        # start Newton from the inverse of x(u) tabulated on a finer u grid
        uf = np.linspace(0.0, 1.0, 4 * _TABLE_SIZE)
        vf = 1.0 - uf
        xf = 3.0 * a[:, None] * uf * vf * vf + 3.0 * (1.0 - b[:, None]) * uf * uf * vf + uf ** 3
        u0 = np.stack([np.interp(s, row, uf) for row in xf])
        table = _solve_param(a[:, None], b[:, None], s[None, :], u0)
        _TABLE = (a, b, table, np.ascontiguousarray(table.T))
    return _TABLE[:3]


def _handle_table_by_s():
    """The table of :func:`_handle_table` laid out (s grid, pairs): the rows a segment's
    samples read are contiguous."""
    _handle_table()
    return _TABLE[3]


def _segment_candidates(s, r, y0, y1, h, drift=None):
    """For every handle pair: the end slopes (m0, m1) for samples ``r`` at normalised times
    ``s`` (the segment from value y0 to y1, duration h) and the segment's error: the largest
    residual, or, with ``drift`` (a weight), the larger of that and ``drift`` times the largest
    residual integrated twice from the segment's start.  The slopes make the residual's zeroth
    and first moments over the segment vanish, so that the residual integrated once and twice
    is back at zero at the segment's end (closed-form 2x2, vectorised over the handle pairs;
    least squares where that is singular, e.g. one sample in between)."""
    a, b, _ = _handle_table()
    table_s = _handle_table_by_s()
    # Arrays are (samples, pairs), C-contiguous: the memory layout that the (pairs, samples)
    # arrays gathered from the (pairs, s) table had, so every sum and cumulative sum over the
    # samples runs in the same order (the same bits); the gather reads contiguous rows.
    n = s.size
    p = s * (_TABLE_SIZE - 1)
    i = np.minimum(p.astype(int), _TABLE_SIZE - 2)
    w = (p - i)[:, None]
    u = table_s[i] * (1.0 - w) + table_s[i + 1] * w
    v = 1.0 - u
    v3 = 3.0 * v
    b1, b2 = v3 * v * u, v3 * u * u  # 3.0 * v * v * u, 3.0 * v * u * u
    # the six sums over the samples in one reduction: (c1, c2, res0) and the same times q
    terms = np.empty((n, 6, a.size))
    c1 = np.multiply(b1, a * h, out=terms[:, 0])
    c2 = np.multiply(-b2, b * h, out=terms[:, 1])
    res0 = np.subtract(r[:, None], y0 * (v * v * v + b1) + y1 * (b2 + u * u * u), out=terms[:, 2])
    np.multiply(terms[:, 0:3], (s - 0.5)[:, None, None], out=terms[:, 3:6])
    s11, s12, t1, s21, s22, t2 = terms.sum(0)
    det = s11 * s22 - s12 * s21
    scale = np.abs(s11 * s22) + np.abs(s12 * s21)
    ok = np.abs(det) > 1e-9 * scale
    det = np.where(ok, det, 1.0)
    m0 = np.where(ok, (s22 * t1 - s12 * t2) / det, 0.0)
    m1 = np.where(ok, (s11 * t2 - s21 * t1) / det, 0.0)
    if not np.all(ok):
        # least squares with a tiny ridge (one interior sample, or degenerate handles)
        l11 = (c1 * c1).sum(0) + 1e-12 * h * h
        l12 = (c1 * c2).sum(0)
        l22 = (c2 * c2).sum(0) + 1e-12 * h * h
        lt1, lt2 = (c1 * res0).sum(0), (c2 * res0).sum(0)
        ld = l11 * l22 - l12 * l12
        m0 = np.where(ok, m0, (l22 * lt1 - l12 * lt2) / ld)
        m1 = np.where(ok, m1, (l11 * lt2 - l12 * lt1) / ld)
    res = res0 - m0 * c1 - m1 * c2
    err = np.abs(res).max(0)
    if drift is not None:
        # the residual integrated twice from the segment's start (normalised time steps)
        ds = np.empty((n, 1))
        ds[0, 0] = s[0]
        np.subtract(s[1:], s[:-1], out=ds[1:, 0])
        e2 = np.cumsum(np.cumsum(res * ds, axis=0) * ds, axis=0) * (h * h)
        err = np.maximum(err, np.abs(e2).max(0) * drift)
    return err, m0, m1, a, b


class _UniformBasis:
    """:func:`_segment_candidates` on a uniform sample grid (a bake's physics steps), by segment
    length.  The samples inside a segment of ``L`` steps sit at ``s = k / L`` whatever the
    segment's start, so everything that does not depend on the samples' values is computed once
    per ``L`` and reused by every segment of that length (a greedy fit probes each length many
    times).  The slopes that make the residual's two moments vanish are linear in four numbers
    (the samples' sum ``R``, their first moment ``Rq``, the end values ``y0`` and ``y1``), and so
    is the residual: ``res = r + [R, Rq, y0, y1] @ N`` for every handle pair at once, ``N``
    tabulated per length, and the same for the residual integrated twice (scaled by the drift
    weight).  A segment's error is then one small matrix product, a subtraction and a maximum.
    Lengths whose 2x2 system is degenerate for some pair (one interior sample) go the general
    way.  Entries are kept up to ``budget_bytes`` (least recently used dropped)."""

    def __init__(self, step_s: float, drift=None, budget_bytes: int = 128 << 20):
        self.step_s, self.drift = step_s, drift
        self._entries = {}
        self._size = 0
        self._budget = budget_bytes

    def get(self, L: int):
        """(N, K, q, screen) for length ``L``: N (4, m, pairs) with m = L - 1 residual rows (and
        m more, the drift's, when a drift weight is set); K (2, 4, pairs): the slopes times h,
        ``[k0, k1] = K @ [R, Rq, y0, y1]``; q = s - 0.5; screen: (rows, N[:, rows]) for every
        SCREEN_STRIDE-th drift row, the last one included (None without a drift weight).  None
        when degenerate."""
        entry = self._entries.pop(L, False)
        if entry is False:
            entry = self._make(L)
            self._size += 0 if entry is None else entry[0].nbytes + (0 if entry[3] is None else entry[3][1].nbytes)
            while self._size > self._budget and self._entries:
                old = self._entries.pop(next(iter(self._entries)))
                self._size -= 0 if old is None else old[0].nbytes + (0 if old[3] is None else old[3][1].nbytes)
        self._entries[L] = entry  # most recently used last
        return entry

    def _make(self, L: int):
        a, b, _ = _handle_table()
        table_s = _handle_table_by_s()
        s = np.arange(1, L) / L
        p = s * (_TABLE_SIZE - 1)
        i = np.minimum(p.astype(int), _TABLE_SIZE - 2)
        w = (p - i)[:, None]
        u = table_s[i] * (1.0 - w) + table_s[i + 1] * w
        v = 1.0 - u
        b1, b2 = 3.0 * v * v * u, 3.0 * v * u * u
        w0, w1 = v * v * v + b1, b2 + u * u * u  # the end values' weights
        g1, g2 = b1 * a, b2 * b  # the slopes' weights over h: c1 = g1 h, c2 = -g2 h
        q = s - 0.5
        g1s, g2s, g1q, g2q = g1.sum(0), g2.sum(0), (g1 * q[:, None]).sum(0), (g2 * q[:, None]).sum(0)
        sw0, sw1, sw0q, sw1q = w0.sum(0), w1.sum(0), (w0 * q[:, None]).sum(0), (w1 * q[:, None]).sum(0)
        det = g2s * g1q - g1s * g2q  # the 2x2 system's determinant over h^2
        if not np.all(np.abs(det) > 1e-9 * (np.abs(g1s * g2q) + np.abs(g2s * g1q))):
            return None
        # k0 = m0 h = (t2 g2s - t1 g2q) / det, k1 = m1 h = (t2 g1s - t1 g1q) / det with
        # t1 = R - y0 sw0 - y1 sw1 and t2 = Rq - y0 sw0q - y1 sw1q
        K = np.stack([np.stack([-g2q, g2s, g2q * sw0 - g2s * sw0q, g2q * sw1 - g2s * sw1q]),
                      np.stack([-g1q, g1s, g1q * sw0 - g1s * sw0q, g1q * sw1 - g1s * sw1q])]) / det
        # res = r - y0 w0 - y1 w1 - k0 g1 + k1 g2 = r + [R, Rq, y0, y1] @ N, and below it the
        # residual integrated twice (ds = 1 / L), weighted; written in place, one array (the
        # same operations as -K0 g1 + K1 g2, then the two cumulative sums times the weight)
        m = L - 1
        N = np.empty((4, m if self.drift is None else 2 * m, a.size))
        res = N[:, :m]
        np.multiply(-K[0][:, None, :], g1, out=res)
        res += K[1][:, None, :] * g2
        res[2] -= w0
        res[3] -= w1
        screen = None
        if self.drift is not None:
            drift = N[:, m:]
            np.cumsum(res, axis=1, out=drift)
            np.cumsum(drift, axis=1, out=drift)
            drift *= self.drift * self.step_s ** 2
            rows = np.arange(2 * m - 1, m - 1, -SCREEN_STRIDE)[::-1]
            screen = (rows, np.ascontiguousarray(N[:, rows]))
        return N, np.ascontiguousarray(K.transpose(0, 2, 1)), q, screen


class _SegmentFitter:
    """Best handles per segment over the samples ``(t, y)`` (see :meth:`fit`), on the uniform
    grid's cached basis when the sample times are evenly spaced (a bake's physics steps)."""

    def __init__(self, t, y, drift, bases):
        self.t, self.y, self.drift = t, y, drift
        dt = np.diff(t)
        step = float(np.median(dt)) if dt.size else 0.0
        uniform = bool(dt.size) and float(np.max(np.abs(dt - step))) <= 1e-9 * step
        self.basis = None
        if uniform:
            step = float(f"{step:.12g}")  # pieces of one step grid share one set of tables
            if (step, drift) not in bases:
                bases[(step, drift)] = _UniformBasis(step, drift)
            self.basis = bases[(step, drift)]
        self.pairs = _handle_table()[:2]

    def fit(self, i, j, bound=None):
        """(error, a, b, m0, m1): the best handles for the segment from key i to key j (sample
        indices; the keys hold the samples' values) over the samples between them (see
        :func:`_segment_candidates`); the handles are ``(t_i + a h, y_i + a h m0)`` and
        ``(t_j - b h, y_j - b h m1)``, h = t_j - t_i.  With ``bound``, an error above it may be
        any value above it (see :meth:`candidates`); within it, all is as without."""
        t, y = self.t, self.y
        h = t[j] - t[i]
        if j - i < 2:  # nothing sampled in between: handles at thirds along the chord
            m = (y[j] - y[i]) / h
            return 0.0, 1.0 / 3.0, 1.0 / 3.0, m, m
        err, m0, m1 = self.candidates(i, j, bound)
        k = int(np.argmin(err))
        a, b = self.pairs
        return float(err[k]), float(a[k]), float(b[k]), float(m0[k]), float(m1[k])

    def candidates(self, i, j, bound=None):
        """(error, m0, m1), one per handle pair (:func:`_segment_candidates`), for a segment with
        samples in between (j >= i + 2).  With ``bound`` (on the uniform grid's tables, with a
        drift weight): a pair whose residual integrated twice already exceeds it on the screen's
        rows (see :meth:`_UniformBasis.get`) gets that partial maximum, a lower bound of its
        error and above ``bound`` too; the other pairs get their errors, the same bits as without
        ``bound`` (when no pair is within it, the slopes are not computed and the errors stand in
        for them).  So which pairs are within ``bound``, the best of them and its error are the
        same; the drift bound is what most pairs miss (on the demo row's dense bake the screen
        leaves a median of one pair of 127)."""
        t, y = self.t, self.y
        h = t[j] - t[i]
        entry = None if self.basis is None else self.basis.get(j - i)
        if entry is None:
            s = (t[i + 1:j] - t[i]) / h
            return _segment_candidates(s, y[i + 1:j], y[i], y[j], h, self.drift)[:3]
        N, K, q, screen = entry
        r = y[i + 1:j]
        x = np.array([r.sum(), r @ q, y[i], y[j]])
        drift = None if self.drift is None else np.cumsum(np.cumsum(r)) * (self.drift * self.basis.step_s ** 2)
        if bound is not None and screen is not None:
            err = _max_residual(x, screen[1], drift[screen[0] - r.size])
            alive = np.flatnonzero(err <= bound)
            if not alive.size:   # (no pair fits: the slopes are not asked for)
                return err, err, err
            if 2 * alive.size <= err.size:   # (else most pairs are left: all at once)
                err[alive] = _max_residual(x, N[:, :, alive], np.concatenate([r, drift]))
                m0, m1 = (K @ x) / h
                return err, m0, m1
        rows = r if drift is None else np.concatenate([r, drift])
        m0, m1 = (K @ x) / h
        return _max_residual(x, N, rows), m0, m1


#: The screen's stride over the drift rows (:meth:`_SegmentFitter.candidates`): on the demo
#: row's dense bake it leaves a median of 1 pair of 127 within the tolerance at stride 4 and 8
#: (mean 21, 24), 6 at stride 16 (mean 41).
SCREEN_STRIDE = 8


def _max_residual(x, N, rows):
    """max over the rows of |x @ N + rows| per handle pair, ``x`` (4,), ``N`` (4, m, pairs).
    ``np.einsum`` takes each entry's sum in the order ((x0 N0 + x1 N1) + x2 N2) + x3 N3 (measured
    on the tables: the same bits as that expression, for every shape), so an entry's bits do not
    depend on which rows or pairs are evaluated with it."""
    return np.abs(np.einsum('k,kmp->mp', x, N) + rows[:, None]).max(0)


def _longest_segment(fitter: _SegmentFitter, i, limit, tol, hint):
    """The farthest sample j <= limit that a segment from key i fits within ``tol`` (and its
    handles): exponential probe from ``hint`` steps, then bisection."""
    good, sol = i + 1, fitter.fit(i, i + 1)
    step = max(2, int(hint))
    while True:
        j = min(i + step, limit)
        cand = fitter.fit(i, j, tol)
        if cand[0] > tol:
            bad = j
            break
        good, sol = j, cand
        if j == limit:
            return good, sol
        step *= 2
    # a failing probe: bisect between the last good and it (first refine below the hint)
    while bad - good > 1:
        mid = (good + bad) // 2
        cand = fitter.fit(i, mid, tol)
        if cand[0] <= tol:
            good, sol = mid, cand
        else:
            bad = mid
    return good, sol


def _keys_from_segments(t, y, key_idx, segs, tolerance):
    """BezierKeys of keys at samples ``key_idx`` and the segments' handles; the outer handles of
    the first and last key have zero length."""
    kt = t[key_idx]
    kv = y[key_idx].copy()
    left = np.stack([kt, kv], axis=1)
    right = left.copy()
    for k, (_, a, b, m0, m1) in enumerate(segs):
        h = kt[k + 1] - kt[k]
        right[k] = (kt[k] + a * h, kv[k] + a * h * m0)
        left[k + 1] = (kt[k + 1] - b * h, kv[k + 1] - b * h * m1)
    return BezierKeys(kt, kv, left, right, float(tolerance), 0.0)


def _fit_free_handles(t, y, tolerance, drift, bases):
    """Keys at sample times holding the samples' values; each segment's handle lengths (from
    ``_HANDLE_FRACTIONS``, a + b <= 1) and end slopes fitted to the samples in between; keys
    placed greedily, each segment as long as it can be within ``tolerance`` and, the residual
    integrated twice, within ``drift`` (a segment over one step is exact), then checked with
    Blender's evaluation (:func:`evaluate_bezier`) and split where a sample misses the
    tolerance.  ``bases``: the :class:`_UniformBasis` cache to use (shared by curves fitted on
    the same times)."""
    n = t.size
    tol = tolerance * _SEARCH_MARGIN
    fitter = _SegmentFitter(t, y, None if drift is None else tol / drift, bases)
    key_idx = [0]
    segs = []
    i, hint = 0, 8
    while i < n - 1:
        j, sol = _longest_segment(fitter, i, n - 1, tol, hint)
        hint = max(2, (j - i) // 2)
        key_idx.append(j)
        segs.append(sol)
        i = j
    key_idx = np.asarray(key_idx)
    for _ in range(n):
        keys = _keys_from_segments(t, y, key_idx, segs, tolerance)
        err = np.abs(keys.evaluate(t) - y)
        over = np.flatnonzero(err > tolerance)
        if over.size == 0:
            return replace(keys, max_error=float(err.max()))
        # split each failing segment at its worst sample
        seg_of = np.searchsorted(key_idx, over, side="right") - 1
        new_idx, new_segs = [key_idx[0]], []
        for k in range(key_idx.size - 1):
            a, b = key_idx[k], key_idx[k + 1]
            if np.any(seg_of == k) and b - a >= 2:
                m = a + 1 + int(np.argmax(err[a + 1:b]))
                new_segs += [fitter.fit(a, m), fitter.fit(m, b)]
                new_idx += [m, b]
            else:
                new_segs.append(segs[k])
                new_idx.append(b)
        key_idx, segs = np.asarray(new_idx), new_segs
    raise AssertionError("fit_bezier did not converge")  # pragma: no cover


#: Default bound on the fit's residual integrated twice over time within a segment (``drift`` of
#: :func:`fit_bezier`, N m s^2 for torques in N m): ``min(DRIFT_MAX, DRIFT_COEF * tolerance **
#: 1.5)``.  An open-loop replay of the keys integrates the torque error twice, and the swing
#: amplifies it (the raised free arm is an inverted pendulum): measured on the 2.6 s first swing
#: of bench/bench_ml_replay.py, a bound of 2.5e-6 keeps the replay within 0.2 cm of the
#: controller at 0.05-0.5 N m, while 1e-5 lets it stray by more than 1 cm at 0.2 N m.
DRIFT_MAX = 2.5e-6
DRIFT_COEF = 2.2e-4


def default_drift(tolerance: float) -> float:
    """The default ``drift`` bound of :func:`fit_bezier` for ``tolerance`` (see DRIFT_MAX)."""
    return min(DRIFT_MAX, DRIFT_COEF * float(tolerance) ** 1.5)


def fit_bezier(times_s, values, tolerance: float, max_keys: Optional[int] = None,
               ridge: float = 1e-4, smooth: float = 1e-2, drift: Optional[float] = None,
               cache: Optional[dict] = None) -> BezierKeys:
    """Fit a sparse Bezier key set to samples ``values`` at ``times_s`` so that every sample is
    within ``tolerance`` (same units as ``values``) as Blender evaluates the curve.  Keys sit at
    sample times and hold the samples' values (the first and last key are the first and last
    sample); see the module docstring for the handles.  ``max_keys`` caps the key count: when
    the fit needs more, the previous method (handles at thirds, least squares, greedy insertion;
    ``ridge`` and ``smooth`` are its penalties) fits with at most ``max_keys`` keys, and the
    tolerance may then be missed (``max_error`` says by how much).  ``drift`` bounds the
    residual (fit minus samples) integrated twice over time within each segment (value units
    times s^2; default :func:`default_drift`; ``math.inf`` switches it off): with it, the
    residual's first two moments vanish over every segment, so an open-loop replay of the curve
    (which integrates the torque error twice) does not drift from key to key.  ``cache``: a
    dict to keep the fit's per-segment-length tables in; several curves (or pieces of one)
    sampled at the same time step and fitted with the same tolerance and drift share them when
    they are given the same dict (a bake's two shoulders and their pieces), at most about
    128 MB per time step and tolerance."""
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
    if t.size == 1:
        v = np.array([y[0]])
        hnd = np.array([[t[0], y[0]]])
        return BezierKeys(t.copy(), v, hnd.copy(), hnd.copy(), float(tolerance), 0.0)
    if drift is None:
        drift = default_drift(tolerance)
    if not drift > 0:
        raise ValueError(f"drift must be positive, got {drift!r}")
    keys = _fit_free_handles(t, y, tolerance, None if math.isinf(drift) else float(drift),
                             {} if cache is None else cache)
    if max_keys is not None and len(keys) > max(2, int(max_keys)):
        return _fit_hermite_greedy(t, y, tolerance, max_keys, ridge, smooth)
    return keys


def fit_torques(times_s, torques_nm, tolerance_nm: float = DEFAULT_TORQUE_TOLERANCE_NM,
                max_keys: Optional[int] = None) -> Tuple[BezierKeys, BezierKeys]:
    """Fit both shoulders' torques (n, 2) = (L, R): one :class:`BezierKeys` per shoulder."""
    u = np.asarray(torques_nm, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise ValueError(f"torques_nm must have shape (n, 2), got {u.shape}")
    cache = {}  # the two shoulders share the sample times: one set of per-length tables
    return tuple(fit_bezier(times_s, u[:, j], tolerance_nm, max_keys, cache=cache) for j in range(2))


def keys_to_sampled_torque(curves, times_s):
    """An open-loop :class:`physics.SampledTorque` evaluating the curves (L, R) at ``times_s``
    (use the physics step grid so that the simulator reads the curves' exact values)."""
    t = np.asarray(times_s, dtype=float)
    return SampledTorque(t, np.stack([c.evaluate(t) for c in curves], axis=1))
