"""Sparse torque keys that ARE the motion, and the controller taking back over after an edit.

Issue 9.  Two things live here (no bpy):

:func:`run_keyed` -- a *key-synchronous* mid-level bake.  The physics never applies the
controller's own per-step torque: it applies a sparse Bezier curve (both shoulders share the
key times), built one segment at a time while the run goes on.  At every key the controller
(a copy, with its memory) previews the motion closed-loop from the body's actual state; the
preview ends at the first change of the controller's state (SFD-U, SFU, GRP, ...) or catch at
least ``min_gap_s`` after the key, or ``max_gap_s`` after it; the next key sits there, and the
segment between is the cubic Bezier (handles at thirds) that fits the preview's torques by least
squares, its start value fixed by the segment before.  The run then plays that segment open
loop, the controller shadowing it (called every step for its memory: swing phase, latches,
grasps, energy targets, but its torque unused), and at the next key it looks again.  So the
controller's feedback acts at the keys only (4 times a second at most), and the curves hold
exactly what the physics applied: replaying them open loop reproduces the bake.

:func:`resimulate` -- the hand-back.  From the bake's snapshot at the key before the first edited
key (the motion up to there is the bake's, bit for bit), the animator's curves play open loop
through the stretch the edited keys shape (up to the key after the last edited key); the
controller shadows that stretch too, so that at the hand-back its memory is that of the motion
that actually happened; from the hand-back key on, it plans the keys again as in
:func:`run_keyed`.  The edited keys (and every key up to the hand-back) keep exactly the
animator's values and handles; the keys after are re-baked.  It is :func:`handback_setup` (the
simulator at the snapshot, the animator's torques, the torque source, the sample grid), the run,
and :func:`handback_finish`; ``physics.live.LiveHandback`` runs the same setup frame by frame for
the Live mode.

Keys are rounded to float32 when they are made (Blender stores F-curve keys in float32), so the
curve the physics applied is the one Blender holds.
"""
from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import mujoco
from mujoco import rollout as mj_rollout
import numpy as np

from .curve_fit import BezierKeys, evaluate_beziers
from .midlevel import MidLevelController, MidLevelParams, UnreachableHolder
from .params import HolderLayout, PrimateParams, SimSettings, StartState
from .simulator import Simulator
from .trajectory import Trajectory
from .traverse import settle_stop

#: Keys are at least this far apart (so at most 1/MIN_GAP_S + 1 keys per shoulder per second)...
MIN_GAP_S = 0.26
#: ... and at most this far apart.
MAX_GAP_S = 0.3
#: A catch may take its key after half MIN_GAP_S while the keys so far stay within this rate.
KEY_BUDGET_PER_S = 3.9
#: After a hand-back, the re-simulated state "coincides" with the bake's at a key when qpos and
#: qvel agree to this (and the controller's memory is the same); see KeyedRun.info["coincide_time_s"].
COINCIDE_TOL = 1e-9
#: How the shooting takes its Jacobian ("fd" or "broyden", see _KeyedSource._shoot).
SHOOT_JACOBIAN = "broyden"
#: Threads of the shooting's batched rollouts (the Jacobian's seven segments run side by side;
#: each rollout is computed alone, so the results are the same bits for any count): two where
#: the machine has them.
SHOOT_THREADS = min(2, os.cpu_count() or 1)


def _same_memory(a, b) -> bool:
    """The controllers' memories (their attributes, recursively) are the same."""
    def eq(x, y, depth=0):
        if depth > 6:
            return True
        if type(x) is not type(y):
            return False
        if isinstance(x, np.ndarray):
            return x.shape == y.shape and bool(np.array_equal(x, y))
        if isinstance(x, dict):
            return x.keys() == y.keys() and all(eq(x[k], y[k], depth + 1) for k in x)
        if isinstance(x, (list, tuple)):
            return len(x) == len(y) and all(eq(u, v, depth + 1) for u, v in zip(x, y))
        if isinstance(x, float) and math.isnan(x):
            return math.isnan(y)
        if hasattr(x, "__dict__") and not isinstance(x, type):
            return eq(vars(x), vars(y), depth + 1)
        try:
            return bool(x == y)
        except Exception:  # noqa: BLE001 (an attribute that does not compare: not the same)
            return False
    return eq(a, b)


def state_label(ctrl) -> str:
    """The controller's state, SFD refined by its sub-state (SFD-U / SFD-L)."""
    sub = getattr(ctrl, "substate", "")
    return sub if ctrl.state == "SFD" and sub in ("SFD-U", "SFD-L") else ctrl.state


def _f32(x):
    return np.asarray(x, dtype=np.float32).astype(np.float64)


