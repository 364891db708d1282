"""Whole-body quantities of the three-link primate, each written once: its vectorised form
(numpy, any leading shape of ``qpos`` (..., 5)) beside its scalar form (one state, plain
floats, for per-step code).

* kinetic energy: :func:`kinetic_energy_j` / :func:`kinetic_energy_j_scalar`, and the
  generalised form 1/2 v^T M v with MuJoCo's mass matrix, :func:`kinetic_energy_mass_matrix_j`;
* potential energy relative to a height: :func:`potential_energy_j` /
  :func:`potential_energy_j_scalar`;
* angular momentum about a point: :func:`angular_momentum` / :func:`angular_momentum_scalar`;
* the grasp rule (the free palm within the tolerance of the target and slower than the palm-speed
  limit): :func:`grasp_test` / :func:`grasp_test_scalar`.

The centre of mass and angle wrapping are geometry and live with the other positions and angles
in :mod:`physics.kinematics` (``com_pos`` / ``com_pos_scalar``, ``wrap_angle`` /
``wrap_angle_scalar``).  The per-step torques of a run are recorded once, by the simulator
(``Trajectory.step_time_s`` / ``step_torque_nm``).

The two forms agree to rounding, not bit for bit (numpy and ``math`` round differently, and
each form keeps the operation order of the code that used it before, so that moving that code
here changed no result); tests/physics/test_body.py checks them against each other and against
MuJoCo's own quantities (``mj_energyPos`` / ``mj_energyVel``, ``subtree_com``, ``subtree_angmom``).
Signs: x forward, z up; angular momentum is + when the body rotates toward +x below the pivot
(about -y, the model's hinge axis).
"""
from __future__ import annotations

import math
from typing import Iterator, Optional, Tuple

import numpy as np

from . import kinematics as kin
from .params import GRAVITY_M_S2, Link, PrimateParams


# -- per-link terms ---------------------------------------------------------------------------
def link_states(qpos, qvel, params: PrimateParams) -> Iterator[Tuple[Link, np.ndarray, np.ndarray, np.ndarray]]:
    """Per link (trunk, arm L, arm R): ``(link, com position (..., 2), com velocity (..., 2),
    absolute angular rate (...))``."""
    s, s_dot = qpos[..., 0:2], qvel[..., 0:2]
    phi, phi_dot = qpos[..., 2], qvel[..., 2]
    trunk, arm = params.trunk, params.arm
    for angle, rate, link in ((phi, phi_dot, trunk),
                              (phi + qpos[..., 3], phi_dot + qvel[..., 3], arm),
                              (phi + qpos[..., 4], phi_dot + qvel[..., 4], arm)):
        sin, cos = np.sin(angle), np.cos(angle)
        r = np.stack([s[..., 0] + link.com_m * sin, s[..., 1] - link.com_m * cos], axis=-1)
        v = np.stack([s_dot[..., 0] + link.com_m * rate * cos, s_dot[..., 1] + link.com_m * rate * sin], axis=-1)
        yield link, r, v, rate


def _link_angles_scalar(qpos, qvel, params: PrimateParams):
    """Per link (trunk, arm L, arm R): ``(link, absolute angle, absolute rate)`` as floats (rate
    None without ``qvel``)."""
    phi = float(qpos[2])
    trunk, arm = params.trunk, params.arm
    angles = (phi, phi + float(qpos[3]), phi + float(qpos[4]))
    if qvel is None:
        rates = (None, None, None)
    else:
        wphi = float(qvel[2])
        rates = (wphi, wphi + float(qvel[3]), wphi + float(qvel[4]))
    return tuple(zip((trunk, arm, arm), angles, rates))


# -- kinetic energy -----------------------------------------------------------------------------
def kinetic_energy_j(qpos, qvel, params: PrimateParams):
    """E_K = sum over links of 1/2 m |v_com|^2 + 1/2 I w^2 (J)."""
    total = 0.0
    for link, _r, v, rate in link_states(qpos, qvel, params):
        total = total + 0.5 * link.mass_kg * np.sum(v * v, axis=-1) + 0.5 * link.inertia_kgm2 * rate * rate
    return total


def kinetic_energy_j_scalar(qpos, qvel, params: PrimateParams) -> float:
    """Scalar form of :func:`kinetic_energy_j` for one state."""
    vx0, vz0 = float(qvel[0]), float(qvel[1])
    total = 0.0
    for link, ang, rate in _link_angles_scalar(qpos, qvel, params):
        c = link.com_m
        ux = vx0 + c * rate * math.cos(ang)
        uz = vz0 + c * rate * math.sin(ang)
        total += 0.5 * link.mass_kg * (ux * ux + uz * uz) + 0.5 * link.inertia_kgm2 * rate * rate
    return total


