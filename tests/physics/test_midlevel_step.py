"""The mid level's per-step helpers give, bit for bit, what the forms they replaced gave: the
pinned dynamics and the energy in one flat tuple (physics.midlevel._pinned_step), the range test
written with comparisons (MidLevelController._in_range).  References are the former code."""
import math

import numpy as np

import physics
from physics.gait import _wrap
from physics.midlevel import MidLevelController, _pinned_consts, _pinned_step, pinned_dynamics
from physics.params import GRAVITY_M_S2

PARAMS = physics.PrimateParams()


def _reference_pinned(consts, theta, q_h, q_f, theta_dot, q_h_dot, q_f_dot):
    k12, k13, m11, m22, m33, g1, g2, g3, m1_1, m2_1 = consts[:10]
    phi = theta - q_h - math.pi
    af = phi + q_f
    phi_dot = theta_dot - q_h_dot
    af_dot = phi_dot + q_f_dot
    c12 = k12 * math.cos(theta - phi)
    c13 = k13 * math.cos(theta - af)
    s12 = k12 * math.sin(theta - phi)
    s13 = k13 * math.sin(theta - af)
    hb1 = s12 * phi_dot * phi_dot + s13 * af_dot * af_dot + g1 * math.sin(theta)
    hb2 = -s12 * theta_dot * theta_dot + g2 * math.sin(phi)
    hb3 = -s13 * theta_dot * theta_dot + g3 * math.sin(af)
    a1, a2 = c12 + m22, c13 + m33
    M = [[m11 + c12 + c13 + a1 + a2, (-c12 - c13) + -m22 + -m33, c13 + 0.0 + m33],
         [-a1 - a2, m1_1, m2_1],
         [a2, -m33, m33]]
    return M, [hb1 + hb2 + hb3, -hb2 - hb3, hb3]


def test_pinned_step_equals_the_former_dynamics_and_energy():
    consts = _pinned_consts(PARAMS)
    mt, ct, ma, ca = consts[10:]
    rng = np.random.default_rng(5)
    for row in rng.uniform(-4.0, 4.0, size=(2000, 10)).tolist():
        theta, q_h, q_f, td, qhd, qfd, sz_p, phi, q_l, q_r = row
        M, h = _reference_pinned(consts, theta, q_h, q_f, td, qhd, qfd)
        v = (td, qhd, qfd)
        ke = 0.5 * sum(M[i][j] * v[i] * v[j] for i in range(3) for j in range(3))
        zc = ((mt * (sz_p - ct * math.cos(phi))) + ma * (sz_p - ca * math.cos(phi + q_l))
              + ma * (sz_p - ca * math.cos(phi + q_r)))
        out = _pinned_step(consts, theta, q_h, q_f, td, qhd, qfd, sz_p, math.cos(phi),
                           math.cos(phi + q_l), math.cos(phi + q_r))
        assert out == tuple(M[0] + M[1] + M[2] + h) + (ke + GRAVITY_M_S2 * zc,)
        assert pinned_dynamics(PARAMS, theta, q_h, q_f, td, qhd, qfd) == (M, h)


def test_in_range_equals_the_former_clip():
    ctrl = MidLevelController(PARAMS, physics.HolderLayout(((0.0, 0.0), (0.9, 0.0))))
    lo, hi = ctrl._q_lo, ctrl._q_hi

    def former(target, current):
        target = current + _wrap(target - current)
        if target > hi and target - 2.0 * math.pi >= lo:
            target -= 2.0 * math.pi
        elif target < lo and target + 2.0 * math.pi <= hi:
            target += 2.0 * math.pi
        return min(max(target, lo), hi)

    rng = np.random.default_rng(7)
    cases = rng.uniform(-12.0, 12.0, size=(20000, 2)).tolist()
    edges = [lo, hi, lo - 2 * math.pi, hi + 2 * math.pi, lo + 1e-12, hi - 1e-12, 0.0, -0.0, math.pi]
    cases += [(a, b) for a in edges for b in edges + [lo + 0.5, hi - 0.5]]
    for target, current in cases:
        assert ctrl._in_range(target, current) == former(target, current)
    assert math.isnan(ctrl._in_range(math.nan, 1.0)) and math.isnan(former(math.nan, 1.0))
