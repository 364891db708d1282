"""The search: :func:`optimise` runs the swings holder after holder (warm starts, retries,
backtracking, the verifying simulation); a swing runs its states SFD -> SFU -> GRP ... up to a
grasp the real :class:`physics.Simulator` confirms."""
from __future__ import annotations

import time
from typing import Callable, List, Optional, Union

import numpy as np

from .. import kinematics as kin
from .. import swing_states as ss
from ..batch_eval import BatchEvaluator, Snapshot, snapshot
from ..midlevel import MidLevelController
from ..params import HolderLayout, PrimateParams, SimSettings, StartState
from ..simulator import Simulator
from ..torque import SampledTorque
from ..trajectory import Event
from .config import OptimiserConfig, ProgressFn
from .constraints import _constraint_failures, constraint_report
from .hang import HANG, check_key_times, hang_keys, hang_report
from .keys import TorqueKeys
from .problem import GRP, _Problem
from .results import OptimiseResult


WarmStart = Union[None, str, SampledTorque, TorqueKeys, Callable]


def _warm_callable(warm: WarmStart) -> Optional[Callable[[np.ndarray], np.ndarray]]:
    """A function of absolute times (n,) -> torques (n, 2), or None for "previous"/zero."""
    if warm is None or (isinstance(warm, str) and warm in ("zero", "default", "previous", "midlevel")):
        return None
    if isinstance(warm, SampledTorque):
        return warm.at
    if isinstance(warm, TorqueKeys):
        return warm
    if callable(warm):
        return lambda t: np.asarray(warm(np.asarray(t, dtype=float)), dtype=float).reshape(-1, 2)
    raise ValueError(f"warm_start must be None, 'zero', 'previous', a SampledTorque, TorqueKeys or a "
                     f"callable, got {warm!r}")


def _commit(prob: _Problem, snap: Snapshot, committed: TorqueKeys, times, values, state: str, t_end: float):
    """Committed keys up to ``t_end`` and the snapshot there (re-simulated with those keys).

    Invariant: the last committed key is never before the snapshot's time, so cutting the new
    keys (at or after that key) changes the curve only after the snapshot."""
    t_cut = max(t_end, committed.times_s[-1])
    keys = committed.extended(times, values, state).truncated(t_cut, state)
    n = int(round((t_end - snap.time_s) / prob.dt))
    if n <= 0:
        return keys, snap
    _q, _v, states = prob.advance(snap, keys, n)
    return keys, snap.with_state(states[-1], snap.time_s + n * prob.dt)


def _swap_lr(f):
    return lambda t: f(t)[:, ::-1]


