"""The high level's ending after its last grasp: the released arm brought under control.

A real arm has muscle tone; after the catch the released arm (and the swing) is braked, not left
limp.  :func:`hang_keys` turns the mid-level controller's own HANG behaviour (the swing braked by
the lean, the free arm's PD, ``free_arm_kp_1_s2`` / ``free_arm_kd_1_s``, with its speed cap) into
a handful of sparse torque keys after the last committed key, so the high level's output stays
sparse keys (Graph-Editor friendly) and the open-loop verification from the start applies
exactly what is baked.

Each key is planned from the state the keys so far lead to (open loop, the Simulator itself):
from there the mid-level controller runs closed loop to the key's time, and the key's value is
the least-squares fit of the smoothstep segment from the previous key to the controller's
torques over that stretch.  So the feedback is refreshed at every key, the keyed curve does not
drift from the controller the way one fit of a closed-loop run would (the stretch after a key
starts from where the keys, not the closed loop, put the body).

:func:`hang_report` gives the figures of a trajectory after its last grasp (the free arm's peak
speed, the energy the shoulder stops took, the time near the stops, the peak torque).
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence

import numpy as np

from ..midlevel import MidLevelController, MidLevelParams
from ..simulator import Simulator
from ..trajectory import Trajectory
from .keys import TorqueKeys

HANG = "HANG"


def check_key_times(key_times_s: Sequence[float], dt: float) -> None:
    """The ending's key times (after the last committed key) at least a physics step apart."""
    gaps = np.diff(np.concatenate([[0.0], np.asarray(key_times_s, dtype=float)]))
    if gaps.size and gaps.min() < dt - 1e-12:
        raise ValueError(f"hang_key_times_s must be at least a physics step ({dt:g} s) apart, "
                         f"got {tuple(key_times_s)!r}")


def hang_keys(sim: Simulator, t0_s: float, u0_nm, key_times_s: Sequence[float],
              mid: Optional[MidLevelParams] = None) -> TorqueKeys:
    """Keys (state ``HANG``) at ``t0_s + key_times_s`` continuing a curve whose last key is
    ``u0_nm`` (L, R) at ``t0_s``, ``sim`` being in the state that curve reaches at ``t0_s``
    (``sim`` is untouched).  The values track the mid-level controller hanging from the hand
    that holds (no target: it brakes the swing and the free arm); see the module docstring.
    Values are clipped to the torque limit, so the smoothstep curve stays within it."""
    dt = sim.settings.timestep_s
    lim = sim.params.torque_limit_nm
    t0 = float(t0_s)
    times = np.array([t0 + float(o) for o in key_times_s])
    if times.size == 0:
        return TorqueKeys(np.zeros(0), np.zeros((0, 2)), [])
    check_key_times(key_times_s, dt)
    cur = sim.clone()
    cur.target = None  # hang here: no grasp in the ending, the controller brakes
    t_prev, v_prev = t0, np.asarray(u0_nm, dtype=float).reshape(2)
    keys = TorqueKeys.single(t0, v_prev, HANG)
    values = []
    for t_k in times:
        n = int(round((t_k - cur.time_s) / dt))
        probe = cur.clone()
        ctrl = MidLevelController(sim.params, sim.holders, mid=mid, settings=sim.settings)
        tr = probe.run(ctrl, n * dt)
        t, u = tr.time_s[1:], tr.torque_nm[1:]
        s = (t - t_prev) / (t_k - t_prev)
        w = s * s * (3.0 - 2.0 * s)
        v_k = v_prev + (w[:, None] * (u - v_prev)).sum(axis=0) / float((w * w).sum())
        v_k = np.clip(v_k, -lim, lim)
        values.append(v_k)
        keys = keys.extended([t_k], v_k[None], HANG)
        cur.run(keys.sampled(cur.time_s, cur.time_s + n * dt, dt), n * dt)
        t_prev, v_prev = float(t_k), v_k
    return TorqueKeys(times, np.array(values), [HANG] * times.size)


def hang_report(traj: Trajectory, joint_limit_margin_deg: float = 3.0,
                from_s: Optional[float] = None) -> Dict[str, object]:
    """Figures of ``traj`` after ``from_s`` (default: its last grasp; None figures without
    one): ``free_arm_peak_speed_rad_s`` (the arm not holding at the end), ``peak_joint_speed_rad_s``
    (both shoulders), ``stop_energy_j`` (what the shoulder stops took: minus the energy the
    bookkeeping does not account for over that stretch, as ``Trajectory.energy_unaccounted_j``),
    ``time_at_joint_limits_s`` (within ``joint_limit_margin_deg`` of a stop), ``max_abs_torque_nm``."""
    if from_s is None:
        grasps = traj.grasp_events()
        if not grasps:
            return {"from_s": None}
        from_s = grasps[-1].time_s
    i0 = int(np.searchsorted(traj.time_s, from_s + 1e-9))
    if i0 <= 0 or i0 >= len(traj.time_s):
        return {"from_s": float(from_s)}
    sl = slice(i0, None)
    free = 4 if traj.reference_hand[-1] == "L" else 3
    q, qd = traj.qpos[sl, 3:5], traj.qvel[sl, 3:5]
    lo, hi = traj.params.shoulder_range_rad
    m = math.radians(joint_limit_margin_deg)
    near = ((q <= lo + m) | (q >= hi - m)).any(axis=1)
    dts = np.diff(traj.time_s[sl], append=traj.time_s[-1])
    booked = traj.actuator_work_j - traj.impact_loss_j + traj.damping_work_j + traj.grip_work_j
    unaccounted = float((traj.total_energy_j[-1] - traj.total_energy_j[i0 - 1]) - (booked[-1] - booked[i0 - 1]))
    return {"from_s": float(from_s), "until_s": float(traj.time_s[-1]),
            "free_arm_peak_speed_rad_s": float(np.abs(traj.qvel[sl, free]).max()),
            "peak_joint_speed_rad_s": float(np.abs(qd).max()),
            "stop_energy_j": max(0.0, -unaccounted),
            "time_at_joint_limits_s": float(np.sum(dts[near])),
            "max_abs_torque_nm": float(np.abs(traj.torque_nm[sl]).max())}
