"""Sparse Bezier torque keys (physics/curve_fit.py): free handle lengths, tolerance as Blender
evaluates the curve (handle correction, x(u) = t), monotone x, fewer keys than the previous
method (handles at thirds), drift of the residual, determinism."""
import math

import numpy as np
import pytest

import physics
from physics import curve_fit as cf
from physics.curve_fit import BezierKeys, fit_bezier, fit_torques
from physics.traverse import row_of_holders, run_traverse

PARAMS = physics.PrimateParams()
SWINGING = physics.StartState(theta_h_deg=-40.0, shoulder_deg=(180.0, 120.0))


@pytest.fixture(scope="module")
def torque():
    """The mid-level controller's torque at every physics step over a short row (3 holders,
    from a swinging start, up to just after the first grasp at about 2.6 s)."""
    traj, st = run_traverse(PARAMS, row_of_holders(3, 0.9), SWINGING, max_duration_s=3.0,
                            sample_dt_s=1 / 24, record_torques=True, raise_on_unreachable=False)
    return st["step_times_s"], st["step_torques_nm"]


# -- an evaluator written from Blender's C code, independent of curve_fit.evaluate_bezier ------
def _correct_bezpart(v1, v2, v3, v4):
    """BKE_fcurve_correct_bezpart (blenkernel/intern/fcurve.cc), scalar."""
    h1 = (v1[0] - v2[0], v1[1] - v2[1])
    h2 = (v4[0] - v3[0], v4[1] - v3[1])
    length = v4[0] - v1[0]
    len1, len2 = abs(h1[0]), abs(h2[0])
    if len1 + len2 == 0.0:
        return v2, v3
    if len1 + len2 > length:
        fac = length / (len1 + len2)
        v2 = (v1[0] - fac * h1[0], v1[1] - fac * h1[1])
        v3 = (v4[0] - fac * h2[0], v4[1] - fac * h2[1])
    return v2, v3


def _blender_eval(keys: BezierKeys, times):
    """Blender's fcurve_eval_keyframes for BEZIER keys: constant extrapolation; in a segment,
    the corrected handles, the root u in [0, 1] of x(u) = t (here with numpy's polynomial roots
    rather than Blender's solve_cubic), then y(u)."""
    kt, kv, lh, rh = keys.times_s, keys.values, keys.left_handles, keys.right_handles
    out = np.empty(len(times))
    for n, t in enumerate(times):
        if t <= kt[0]:
            out[n] = kv[0]
            continue
        if t >= kt[-1]:
            out[n] = kv[-1]
            continue
        k = int(np.searchsorted(kt, t, side="right") - 1)
        p0, p3 = (kt[k], kv[k]), (kt[k + 1], kv[k + 1])
        p1, p2 = _correct_bezpart(p0, tuple(rh[k]), tuple(lh[k + 1]), p3)
        c0 = p0[0] - t
        c1 = 3.0 * (p1[0] - p0[0])
        c2 = 3.0 * (p0[0] - 2.0 * p1[0] + p2[0])
        c3 = p3[0] - p0[0] + 3.0 * (p1[0] - p2[0])
        roots = np.roots([c3, c2, c1, c0])
        real = roots[np.abs(roots.imag) < 1e-9].real
        u = real[(real >= -1e-9) & (real <= 1 + 1e-9)]
        assert u.size >= 1, (t, roots)
        u = float(np.clip(u[0], 0.0, 1.0))
        v = 1.0 - u
        out[n] = v ** 3 * p0[1] + 3 * v * v * u * p1[1] + 3 * v * u * u * p2[1] + u ** 3 * p3[1]
    return out


def _old_fit(t, y, tol):
    """The previous method (handles at thirds, least squares, greedy insertion)."""
    return cf._fit_hermite_greedy(np.asarray(t, float), np.asarray(y, float), tol, None, 1e-4, 1e-2)


