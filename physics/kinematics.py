"""Planar kinematics of the three-link primate, vectorised over samples.

All functions take generalised coordinates ``qpos`` of shape (..., 5):
``[shoulder_x_m, shoulder_z_m, trunk_angle_rad, shoulder_L_rad, shoulder_R_rad]`` and follow
the angle conventions of :mod:`physics.params`.  They are the independent, analytic side of the
simulator's outputs (MuJoCo computes the same quantities internally).  Angle wrapping and the
centre of mass also have a scalar form (one state, plain floats) beside the vectorised one; the
other whole-body quantities (energies, angular momentum, the grasp rule) are in
:mod:`physics.body`.
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np

from .params import HANDS, PrimateParams

HAND_INDEX = {"L": 0, "R": 1}
QPOS_X, QPOS_Z, QPOS_TRUNK, QPOS_L, QPOS_R = range(5)
SHOULDER_QPOS = {"L": QPOS_L, "R": QPOS_R}


def direction(angle_rad):
    """Unit vector (x, z) of a link at absolute ``angle_rad`` from the downward vertical."""
    angle_rad = np.asarray(angle_rad, dtype=float)
    return np.stack([np.sin(angle_rad), -np.cos(angle_rad)], axis=-1)


def wrap_angle(angle_rad):
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle_rad, dtype=float), 2.0 * np.pi)


def wrap_angle_scalar(angle_rad: float) -> float:
    """Scalar form of :func:`wrap_angle`."""
    return math.pi - (math.pi - angle_rad) % (2.0 * math.pi)


def vector_angle(vec):
    """Absolute angle (from the downward vertical, toward +x) of vectors (..., 2)."""
    vec = np.asarray(vec, dtype=float)
    return np.arctan2(vec[..., 0], -vec[..., 1])


def arm_angle(qpos, hand: str):
    """Absolute angle of a hand's arm (shoulder -> palm)."""
    qpos = np.asarray(qpos, dtype=float)
    return qpos[..., QPOS_TRUNK] + qpos[..., SHOULDER_QPOS[hand]]


def shoulder_pos(qpos):
    qpos = np.asarray(qpos, dtype=float)
    return qpos[..., QPOS_X:QPOS_Z + 1]


def palm_pos(qpos, params: PrimateParams, hand: str):
    """Palm position (x, z) of ``hand``."""
    return shoulder_pos(qpos) + params.arm_length_m * direction(arm_angle(qpos, hand))


def palm_vel(qpos, qvel, params: PrimateParams, hand: str):
    """Palm velocity (x, z) of ``hand``."""
    qpos = np.asarray(qpos, dtype=float)
    qvel = np.asarray(qvel, dtype=float)
    a = arm_angle(qpos, hand)
    a_dot = qvel[..., QPOS_TRUNK] + qvel[..., SHOULDER_QPOS[hand]]
    d_dir = np.stack([np.cos(a), np.sin(a)], axis=-1)  # d/da of direction(a)
    return qvel[..., QPOS_X:QPOS_Z + 1] + params.arm_length_m * a_dot[..., None] * d_dir


def pinned_qvel(qpos, angular_rates, params: PrimateParams, hand: str) -> np.ndarray:
    """The full qvel (5,) for angular rates (trunk, shoulder L, shoulder R) in rad/s with
    ``hand``'s palm at rest (its grip holds it): the shoulder's velocity follows from the rates."""
    qpos = np.asarray(qpos, dtype=float)
    rates = np.asarray(angular_rates, dtype=float).reshape(3)
    qvel = np.concatenate([[0.0, 0.0], rates])
    qvel[QPOS_X:QPOS_Z + 1] = -palm_vel(qpos, qvel, params, hand)
    return qvel


def hip_pos(qpos, params: PrimateParams):
    qpos = np.asarray(qpos, dtype=float)
    return shoulder_pos(qpos) + params.trunk_length_m * direction(qpos[..., QPOS_TRUNK])


def com_pos(qpos, params: PrimateParams):
    """Whole-body centre of mass (x, z)."""
    qpos = np.asarray(qpos, dtype=float)
    trunk, arm = params.trunk, params.arm
    s = shoulder_pos(qpos)
    acc = trunk.mass_kg * trunk.com_m * direction(qpos[..., QPOS_TRUNK])
    for hand in HANDS:
        acc = acc + arm.mass_kg * arm.com_m * direction(arm_angle(qpos, hand))
    return s + acc / params.total_mass_kg


def com_pos_scalar(qpos, params: PrimateParams, origin_xz=(0.0, 0.0)) -> Tuple[float, float]:
    """Scalar form of :func:`com_pos` for one state, relative to ``origin_xz``:
    sum over links of m (link com - origin) / total mass."""
    sx, sz = float(qpos[0]) - float(origin_xz[0]), float(qpos[1]) - float(origin_xz[1])
    phi = float(qpos[2])
    trunk, arm = params.trunk, params.arm
    mx = mz = 0.0
    for link, ang in ((trunk, phi), (arm, phi + float(qpos[3])), (arm, phi + float(qpos[4]))):
        mx += link.mass_kg * (sx + link.com_m * math.sin(ang))
        mz += link.mass_kg * (sz - link.com_m * math.cos(ang))
    return mx / params.total_mass_kg, mz / params.total_mass_kg


def theta_h(qpos, hand: str):
    """Angle of the holding arm (hand -> shoulder) to the vertical; + when the shoulder is ahead."""
    return wrap_angle(arm_angle(qpos, hand) + np.pi)


def alpha(qpos, params: PrimateParams, grasp_hand: str, target_xz):
    """Signed angle GST at the shoulder S, from the grasping arm SG to the target ST (paper Fig. 3)."""
    target_xz = np.asarray(target_xz, dtype=float)
    st = target_xz - shoulder_pos(qpos)
    return wrap_angle(vector_angle(st) - arm_angle(qpos, grasp_hand))


def other_hand(hand: str) -> str:
    return "R" if hand == "L" else "L"
