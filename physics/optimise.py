"""High-level control: per-state optimisation of the shoulder torque curves (paper section 4.3).

The paper adjusts "the position of the control points of the curves representing the rotary
torque values" by observing a performance metric per swing state (its Table 1).  This module
does that, state by state along the swing, with the local objectives of Table 1:

=====  ==================================  ==========================================
state  energy term (over the state)        posture term (penalty at the state's end)
=====  ==================================  ==========================================
SFD    maximise E_K at the end             trunk parallel to the holding arm (q_h ~ pi)
SFU    maximise E_P at the end             trunk perpendicular to the ground (gamma ~ 0)
SBD    maximise E_K at the end             trunk parallel to the holding arm (q_h ~ pi)
SBU    maximise E_P at the end             trunk perpendicular to the ground (gamma ~ 0)
GRP    minimise D_gt (grasp)               trunk perpendicular to the ground (gamma ~ 0)
=====  ==================================  ==========================================

A whole-window "smallest D_gt" objective was tried first, on a prototype in development
(cubic B-spline torques, CMA-ES): it is easy to cheat (with joint stops its best solutions leaned
on the stops at 48 rad/s and spent 331 J of actuator work for a 30 J gain) and, with palm-speed,
joint-range and joint-speed bounds, solved 0 of 4 runs from rest in 6,000 evaluations; the
per-state local objectives are what make this work.

**Variables.**  Each state owns ``keys_per_state`` keys per shoulder, evenly spaced over its
(estimated) interval, the last one on the state's end.  Between keys the torque follows a
cubic Hermite segment with zero slope at both keys ("smoothstep", C1-smooth, no overshoot, so
keys within the torque limit keep the whole curve within it, and each segment depends only on
its two keys, so committing a state never changes the curve before it).  A Blender F-curve
reproduces it exactly with Bezier keys whose handles are flat and placed a third of the way to
the neighbouring keys (:meth:`TorqueKeys.fcurve_keys`).

**Constraints** (a violating candidate ranks below every feasible one, however good its
objective; infeasible ones rank by the size of the violation):

* torque limit ``params.torque_limit_nm`` (by construction: key values are clipped to it and
  the excursion of the search variable beyond it is penalised);
* joint range: time with a shoulder within ``joint_limit_margin_deg`` of its stop (no leaning
  on the stops);
* joint-speed cap ``params.max_joint_speed_rad_s`` on both shoulders;
* the grasp rule of :class:`physics.Simulator` (palm within ``SimSettings.grasp_tolerance_m``
  and slower than ``SimSettings.grasp_max_speed_m_s``), applied with safety margins
  (``grasp_tolerance_margin``, ``grasp_speed_margin``) so that the simulator's own rule fires;
* smooth curves: the representation above plus a small penalty on key-to-key jumps.

**Search.**  A seeded CMA-ES (numpy, :class:`CMAES`) per state; each generation's candidates
run as one multi-threaded ``mujoco.rollout`` call (:class:`physics.batch_eval.BatchEvaluator`)
and are scored with vectorised numpy.  The swing phase of every candidate comes from
:func:`physics.swing_states.classify`.

**Sequencing.**  SFD -> SFU -> (alarm) GRP within a forward swing; if GRP cannot grasp, GRP is
retried over the whole up-swing, then the swing continues SBD -> SBU -> SFD ... (at most
``max_forward_swings`` per holder).  The end state of one state is the start of the next.  Each
grasp is verified with the real :class:`physics.Simulator` (its grasp rule must fire), which also
supplies the post-grasp state for the next holder.  The final curves are re-simulated from the
start for the returned trajectory.

Entry point: :func:`optimise`.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable, Dict, List, Optional, Sequence, Union

import numpy as np

from . import kinematics as kin
from . import swing_states as ss
from .batch_eval import BatchEvaluator, Snapshot, grasp_scan, snapshot
from .body import kinetic_energy_j, potential_energy_j
from .params import HANDS, HolderLayout, PrimateParams, SimSettings, StartState
from .simulator import Simulator
from .torque import SampledTorque
from .trajectory import Event, Trajectory

GRP = ss.GRP
ProgressFn = Callable[[str, int, float], None]


class OptimisationCancelled(RuntimeError):
    """Raised by :func:`optimise` when its cancel flag is set (checked once per generation)."""


# -- configuration ----------------------------------------------------------------------------
@dataclass(frozen=True)
class OptimiserConfig:
    """Settings of the high-level controller.  Units in the names; weights documented inline."""

    keys_per_state: int = 3
    grp_keys: int = 3                 # GRP's keys per shoulder (one more over the whole up-swing)
    # a state starting just after a grasp gets this many extra keys, min_key_gap_s apart from its start:
    # the released arm is left overhead and must be lowered under control at once
    early_keys: int = 3
    early_window_s: float = 0.3           # ... as does every state starting this soon after it
    min_key_gap_s: float = 0.05
    population: int = 16              # candidates per generation (a multiple of the threads)
    max_generations: int = 25         # per swing state (SFD, SFU, SBD, SBU)
    grp_max_generations: int = 60     # per GRP attempt
    grp_extra_generations: int = 6    # generations kept after GRP's first feasible grasp
    stall_generations: int = 6        # stop a state after this many generations without gain
    grp_stall_generations: int = 15   # the same for GRP (the last centimetres need patience)
    sigma0: float = 0.3               # initial CMA-ES step, as a fraction of the torque limit
    # posture penalties (Table 1's "targeted posture"), at the end of the state:
    posture_weight_j_per_rad2: float = 20.0     # E_K / E_P states: J per rad^2 of posture error
    # ... and the posture is held, not flown through: J per (rad/s)^2 of shoulder rates at the end
    # (without it E_K is maximised by whirling the free arm toward its stop)
    end_rate_weight_j_s2_per_rad2: float = 0.3
    grp_posture_weight_m_per_rad2: float = 0.02  # GRP: metres of D_gt per rad^2 of gamma
    # smoothness: objective units per (key jump / torque limit)^2, summed over the state's keys
    smooth_weight: float = 0.2
    # E_K / E_P states: J per unit of constraint violation in the lookahead_s after the state's
    # end (torque held at its last key)
    lookahead_s: float = 0.12
    lookahead_weight: float = 10.0
    grp_smooth_weight: float = 0.002
    # GRP objective: min over the window of D_gt + this * (palm speed above the limit), m per m/s
    grp_speed_weight_s: float = 0.2
    grasp_tolerance_margin: float = 0.95  # the optimiser grasps within 0.95 * tolerance ...
    grasp_speed_margin: float = 0.95      # ... and below 0.95 * the palm-speed limit (its rollouts
    # match the Simulator to 1e-12 m, so the Simulator then grasps at the same step or before)
    joint_limit_margin_deg: float = 3.0   # "at the stop": within this of a shoulder limit
    # at the grasp both shoulders must be this far from their stops: the released arm keeps
    # moving after the impact and would otherwise end on its stop in the next swing
    grasp_stop_clearance_deg: float = 15.0
    # GRP's alarm (paper 4.2.2): D_gt below this during the forward up-swing starts GRP
    grp_alarm_d_gt_m: float = 0.45
    grp_min_window_s: float = 0.3         # GRP starts at least this long before the swing's top
    grp_after_top_s: float = 0.25         # GRP's window runs this long past the top
    max_forward_swings: int = 3           # per holder
    max_state_s: float = 1.6              # longest state interval considered
    horizon_factor: float = 1.5           # rollout horizon / estimated state duration
    hang_s: float = 0.6                   # simulated after the last grasp (torques ramp to 0)
    time_budget_s: float = 300.0          # whole optimisation; exceeded -> stops, success False
    # when a swing fails, retry it warm-started from the mid-level controller's curve from there
    midlevel_fallback: bool = False
    swing_retries: int = 2                # a failed swing is retried (fresh CMA-ES samples)
    # when every try of a swing fails, the previous grasp may be what doomed it (the released arm
    # left heading for its stop): go back to the previous swing's start and redo that swing, up
    # to this many times per run
    max_backtracks: int = 3
    midlevel_max_s: float = 8.0

    def __post_init__(self) -> None:
        if self.keys_per_state < 1:
            raise ValueError("keys_per_state must be at least 1")
        if self.population < 4:
            raise ValueError("population must be at least 4")
        for name in ("min_key_gap_s", "sigma0", "max_state_s", "horizon_factor", "time_budget_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("swing_retries", "max_backtracks"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, got {getattr(self, name)!r}")


# -- torque curve representation -------------------------------------------------------------
def eval_keys(times_s: np.ndarray, values: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Zero-slope cubic Hermite ("smoothstep") through keys, constant outside.

    ``times_s`` (m,) strictly increasing, ``values`` (..., m, 2), ``t_s`` (n,) -> (..., n, 2).
    """
    times_s = np.asarray(times_s, dtype=float)
    values = np.asarray(values, dtype=float)
    t = np.asarray(t_s, dtype=float)
    m = times_s.size
    if m == 1:
        return np.broadcast_to(values[..., :1, :], values.shape[:-2] + (t.size, 2)).copy()
    tc = np.clip(t, times_s[0], times_s[-1])
    i = np.clip(np.searchsorted(times_s, tc, side="right") - 1, 0, m - 2)
    s = (tc - times_s[i]) / (times_s[i + 1] - times_s[i])
    w = (s * s * (3.0 - 2.0 * s))[:, None]
    v0 = values[..., i, :]
    v1 = values[..., i + 1, :]
    return v0 + (v1 - v0) * w