def optimise(params: PrimateParams, holders: HolderLayout, settings: Optional[SimSettings] = None,
             start: Optional[StartState] = None, config: Optional[OptimiserConfig] = None,
             warm_start: WarmStart = None, seed: int = 0, nthread: int = 2,
             progress: Optional[ProgressFn] = None, cancel=None,
             max_grasps: Optional[int] = None) -> OptimiseResult:
    """Optimise the shoulder torque curves so the primate grasps holder after holder.

    ``start`` is the start state on ``holders.start_holder`` (default: hanging at rest).  The
    run continues from grasp to grasp until the last holder (or ``max_grasps`` grasps).
    ``warm_start``: None / "zero" (zero torque), "previous" (each swing starts from the previous
    swing's curve, shifted in time and mirrored left/right), "midlevel" (each swing starts from the
    mid-level controller's curve from that swing's start, :func:`midlevel_curve`), or a curve
    over absolute time (a
    :class:`SampledTorque`, e.g. the mid-level controller's baked curve, :class:`TorqueKeys`, or
    ``f(times_s (n,)) -> (n, 2)``).  ``seed`` makes the result reproducible (independent of
    ``nthread``).  ``progress(state, generation, best_objective)`` is called once per generation;
    ``cancel`` (a callable returning True, or a ``threading.Event``) is checked once per
    generation and raises :class:`OptimisationCancelled`.
    """
    settings = settings or SimSettings()
    if settings.grip_seat_s > 0.0:
        # its batch rollouts (native MuJoCo, many candidates at once) keep the grip where the
        # hand closed, so what it optimised would not be what the Simulator then runs
        raise ValueError(f"grip seating (grip_seat_s {settings.grip_seat_s:g} s) is not modelled by the "
                         f"optimiser's rollouts; set grip_seat_s to 0 for the high level")
    cfg = config or OptimiserConfig()
    if cfg.hang_control:
        check_key_times(cfg.hang_key_times_s, settings.timestep_s)  # (before the search, not after)
    t_wall0 = time.perf_counter()
    sim = Simulator(params, holders, settings, start)
    rng = np.random.default_rng(seed)
    warm_abs = _warm_callable(warm_start)
    use_previous = isinstance(warm_start, str) and warm_start == "previous"
    last_holder = holders.count - 1
    wanted = (last_holder - holders.start_holder) if max_grasps is None else int(max_grasps)
    committed = TorqueKeys.single(sim.time_s, np.zeros(2), "start")
    grasps: List[Event] = []
    first_grasp_wall = None
    message = ""
    prev_swing = None  # (keys, t_start, hand) of the previous successful swing
    done = []  # per grasped swing, what to restore to redo it: (simulator state, committed, prev_swing)
    backtracks = 0
    with BatchEvaluator(sim.model, nthread) as ev:
        prob = _Problem(params, holders, settings, cfg, ev, rng, progress, cancel, t_wall0)
        while len(grasps) < wanted and sim.target is not None:
            swing_start = snapshot(sim)
            before = (sim.save_state(), committed, prev_swing)
            warm = warm_abs
            if use_previous and prev_swing is not None:
                pk, pt0, phand = prev_swing
                shift = swing_start.time_s - pt0
                base = (lambda t, pk=pk, shift=shift: pk(np.asarray(t) - shift))
                warm = _swap_lr(base) if phand != swing_start.holding_hand else base
            tries = [warm] * (1 + cfg.swing_retries)
            if cfg.midlevel_fallback and warm_start != "midlevel":
                tries.append("midlevel")
            if warm_start == "midlevel":
                tries = ["midlevel"]
            for w in tries:
                if isinstance(w, str):  # "midlevel": the mid-level controller's curve from here
                    w = midlevel_curve(sim, cfg.midlevel_max_s).at
                ok, keys, msg = _optimise_one_swing(prob, sim, swing_start, committed, w)
                if ok or prob.over_budget():
                    break
            if not ok and done and backtracks < cfg.max_backtracks and not prob.over_budget():
                # redo the previous swing (fresh samples: the generator has moved on)
                backtracks += 1
                saved, committed, prev_swing = done.pop()
                sim.restore_state(saved)
                grasps.pop()
                continue
            if not ok:
                message = msg
                if prob.over_budget():  # the search was cut short, whatever the last state said
                    message = (f"time budget of {cfg.time_budget_s:g} s exhausted before holder "
                               f"{swing_start.target_holder} ({msg}); raise time_budget_s")
                committed = keys
                break
            done.append(before)
            committed = keys
            grasps.append(sim.events[-1] if sim.events[-1].type == "grasp" else
                          [e for e in sim.events if e.type == "grasp"][-1])
            if first_grasp_wall is None:
                first_grasp_wall = time.perf_counter() - t_wall0
            prev_swing = (committed, swing_start.time_s, swing_start.holding_hand)
        evaluations = prob.evaluations
        records = prob.records
    # final curve: the ending after the last key (the released arm under control, hang.py),
    # then verify from the start: the verification applies exactly the keys returned
    t_last = float(committed.times_s[-1])
    final = _ending(params, holders, settings, start, committed, cfg)
    duration = t_last + cfg.hang_s
    torque = final.sampled(0.0, duration, settings.timestep_s)
    vsim = Simulator(params, holders, settings, start)
    traj = vsim.run(torque, duration)
    vgrasps = traj.grasp_events()
    constraints = constraint_report(traj, settings, joint_limit_margin_deg=cfg.joint_limit_margin_deg)
    success = len(vgrasps) >= wanted and wanted > 0 and not message and constraints["feasible"]
    if len(vgrasps) < len(grasps) and not message:
        message = f"verification grasped {len(vgrasps)} holders, the optimiser {len(grasps)}"
        success = False
    if not constraints["feasible"] and not message:
        message = "verification broke a constraint: " + _constraint_failures(constraints, cfg.joint_limit_margin_deg)
    return OptimiseResult(success=success, torque=torque, keys=final, trajectory=traj, grasps=vgrasps,
                          states=records, evaluations=evaluations, wall_time_s=time.perf_counter() - t_wall0,
                          first_grasp_wall_time_s=first_grasp_wall, seed=seed, nthread=nthread, message=message,
                          constraints=constraints, backtracks=backtracks,
                          hang=hang_report(traj, cfg.joint_limit_margin_deg))