@pytest.mark.parametrize("tol", [0.05, 0.5])
def test_tolerance_holds_as_blender_evaluates_with_monotone_x(torque, tol):
    t, u = torque
    for j, keys in enumerate(fit_torques(t, u, tol)):
        y = u[:, j]
        assert keys.max_error <= tol
        assert np.abs(keys.evaluate(t) - y).max() <= tol
        # every sample within the tolerance under an independent Blender-style evaluation
        step = 1 if tol == 0.5 else 3
        assert np.abs(_blender_eval(keys, t[::step]) - y[::step]).max() <= tol + 1e-9
        # x(u) monotone on every segment: the handles' times stay inside the segment, in order,
        # and Blender's handle correction has nothing to do
        x0, x1 = keys.times_s[:-1], keys.right_handles[:-1, 0]
        x2, x3 = keys.left_handles[1:, 0], keys.times_s[1:]
        assert np.all(x1 >= x0) and np.all(x2 >= x1) and np.all(x3 >= x2)
        assert np.all((x1 - x0) + (x3 - x2) <= (x3 - x0) * (1 + 1e-12))
        for k in range(len(keys) - 1):
            p1, p2 = _correct_bezpart((x0[k], keys.values[k]), tuple(keys.right_handles[k]),
                                      tuple(keys.left_handles[k + 1]), (x3[k], keys.values[k + 1]))
            assert p1 == tuple(keys.right_handles[k]) and p2 == tuple(keys.left_handles[k + 1])
        # the handles are not all at thirds (free handle lengths are used)
        frac = (x1 - x0) / (x3 - x0)
        assert np.abs(frac - 1 / 3).max() > 0.1
        # keys hold the samples' values at sample times, first and last sample included
        idx = np.searchsorted(t, keys.times_s)
        assert np.allclose(t[idx], keys.times_s, atol=0) and np.array_equal(keys.values, y[idx])
        assert idx[0] == 0 and idx[-1] == t.size - 1


def test_fewer_keys_than_the_previous_method(torque):
    t, u = torque
    # measured: 42-43 keys against 117-127 at 0.05 N m, 39-40 against 81-86 at 0.2 N m and
    # 39-40 against 67-69 at 0.5 N m (the drift bound, not the tolerance, limits the segments
    # from about 0.05 N m up)
    for tol, ratio in ((0.05, 0.45), (0.2, 0.55), (0.5, 0.7)):
        for j in range(2):
            new = fit_bezier(t, u[:, j], tol)
            old = _old_fit(t, u[:, j], tol)
            assert old.max_error <= tol and new.max_error <= tol
            print(f"tol {tol} N m, shoulder {'LR'[j]}: {len(new)} keys (previous method {len(old)})")
            assert len(new) <= ratio * len(old), (tol, j, len(new), len(old))


def test_residual_drift_is_bounded_and_resets_at_keys(torque):
    t, u = torque
    tol = 0.2
    bound = cf.default_drift(tol)
    for j, keys in enumerate(fit_torques(t, u, tol)):
        e = keys.evaluate(t) - u[:, j]
        key_idx = np.searchsorted(t, keys.times_s)
        worst = 0.0
        for a, b in zip(key_idx[:-1], key_idx[1:]):
            dt = np.diff(t[a:b + 1])
            e1 = np.cumsum(e[a + 1:b + 1] * dt)
            e2 = np.cumsum(e1 * dt)
            worst = max(worst, np.abs(e2).max())
            # the residual's moments vanish over the segment: integrated once and twice it is
            # back at (about) zero at the segment's end
            assert abs(e1[-1]) <= 1e-9 + 1e-3 * np.abs(e1).max(initial=0.0), (a, b)
            assert abs(e2[-1]) <= 0.02 * bound, (a, b)
        assert worst <= bound * 1.05


def test_deterministic(torque):
    t, u = torque
    a = fit_torques(t, u, 0.5)
    b = fit_torques(t.copy(), u.copy(), 0.5)
    for ca, cb in zip(a, b):
        for name in ("times_s", "values", "left_handles", "right_handles"):
            assert np.array_equal(getattr(ca, name), getattr(cb, name))
        assert ca.max_error == cb.max_error


def test_smooth_decay_needs_few_keys_and_step_like_curves_fit():
    # a PD-like decay after a sharp turn: the free handle lengths follow it with few keys
    t = np.arange(0.0, 0.5, 0.002)
    y = 20.0 * np.exp(-t / 0.04) * np.cos(6.0 * t) + 3.0
    keys = fit_bezier(t, y, 0.05, drift=math.inf)
    assert keys.max_error <= 0.05 and len(keys) <= 8
    old = _old_fit(t, y, 0.05)
    assert len(keys) < len(old)
    # a jump between two samples: a key on each side, still within the tolerance everywhere
    y2 = np.where(t < 0.2, 1.0, 6.0) + 0.1 * np.sin(20 * t)
    k2 = fit_bezier(t, y2, 0.01)
    assert np.abs(_blender_eval(k2, t) - y2).max() <= 0.01 + 1e-9
    # tiny inputs
    one = fit_bezier([0.0], [2.0], 0.1)
    assert len(one) == 1 and one.evaluate([5.0]).tolist() == [2.0]
    two = fit_bezier([0.0, 1.0], [2.0, 4.0], 0.1)
    assert len(two) == 2 and np.isclose(two.evaluate(0.5), 3.0)
    three = fit_bezier([0.0, 1.0, 2.0], [0.0, 5.0, 0.0], 0.1)
    assert np.abs(three.evaluate([0.0, 1.0, 2.0]) - [0.0, 5.0, 0.0]).max() <= 0.1