@dataclass
class TorqueKeys:
    """Keys of both shoulders' torque curves at shared times.

    ``times_s`` (m,), ``values_nm`` (m, 2) = (L, R), ``states`` (m,) the state each key belongs
    to (the key ends that state's interval or lies inside it).
    """

    times_s: np.ndarray
    values_nm: np.ndarray
    states: List[str]

    @classmethod
    def single(cls, time_s: float, value_nm, state: str = "") -> "TorqueKeys":
        return cls(np.array([float(time_s)]), np.asarray(value_nm, dtype=float).reshape(1, 2), [state])

    def copy(self) -> "TorqueKeys":
        return TorqueKeys(self.times_s.copy(), self.values_nm.copy(), list(self.states))

    def __call__(self, t_s) -> np.ndarray:
        return eval_keys(self.times_s, self.values_nm, np.atleast_1d(np.asarray(t_s, dtype=float)))

    def truncated(self, t_end_s: float, state: str = "") -> "TorqueKeys":
        """Keys before ``t_end_s``, plus a key at ``t_end_s`` with the curve's value there (the
        curve up to the last kept key is unchanged; after it, it eases to that value)."""
        v_end = self(t_end_s)[0]
        keep = self.times_s < t_end_s - 1e-9
        times = np.append(self.times_s[keep], t_end_s)
        values = np.vstack([self.values_nm[keep], v_end])
        states = [s for s, k in zip(self.states, keep) if k] + [state]
        if times.size >= 2 and times[-1] - times[-2] < 1e-9:
            times, values, states = times[:-1], values[:-1], states[:-1]
        return TorqueKeys(times, values, states)

    def extended(self, times_s, values_nm, state: str) -> "TorqueKeys":
        times_s = np.asarray(times_s, dtype=float)
        return TorqueKeys(np.append(self.times_s, times_s), np.vstack([self.values_nm, values_nm]),
                          self.states + [state] * times_s.size)

    def sampled(self, t0_s: float, t1_s: float, dt_s: float) -> SampledTorque:
        """A :class:`SampledTorque` with a sample on every simulation step from t0 to t1."""
        n = int(round((t1_s - t0_s) / dt_s))
        t = t0_s + np.arange(n + 1) * dt_s
        return SampledTorque(t, self(t))

    def fcurve_keys(self, hand: str) -> List[Dict[str, object]]:
        """Blender F-curve keys for ``hand``'s torque that reproduce the curve exactly.

        Each key: ``time_s``, ``value_nm``, ``handle_left`` and ``handle_right`` as (time_s,
        value_nm) (flat, a third of the way to the neighbouring key; use handle type 'FREE' or
        'ALIGNED' and interpolation 'BEZIER'), and ``state``.  Extrapolation is constant.
        """
        j = HANDS.index(hand)
        out = []
        t, v = self.times_s, self.values_nm[:, j]
        for i in range(t.size):
            left = (t[i] - (t[i] - t[i - 1]) / 3.0) if i > 0 else t[i] - 0.05
            right = (t[i] + (t[i + 1] - t[i]) / 3.0) if i + 1 < t.size else t[i] + 0.05
            out.append({"time_s": float(t[i]), "value_nm": float(v[i]),
                        "handle_left": (float(left), float(v[i])),
                        "handle_right": (float(right), float(v[i])), "state": self.states[i]})
        return out

    def as_dict(self) -> Dict[str, object]:
        return {"times_s": self.times_s.tolist(), "values_nm": self.values_nm.tolist(), "states": list(self.states)}


