"""Forward dynamics of the primate under a torque source, with grasp, release and miss.

This is the paper's forward-dynamics module (section 4.1) on MuJoCo instead of SD/FAST.
Controllers (mid-level, high-level) plug in as torque sources.
"""
from __future__ import annotations

import math
from typing import Callable, Dict, List, Optional, Union

import mujoco
import numpy as np

from . import kinematics as kin
from .grip import plastic_impact
from .model import build_model
from .params import HANDS, HolderLayout, PrimateParams, SimSettings, StartState
from .torque import SampledTorque
from .trajectory import Event, Trajectory

TorqueSource = Union[None, Callable, SampledTorque, np.ndarray]


class SimulationDiverged(RuntimeError):
    """The simulation produced non-finite or absurd values.  ``time_s`` is when it was noticed."""

    def __init__(self, time_s: float, reason: str):
        super().__init__(f"simulation diverged at t={time_s:.4f} s: {reason}")
        self.time_s = time_s
        self.reason = reason


def start_qpos_qvel(params: PrimateParams, holder_xz, hand: str, start: StartState):
    """Generalised position and velocity for ``start`` with ``hand`` on the holder at ``holder_xz``."""
    th = math.radians(start.theta_h_deg)
    th_dot = math.radians(start.theta_h_rate_deg_s)
    q = [math.radians(a) for a in start.shoulder_deg]
    q_dot = [math.radians(a) for a in start.shoulder_rate_deg_s]
    h = kin.HAND_INDEX[hand]
    la = params.arm_length_m
    sx = holder_xz[0] + la * math.sin(th)
    sz = holder_xz[1] - la * math.cos(th)
    trunk = th + math.pi - q[h]
    sx_dot = la * th_dot * math.cos(th)
    sz_dot = la * th_dot * math.sin(th)
    trunk_dot = th_dot - q_dot[h]
    return (np.array([sx, sz, trunk, q[0], q[1]]), np.array([sx_dot, sz_dot, trunk_dot, q_dot[0], q_dot[1]]))


def hanging_start(hand: str = "L", theta_h_deg: float = 0.0, theta_h_rate_deg_s: float = 0.0) -> StartState:
    """Holding arm overhead, free arm at the side."""
    shoulders = (180.0, 0.0) if hand == "L" else (0.0, 180.0)
    return StartState(theta_h_deg=theta_h_deg, shoulder_deg=shoulders, theta_h_rate_deg_s=theta_h_rate_deg_s)