def kinetic_energy_mass_matrix_j(mass_matrix: np.ndarray, qvel: np.ndarray) -> float:
    """E_K = 1/2 v^T M v (J) with the joint-space inertia ``mass_matrix`` (MuJoCo's ``mj_fullM``);
    the same quantity as :func:`kinetic_energy_j` in generalised coordinates."""
    return 0.5 * float(qvel @ mass_matrix @ qvel)


# -- potential energy ---------------------------------------------------------------------------
def potential_energy_j(qpos, params: PrimateParams, ref_z_m):
    """E_P = M g (z_com - ref_z_m) (J), e.g. relative to the held holder's height (``ref_z_m``
    broadcasts against the samples)."""
    return params.total_mass_kg * GRAVITY_M_S2 * (kin.com_pos(qpos, params)[..., 1] - ref_z_m)


def potential_energy_j_scalar(qpos, params: PrimateParams, ref_z_m: float) -> float:
    """Scalar form of :func:`potential_energy_j`: g * sum over links of m (z_com - ref_z_m)."""
    sz = float(qpos[1]) - float(ref_z_m)
    zc = 0.0
    for link, ang, _rate in _link_angles_scalar(qpos, None, params):
        zc += link.mass_kg * (sz - link.com_m * math.cos(ang))
    return GRAVITY_M_S2 * zc


# -- angular momentum ---------------------------------------------------------------------------
def angular_momentum(qpos, qvel, params: PrimateParams, pivot_xz):
    """Whole-body angular momentum about ``pivot_xz`` (kg m^2/s), + rotating toward +x below it.

    A point mass at ``r`` (relative to the pivot) with velocity ``v`` contributes
    ``m (r_x v_z - r_z v_x)``; a link rotating at ``w`` adds ``I w``."""
    pivot = np.asarray(pivot_xz, dtype=float)
    total = 0.0
    for link, r, v, rate in link_states(qpos, qvel, params):
        rel = r - pivot
        total = total + link.mass_kg * (rel[..., 0] * v[..., 1] - rel[..., 1] * v[..., 0]) + link.inertia_kgm2 * rate
    return total


def angular_momentum_scalar(qpos, qvel, params: PrimateParams, pivot_xz) -> float:
    """Scalar form of :func:`angular_momentum` for one state."""
    sx, sz = float(qpos[0]) - float(pivot_xz[0]), float(qpos[1]) - float(pivot_xz[1])
    vx, vz = float(qvel[0]), float(qvel[1])
    total = 0.0
    for link, ang, rate in _link_angles_scalar(qpos, qvel, params):
        c = link.com_m
        sa, ca = math.sin(ang), math.cos(ang)
        rx, rz = sx + c * sa, sz - c * ca
        ux, uz = vx + c * rate * ca, vz + c * rate * sa
        total += link.mass_kg * (rx * uz - rz * ux) + link.inertia_kgm2 * rate
    return total


# -- the grasp rule -----------------------------------------------------------------------------
def grasp_test(qpos, qvel, params: PrimateParams, hand: str, target_xz, tol_m: float, vmax_m_s: float):
    """The grasp rule over states (..., 5): ``hand``'s palm within ``tol_m`` of ``target_xz`` and
    slower than ``vmax_m_s`` (the target is fixed, so this is the speed relative to it).

    Returns ``(d_gt_m (...), palm_speed_m_s (...), grasps (...) bool)``."""
    p = kin.palm_pos(qpos, params, hand)
    d = np.hypot(p[..., 0] - target_xz[0], p[..., 1] - target_xz[1])
    speed = np.linalg.norm(kin.palm_vel(qpos, qvel, params, hand), axis=-1)
    return d, speed, (d <= tol_m) & (speed <= vmax_m_s)


def grasp_test_scalar(qpos, qvel, params: PrimateParams, hand: str, target_xz, tol_m: float,
                      vmax_m_s: float) -> Tuple[float, Optional[float], bool]:
    """Scalar form of :func:`grasp_test` for one state (what the simulator checks every step).

    Returns ``(squared palm-target distance (m^2), palm speed (m/s) or None when the palm is
    outside the tolerance (not computed), grasps)``."""
    q = np.asarray(qpos).tolist()
    la = params.arm_length_m
    a = q[2] + q[kin.SHOULDER_QPOS[hand]]
    dx = q[0] + la * math.sin(a) - target_xz[0]
    dz = q[1] - la * math.cos(a) - target_xz[1]
    gap2 = dx * dx + dz * dz
    if gap2 > tol_m ** 2:
        return gap2, None, False
    speed = float(np.linalg.norm(kin.palm_vel(qpos, qvel, params, hand)))
    return gap2, speed, speed <= vmax_m_s


__all__ = ["link_states", "kinetic_energy_j", "kinetic_energy_j_scalar", "kinetic_energy_mass_matrix_j",
           "potential_energy_j", "potential_energy_j_scalar", "angular_momentum",
           "angular_momentum_scalar", "grasp_test", "grasp_test_scalar"]