# -- CMA-ES -----------------------------------------------------------------------------------
class CMAES:
    """A compact (mu/mu_w, lambda) CMA-ES (Hansen's tutorial defaults), numpy only, seeded.

    ``ask()`` -> (lambda, n) candidates; ``tell(x, f)`` with the fitness to minimise.  The first
    generation contains the mean itself (the warm start is always evaluated).
    """

    def __init__(self, mean: np.ndarray, sigma: float, popsize: int, rng: np.random.Generator):
        n = mean.size
        self.n, self.lam, self.rng = n, int(popsize), rng
        self.mean = np.asarray(mean, dtype=float).copy()
        self.sigma = float(sigma)
        mu = self.lam // 2
        w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
        self.w = w / w.sum()
        self.mu = mu
        self.mueff = 1.0 / np.sum(self.w ** 2)
        me = self.mueff
        self.cc = (4 + me / n) / (n + 4 + 2 * me / n)
        self.cs = (me + 2) / (n + me + 5)
        self.c1 = 2 / ((n + 1.3) ** 2 + me)
        self.cmu = min(1 - self.c1, 2 * (me - 2 + 1 / me) / ((n + 2) ** 2 + me))
        self.damps = 1 + 2 * max(0.0, math.sqrt((me - 1) / (n + 1)) - 1) + self.cs
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        self.pc = np.zeros(n)
        self.ps = np.zeros(n)
        self.C = np.eye(n)
        self.B = np.eye(n)
        self.D = np.ones(n)
        self.gen = 0

    def ask(self) -> np.ndarray:
        z = self.rng.standard_normal((self.lam, self.n))
        x = self.mean + self.sigma * (z * self.D) @ self.B.T
        if self.gen == 0:
            x[0] = self.mean
        return x

    def tell(self, x: np.ndarray, f: np.ndarray) -> None:
        order = np.argsort(f, kind="stable")
        sel = x[order[:self.mu]]
        old = self.mean
        self.mean = self.w @ sel
        y = (self.mean - old) / self.sigma
        c_inv_sqrt = self.B @ np.diag(1.0 / self.D) @ self.B.T
        self.ps = (1 - self.cs) * self.ps + math.sqrt(self.cs * (2 - self.cs) * self.mueff) * (c_inv_sqrt @ y)
        norm_ps = np.linalg.norm(self.ps)
        hsig = norm_ps / math.sqrt(1 - (1 - self.cs) ** (2 * (self.gen + 1))) / self.chi_n < 1.4 + 2 / (self.n + 1)
        self.pc = (1 - self.cc) * self.pc + hsig * math.sqrt(self.cc * (2 - self.cc) * self.mueff) * y
        art = (sel - old) / self.sigma
        self.C = ((1 - self.c1 - self.cmu) * self.C
                  + self.c1 * (np.outer(self.pc, self.pc) + (1 - hsig) * self.cc * (2 - self.cc) * self.C)
                  + self.cmu * (art.T * self.w) @ art)
        self.sigma *= math.exp((self.cs / self.damps) * (norm_ps / self.chi_n - 1))
        self.sigma = min(self.sigma, 2.0)
        self.C = 0.5 * (self.C + self.C.T)
        d2, self.B = np.linalg.eigh(self.C)
        self.D = np.sqrt(np.maximum(d2, 1e-20))
        self.gen += 1


