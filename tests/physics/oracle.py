"""Independent reference dynamics for the physics tests: the three-link tree hanging from a bar.

Derived by hand, in reduced (minimal) coordinates, without MuJoCo.  The holding palm is a fixed
pivot P (the bar); the generalised coordinates are the three ABSOLUTE link angles (from the
downward vertical, positive toward +x, as in physics/params.py):

    th = (a_h, phi, a_f)   holding arm (shoulder -> palm), trunk (shoulder -> hip), free arm.

The shoulder is S = P - La dir(a_h), dir(a) = (sin a, -cos a).  Every material point is
r = P + sum_j l_j dir(th_j) with constant lever arms l_j; for the centres of mass:

    holding arm  l = (-(La - ca), 0,  0 )
    trunk        l = (-La,        ct, 0 )
    free arm     l = (-La,        0,  ca)
    free palm    l = (-La,        0,  La)   (not a mass; for the hand position)

Since dir'(a) = (cos a, sin a) and dir'(a).dir'(b) = cos(a - b), the kinetic energy is

    T = 1/2 sum_jk A_jk cos(th_j - th_k) thd_j thd_k + 1/2 sum_j I_j thd_j^2,
    A_jk = sum_i m_i l_ij l_ik,

and the potential V = g sum_i m_i z_i = -g sum_j B_j cos th_j (+ const), B_j = sum_i m_i l_ij.
Lagrange's equations (d/dt dT/dthd - dT/dth + dV/dth = Q) give

    M(th) thdd = Q - c(th, thd) - g(th),
    M_jk = A_jk cos(th_j - th_k) + I_j delta_jk,
    c_j  = sum_k A_jk sin(th_j - th_k) thd_k^2,
    g_j  = g B_j sin th_j.

Written out for this tree (m_a arm mass, m_t trunk mass, m = m_t + 2 m_a):

    A_hh = m_a (La - ca)^2 + (m_t + m_a) La^2     A_hp = -m_t La ct     A_hf = -m_a La ca
    A_pp = m_t ct^2                               A_pf = 0              A_ff = m_a ca^2
    B_h = -(m_a (La - ca) + (m_t + m_a) La)       B_p = m_t ct          B_f = m_a ca

The shoulder angles are q_h = a_h - phi and q_f = a_f - phi, so a shoulder torque tau (plus
the joint damping -b qd) does virtual work tau dq: Q = (tau_h, -tau_h - tau_f, tau_f).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

G = 9.81


@dataclass(frozen=True)
class HangingTree:
    """Body data: arm mass/length/com/inertia, trunk mass/length/com/inertia, damping, bar P."""

    m_a: float
    La: float
    ca: float
    Ia: float
    m_t: float
    Lt: float
    ct: float
    It: float
    damping: float = 0.0
    pivot: tuple = (0.0, 0.0)

    @classmethod
    def from_params(cls, params, pivot=(0.0, 0.0)) -> "HangingTree":
        a, t = params.arm, params.trunk
        return cls(a.mass_kg, a.length_m, a.com_m, a.inertia_kgm2,
                   t.mass_kg, t.length_m, t.com_m, t.inertia_kgm2,
                   params.joint_damping_nms, (float(pivot[0]), float(pivot[1])))

    # -- the written-out coefficients ---------------------------------------------------------
    @property
    def A(self) -> np.ndarray:
        ma, La, ca, mt, ct = self.m_a, self.La, self.ca, self.m_t, self.ct
        return np.array([
            [ma * (La - ca) ** 2 + (mt + ma) * La ** 2, -mt * La * ct, -ma * La * ca],
            [-mt * La * ct, mt * ct ** 2, 0.0],
            [-ma * La * ca, 0.0, ma * ca ** 2],
        ])

    @property
    def B(self) -> np.ndarray:
        ma, La, ca, mt, ct = self.m_a, self.La, self.ca, self.m_t, self.ct
        return np.array([-(ma * (La - ca) + (mt + ma) * La), mt * ct, ma * ca])

    @property
    def I(self) -> np.ndarray:
        return np.array([self.Ia, self.It, self.Ia])

    def mass_matrix(self, th) -> np.ndarray:
        th = np.asarray(th, dtype=float)
        return self.A * np.cos(th[:, None] - th[None, :]) + np.diag(self.I)

    def accel(self, th, thd, tau_h: float, tau_f: float) -> np.ndarray:
        th = np.asarray(th, dtype=float)
        thd = np.asarray(thd, dtype=float)
        M = self.mass_matrix(th)
        c = (self.A * np.sin(th[:, None] - th[None, :])) @ (thd ** 2)
        g = G * self.B * np.sin(th)
        qd_h = thd[0] - thd[1]
        qd_f = thd[2] - thd[1]
        uh = tau_h - self.damping * qd_h
        uf = tau_f - self.damping * qd_f
        Q = np.array([uh, -uh - uf, uf])
        return np.linalg.solve(M, Q - c - g)

    # -- outputs ------------------------------------------------------------------------------
    def shoulder(self, th) -> np.ndarray:
        th = np.asarray(th, dtype=float)
        return np.array(self.pivot) - self.La * np.array([math.sin(th[0]), -math.cos(th[0])])

    def free_palm(self, th) -> np.ndarray:
        th = np.asarray(th, dtype=float)
        return self.shoulder(th) + self.La * np.array([math.sin(th[2]), -math.cos(th[2])])

    def energy(self, th, thd) -> float:
        """Total energy, potential relative to the bar height (z_P = 0 gives the world's when P_z = 0)."""
        th = np.asarray(th, dtype=float)
        thd = np.asarray(thd, dtype=float)
        T = 0.5 * thd @ self.mass_matrix(th) @ thd
        V = -G * float(self.B @ np.cos(th)) + G * (self.m_t + 2 * self.m_a) * self.pivot[1]
        return float(T + V)

    def com(self, th) -> np.ndarray:
        """Whole-body centre of mass (x, z)."""
        th = np.asarray(th, dtype=float)
        m = self.m_t + 2 * self.m_a
        d = np.stack([np.sin(th), -np.cos(th)], axis=-1)
        return np.array(self.pivot) + (self.B @ d) / m

    def angular_momentum(self, th, thd) -> float:
        """Angular momentum about the pivot P, about the -y axis (positive with the angles)."""
        # H = sum_j p_j over the generalised momenta of absolute angles (a rigid rotation of all
        # links by d moves every point by d * (r - P)^perp): H = 1^T M thd.
        return float(np.ones(3) @ self.mass_matrix(th) @ np.asarray(thd, dtype=float))

    # -- integration --------------------------------------------------------------------------
    def simulate(self, th0, thd0, duration_s: float, torque=None, dt_hold: float = None,
                 rtol: float = 1e-10, atol: float = 1e-12):
        """Integrate from (th0, thd0).  ``torque``: None, or an array (n, 2) of (tau_h, tau_f)
        held constant over consecutive intervals of ``dt_hold`` (the simulator's zero-order
        hold), integrated interval by interval so the RHS is smooth within each.
        Returns (th, thd) at ``duration_s``."""
        y = np.concatenate([np.asarray(th0, float), np.asarray(thd0, float)])

        def rhs(_t, y, uh, uf):
            return np.concatenate([y[3:], self.accel(y[:3], y[3:], uh, uf)])

        if torque is None:
            sol = solve_ivp(rhs, (0.0, duration_s), y, method="DOP853", rtol=rtol, atol=atol,
                            args=(0.0, 0.0))
            y = sol.y[:, -1]
        else:
            torque = np.asarray(torque, float)
            n = int(round(duration_s / dt_hold))
            for k in range(n):
                # the RHS is smooth within a hold interval; starting with the whole interval as
                # the trial step spares the step-size search (the error control still applies)
                t_a, t_b = k * dt_hold, (k + 1) * dt_hold
                sol = solve_ivp(rhs, (t_a, t_b), y, method="DOP853", rtol=rtol, atol=atol,
                                first_step=t_b - t_a, args=(torque[k, 0], torque[k, 1]))
                y = sol.y[:, -1]
        return y[:3], y[3:]


# -- conversions from the simulator's generalised coordinates --------------------------------
def tree_state(qpos, qvel, holding_hand: str):
    """(th, thd) of the hanging tree from MuJoCo qpos/qvel = [x, z, phi, q_L, q_R] (+ rates)."""
    h, f = (3, 4) if holding_hand == "L" else (4, 3)
    th = np.array([qpos[2] + qpos[h], qpos[2], qpos[2] + qpos[f]])
    thd = np.array([qvel[2] + qvel[h], qvel[2], qvel[2] + qvel[f]])
    return th, thd


def hand_torques(torque_lr, holding_hand: str) -> np.ndarray:
    """(L, R) shoulder torques (n, 2) -> (holding, free)."""
    torque_lr = np.asarray(torque_lr, dtype=float)
    return torque_lr if holding_hand == "L" else torque_lr[:, ::-1]


def rest_energy(tree: HangingTree) -> float:
    """Energy of the hanging rest: holding arm straight up from the shoulder, the rest below."""
    return tree.energy([math.pi, 0.0, 0.0], [0.0, 0.0, 0.0])


def momenta_about_palm(tree: HangingTree, th, thd, palm_vel_xz) -> np.ndarray:
    """Generalised momenta conjugate to the absolute angles th when the tree's root palm moves.

    With the root palm's position (x_P, z_P) as two extra coordinates, every point moves with
    v = v_P + sum_j l_j thd_j dir'(th_j), so T gains the cross terms v_P . sum_j B_j thd_j dir'(th_j)
    and p_j = (M thd)_j + B_j dir'(th_j) . v_P.  A grip impulse at the palm acts only on
    (x_P, z_P), so these three momenta are what a plastic grasp at that palm conserves.
    """
    th = np.asarray(th, dtype=float)
    dprime = np.stack([np.cos(th), np.sin(th)], axis=-1)  # (3, 2)
    return tree.mass_matrix(th) @ np.asarray(thd, float) + tree.B * (dprime @ np.asarray(palm_vel_xz, float))
