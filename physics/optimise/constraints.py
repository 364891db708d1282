"""The optimiser's constraints checked on a simulated trajectory, and their failures in words."""
from __future__ import annotations

import math
from typing import Dict, Optional

import numpy as np

from ..params import SimSettings
from ..trajectory import Trajectory


def constraint_report(traj: Trajectory, settings: Optional[SimSettings] = None,
                      until_s: Optional[float] = None, joint_limit_margin_deg: float = 1.0) -> Dict[str, object]:
    """The optimiser's constraints checked on a simulated :class:`Trajectory` up to ``until_s``
    (default: the last grasp): peak shoulder speed vs ``max_joint_speed_rad_s``, time within
    ``joint_limit_margin_deg`` of a shoulder stop, peak torque vs the limit, palm speed of each
    grasp vs ``grasp_max_speed_m_s``.  ``feasible`` is True when all hold."""
    settings = settings or SimSettings()
    p = traj.params
    grasps = traj.grasp_events()
    if until_s is None:
        until_s = grasps[-1].time_s if grasps else float(traj.time_s[-1])
    mask = traj.time_s <= until_s + 1e-9
    q, qd = traj.qpos[mask, 3:5], traj.qvel[mask, 3:5]
    lo, hi = p.shoulder_range_rad
    margin = math.radians(joint_limit_margin_deg)
    at_limit = ((q <= lo + margin) | (q >= hi - margin)).any(axis=1)
    dts = np.diff(traj.time_s[mask], append=traj.time_s[mask][-1])
    out = {
        "until_s": float(until_s),
        "max_joint_speed_rad_s": float(np.abs(qd).max()) if qd.size else 0.0,
        "joint_speed_cap_rad_s": p.max_joint_speed_rad_s,
        "time_at_joint_limits_s": float(np.sum(dts[at_limit])),
        "max_abs_torque_nm": float(np.abs(traj.torque_nm[mask]).max()) if mask.any() else 0.0,
        "torque_limit_nm": p.torque_limit_nm,
        "grasp_palm_speeds_m_s": [float(e.palm_speed_m_s) for e in grasps if e.time_s <= until_s + 1e-9],
        "grasp_max_speed_m_s": settings.grasp_max_speed_m_s,
    }
    out["feasible"] = bool(out["max_joint_speed_rad_s"] <= p.max_joint_speed_rad_s + 1e-9
                           and out["time_at_joint_limits_s"] == 0.0
                           and out["max_abs_torque_nm"] <= p.torque_limit_nm + 1e-9
                           and all(v <= settings.grasp_max_speed_m_s for v in out["grasp_palm_speeds_m_s"]))
    return out


def _constraint_failures(c: Dict[str, object], margin_deg: float) -> str:
    """The broken constraints of a :func:`constraint_report`, in words."""
    out = []
    if c["max_joint_speed_rad_s"] > c["joint_speed_cap_rad_s"] + 1e-9:
        out.append(f"shoulder speed {c['max_joint_speed_rad_s']:.1f} rad/s over the cap {c['joint_speed_cap_rad_s']:g}")
    if c["time_at_joint_limits_s"] > 0.0:
        out.append(f"{c['time_at_joint_limits_s']:.3f} s within {margin_deg:g} deg of a shoulder stop")
    if c["max_abs_torque_nm"] > c["torque_limit_nm"] + 1e-9:
        out.append(f"torque {c['max_abs_torque_nm']:.1f} N m over the limit {c['torque_limit_nm']:g}")
    fast = [v for v in c["grasp_palm_speeds_m_s"] if v > c["grasp_max_speed_m_s"]]
    if fast:
        out.append(f"grasp at {max(fast):.2f} m/s over the palm-speed limit {c['grasp_max_speed_m_s']:g}")
    return "; ".join(out) or "none named"