# -- results ----------------------------------------------------------------------------------
@dataclass
class StateRecord:
    """One optimised state: its interval, keys, objective history (best per generation)."""

    state: str
    holder: int                  # the target holder of this swing
    attempt: str                 # "", "alarm" or "whole-up-swing" (GRP), "commit" ...
    start_s: float
    end_s: float
    key_times_s: List[float]
    key_values_nm: List[List[float]]
    best_objective: float
    metric_name: str             # "E_K_j" | "E_P_j" | "D_gt_m"
    metric_value: float
    feasible: bool
    violation: float             # constraint violation of the best candidate (0 = feasible)
    grasped: bool
    generations: int
    evaluations: int
    history: List[float]         # best objective after each generation
    wall_time_s: float

    def as_dict(self) -> Dict[str, object]:
        return asdict(self)


@dataclass
class OptimiseResult:
    """The high-level controller's output.

    ``torque`` (a :class:`SampledTorque` over the whole run, one sample per step, usable as
    ``Simulator.run``'s torque), ``keys`` (the F-curve keys, :class:`TorqueKeys`), ``trajectory``
    (the verifying simulation from the start), ``grasps`` (its grasp events), ``states`` (per-state
    records with the objective history), ``success`` (every requested holder grasped, verified),
    ``evaluations`` (candidate rollouts), ``wall_time_s``, ``first_grasp_wall_time_s`` (wall time
    when the first verified grasp was found), ``seed``, ``nthread``, ``message``, ``constraints`` (:func:`constraint_report` of the
    verifying trajectory up to the last grasp; ``success`` requires ``feasible``).
    """

    success: bool
    torque: SampledTorque
    keys: TorqueKeys
    trajectory: Optional[Trajectory]
    grasps: List[Event]
    states: List[StateRecord]
    evaluations: int
    wall_time_s: float
    first_grasp_wall_time_s: Optional[float]
    seed: int
    nthread: int
    message: str = ""
    constraints: Dict[str, object] = field(default_factory=dict)
    backtracks: int = 0   # swings redone because the swing after them found no feasible curve

    def objective_history(self) -> List[Dict[str, object]]:
        """Per-state objective history for REPORT.json."""
        return [{"state": r.state, "holder": r.holder, "attempt": r.attempt, "start_s": r.start_s,
                 "end_s": r.end_s, "metric": r.metric_name, "metric_value": r.metric_value,
                 "best_objective": r.best_objective, "feasible": r.feasible, "grasped": r.grasped,
                 "generations": r.generations, "evaluations": r.evaluations, "history": r.history,
                 "wall_time_s": r.wall_time_s} for r in self.states]

    def report(self) -> Dict[str, object]:
        """JSON-ready summary: grasps, objective history per state, wall time."""
        return {"controller": "high", "success": self.success, "seed": self.seed, "nthread": self.nthread,
                "wall_time_s": self.wall_time_s, "first_grasp_wall_time_s": self.first_grasp_wall_time_s,
                "evaluations": self.evaluations, "message": self.message, "constraints": self.constraints,
                "backtracks": self.backtracks,
                "grasps": [e.as_dict() for e in self.grasps],
                "objective_history": self.objective_history(), "keys": self.keys.as_dict()}