@dataclass
class KeyedRun:
    """A key-synchronous run: ``curves`` (L, R) with common key times, the ``trajectory``
    (sampled), ``snapshots`` (per key: the simulator's saved state and the controller's memory
    just before the key's step), the per-step applied torques ``step_times_s`` /
    ``step_torques_nm``, state labels per step ``step_labels``, ``stats`` (traverse-like), and
    for a hand-back run: ``resume_key``, ``handback_key`` (indices into the curves' keys)."""

    curves: Tuple[BezierKeys, BezierKeys]
    trajectory: Trajectory
    snapshots: List[tuple]
    step_times_s: np.ndarray
    step_torques_nm: np.ndarray
    step_labels: List[str]
    controller: MidLevelController
    failure: Optional[UnreachableHolder] = None
    resume_key: Optional[int] = None
    handback_key: Optional[int] = None
    handback_time_s: Optional[float] = None
    info: Dict[str, object] = field(default_factory=dict)

    @property
    def key_times_s(self) -> np.ndarray:
        return self.curves[0].times_s

    def keys_per_second(self) -> float:
        t = self.trajectory.time_s
        return len(self.curves[0]) / max(float(t[-1] - t[0]), 1e-9)


class _KeyedSource:
    """The torque source of a key-synchronous run (see the module docstring)."""

    def __init__(self, ctrl: MidLevelController, psim: Simulator, t0: float, dt: float,
                 min_gap_s: float, max_gap_s: float, fixed=None, t_handback: Optional[float] = None,
                 keys=None, evaluator=None, fixed_k0: int = 0):
        self.ctrl = ctrl
        #: evaluator(BezierKeys, times_s) -> values: how the torque curves are evaluated (default
        #: BezierKeys.evaluate; the Blender side passes Blender's own F-curve evaluation, so that
        #: the physics applies to the last bit what the low level will read from the keys)
        #: (None: both shoulders in one evaluate_beziers, the same bits as BezierKeys.evaluate each)
        self.evaluator = evaluator
        self.fixed_k0 = int(fixed_k0)
        self.psim = psim
        self.t0 = float(t0)
        self.dt = float(dt)
        self.min_steps = max(1, int(round(min_gap_s / dt)))
        self.max_steps = max(self.min_steps, int(round(max_gap_s / dt)))
        self.lim = ctrl.params.torque_limit_nm
        # keys so far: time, value (2), left handle (2, 2), right handle (2, 2)
        self.kt: List[float] = []
        self.kv: List[np.ndarray] = []
        self.lh: List[np.ndarray] = []
        self.rh: List[np.ndarray] = []
        if keys is not None:
            kt, kv, lh, rh = keys
            self.kt, self.kv, self.lh, self.rh = list(kt), list(kv), list(lh), list(rh)
        self.fixed = fixed  # (k, 2) torques of the fixed stretch at steps k_begin.. (hand-back)
        self.t_handback = t_handback
        self.next_step = 0 if t_handback is None else int(round((t_handback - t0) / dt))
        self.plan = None  # (k_begin, torques (n, 2)) of the current segment
        self.snapshots: List[tuple] = []
        self.step_t: List[float] = []
        self.step_u: List[Tuple[float, float]] = []
        self.step_label: List[str] = []
        self.step_work: List[np.ndarray] = []
        self.state = ""
        self.shoot = True
        self.shoot_iters = 3
        self.shoot_tol = 0.003  # rad (the features' largest miss accepted without shooting)
        self.shoot_stats: List[float] = []
        #: (hand-back) the bake's snapshots by step: at every key planned after the hand-back the
        #: re-simulated state is compared with the bake's at the same step (``closest``: the
        #: smallest max |dqpos|, |dqvel| met; ``coincide_step``: the first step where it is within
        #: COINCIDE_TOL with the controller's memory the same, None if never)
        self.reference: Optional[Dict[int, tuple]] = None
        self.closest = math.inf
        self.coincide_step: Optional[int] = None
        self._roller = None  # (one mujoco.rollout.Rollout for the run's shooting)
        self._thread_data: List[mujoco.MjData] = []
        #: the shooting's Jacobian: "fd" (finite differences every iteration, 7 rollouts each)
        #: or "broyden" (finite differences once, then one rollout per iteration)
        self.jacobian = SHOOT_JACOBIAN
        # cumulative actuator and damping work since the run's start (kept in the snapshots)
        self.work = np.zeros(2)
        self._q_prev = None
        self._u_prev = None

    # the Simulator forwards events to the torque source: the controller must see them
    def on_event(self, event, sim) -> None:
        self.ctrl.on_event(event, sim)

    def _room_for_key(self, k: int) -> bool:
        """A key at step ``k`` keeps the keys so far within KEY_BUDGET_PER_S per second."""
        if not self.kt:
            return True
        span = k * self.dt + self.t0 - self.kt[0]
        return len(self.kt) <= KEY_BUDGET_PER_S * span  # (the first key is free)

    def _k(self, t_s: float) -> int:
        return int(round((t_s - self.t0) / self.dt))

    def __call__(self, t_s: float, sim):
        k = self._k(t_s)
        q = sim.data.qpos[3:5].copy()
        if self._q_prev is not None:
            dq = q - self._q_prev
            self.work += (float(np.dot(self._u_prev, dq)),
                          -sim.params.joint_damping_nms * float(np.dot(dq, dq)) / self.dt)
        self._q_prev = q
        self.step_work.append(self.work.copy())
        if k >= self.next_step:
            self._plan_segment(k, sim)
        self.ctrl(t_s, sim)  # the controller's memory follows the motion (its torque unused)
        self.state = self.ctrl.state
        if self.plan is not None and k >= self.plan[0] and k - self.plan[0] < len(self.plan[1]):
            u = self.plan[1][k - self.plan[0]]
        else:  # the fixed (animator's) stretch
            u = self.fixed[k - self.fixed_k0]
        self.step_t.append(t_s)
        self.step_u.append((min(max(u[0], -self.lim), self.lim), min(max(u[1], -self.lim), self.lim)))
        self._u_prev = np.array(self.step_u[-1])
        self.step_label.append(state_label(self.ctrl))
        return u[0], u[1]

    def _preview(self, k0: int, sim):
        """The controller's closed-loop torques from the current state, step by step (the
        Simulator's own loop), until the segment's end: ``(n_steps, times, torques)``."""
        ps = self.psim
        ps.restore_state(sim.save_state())
        pc = copy.deepcopy(self.ctrl)
        m, d = ps.model, ps.data
        lim = self.lim
        us = []
        qs = [np.concatenate([d.qpos, d.qvel])]
        prev = None
        end = self.max_steps
        n_events = len(ps.events)
        for j in range(self.max_steps + 1):
            ps.time_s = self.t0 + (k0 + j) * self.dt
            if j > 0 and len(ps.events) > n_events and any(
                    e.type == "grasp" for e in ps.events[n_events:]) and (
                    j >= self.min_steps or (j >= self.min_steps // 2 and self._room_for_key(k0 + j))):
                end = j  # a catch: the key at the catch (early only while the key budget allows)
                break
            u = pc(ps.time_s, ps)
            u = (min(max(float(u[0]), -lim), lim), min(max(float(u[1]), -lim), lim))
            lab = state_label(pc)
            us.append(u)
            if j >= self.min_steps and prev is not None and lab != prev:
                end = j
                break
            prev = lab
            if j == self.max_steps:
                break
            d.ctrl[0], d.ctrl[1] = u
            mujoco.mj_step(m, d)
            qs.append(np.concatenate([d.qpos, d.qvel]))
            ps.time_s = self.t0 + (k0 + j + 1) * self.dt
            ps._check_grasp(pc)
        return end, np.asarray(us, dtype=float), np.asarray(qs[:end + 1])

    def _compare_with_bake(self, k0: int, sim) -> None:
        ref = self.reference.get(k0)
        if ref is None:
            return
        d = float(max(np.abs(sim.data.qpos - ref[0][0]).max(), np.abs(sim.data.qvel - ref[0][1]).max()))
        self.closest = min(self.closest, d)
        if d <= COINCIDE_TOL and self.coincide_step is None and \
                _same_memory(self.ctrl, ref[1]) and ref[0][5] == sim.holding:
            self.coincide_step = k0

    def _plan_segment(self, k0: int, sim) -> None:
        t_k = self.t0 + k0 * self.dt
        if self.reference is not None:
            self._compare_with_bake(k0, sim)
        self.snapshots.append((sim.save_state(), copy.deepcopy(self.ctrl), len(self.kt),
                               self.work.copy(), None if self._q_prev is None else self._q_prev.copy(),
                               None if self._u_prev is None else self._u_prev.copy(),
                               sim.data.qacc_warmstart.copy()))
        n, us, qs = self._preview(k0, sim)
        h = n * self.dt
        if not self.kt or self.kt[-1] < t_k - 0.5 * self.dt:
            # the first key: the controller's torque now
            v0 = _f32(us[0])
            self.kt.append(float(t_k)); self.kv.append(v0)
            self.lh.append(np.stack([np.full(2, t_k), v0], axis=1))
            self.rh.append(np.stack([np.full(2, t_k), v0], axis=1))
        v0 = self.kv[-1]
        # least squares: y(u) = B0 v0 + B1 (v0 + h m0 / 3) + B2 (v1 - h m1 / 3) + B3 v1
        u = np.arange(us.shape[0]) / n
        w = 1.0 - u
        b0, b1, b2, b3 = w ** 3, 3 * w * w * u, 3 * w * u * u, u ** 3
        A = np.stack([b1, b2, b3], axis=1)  # unknowns: P1, P2, P3 (control values)
        rhs = us - np.outer(b0, v0)
        sol, *_ = np.linalg.lstsq(A, rhs, rcond=None)
        if self.shoot:
            sol = self._shoot(sim, k0, n, v0, sol, qs)
        p1, p2, p3 = _f32(sol[0]), _f32(sol[1]), _f32(sol[2])
        t1 = float(self.t0 + (k0 + n) * self.dt)  # (the step time itself, to the last bit)
        t_a, t_b = _f32([t_k + h / 3.0, t1 - h / 3.0])
        self.rh[-1] = np.stack([np.full(2, t_a), p1], axis=1)
        self.kt.append(t1); self.kv.append(p3)
        self.lh.append(np.stack([np.full(2, t_b), p2], axis=1))
        self.rh.append(np.stack([np.full(2, t1), p3], axis=1))
        # what the physics applies over the segment: Blender's evaluation of these two keys
        times = self.t0 + np.arange(k0, k0 + n + 1) * self.dt
        kt2 = np.asarray(self.kt[-2:], dtype=float)
        if self.evaluator is None:
            vals = evaluate_beziers(kt2, np.stack(self.kv[-2:]), np.stack(self.lh[-2:]),
                                    np.stack(self.rh[-2:]), times)
        else:
            vals = np.stack([self.evaluator(BezierKeys(kt2, np.array([self.kv[-2][j], self.kv[-1][j]]),
                                                       np.array([self.lh[-2][j], self.lh[-1][j]]),
                                                       np.array([self.rh[-2][j], self.rh[-1][j]])), times)
                             for j in range(2)], axis=1)
        self.plan = (k0, vals)
        self.next_step = k0 + n

    def _segment_torques(self, v0, P, n):
        """(nroll, n, 2) torques of segments with control values P (nroll, 3, 2) (handles at
        thirds, so the Bezier's time is linear in its parameter)."""
        u = np.arange(n) / n
        w = 1.0 - u
        B = np.stack([3 * w * w * u, 3 * w * u * u, u ** 3], axis=1)  # (n, 3)
        return (w ** 3)[None, :, None] * v0[None, None, :] + np.einsum("nk,rkj->rnj", B, P)

    def _shoot(self, sim, k0, n, v0, P0, qs):
        """Control values of the segment whose open-loop motion tracks the preview's (joint
        angles at a third, two thirds and the end, rates and the free palm at the end):
        Gauss-Newton, finite-difference Jacobians from batched MuJoCo rollouts."""
        m = self.psim.model
        ps = self.psim
        ps.restore_state(sim.save_state())
        d = ps.data
        spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        cspec = int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_EQ_ACTIVE) | \
            int(mujoco.mjtState.mjSTATE_MOCAP_POS)
        x0 = np.empty(mujoco.mj_stateSize(m, spec)); mujoco.mj_getState(m, d, x0, spec)
        c0 = np.empty(mujoco.mj_stateSize(m, cspec)); mujoco.mj_getState(m, d, c0, cspec)
        picks = sorted({max(1, n // 3), max(1, (2 * n) // 3), n})
        nq = m.nq

        def feats(states):  # states (nroll, n, nstate): after steps 1..n
            f = [states[:, j - 1, 1 + 2:1 + nq] for j in picks]
            f.append(0.15 * states[:, n - 1, 1 + nq + 2:1 + 2 * nq])
            return np.concatenate(f, axis=1)
        ref = np.concatenate([qs[j, 2:nq] for j in picks] + [0.15 * qs[n, nq + 2:2 * nq]])
        P = np.array(P0, dtype=float)
        eps = 0.05

        def with_neighbours(P):  # P and its six finite-difference neighbours, one batched rollout
            cand = np.repeat(P[None], 7, axis=0)
            for i in range(6):
                cand[1 + i, i // 2, i % 2] += eps
            F = feats(self._rollout(x0, c0, self._segment_torques(v0, cand, n)))
            return F[0], (F[1:] - F[0]).T / eps  # features at P, Jacobian (nf, 6)

        def step_from(P, J, r):
            Pn = P + np.linalg.solve(J.T @ J + 1e-4 * np.eye(6), J.T @ r).reshape(3, 2)
            Pn[2] = np.clip(Pn[2], -self.lim, self.lim)  # (the key; handles may reach beyond)
            return Pn

        if self.jacobian == "fd":
            # Gauss-Newton with a fresh finite-difference Jacobian each iteration (as the
            # first version; the same numbers, the base and its neighbours in one call)
            F0 = J = None
            for it in range(self.shoot_iters):
                if J is None:
                    F0, J = with_neighbours(P)
                r = ref - F0
                if float(np.abs(r).max()) < self.shoot_tol:
                    break
                P = step_from(P, J, r)
                J = None
            if F0 is None:  # (no iteration)
                F0 = feats(self._rollout(x0, c0, self._segment_torques(v0, P[None], n)))[0]
            self.shoot_stats.append(float(np.abs(ref - F0).max()))
            return P
        # Broyden: the Jacobian once per segment, rank-one updates from one rollout per iteration
        F0, J = with_neighbours(P)
        best_P, best_err = P, float(np.abs(ref - F0).max())
        for it in range(self.shoot_iters):
            r = ref - F0
            if float(np.abs(r).max()) < self.shoot_tol:
                break
            Pn = step_from(P, J, r)
            Fn = feats(self._rollout(x0, c0, self._segment_torques(v0, Pn[None], n)))[0]
            dp = (Pn - P).ravel()
            den = float(dp @ dp)
            if den > 0.0:
                J = J + np.outer((Fn - F0) - J @ dp, dp) / den
            P, F0 = Pn, Fn
            err = float(np.abs(ref - F0).max())
            if err < best_err:
                best_P, best_err = P, err
        self.shoot_stats.append(best_err)
        return best_P

    def _rollout(self, x0, c0, torques):
        m, d = self.psim.model, self.psim.data
        nroll, n, _ = torques.shape
        control = np.repeat(np.repeat(c0[None, None, :], n, axis=1), nroll, axis=0)
        control[:, :, :2] = np.clip(torques, -self.lim, self.lim)
        out = np.empty((nroll, n, x0.size))
        if self._roller is None:
            self._roller = mj_rollout.Rollout(nthread=SHOOT_THREADS)
            self._thread_data = [mujoco.MjData(m) for _ in range(SHOOT_THREADS - 1)]
        for extra in self._thread_data:  # (each thread's scratch data: the preview's, copied)
            mujoco.mj_copyData(extra, m, d)
        self._roller.rollout([m] * nroll, [d, *self._thread_data], np.repeat(x0[None], nroll, axis=0), control,
                           control_spec=int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_EQ_ACTIVE)
                           | int(mujoco.mjtState.mjSTATE_MOCAP_POS), skip_checks=True, nstep=n,
                           initial_warmstart=None, state=out, sensordata=np.empty((nroll, n, 0)),
                           chunk_size=None)
        return out

    def close(self) -> None:
        """Release the shooting's batched-rollout threads (made again when needed)."""
        if self._roller is not None:
            self._roller.close()
            self._roller = None

    def curves(self) -> Tuple[BezierKeys, BezierKeys]:
        kt = np.asarray(self.kt, dtype=float)
        out = []
        for j in range(2):
            out.append(BezierKeys(kt, np.array([v[j] for v in self.kv]),
                                  np.array([h[j] for h in self.lh]), np.array([h[j] for h in self.rh])))
        return tuple(out)


def preview_simulator(params, holders, settings, start=None) -> Simulator:
    """The simulator of the previews and the shooting's rollouts: MuJoCo's energy off (nothing
    samples it there; its computation does not feed back, so qpos and qvel keep their bits).
    (Measured 2026-12-17 with mujoco 4.0.1: an RK4 step of this model costs the same with the
    energy on and off, 52.2 against 52.3 us, so this saves nothing measurable.)"""
    psim = Simulator(params, holders, settings, start)
    psim.model.opt.enableflags &= ~int(mujoco.mjtEnableBit.mjENBL_ENERGY)
    return psim


def _finish(src: _KeyedSource, traj: Trajectory, **extra) -> KeyedRun:
    src.close()
    return KeyedRun(curves=src.curves(), trajectory=traj, snapshots=src.snapshots,
                    step_times_s=np.asarray(src.step_t), step_torques_nm=np.asarray(src.step_u).reshape(-1, 2),
                    step_labels=src.step_label, controller=src.ctrl, failure=src.ctrl.failure, **extra)


def run_keyed(params: PrimateParams, holders: HolderLayout, start: Optional[StartState] = None,
              mid: Optional[MidLevelParams] = None, settings: Optional[SimSettings] = None,
              max_duration_s: float = 60.0, sample_dt_s: Optional[float] = 1.0 / 24.0,
              settle_s: float = 1.0, min_gap_s: float = MIN_GAP_S, max_gap_s: float = MAX_GAP_S,
              controller: Optional[MidLevelController] = None, shoot_iters: int = 3,
              shoot_tol: float = 0.003, evaluator=None) -> KeyedRun:
    """The key-synchronous mid-level bake (see the module docstring).  ``controller``: a
    MidLevelController to use (e.g. one that records); ends like ``run_traverse`` (the last
    holder plus ``settle_s``, a failure, or ``max_duration_s``)."""
    settings = settings or SimSettings()
    sim = Simulator(params, holders, settings, start)
    psim = preview_simulator(params, holders, settings, start)
    ctrl = controller or MidLevelController(params, holders, mid, settings)
    src = _KeyedSource(ctrl, psim, 0.0, settings.timestep_s, min_gap_s, max_gap_s,
                       evaluator=evaluator)
    src.shoot_iters, src.shoot_tol = shoot_iters, shoot_tol
    traj = sim.run(src, max_duration_s, sample_dt_s=sample_dt_s, stop=settle_stop(ctrl, settle_s))
    return _finish(src, traj)


def edited_keys(original: Sequence[BezierKeys], edited: Sequence[BezierKeys], tol: float = 1e-6):
    """Indices (first, last) of the keys that differ between ``original`` and ``edited`` (either
    shoulder; same key times required), or None when nothing changed."""
    changed = np.zeros(len(original[0]), dtype=bool)
    for o, e in zip(original, edited):
        if len(o) != len(e) or np.any(np.abs(o.times_s - e.times_s) > tol):
            raise ValueError("resimulate: the edited curves must keep the bake's keys (same count "
                             "and times); added, deleted or moved keys need a fresh bake")
        changed |= np.abs(o.values - e.values) > tol
        changed |= np.any(np.abs(o.left_handles - e.left_handles) > tol, axis=1)
        changed |= np.any(np.abs(o.right_handles - e.right_handles) > tol, axis=1)
    idx = np.flatnonzero(changed)
    return None if idx.size == 0 else (int(idx[0]), int(idx[-1]))


@dataclass
class HandbackSetup:
    """A hand-back re-simulation set up and not yet run (:func:`handback_setup`): the simulator
    ``sim`` at the resume key's snapshot, the torque source ``src`` (the animator's curves, then
    the controller), the ``stop`` test, and where things are: ``first`` / ``last`` edited key,
    ``resume_key`` (``t_r``, step ``k_r``), ``handback_key`` (``t_h``, step ``k_h``; None / inf /
    None without a hand-back), ``duration_s`` of the run from ``t_r``, the animator's torques
    ``fixed`` per step from ``k_r``.  With ``sample_dt_s``: the run first goes to the first step
    on the sample grid, ``k_f`` (its torque source is called at ``k_f`` again by the sampled run
    that follows, as the two ``Simulator.run`` calls do), and the sampled run then has
    ``sample_steps`` (steps from ``k_f``) over ``rest_s`` with ``sample_phase_s``.  Both
    :func:`resimulate` (one go) and ``physics.live.LiveHandback`` (frame by frame) run it."""

    bake: KeyedRun
    edited: Tuple[BezierKeys, ...]
    sim: Simulator
    src: "_KeyedSource"
    stop: object
    dt: float
    first: int
    last: int
    resume_key: int
    t_r: float
    k_r: int
    handback_key: Optional[int]
    t_h: float
    k_h: Optional[int]
    duration_s: float
    fixed: np.ndarray
    n_before: int
    sample_dt_s: Optional[float]
    k_f: int = 0
    sample_phase_s: float = 0.0
    rest_s: float = 0.0
    sample_steps: Optional[np.ndarray] = None


def handback_setup(bake: KeyedRun, edited: Sequence[BezierKeys], params: PrimateParams,
                   holders: HolderLayout, settings: Optional[SimSettings] = None,
                   max_duration_s: float = 60.0, sample_dt_s: Optional[float] = 1.0 / 24.0,
                   settle_s: float = 1.0, min_gap_s: float = MIN_GAP_S, max_gap_s: float = MAX_GAP_S,
                   handback: bool = True, evaluator=None, fixed_torques=None,
                   simulators: Optional[Tuple[Simulator, Simulator]] = None) -> HandbackSetup:
    """Everything :func:`resimulate` does before it runs (same arguments; see there).
    ``simulators``: ``(sim, preview)`` to use instead of new ones (a ``Simulator`` and a
    :func:`preview_simulator` of the same params, holders and settings, whatever state they
    are in: ``sim`` is restored to the bake's snapshot, the preview restored at each use)."""
    settings = settings or SimSettings()
    span = edited_keys(bake.curves, edited)
    if span is None:
        raise ValueError("resimulate: no key was edited")
    first, last = span
    r = max(first - 1, 0)
    snap = _snapshot_at_key(bake, r)
    state, ctrl_mem = snap[0], snap[1]
    dt = settings.timestep_s
    sim = Simulator(params, holders, settings) if simulators is None else simulators[0]
    sim.restore_state(state)
    sim.data.qacc_warmstart[:] = snap[6]  # (the solver's warm start too: bit for bit)
    t_r = float(sim.time_s)
    ctrl = copy.deepcopy(ctrl_mem)
    h = min(last + 1, len(edited[0]) - 1)
    duration = max(max_duration_s - t_r, dt)
    # the animator's curves at the step times of the run (on the bake's step grid, k dt)
    k_r = int(round(t_r / dt))
    n_fixed = int(round(duration / dt)) + 2
    if handback and not (h == len(edited[0]) - 1 and last == h):
        # (the controller plans from the hand-back key on: the animator's curve is needed up to it)
        n_fixed = min(n_fixed, int(round(float(edited[0].times_s[h]) / dt)) - k_r + 2)
    times = (k_r + np.arange(max(n_fixed, 2))) * dt
    if fixed_torques is not None:
        fixed = np.asarray(fixed_torques(times), dtype=float).reshape(-1, 2)
    elif evaluator is None and all(np.array_equal(c.times_s, edited[0].times_s) for c in edited):
        fixed = evaluate_beziers(edited[0].times_s, np.stack([c.values for c in edited], axis=1),
                                 np.stack([c.left_handles for c in edited], axis=1),
                                 np.stack([c.right_handles for c in edited], axis=1), times)
    else:
        ev = evaluator or (lambda keys, t: keys.evaluate(t))
        fixed = np.stack([ev(c, times) for c in edited], axis=1)
    # per key up to the hand-back: time, value (2), left and right handle (2, 2) (rows of one
    # stacked array each; the source replaces its keys, never writes into them)
    kt = edited[0].times_s[:h + 1].tolist()
    keys = (kt, list(np.stack([edited[0].values[:h + 1], edited[1].values[:h + 1]], axis=1)),
            list(np.stack([edited[0].left_handles[:h + 1], edited[1].left_handles[:h + 1]], axis=1)),
            list(np.stack([edited[0].right_handles[:h + 1], edited[1].right_handles[:h + 1]], axis=1)))
    t_h = float(edited[0].times_s[h]) if handback else math.inf
    if handback and h == len(edited[0]) - 1 and last == h:
        t_h = math.inf  # the last key was edited: the animator's curve to the end
    psim = preview_simulator(params, holders, settings) if simulators is None else simulators[1]
    src = _KeyedSource(ctrl, psim, 0.0, dt, min_gap_s, max_gap_s, fixed=fixed,
                       t_handback=t_h if math.isfinite(t_h) else t_r + 10 * max_duration_s, keys=keys,
                       evaluator=evaluator, fixed_k0=k_r)
    src.work, src._q_prev, src._u_prev = snap[3].copy(), snap[4], snap[5]
    if not handback or not math.isfinite(t_h):
        src.next_step = 1 << 60
    else:
        src.reference = {int(round(s[0][7] / dt)): s for s in bake.snapshots if s[0][7] > t_h - 0.5 * dt}
    stop = settle_stop(ctrl, settle_s)
    n_before = len(sim.events)  # the bake's, restored with the state
    setup = HandbackSetup(bake=bake, edited=tuple(edited), sim=sim, src=src, stop=stop, dt=dt,
                          first=first, last=last, resume_key=r, t_r=t_r, k_r=k_r,
                          handback_key=h if math.isfinite(t_h) else None, t_h=t_h,
                          k_h=src.next_step if math.isfinite(t_h) else None,
                          duration_s=duration, fixed=fixed, n_before=n_before, sample_dt_s=sample_dt_s)
    if sample_dt_s:
        # the samples fall on the bake's grid (the frames): run to the first grid step first
        j_f = math.ceil(t_r / sample_dt_s - 1e-9)
        setup.k_f = k_f = int(round(j_f * sample_dt_s / dt))
        setup.sample_phase_s = phase = j_f * sample_dt_s - k_f * dt
        setup.rest_s = rest = max(duration - (k_f - k_r) * dt, dt)
        setup.sample_steps = sample_steps(rest, dt, sample_dt_s, phase)
    return setup


def sample_steps(duration_s: float, dt: float, sample_dt_s: float, phase_s: float = 0.0) -> np.ndarray:
    """The steps (from the run's start) ``Simulator.run(..., duration_s, sample_dt_s=...,
    sample_phase_s=...)`` samples (its own expression)."""
    nsteps = int(round(duration_s / dt))
    n_samples = int(math.floor((duration_s - min(phase_s, 0.0)) / sample_dt_s + 1e-9)) + 1
    return np.unique(np.clip(np.round((phase_s + np.arange(n_samples) * sample_dt_s) / dt).astype(int),
                             0, nsteps))


def handback_finish(setup: HandbackSetup, traj: Trajectory) -> KeyedRun:
    """The KeyedRun of a hand-back run ``setup`` has run (``traj``: its sampled run's trajectory)."""
    s, src, dt, t_r = setup, setup.src, setup.dt, setup.t_r
    traj.events = list(s.sim.events[s.n_before:])
    # cumulative work since the bake's start (the source keeps it across the runs)
    steps = np.rint((traj.time_s - t_r) / dt).astype(int)  # (the source's calls from t_r)
    w = np.asarray(src.step_work).reshape(-1, 2)
    steps = np.clip(steps, 0, len(w) - 1)
    traj.actuator_work_j = w[steps, 0].copy()
    traj.damping_work_j = w[steps, 1].copy()
    traj.resume_time_s = t_r
    t_h = s.t_h
    run = _finish(src, traj, resume_key=s.resume_key, handback_key=s.handback_key,
                  handback_time_s=t_h if math.isfinite(t_h) else None)
    if not math.isfinite(t_h):
        run.curves = tuple(s.edited)
    else:
        # keys before the resume key are the bake's (= the animator's: not edited)
        run.curves = tuple(_splice(e, c) for e, c in zip(s.edited, run.curves))
    run.info.update(first_edited_key=s.first, last_edited_key=s.last, resume_time_s=t_r,
                    closest_to_bake=src.closest,
                    coincide_time_s=None if src.coincide_step is None else src.coincide_step * dt)
    return run


def resimulate(bake: KeyedRun, edited: Sequence[BezierKeys], params: PrimateParams,
               holders: HolderLayout, settings: Optional[SimSettings] = None,
               max_duration_s: float = 60.0, sample_dt_s: Optional[float] = 1.0 / 24.0,
               settle_s: float = 1.0, min_gap_s: float = MIN_GAP_S, max_gap_s: float = MAX_GAP_S,
               handback: bool = True, evaluator=None, fixed_torques=None) -> KeyedRun:
    """Re-simulate ``bake`` with the animator's ``edited`` curves (L, R; the bake's key times):
    from the snapshot at the key before the first edited key, the edited curves open loop up to
    the key after the last edited one, then the controller (with ``handback``; without: the
    edited curves open loop to the end, the plain low-level replay).  The returned run's
    ``trajectory`` starts at the resume key (its samples on the bake's sample grid); ``curves``
    are the whole curves (the bake's keys before the resume key, the animator's up to the
    hand-back, re-baked after).  :func:`handback_setup`, the run, :func:`handback_finish`
    (``physics.live.LiveHandback`` runs the same setup frame by frame)."""
    s = handback_setup(bake, edited, params, holders, settings, max_duration_s, sample_dt_s,
                       settle_s, min_gap_s, max_gap_s, handback, evaluator, fixed_torques)
    sim, src, dt = s.sim, s.src, s.dt
    if sample_dt_s:
        if s.k_f > s.k_r:
            sim.run(src, (s.k_f - s.k_r) * dt, sample_dt_s=(s.k_f - s.k_r) * dt)
        traj = sim.run(src, s.rest_s, sample_dt_s=sample_dt_s, stop=s.stop,
                       sample_phase_s=s.sample_phase_s)
    else:
        traj = sim.run(src, s.duration_s, stop=s.stop)
    return handback_finish(s, traj)


def _splice(edited: BezierKeys, planned: BezierKeys) -> BezierKeys:
    """The animator's keys before ``planned``'s first key, then ``planned``'s."""
    n0 = int(np.searchsorted(edited.times_s, planned.times_s[0] - 1e-9))
    cat = lambda a, b: np.concatenate([a[:n0], b])
    return BezierKeys(cat(edited.times_s, planned.times_s), cat(edited.values, planned.values),
                      cat(edited.left_handles, planned.left_handles),
                      cat(edited.right_handles, planned.right_handles))


def _snapshot_at_key(bake: KeyedRun, r: int):
    """The bake's latest snapshot at or before key ``r`` (the state at that key's step)."""
    kt = bake.curves[0].times_s
    best = None
    for s in bake.snapshots:
        if s[0][7] <= kt[r] + 1e-9 and (best is None or s[0][7] > best[0][7]):
            best = s
    if best is None:
        raise ValueError(f"no snapshot at or before key {r} ({kt[r]:.3f} s) in the bake")
    return best


_PER_SAMPLE = ("time_s", "qpos", "qvel", "qacc", "torque_nm", "total_energy_j", "kinetic_energy_j",
               "holding_hand", "reference_hand", "holding_holder", "reference_holder",
               "target_holder", "state", "actuator_work_j", "damping_work_j", "impact_loss_j",
               "grip_work_j")


def _cut(traj: Trajectory, keep: np.ndarray) -> Dict[str, object]:
    out = {}
    for name in _PER_SAMPLE:
        v = getattr(traj, name)
        out[name] = [v[i] for i in np.flatnonzero(keep)] if isinstance(v, list) else np.asarray(v)[keep]
    return out


def splice(bake: Trajectory, resim: Trajectory, t_from: float = -math.inf) -> Trajectory:
    """The bake's samples from ``t_from`` up to (not including) the re-simulation's first
    sample, then the re-simulation's; events likewise."""
    t_r = float(resim.time_s[0])
    a = _cut(bake, (bake.time_s >= t_from - 1e-9) & (bake.time_s < t_r - 1e-9))
    b = _cut(resim, np.ones(len(resim.time_s), dtype=bool))
    merged = {k: (a[k] + b[k]) if isinstance(a[k], list) else np.concatenate([a[k], b[k]])
              for k in _PER_SAMPLE}
    # (an event at the resume time itself, a catch there, happened before the resume)
    events = [e for e in bake.events if t_from - 1e-9 <= e.time_s <= _resume_time(resim, t_r) + 1e-9] + \
        list(resim.events)
    return Trajectory(params=bake.params, holders=bake.holders, timestep_s=bake.timestep_s,
                      events=events, **merged)


def _resume_time(resim: Trajectory, t_first: float) -> float:
    return float(getattr(resim, "resume_time_s", t_first))


def merge(bake: KeyedRun, resim: KeyedRun) -> KeyedRun:
    """One run for the curves after a re-simulation: the bake up to the resume key, the
    re-simulation after (snapshots, steps, trajectory), the re-simulation's curves; what a later
    edit of these curves re-simulates from."""
    t_r = float(resim.info["resume_time_s"])
    snaps = [s for s in bake.snapshots if s[0][7] <= t_r + 1e-9] + \
        [s for s in resim.snapshots if s[0][7] > t_r + 1e-9]
    before = bake.step_times_s < t_r - 1e-9
    return KeyedRun(curves=resim.curves, trajectory=splice(bake.trajectory, resim.trajectory),
                    snapshots=snaps,
                    step_times_s=np.concatenate([bake.step_times_s[before], resim.step_times_s]),
                    step_torques_nm=np.concatenate([bake.step_torques_nm[before], resim.step_torques_nm]),
                    step_labels=[l for l, b in zip(bake.step_labels, before) if b] + list(resim.step_labels),
                    controller=resim.controller, failure=resim.failure, info=dict(resim.info))
