"""The shared context of one optimisation run (:class:`_Problem`): rollouts of candidate key
values from a snapshot, the constraint violations, the per-state objectives of the paper's
Table 1 (E_K / E_P states and GRP) and the CMA-ES loop over one state's keys."""
from __future__ import annotations

import math
import time
from typing import List, Optional

import numpy as np

from .. import kinematics as kin
from .. import swing_states as ss
from ..batch_eval import Snapshot, grasp_scan
from ..body import kinetic_energy_j, potential_energy_j
from .cmaes import CMAES
from .config import OptimisationCancelled
from .keys import TorqueKeys, eval_keys
from .results import StateRecord

GRP = ss.GRP


class _Problem:
    """Shared context of one optimisation run."""

    def __init__(self, params, holders, settings, config, evaluator, rng, progress, cancel, t_start_wall):
        self.params, self.holders, self.settings, self.cfg = params, holders, settings, config
        self.ev, self.rng = evaluator, rng
        self.progress, self.cancel = progress, cancel
        self.dt = settings.timestep_s
        self.lim = params.torque_limit_nm
        self.lo, self.hi = params.shoulder_range_rad
        self.margin = math.radians(config.joint_limit_margin_deg)
        self.holder_xz = np.asarray(holders.positions_m, dtype=float)
        self.t_wall0 = t_start_wall
        self.records: List[StateRecord] = []
        self.evaluations = 0

    # -- helpers ----------------------------------------------------------------------------
    def cancelled(self) -> bool:
        c = self.cancel
        if c is None:
            return False
        if hasattr(c, "is_set"):
            return bool(c.is_set())
        return bool(c())

    def over_budget(self) -> bool:
        return time.perf_counter() - self.t_wall0 > self.cfg.time_budget_s

    def step_times(self, snap: Snapshot, n: int) -> np.ndarray:
        return snap.time_s + np.arange(n) * self.dt

    def rollout(self, snap: Snapshot, keys_list_values, key_times, n):
        """Rollout K curves (committed keys + candidate values at ``key_times``)."""
        t = self.step_times(snap, n)
        u = eval_keys(key_times, keys_list_values, t)
        qpos, qvel, states = self.ev.run(snap, u)
        return u, qpos, qvel, states

    def advance(self, snap: Snapshot, keys: TorqueKeys, n: int):
        """Roll out the committed curve for n steps; returns (qpos, qvel, states) of one run."""
        u = keys(self.step_times(snap, n))[None]
        qpos, qvel, states = self.ev.run(snap, u)
        return qpos[0], qvel[0], states[0]

    def classify(self, qpos, qvel, snap: Snapshot) -> np.ndarray:
        n = qpos.shape[0]
        return ss.classify(qpos, qvel, self.params, [snap.holding_hand] * n, snap.pivot_xz)["state"]

    def state_now(self, snap: Snapshot) -> str:
        return str(self.classify(snap.qpos[None], snap.qvel[None], snap)[0])

    def target_xz(self, snap: Snapshot) -> Optional[np.ndarray]:
        return None if snap.target_holder < 0 else self.holder_xz[snap.target_holder]

    def violations(self, qpos, qvel, u, end_idx) -> np.ndarray:
        """Constraint violation (K,) over steps 0..end_idx: 0 means feasible."""
        K, n = qpos.shape[:2]
        mask = np.arange(n)[None, :] <= end_idx[:, None]
        q = qpos[..., 3:5]
        qd = qvel[..., 3:5]
        at_limit = ((q <= self.lo + self.margin) | (q >= self.hi - self.margin)).any(axis=-1)
        t_limit = np.sum(at_limit & mask, axis=1) * self.dt
        over = np.max(np.where(mask[..., None], np.abs(qd) - self.params.max_joint_speed_rad_s, -1.0), axis=(1, 2))
        u_over = np.max(np.where(mask[..., None], np.abs(u) - self.lim - 1e-9, -1.0), axis=(1, 2))
        finite = np.isfinite(qpos).all(axis=(1, 2)) & np.isfinite(qvel).all(axis=(1, 2))
        viol = 10.0 * t_limit + np.maximum(over, 0.0) + np.maximum(u_over, 0.0)
        return np.where(finite, viol, 1e6)

    # -- one state ---------------------------------------------------------------------------
    def estimate_end(self, name: str, snap: Snapshot, committed: TorqueKeys, warm) -> float:
        """Duration (s) of state ``name`` from ``snap`` under the warm-start curve."""
        n = int(round(self.cfg.max_state_s / self.dt))
        t = self.step_times(snap, n)
        base = committed(t)
        if warm is not None:
            last_key = committed.times_s[-1]
            w = warm(t)
            base = np.where((t > last_key)[:, None], w, base)
        qpos, qvel, _ = self.ev.run(snap, base[None])
        end = self.end_index(name, qpos, qvel, snap)[0]
        return float(min((end + 1) * self.dt, self.cfg.max_state_s))

    def end_index(self, name: str, qpos, qvel, snap: Snapshot) -> np.ndarray:
        """Per candidate, the first step index where state ``name`` has ended (else n-1)."""
        K, n = qpos.shape[:2]
        ends = np.full(K, n - 1)
        same = {ss.SFD: (ss.SFD,), ss.SBD: (ss.SBD,), ss.SFU: (ss.SFD, ss.SFU), ss.SBU: (ss.SBD, ss.SBU)}[name]
        for k in range(K):
            if not np.isfinite(qpos[k]).all():
                continue
            st = self.classify(qpos[k], qvel[k], snap)
            out = ~np.isin(st, same)
            if out.any():
                ends[k] = int(np.argmax(out))
        return ends

    def key_times(self, committed: TorqueKeys, t_start: float, duration: float, m: int,
                  early: bool = False) -> np.ndarray:
        """``m`` keys evenly over (start, start + duration]; ``early`` adds one ``min_key_gap_s``
        after the start (a quick response right after a grasp)."""
        first = max(t_start, committed.times_s[-1])
        n_early = self.cfg.early_keys if early else 0
        gap = self.cfg.min_key_gap_s
        t_end = max(t_start + duration, first + (m + n_early) * gap)
        if n_early:
            lead = first + gap * np.arange(1, n_early + 1)
            return np.append(lead, lead[-1] + (t_end - lead[-1]) * (np.arange(1, m + 1) / m))
        return first + (t_end - first) * (np.arange(1, m + 1) / m)

    def warm_values(self, times, committed: TorqueKeys, warm) -> np.ndarray:
        if warm is None:
            return np.repeat(committed.values_nm[-1:], times.size, axis=0)
        return np.clip(warm(times), -self.lim, self.lim)

    def run_cma(self, label: str, snap: Snapshot, committed: TorqueKeys, times: np.ndarray,
                x0_nm: np.ndarray, n_steps: int, score, max_gen: int, extra_after_success: Optional[int]):
        """CMA-ES over the key values at ``times``.  ``score(u, qpos, qvel, values_nm)`` returns
        (fitness, feasible, success, info) arrays.  Returns the best candidate and its data."""
        cfg = self.cfg
        m = times.size
        all_times = np.append(committed.times_s, times)
        cma = CMAES((x0_nm / self.lim).ravel(), cfg.sigma0, cfg.population, self.rng)
        best = None
        history = []
        stall = 0
        success_gen = None
        evals = 0
        for gen in range(max_gen):
            if self.cancelled():
                raise OptimisationCancelled(f"cancelled during {label}, generation {gen}")
            x = cma.ask()
            vals = self.lim * np.clip(x, -1.0, 1.0).reshape(-1, m, 2)
            box = np.sum(np.maximum(np.abs(x) - 1.0, 0.0) ** 2, axis=1)
            prefix = np.broadcast_to(committed.values_nm, (vals.shape[0],) + committed.values_nm.shape)
            u, qpos, qvel, states = self.rollout(snap, np.concatenate([prefix, vals], axis=1), all_times, n_steps)
            fit, feas, succ, info = score(u, qpos, qvel, vals, committed.values_nm[-1])
            fit = fit + box
            rank = np.where(feas, fit, 1e3 + info["violation"])
            evals += x.shape[0]
            cma.tell(x, rank)
            i = int(np.argmin(rank))
            improved = best is None or rank[i] < best["rank"] - 1e-6
            if improved:
                best = {"rank": float(rank[i]), "fit": float(fit[i]), "values": vals[i].copy(),
                        "feasible": bool(feas[i]), "success": bool(succ[i]),
                        "info": {k: (v[i] if isinstance(v, np.ndarray) else v) for k, v in info.items()},
                        "states": states[i], "qpos": qpos[i], "qvel": qvel[i]}
                stall = 0
            else:
                stall += 1
            history.append(best["rank"])
            if self.progress is not None:
                self.progress(label, gen, best["rank"])
            if best["success"] and success_gen is None:
                success_gen = gen
            if success_gen is not None and extra_after_success is not None and gen - success_gen >= extra_after_success:
                break
            patience = cfg.stall_generations if extra_after_success is None else cfg.grp_stall_generations
            if stall >= patience and best["feasible"] and (extra_after_success is None or gen >= max_gen // 2):
                break  # (while nothing is feasible, it searches on to max_gen)
            if self.over_budget():
                break
        self.evaluations += evals
        best["history"] = history
        best["evaluations"] = evals
        best["generations"] = len(history)
        return best

    def _record(self, name, snap, attempt, t_end, times, best, metric_name, t_wall):
        self.records.append(StateRecord(
            state=name, holder=snap.target_holder, attempt=attempt, start_s=snap.time_s, end_s=float(t_end),
            key_times_s=[float(t) for t in times], key_values_nm=best["values"].tolist(),
            best_objective=best["rank"], metric_name=metric_name, metric_value=float(best["info"]["metric"]),
            feasible=best["feasible"], violation=float(best["info"]["violation"]), grasped=bool(best["success"]),
            generations=best["generations"],
            evaluations=best["evaluations"], history=best["history"], wall_time_s=time.perf_counter() - t_wall))

    def smooth_pen(self, vals, last_nm, weight):
        seq = np.concatenate([np.broadcast_to(last_nm, (vals.shape[0], 1, 2)), vals], axis=1) / self.lim
        return weight * np.sum(np.diff(seq, axis=1) ** 2, axis=(1, 2))

    def optimise_swing_state(self, name: str, snap: Snapshot, committed: TorqueKeys, warm,
                             early: bool = False):
        """SFD / SBD (E_K) or SFU / SBU (E_P) from ``snap``.  Returns (best, times, end_time)."""
        cfg = self.cfg
        t_wall = time.perf_counter()
        dur = max(self.estimate_end(name, snap, committed, warm), 0.12)
        times = self.key_times(committed, snap.time_s, dur, cfg.keys_per_state, early)
        n = int(round(min(cfg.max_state_s, cfg.horizon_factor * (times[-1] - snap.time_s) + 0.1) / self.dt))
        hold = snap.holding_hand
        j_hold = kin.SHOULDER_QPOS[hold]
        z_ref = self.holder_xz[snap.holding_holder, 1]
        down = name in (ss.SFD, ss.SBD)
        look = int(round(cfg.lookahead_s / self.dt))

        def score(u, qpos, qvel, vals, last_nm):
            K = qpos.shape[0]
            end = self.end_index(name, qpos, qvel, snap)
            qe, ve = qpos[np.arange(K), end], qvel[np.arange(K), end]
            if down:
                metric = kinetic_energy_j(qe, ve, self.params)
                post = (qe[:, j_hold] - math.pi) ** 2
            else:
                metric = potential_energy_j(qe, self.params, z_ref)
                post = kin.wrap_angle(qe[:, 2]) ** 2
            rates = np.sum(ve[:, 3:5] ** 2, axis=1)
            fit = (-metric + cfg.posture_weight_j_per_rad2 * post + cfg.end_rate_weight_j_s2_per_rad2 * rates
                   + self.smooth_pen(vals, last_nm, cfg.smooth_weight))
            viol = self.violations(qpos, qvel, u, end)
            # lookahead: violations just after the end (torque held) steer away from end states
            # the next state could not recover from (a penalty, not a constraint)
            ahead = self.violations(qpos, qvel, u, np.minimum(end + look, n - 1)) - viol
            fit = fit + cfg.lookahead_weight * np.maximum(ahead, 0.0)
            fit = np.where(np.isfinite(fit), fit, 1e6)
            return fit, viol <= 0, np.zeros(K, bool), {"violation": viol, "metric": metric, "end": end}

        best = self.run_cma(name, snap, committed, times, self.warm_values(times, committed, warm), n, score,
                            cfg.max_generations, None)
        t_end = snap.time_s + (best["info"]["end"] + 1) * self.dt
        self._record(name, snap, "", t_end, times, best, "E_K_j" if down else "E_P_j", t_wall)
        return best, times, t_end

    def prefix_feasible(self, snap: Snapshot, keys: TorqueKeys, k: int) -> bool:
        """Whether the curve ``keys`` from ``snap`` meets every constraint over ``k`` steps."""
        if k <= 0:
            return True
        q, v, _ = self.advance(snap, keys, k)
        u = keys(self.step_times(snap, k))[None]
        return bool(self.violations(q[None], v[None], u, np.array([k - 1]))[0] <= 0)

    def grasp_score(self, snap: Snapshot):
        """GRP's scoring of a batch: ``score(u, qpos, qvel, vals, last_nm)`` -> (fitness, feasible,
        success, info), all (K,).  ``success`` = the grasp rule fires (with the margins) AND every
        constraint holds up to the grasp; a constraint violation makes a candidate infeasible
        however small its D_gt."""
        cfg = self.cfg
        target = self.target_xz(snap)
        free = snap.free_hand
        tol = self.settings.grasp_tolerance_m * cfg.grasp_tolerance_margin
        vmax = self.settings.grasp_max_speed_m_s * cfg.grasp_speed_margin

        def score(u, qpos, qvel, vals, last_nm):
            K, n = qpos.shape[:2]
            d, speed, g = grasp_scan(qpos, qvel, self.params, free, target, tol, vmax)
            grasped = g >= 0
            soft = d + cfg.grp_speed_weight_s * np.maximum(speed - vmax, 0.0)
            soft = np.where(np.isfinite(soft), soft, 1e3)
            i_min = np.argmin(soft, axis=1)
            at = np.where(grasped, g, i_min)
            gamma = kin.wrap_angle(qpos[np.arange(K), at, 2])
            gamma = np.where(np.isfinite(gamma), gamma, 10.0)
            v_at = speed[np.arange(K), at]
            fit = np.where(grasped, -1.0 + 0.1 * v_at / vmax, soft[np.arange(K), i_min])
            fit = fit + cfg.grp_posture_weight_m_per_rad2 * gamma ** 2 + self.smooth_pen(vals, last_nm, cfg.grp_smooth_weight)
            end = np.where(grasped, g, n - 1)
            viol = self.violations(qpos, qvel, u, end)
            q_at = qpos[np.arange(K), at, 3:5]
            clearance = np.minimum(q_at - self.lo, self.hi - q_at).min(axis=1)
            short = np.maximum(math.radians(cfg.grasp_stop_clearance_deg) - clearance, 0.0)
            viol = viol + np.where(grasped & np.isfinite(short), short, 0.0)
            feas = viol <= 0
            metric = np.where(grasped, d[np.arange(K), at], np.min(np.where(np.isfinite(d), d, 1e3), axis=1))
            return fit, feas, grasped & feas, {"violation": viol, "metric": metric, "end": end, "grasp": g}

        return score

    def optimise_grp(self, snap: Snapshot, committed: TorqueKeys, t_top: float, warm, attempt: str):
        """GRP from ``snap`` until ``t_top + grp_after_top_s``: minimise D_gt, grasp."""
        cfg = self.cfg
        t_wall = time.perf_counter()
        m = cfg.grp_keys + (1 if attempt == "whole-up-swing" else 0)
        dur = max(t_top - snap.time_s, m * cfg.min_key_gap_s)
        times = self.key_times(committed, snap.time_s, dur, m)
        n = int(round((times[-1] - snap.time_s + cfg.grp_after_top_s) / self.dt))
        score = self.grasp_score(snap)

        best = self.run_cma(GRP, snap, committed, times, self.warm_values(times, committed, warm), n, score,
                            cfg.grp_max_generations, cfg.grp_extra_generations)
        t_end = snap.time_s + (best["info"]["end"] + 1) * self.dt
        self._record(GRP, snap, attempt, t_end, times, best, "D_gt_m", t_wall)
        return best, times, t_end