# -- warm starts ------------------------------------------------------------------------------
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


# -- the acceptance setup ---------------------------------------------------------------------
@dataclass(frozen=True)
class SingleSwingSetup:
    """The paper's single swing-and-grasp experiment (section 6, Table 2), as set up here."""

    params: PrimateParams
    holders: HolderLayout
    start: StartState
    description: str


def single_swing_setup(theta_h_deg: float = -40.0, spacing_m: float = 0.9) -> SingleSwingSetup:
    """Gibbon body holding holder 0 with the left hand, at rest at the back end of a swing
    (holding arm ``theta_h_deg`` behind the vertical, overhead; free arm along the trunk), the
    target ``spacing_m`` ahead at the same height (the demo scene's start).  A free swing (zero
    torque) from here swings to about +37 degrees and back, its free palm never nearer the
    target than 0.79 m: the paper's FS ("lack of strength, grasping unsuccessful", smallest D_gt
    0.8).  Measured smallest D_gt of the free swing for other starts: -35 deg 0.90 m, -45 deg
    0.69 m, -50 deg 0.58 m."""
    return SingleSwingSetup(
        params=PrimateParams(),
        holders=HolderLayout(((0.0, 0.0), (float(spacing_m), 0.0)), start_hand="L"),
        start=StartState(theta_h_deg=float(theta_h_deg), shoulder_deg=(180.0, 0.0)),
        description=(f"hold holder 0 (L hand), at rest at theta_h = {theta_h_deg:g} deg, arm overhead, "
                     f"free arm along the trunk; target {spacing_m:g} m ahead at the same height"))


# -- the optimiser ----------------------------------------------------------------------------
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
            feasible=best["feasible"], violation=float(best["info"]["violation"]), grasped=bool(best["success"]), generations=best["generations"],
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
        target = self.target_xz(snap)
        free = snap.free_hand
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
    cfg = config or OptimiserConfig()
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
    # final curve: ramp to zero after the end, then verify from the start
    t_last = committed.times_s[-1]
    final = committed.extended([t_last + 0.3], np.zeros((1, 2)), "HANG")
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
                          constraints=constraints, backtracks=backtracks)


def clone_simulator(sim: Simulator) -> Simulator:
    """An independent Simulator in the same state as ``sim`` (grips, target, time); events empty."""
    c = Simulator(sim.params, sim.holders, sim.settings)
    c.restore_state(sim.save_state())
    c.events = []
    return c


def midlevel_curve(sim: Simulator, max_s: float = 8.0) -> SampledTorque:
    """The mid-level controller's torque curve from ``sim``'s current state until its next grasp
    (or ``max_s``), over absolute time: a warm start for the optimiser (``sim`` is untouched)."""
    from .midlevel import MidLevelController
    c = clone_simulator(sim)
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
    state = {}

    def grasped(s):
        return any(e.type == "grasp" for e in s.events[n_before:])

    saved = sim.save_state()  # rewind point in case the grasp does not fire
    sim.run(torque, duration, stop=grasped)
    ok = any(e.type == "grasp" and e.holder == target for e in sim.events[n_before:])
    if not ok:
        sim.restore_state(saved)
    return ok


__all__ = ["clone_simulator", "midlevel_curve", "SingleSwingSetup", "single_swing_setup", "constraint_report", "OptimiserConfig", "OptimiseResult", "StateRecord", "TorqueKeys", "CMAES", "eval_keys", "optimise",
           "OptimisationCancelled"]