def _ending(params, holders, settings, start, committed: TorqueKeys, cfg: OptimiserConfig) -> TorqueKeys:
    """``committed`` and the keys after its last one: with ``cfg.hang_control``, the mid-level
    controller's hang turned into keys at ``cfg.hang_key_times_s`` (those within ``hang_s``,
    :func:`hang_keys`, from the state ``committed`` reaches at its last key, simulated from
    the start as the verification does); without it, or with no key time within ``hang_s``
    (the last committed torque would be held open loop), the torques ease to zero over 0.3 s."""
    t_last = float(committed.times_s[-1])
    times = [t for t in cfg.hang_key_times_s if t <= cfg.hang_s + 1e-9]
    if not cfg.hang_control or not times:
        return committed.extended([t_last + 0.3], np.zeros((1, 2)), HANG)
    sim = Simulator(params, holders, settings, start)
    if t_last > 0.0:
        sim.run(committed.sampled(0.0, t_last, settings.timestep_s), t_last)
    tail = hang_keys(sim, t_last, committed.values_nm[-1], times)
    return committed.extended(tail.times_s, tail.values_nm, HANG)


def midlevel_curve(sim: Simulator, max_s: float = 8.0) -> SampledTorque:
    """The mid-level controller's torque curve from ``sim``'s current state until its next grasp
    (or ``max_s``), over absolute time: a warm start for the optimiser (``sim`` is untouched)."""
    c = sim.clone()
    ctrl = MidLevelController(sim.params, sim.holders, settings=sim.settings)

    def stop(s):
        return ctrl.failure is not None or any(e.type == "grasp" for e in s.events)

    traj = c.run(ctrl, max_s, stop=stop)
    return SampledTorque(traj.time_s, traj.torque_nm)


