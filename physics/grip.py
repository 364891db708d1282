"""The grip: plastic impact of a hand closing on a holder.

When a palm closes on a holder, the palm's velocity drops to zero instantly (a perfectly
plastic impact).  For a constraint Jacobian J (the rows of every grip active after the
switch), the post-impact velocity is the projection

    v+ = v - M^-1 J^T (J M^-1 J^T)^-1 J v

which is the velocity closest to v in the kinetic-energy metric that satisfies J v+ = 0.  It
conserves the angular momentum about the new pivot (the impulse acts through it) and loses
kinetic energy 1/2 (v - v+)^T M (v - v+).  M and J come from MuJoCo's ``mj_fullM`` and
``mj_jacSite`` (MuJoCo documentation, API reference).  tests/physics/test_impact.py checks the
result against an independent derivation (the angle momenta about the grasping palm are
conserved) and tests/physics/test_bookkeeping.py the energy it books.
"""
from __future__ import annotations

from typing import Iterable, Tuple

import mujoco
import numpy as np

from .body import kinetic_energy_mass_matrix_j

PLANE_ROWS = (0, 2)  # x and z rows of a 3-D site Jacobian


def mass_matrix(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """Dense joint-space inertia matrix M(q) (``mj_forward`` must have run)."""
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    return M


def site_jacobian_xz(model: mujoco.MjModel, data: mujoco.MjData, site_id: int) -> np.ndarray:
    """2 x nv Jacobian of a site's (x, z) position."""
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, site_id)
    return jacp[list(PLANE_ROWS)]


def plastic_impact(model: mujoco.MjModel, data: mujoco.MjData,
                   site_ids: Iterable[int]) -> Tuple[np.ndarray, float, float]:
    """Velocity after a plastic impact that pins every site in ``site_ids``.

    Returns ``(qvel_after, kinetic_energy_before_j, kinetic_energy_after_j)``.  ``data`` is left
    with its kinematics computed at the current state; its ``qvel`` is not changed.
    """
    mujoco.mj_forward(model, data)
    M = mass_matrix(model, data)
    J = np.vstack([site_jacobian_xz(model, data, s) for s in site_ids])
    v = data.qvel.copy()
    minv_jt = np.linalg.solve(M, J.T)
    impulse = np.linalg.solve(J @ minv_jt, J @ v)
    v_after = v - minv_jt @ impulse
    return v_after, kinetic_energy_mass_matrix_j(M, v), kinetic_energy_mass_matrix_j(M, v_after)


# -- seating: the grip anchor pulled from where the palm closed onto the holder's centre ----------
def seat_fraction(j: int, n: int) -> float:
    """How far (0..1) the anchor has moved after seating step ``j`` (0-based) of ``n``: the
    quintic smoothstep 10 s^3 - 15 s^4 + 6 s^5 at s = (j + 1) / n, whose velocity and
    acceleration vanish at both ends (no impulse on the body when the seating starts or ends)."""
    s = min(max((j + 1) / n, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def grip_force_generalised(model: mujoco.MjModel, data: mujoco.MjData, eq_id: int) -> np.ndarray:
    """The generalised force (nv,) of equality ``eq_id``'s constraint rows, J^T f, from the
    constraint solver's answer in ``data`` (``mj_forward`` must have run)."""
    rows = np.flatnonzero((data.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (data.efc_id == eq_id))
    if rows.size == 0:
        return np.zeros(model.nv)
    jac = data.efc_J.reshape(-1, model.nv)[rows] if mujoco.mj_isSparse(model) == 0 else _sparse_rows(model, data, rows)
    return jac.T @ data.efc_force[rows]


def _sparse_rows(model: mujoco.MjModel, data: mujoco.MjData, rows: np.ndarray) -> np.ndarray:
    dense = np.zeros((data.nefc, model.nv))
    mujoco.mju_sparse2dense(dense, data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind)
    return dense[rows]