def test_editing_a_key_moves_its_handles_and_max_keys_and_validation(torque):
    t, u = torque
    keys = fit_bezier(t, u[:, 0], 0.5)
    i = len(keys) // 2
    moved = keys.with_key_value(i, keys.values[i] + 3.0)
    assert np.isclose(moved.evaluate(keys.times_s[i]), keys.values[i] + 3.0)
    assert np.allclose(moved.left_handles[i], keys.left_handles[i] + [0.0, 3.0])
    assert np.allclose(moved.right_handles[i], keys.right_handles[i] + [0.0, 3.0])
    far = (t < keys.times_s[i - 1]) | (t > keys.times_s[i + 1])
    assert np.array_equal(moved.evaluate(t[far]), keys.evaluate(t[far]))
    # a key cap the fit cannot meet: the previous method with at most that many keys
    capped = fit_bezier(t, u[:, 0], 0.01, max_keys=20)
    assert len(capped) <= 20 and capped.max_error > 0.01
    with pytest.raises(ValueError, match="drift"):
        fit_bezier(t, u[:, 0], 0.5, drift=0.0)
    with pytest.raises(ValueError, match="tolerance"):
        fit_bezier(t, u[:, 0], -1.0)


def test_uniform_grid_path_matches_the_general_one(torque):
    """On evenly spaced samples (a bake's physics steps) a segment's handles come from the
    per-length tables of ``_UniformBasis``; the general path evaluates the same closed-form
    fit from the samples' own times.  Both give every handle pair the same error and the same
    slopes, to rounding, over segments of every length the fit uses (with and without the
    drift bound), and the uniform path is the one taken."""
    t, u = torque
    y = u[:, 1]
    for drift in (None, 0.49 / cf.default_drift(0.5)):
        fitter = cf._SegmentFitter(t, y, drift, {})
        assert fitter.basis is not None, "a uniform grid is not recognised"
        for i, j in ((100, 103), (0, 40), (333, 400), (500, 800), (1200, 1202)):
            h = t[j] - t[i]
            got = fitter.candidates(i, j)
            want = cf._segment_candidates((t[i + 1:j] - t[i]) / h, y[i + 1:j], y[i], y[j], h, drift)[:3]
            for g, w in zip(got, want):
                np.testing.assert_allclose(g, w, rtol=1e-7, atol=1e-9 * max(1.0, float(np.abs(w).max())))
    jittered = t + np.where(np.arange(t.size) % 2, 1e-7, 0.0)
    assert cf._SegmentFitter(jittered, y, None, {}).basis is None, "an uneven grid must take the general path"


def test_the_bounded_screen_keeps_every_pair_within_the_bound_to_the_bit(torque):
    """``candidates(i, j, bound)`` (the search's probes): the pairs within ``bound`` get the
    errors the full evaluation gives them, bit for bit; every other pair an error above it; so
    ``fit`` finds the same best pair and handles whenever one is within it, and the screen does
    cut pairs (segments long enough that the drift bound binds)."""
    t, u = torque
    y = u[:, 0]
    tol = 0.5 * cf._SEARCH_MARGIN
    fitter = cf._SegmentFitter(t, y, tol / cf.default_drift(0.5), {})
    screened = 0
    for i, j in ((100, 130), (0, 40), (333, 400), (500, 800), (1200, 1260), (1400, 1417)):
        full, m0, m1 = fitter.candidates(i, j)
        for bound in (0.5 * tol, tol, 2.0 * tol, float(np.median(full))):
            got, g0, g1 = fitter.candidates(i, j, bound)
            within = full <= bound
            np.testing.assert_array_equal(got[within], full[within])
            assert np.all(got[~within] > bound)
            screened += int(np.sum(got != full))
            if within.any():
                np.testing.assert_array_equal(g0, m0)
                np.testing.assert_array_equal(g1, m1)
                assert fitter.fit(i, j, bound) == fitter.fit(i, j)
    assert screened > 0


def test_a_shared_cache_gives_the_same_keys(torque):
    """``fit_bezier(cache=...)``: curves (and pieces of one) on the same step grid share the
    per-length tables; sharing changes no bit of the keys, and the tables are reused (both
    shoulders' fits of one bake build them once)."""
    t, u = torque
    cache = {}
    shared = [fit_bezier(t, u[:, j], 0.5, cache=cache) for j in range(2)]
    alone = [fit_bezier(t, u[:, j], 0.5) for j in range(2)]
    for a, b in zip(shared, alone):
        for field in ("times_s", "values", "left_handles", "right_handles"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field
    (basis,) = cache.values()
    built = len(basis._entries)
    fit_bezier(t[100:900], u[100:900, 0], 0.5, cache=cache)  # a piece: its lengths already built
    assert len(cache) == 1 and len(basis._entries) <= built + 5