class Simulator:
    """Steps the MuJoCo model from a start state under a torque source.

    Grasp rule: the free palm within ``settings.grasp_tolerance_m`` of the target holder and moving
    slower than ``settings.grasp_max_speed_m_s`` relative to it closes the grip there (plastic
    impact applied analytically, grip anchored at the palm, so no spurious impulse).  A faster
    pass is recorded once per pass as a "miss".  By default the old grip releases at the grasp
    and the target advances to the next holder.
    """

    def __init__(self, params: PrimateParams, holders: HolderLayout, settings: Optional[SimSettings] = None,
                 start: Optional[StartState] = None):
        self.params = params
        self.holders = holders
        self.settings = settings or SimSettings()
        self.bm = build_model(params, holders, self.settings)
        self.model = self.bm.model
        self.index = self.bm.index
        self.data = mujoco.MjData(self.model)
        self.holder_xz = np.asarray(holders.positions_m, dtype=float)
        self.reset(start)

    # -- state --------------------------------------------------------------------------------
    def reset(self, start: Optional[StartState] = None, hand: Optional[str] = None,
              holder: Optional[int] = None) -> None:
        m, d = self.model, self.data
        hand = hand or self.holders.start_hand
        holder = self.holders.start_holder if holder is None else holder
        start = start or hanging_start(hand)
        mujoco.mj_resetData(m, d)
        self.time_s = 0.0
        self.events: List[Event] = []
        self.holding: Dict[str, Optional[int]] = {h: None for h in HANDS}
        self.target: Optional[int] = self.holders.target if holder == self.holders.start_holder else (
            holder + 1 if holder + 1 < self.holders.count else None)
        self._miss_latched = {h: False for h in HANDS}
        self.impact_loss_j = 0.0
        qpos, qvel = start_qpos_qvel(self.params, self.holder_xz[holder], hand, start)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        for h in HANDS:
            d.eq_active[self.index.grip_eq[h]] = 0
        self._close_grip(hand, holder, anchor_xz=self.holder_xz[holder])
        self.primary_hand = hand
        self.last_holder = holder
        mujoco.mj_forward(m, d)
        lo, hi = self.params.shoulder_range_rad
        for h, qv in zip(HANDS, qpos[3:5]):
            if not lo - 1e-9 <= qv <= hi + 1e-9:
                raise ValueError(
                    f"start shoulder angle {h} = {math.degrees(qv):.1f} deg is outside the shoulder range "
                    f"{self.params.shoulder_min_deg:.0f}..{self.params.shoulder_max_deg:.0f} deg")

    def _close_grip(self, hand: str, holder: int, anchor_xz) -> None:
        self.data.mocap_pos[self.index.grip_mocap[hand]] = (anchor_xz[0], 0.0, anchor_xz[1])
        self.data.eq_active[self.index.grip_eq[hand]] = 1
        self.holding[hand] = holder

    def holding_hands(self) -> List[str]:
        return [h for h in HANDS if self.holding[h] is not None]

    @property
    def holding_hand(self) -> str:
        """The hand that holds ("" if none).  With both holding, the one that grasped last."""
        hands = self.holding_hands()
        if not hands:
            return ""
        return self.primary_hand if self.primary_hand in hands else hands[0]

    @property
    def grasping_hand(self) -> str:
        return kin.other_hand(self.primary_hand)

    def palm_xz(self, hand: str) -> np.ndarray:
        return kin.palm_pos(self.data.qpos, self.params, hand)

    def palm_vel_xz(self, hand: str) -> np.ndarray:
        return kin.palm_vel(self.data.qpos, self.data.qvel, self.params, hand)

    # -- grip switching -----------------------------------------------------------------------
    def release(self, hand: str, controller=None) -> None:
        """Open ``hand``'s grip (no-op if it holds nothing)."""
        holder = self.holding[hand]
        if holder is None:
            return
        self.data.eq_active[self.index.grip_eq[hand]] = 0
        self.holding[hand] = None
        self._emit(Event(self.time_s, "release", hand, holder), controller)

    def grasp(self, hand: str, holder: int, controller=None) -> Event:
        """Close ``hand`` on ``holder`` now: plastic impact, grip anchored at the palm."""
        m, d = self.model, self.data
        staying = [h for h in self.holding_hands() if h != hand and not self.settings.release_on_grasp]
        pinned = [self.index.palm_site[h] for h in staying] + [self.index.palm_site[hand]]
        speed = float(np.linalg.norm(self.palm_vel_xz(hand)))
        v_after, ke_before, ke_after = plastic_impact(m, d, pinned)
        anchor = self.palm_xz(hand)
        d.qvel[:] = v_after
        lost = ke_before - ke_after
        self.impact_loss_j += lost
        old = [h for h in self.holding_hands() if h != hand]
        self._close_grip(hand, holder, anchor)
        self.primary_hand = hand
        self.last_holder = holder
        ev = Event(self.time_s, "grasp", hand, holder, speed, lost)
        self._emit(ev, controller)
        if self.settings.release_on_grasp:
            for h in old:
                self.release(h, controller)
        if self.settings.advance_target_on_grasp:
            nxt = holder + 1
            self.target = nxt if nxt < self.holders.count else None
        mujoco.mj_forward(m, d)
        return ev

    def _emit(self, event: Event, controller) -> None:
        self.events.append(event)
        hook = getattr(controller, "on_event", None)
        if hook is not None:
            hook(event, self)

    def _check_grasp(self, controller) -> None:
        """Grasp or miss test for the free hand(s) against the target; called every step."""
        target = self.target
        if target is None:
            return
        qpos = self.data.qpos
        tx, tz = self.holder_xz[target]
        la = self.params.arm_length_m
        tol = self.settings.grasp_tolerance_m
        for hand in HANDS:
            if self.holding[hand] is not None:
                continue
            a = qpos[2] + qpos[kin.SHOULDER_QPOS[hand]]
            dx = qpos[0] + la * math.sin(a) - tx
            dz = qpos[1] - la * math.cos(a) - tz
            dist2 = dx * dx + dz * dz
            if dist2 > tol * tol:
                if self._miss_latched[hand] and dist2 > (2.0 * tol) ** 2:
                    self._miss_latched[hand] = False
                continue
            speed = float(np.linalg.norm(self.palm_vel_xz(hand)))
            if speed <= self.settings.grasp_max_speed_m_s:
                self.grasp(hand, target, controller)
                return
            if not self._miss_latched[hand]:
                self._miss_latched[hand] = True
                self._emit(Event(self.time_s, "miss", hand, target, speed, 0.0), controller)

    # -- running ------------------------------------------------------------------------------
    def _torque_plan(self, torque: TorqueSource, nsteps: int, t0: float):
        """Per-step torques (nsteps+1, 2) for open-loop sources, or None for callables."""
        if torque is None:
            return np.zeros((nsteps + 1, 2))
        if isinstance(torque, SampledTorque):
            return torque.at(t0 + np.arange(nsteps + 1) * self.settings.timestep_s)
        if callable(torque):
            return None
        arr = np.asarray(torque, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < nsteps:
            raise ValueError(f"a torque array must have shape ({nsteps}, 2) or longer, got {arr.shape}")
        if not np.all(np.isfinite(arr[:nsteps])):
            k = int(np.argwhere(~np.isfinite(arr[:nsteps]))[0, 0])
            raise ValueError(f"torque array has a non-finite value at step {k}")
        out = np.empty((nsteps + 1, 2))
        out[:nsteps] = arr[:nsteps]
        out[nsteps] = arr[min(nsteps, arr.shape[0] - 1)]
        return out

    def _check_finite(self) -> None:
        d = self.data
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise SimulationDiverged(self.time_s, "non-finite joint positions or velocities")
        speed = float(np.abs(d.qvel[2:]).max())
        if speed > self.settings.max_speed_rad_s:
            raise SimulationDiverged(self.time_s, f"angular speed {speed:.3g} rad/s exceeds "
                                     f"{self.settings.max_speed_rad_s:.3g} rad/s")
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
            raise SimulationDiverged(self.time_s, "MuJoCo reported non-finite accelerations")

    def run(self, torque: TorqueSource = None, duration_s: float = 1.0,
            sample_dt_s: Optional[float] = None,
            stop: Optional[Callable[["Simulator"], bool]] = None) -> Trajectory:
        """Simulate ``duration_s`` from the current state and return the recorded Trajectory.

        ``torque``: None (zero), ``f(t_s, sim) -> (tau_L, tau_R)`` called every step, a
        :class:`SampledTorque`, or an array (nsteps, 2) in N m.  Torques are clipped to the limit.
        ``sample_dt_s``: output sample spacing (default every step); samples fall on the nearest
        step.  ``stop(sim)`` is checked at each sample and ends the run early when true.
        """
        if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be a positive number, got {duration_s!r}")
        m, d = self.model, self.data
        dt = self.settings.timestep_s
        nsteps = int(round(duration_s / dt))
        t0 = self.time_s
        plan = self._torque_plan(torque, nsteps, t0)
        fn = torque if plan is None else None
        controller = torque if fn is not None else None
        lim = self.params.torque_limit_nm
        if sample_dt_s is None:
            sample_steps = np.arange(nsteps + 1)
        else:
            if not (sample_dt_s > 0 and math.isfinite(sample_dt_s)):
                raise ValueError(f"sample_dt_s must be positive, got {sample_dt_s!r}")
            n_samples = int(math.floor(duration_s / sample_dt_s + 1e-9)) + 1
            sample_steps = np.unique(np.minimum(np.round(np.arange(n_samples) * sample_dt_s / dt).astype(int), nsteps))
        is_sample = np.zeros(nsteps + 1, dtype=bool)
        is_sample[sample_steps] = True
        ns = sample_steps.size
        rec_qpos = np.empty((ns, 5)); rec_qvel = np.empty((ns, 5)); rec_qacc = np.empty((ns, 5))
        rec_u = np.empty((ns, 2)); rec_energy = np.empty((ns, 2))
        rec_hold: List[str] = []; rec_ref_hand: List[str] = []; rec_state: List[str] = []
        rec_holder = np.empty(ns, dtype=int); rec_ref_holder = np.empty(ns, dtype=int)
        rec_target = np.empty(ns, dtype=int); rec_impact = np.empty(ns)
        rec_step = np.empty(ns, dtype=int)
        step_q = np.empty((nsteps + 1, 2))
        step_u = np.empty((nsteps + 1, 2))
        ctrl = d.ctrl
        qpos = d.qpos
        check_grasp = self._check_grasp
        mj_step = mujoco.mj_step
        i = 0
        k_end = nsteps
        for k in range(nsteps + 1):
            self.time_s = t0 + k * dt
            if fn is None:
                u = plan[k]
            else:
                u = fn(self.time_s, self)
            uL = min(max(float(u[0]), -lim), lim)
            uR = min(max(float(u[1]), -lim), lim)
            if uL != uL or uR != uR:
                raise ValueError(f"torque source returned NaN at t={self.time_s:.4f} s")
            ctrl[0] = uL
            ctrl[1] = uR
            step_q[k] = qpos[3:5]
            step_u[k, 0] = uL
            step_u[k, 1] = uR
            if is_sample[k]:
                mujoco.mj_forward(m, d)
                self._check_finite()
                rec_qpos[i] = qpos; rec_qvel[i] = d.qvel; rec_qacc[i] = d.qacc
                rec_u[i] = ctrl; rec_energy[i] = d.energy
                hh = self.holding_hand
                rec_hold.append(hh)
                rec_ref_hand.append(hh or self.primary_hand)
                rec_holder[i] = self.holding[hh] if hh else -1
                rec_ref_holder[i] = self.last_holder
                rec_target[i] = -1 if self.target is None else self.target
                rec_impact[i] = self.impact_loss_j
                rec_state.append(str(getattr(controller, "state", "")))
                rec_step[i] = k
                i += 1
                if stop is not None and stop(self):
                    k_end = k
                    break
            if k == nsteps:
                break
            mj_step(m, d)
            self.time_s = t0 + (k + 1) * dt
            check_grasp(controller)
        self._check_finite()
        ns = i
        # Actuator work: torque is held over each step, so W = sum tau_k . (q_{k+1} - q_k).
        dq = np.diff(step_q[:k_end + 1], axis=0)
        step_work = np.concatenate([[0.0], np.cumsum(np.sum(step_u[:k_end] * dq, axis=1))])
        b = self.params.joint_damping_nms
        step_damp = np.concatenate([[0.0], np.cumsum(-b * np.sum(dq * dq, axis=1) / dt)])
        steps = rec_step[:ns]
        return Trajectory(
            params=self.params, holders=self.holders, timestep_s=dt,
            time_s=t0 + steps * dt, qpos=rec_qpos[:ns], qvel=rec_qvel[:ns], qacc=rec_qacc[:ns],
            torque_nm=rec_u[:ns], total_energy_j=rec_energy[:ns].sum(axis=1),
            kinetic_energy_j=rec_energy[:ns, 1].copy(),
            holding_hand=rec_hold, reference_hand=rec_ref_hand, holding_holder=rec_holder[:ns],
            reference_holder=rec_ref_holder[:ns], target_holder=rec_target[:ns], state=rec_state,
            actuator_work_j=step_work[steps], damping_work_j=step_damp[steps], impact_loss_j=rec_impact[:ns],
            events=[e for e in self.events if t0 - 1e-12 <= e.time_s <= t0 + k_end * dt + 1e-12],
        )