def _optimise_one_swing(prob: _Problem, sim: Simulator, snap: Snapshot, committed: TorqueKeys, warm):
    """States along one holder's swing up to a verified grasp.  Returns (ok, committed, message)."""
    cfg = prob.cfg
    forward = 0
    name = prob.state_now(snap)
    # after a grasp the released arm keeps moving: the swing's first state gets an early key
    after_grasp = snap.holding_holder != prob.holders.start_holder
    t_grasp0 = snap.time_s
    first_state = after_grasp
    while True:
        if prob.over_budget():
            return False, committed, "time budget exhausted"
        if name in (ss.SFD, ss.SBD, ss.SBU):
            if first_state:  # a state that ends at once (just after a grasp) is not optimised
                dur = prob.estimate_end(name, snap, committed, warm)
                if dur <= 2 * cfg.min_key_gap_s:
                    n = int(round(dur / prob.dt))
                    committed = committed.truncated(max(snap.time_s + n * prob.dt, committed.times_s[-1]), name)
                    if n > 0:
                        _q, _v, states = prob.advance(snap, committed, n)
                        snap = snap.with_state(states[-1], snap.time_s + n * prob.dt)
                    name = {ss.SFD: ss.SFU, ss.SBD: ss.SBU, ss.SBU: ss.SFD}[name]
                    continue
            early = after_grasp and snap.time_s - t_grasp0 < cfg.early_window_s
            best, times, t_end = prob.optimise_swing_state(name, snap, committed, warm, early=early)
            first_state = False
            if not best["feasible"]:
                return False, committed, f"{name} before holder {snap.target_holder}: no feasible curve"
            committed, snap = _commit(prob, snap, committed, times, best["values"], name, t_end)
            name = {ss.SFD: ss.SFU, ss.SBD: ss.SBU, ss.SBU: ss.SFD}[name]
            continue
        # SFU, then GRP from its alarm
        forward += 1
        sfu_snap, sfu_keys = snap, committed
        early = after_grasp and snap.time_s - t_grasp0 < cfg.early_window_s
        best, times, t_top = prob.optimise_swing_state(ss.SFU, snap, committed, warm, early=early)
        first_state = False
        d = np.hypot(*(kin.palm_pos(best["qpos"], prob.params, snap.free_hand) - prob.target_xz(snap)).T)
        k_top = int(round((t_top - snap.time_s) / prob.dt))
        alarm = np.flatnonzero(d[:k_top] <= cfg.grp_alarm_d_gt_m)
        k_g = int(alarm[0]) if alarm.size else k_top
        k_g = max(0, min(k_g, int(round((t_top - cfg.grp_min_window_s - snap.time_s) / prob.dt))))
        t_g = snap.time_s + k_g * prob.dt
        if k_g > 0:
            keys_g, snap_g = _commit(prob, snap, committed, times, best["values"], ss.SFU, t_g)
        else:
            keys_g, snap_g = committed, snap
        sfu_best, sfu_times = best, times
        # GRP from the alarm keeps the SFU curve before it: only if that part is feasible (an
        # infeasible SFU may violate a constraint before the alarm, where GRP's check starts)
        alarm_ok = best["feasible"] or prob.prefix_feasible(snap, keys_g, k_g)
        for attempt, (s0, k0) in (("alarm", (snap_g, keys_g)), ("whole-up-swing", (sfu_snap, sfu_keys))):
            if attempt == "alarm" and not alarm_ok:
                continue
            if attempt == "whole-up-swing" and k_g == 0:
                continue
            gbest, gtimes, t_grasp = prob.optimise_grp(s0, k0, t_top, warm, attempt)
            if gbest["success"]:
                keys, _snap = _commit(prob, s0, k0, gtimes, gbest["values"], GRP, t_grasp)
                ok = _verify_grasp(prob, sim, keys, t_grasp)
                if ok:  # keys stay as verified (the simulator may grasp a little before t_grasp)
                    return True, keys, ""
        # no grasp this forward swing: keep the energy-maximising SFU to the top, swing on
        if not sfu_best["feasible"]:
            return False, committed, f"SFU before holder {snap.target_holder}: no feasible curve"
        if forward >= cfg.max_forward_swings:
            return False, committed, f"no grasp of holder {snap.target_holder} in {forward} forward swings"
        committed, snap = _commit(prob, sfu_snap, sfu_keys, sfu_times, sfu_best["values"], ss.SFU, t_top)
        name = ss.SBD


def _verify_grasp(prob: _Problem, sim: Simulator, keys: TorqueKeys, t_grasp: float) -> bool:
    """Run the real Simulator from its current state with ``keys`` until its grasp rule fires."""
    n_before = len(sim.events)
    target = sim.target
    t0 = sim.time_s
    duration = t_grasp - t0 + 0.05
    torque = keys.sampled(t0, t0 + duration + prob.dt, prob.dt)

    def grasped(s):
        return any(e.type == "grasp" for e in s.events[n_before:])

    saved = sim.save_state()  # rewind point in case the grasp does not fire
    sim.run(torque, duration, stop=grasped)
    ok = any(e.type == "grasp" and e.holder == target for e in sim.events[n_before:])
    if not ok:
        sim.restore_state(saved)
    return ok
