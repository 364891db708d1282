"""Continuous brachiation along a row of holders under the mid-level controller.

:func:`run_traverse` runs the :class:`physics.midlevel.MidLevelController` from a start state
until it hangs at the last holder (plus ``settle_s``), a holder proves unreachable, or
``max_duration_s`` passes.  It returns the recorded :class:`physics.Trajectory` and per-swing
statistics; an unreachable holder raises :class:`physics.midlevel.UnreachableHolder` (with the
trajectory and statistics attached as ``.trajectory`` and ``.stats``) unless
``raise_on_unreachable=False``.
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence, Tuple


from .midlevel import MidLevelController, MidLevelParams
from .ricochet import make_controller
from .params import HolderLayout, PrimateParams, SimSettings, StartState
from .simulator import Simulator
from .swing_states import state_intervals
from .trajectory import Trajectory


def row_of_holders(count: int = 6, spacing_m: float = 0.9, offsets_deg: Sequence[float] = (),
                   start_xz=(0.0, 0.0), **layout_kwargs) -> HolderLayout:
    """``count`` holders, consecutive ones ``spacing_m`` apart (distance along the line joining
    them), the i-th step rising at ``offsets_deg[i]`` degrees (0 when not given)."""
    pts = [tuple(map(float, start_xz))]
    for i in range(count - 1):
        a = math.radians(offsets_deg[i]) if i < len(offsets_deg) else 0.0
        x, z = pts[-1]
        pts.append((x + spacing_m * math.cos(a), z + spacing_m * math.sin(a)))
    return HolderLayout(tuple(pts), **layout_kwargs)


def settle_stop(ctrl, settle_s: float):
    """``stop(sim)`` for ``Simulator.run``: true once the controller failed, or ``settle_s``
    after it was done (the last holder grasped) or the row ran out of targets."""
    done_at = [None]

    def stop(s: Simulator) -> bool:
        if ctrl.failure is not None:
            return True
        if ctrl.done or s.target is None:
            if done_at[0] is None:
                done_at[0] = s.time_s
            return s.time_s - done_at[0] >= settle_s
        return False
    return stop


def run_traverse(params: PrimateParams, holders: HolderLayout, start: Optional[StartState] = None,
                 mid_params: Optional[MidLevelParams] = None, settings: Optional[SimSettings] = None,
                 max_duration_s: float = 120.0, sample_dt_s: Optional[float] = 0.01,
                 settle_s: float = 1.0, raise_on_unreachable: bool = True,
                 controller: Optional[MidLevelController] = None,
                 record_torques: bool = False) -> Tuple[Trajectory, Dict[str, object]]:
    """Traverse ``holders`` from ``start``; returns ``(trajectory, stats)``.

    ``stats``: ``success`` (every holder after the start one grasped), ``holders_reached``,
    ``per_holder`` (one dict per target: forward_swings, grasp_s, palm_speed_m_s,
    kinetic_energy_lost_j, min_d_gt_m, misses), ``forward_swings_first``,
    ``forward_swings_later`` (list), ``peak_joint_speed_rad_s``, ``failure`` (dict or None),
    ``timed_out``, ``intervals`` (state intervals), ``summary`` (Trajectory.summary()), the pace
    (:func:`pace_stats`: ``seconds_per_holder``, ``mean_seconds_per_holder``,
    ``forward_speed_m_s``); with
    ``record_torques`` also ``step_times_s`` and ``step_torques_nm`` (n, 2): the torques of every
    physics step (what curve_fit.fit_torques should fit when the trajectory is sampled per frame).
    """
    settings = settings or SimSettings()
    mid = mid_params or MidLevelParams()
    sim = Simulator(params, holders, settings, start)
    ctrl = controller or make_controller(params, holders, mid, settings, record_torques=record_torques)
    traj = sim.run(ctrl, max_duration_s, sample_dt_s=sample_dt_s, stop=settle_stop(ctrl, settle_s))
    stats = traverse_stats(traj, ctrl)
    stats["timed_out"] = ctrl.failure is None and not stats["success"] and stats["fall"] is None
    if ctrl.record_torques:
        stats["step_times_s"], stats["step_torques_nm"] = ctrl.torque_log()
    if ctrl.failure is not None and raise_on_unreachable:
        err = ctrl.failure
        err.trajectory = traj
        err.stats = stats
        raise err
    return traj, stats


def traverse_stats(traj: Trajectory, ctrl: MidLevelController) -> Dict[str, object]:
    """Per-holder and overall figures of a traverse (see :func:`run_traverse`)."""
    summary = traj.summary()
    per = []
    for sw in ctrl.swings:
        per.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in sw.items()})
    grasps = [e for e in traj.events if e.type == "grasp"]
    targets = list(range(traj.holders.start_holder + 1, traj.holders.count))
    reached = [e.holder for e in grasps]
    success = all(t in reached for t in targets)
    fw = [p["forward_swings"] for p in per if p.get("grasp_s") is not None]
    return {
        "success": bool(success),
        "holders_reached": reached,
        "per_holder": per,
        "forward_swings_first": fw[0] if fw else None,
        "forward_swings_later": fw[1:],
        "palm_speeds_m_s": [e.palm_speed_m_s for e in grasps],
        "kinetic_energy_lost_j": [e.kinetic_energy_lost_j for e in grasps],
        "peak_joint_speed_rad_s": float(summary["max_joint_speed_rad_s"]),
        "failure": None if ctrl.failure is None else ctrl.failure.as_dict(),
        "intervals": [iv.as_dict() for iv in state_intervals(traj.time_s, traj.state)],
        "duration_s": float(traj.time_s[-1] - traj.time_s[0]),
        "summary": summary,
        # flight (physics/ricochet.py): per release, and the fall that ended a missed flight
        "flights": summary.get("flights", []),
        "fall": summary.get("fall"),
        **pace_stats(traj.holders, grasps),
    }


def pace_stats(holders, grasps) -> Dict[str, object]:
    """The traverse's pace from its ``grasps`` (grasp events, in order): ``seconds_per_holder``
    (catch to catch, from the first catch on), their mean, and ``forward_speed_m_s`` (the
    horizontal distance from the first caught holder to the last over the time between; None
    with fewer than two catches)."""
    times = [e.time_s for e in grasps]
    gaps = [float(b - a) for a, b in zip(times[:-1], times[1:])]
    if not gaps:
        return {"seconds_per_holder": [], "mean_seconds_per_holder": None, "forward_speed_m_s": None}
    x = [float(holders.positions_m[e.holder][0]) for e in (grasps[0], grasps[-1])]
    return {"seconds_per_holder": gaps, "mean_seconds_per_holder": sum(gaps) / len(gaps),
            "forward_speed_m_s": abs(x[1] - x[0]) / (times[-1] - times[0])}
