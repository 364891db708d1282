"""Forward dynamics of the primate under a torque source, with grasp, release and miss.

This is the paper's forward-dynamics module (section 4.1) on MuJoCo instead of SD/FAST.
Controllers (mid-level, high-level) plug in as torque sources.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable, Dict, List, Optional, Tuple, Union

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from . import body
from . import kinematics as kin
from .batch_eval import CONTROL_SPEC, QPOS_ADR, STATE_SPEC
from .grip import grip_force_generalised, plastic_impact, seat_fraction
from .model import build_model
from .params import HANDS, HolderLayout, PrimateParams, SimSettings, StartState
from .torque import SampledTorque
from .trajectory import Event, Flight, Trajectory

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

    Flight: a torque source that calls ``sim.release(hand)`` (from its ``__call__`` or
    ``on_event``) while ``hand`` is the only one holding lets go into flight: a "release" event,
    no grip on, and the body a free planar three-link chain under gravity (the root's slide
    joints are free).  A catch in flight is the same grasp rule against the target; a fast pass
    is a "miss".  While airborne, a centre of mass below ``fall_level_m`` is a "fall" event and
    ends the run (later runs end at their first sample).  ``fall_level_m`` is set at each take-off:
    ``fall_z_m`` if set (a floor's height), else a body length (trunk + arm) below the lowest
    holder or the palm that let go, whichever is lower (a grip forced elsewhere than a holder
    counts as a holder).  Each release into flight is
    a :class:`Flight` in ``sim.flights`` and ``Trajectory.flights``.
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
        # the state's arrays (views of data's own memory, for the life of data): read per step
        # without the bindings' array getters
        self._qpos_view, self._qvel_view = self.data.qpos, self.data.qvel
        self.holder_xz = np.asarray(holders.positions_m, dtype=float)
        self._holder_list = [tuple(p) for p in holders.positions_m]
        self.fall_z_m: Optional[float] = None
        self._scratch: Optional[mujoco.MjData] = None
        self.reset(start)

    # -- state --------------------------------------------------------------------------------
    def reset(self, start: Optional[StartState] = None, hand: Optional[str] = None,
              holder: Optional[int] = None) -> None:
        hand = hand or self.holders.start_hand
        holder = self.holders.start_holder if holder is None else holder
        start = start or hanging_start(hand)
        target = self.holders.target if holder == self.holders.start_holder else None
        qpos, qvel = start_qpos_qvel(self.params, self.holder_xz[holder], hand, start)
        self._begin(qpos, qvel, 0.0, hand, holder, self.holder_xz[holder], target,
                    "start shoulder angle (StartState.shoulder_deg)", 1e-9)

    def resume(self, qpos, qvel, time_s: float, holding_hand: str, holding_holder: int) -> None:
        """Continue from a recorded mid-run state instead of a start state: ``qpos``, ``qvel``
        (5,) at ``time_s``, ``holding_hand`` holding ``holding_holder`` (its grip anchored where
        that palm is), the next holder as the target.  Events and impact losses start empty.
        Raises ValueError naming what does not fit (the palm away from its holder, a shoulder
        out of range, a non-finite value)."""
        qpos = np.asarray(qpos, dtype=float).reshape(-1)
        qvel = np.asarray(qvel, dtype=float).reshape(-1)
        if qpos.shape != (5,) or qvel.shape != (5,):
            raise ValueError(f"resume: qpos and qvel must have 5 values, got {qpos.size} and {qvel.size}")
        if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel)) and math.isfinite(time_s)):
            raise ValueError("resume: the state has a non-finite value")
        if holding_hand not in HANDS:
            raise ValueError(f"resume: holding_hand must be 'L' or 'R', got {holding_hand!r}")
        if not 0 <= int(holding_holder) < self.holders.count:
            raise ValueError(f"resume: holding_holder {holding_holder!r} is not one of the "
                             f"{self.holders.count} holders")
        holder = int(holding_holder)
        palm = kin.palm_pos(qpos, self.params, holding_hand)
        gap = float(np.hypot(*(palm - self.holder_xz[holder])))
        if gap > self.settings.grasp_tolerance_m + 1e-3:
            raise ValueError(f"resume: the {holding_hand} palm is {gap:.3f} m from holder {holder}, "
                             f"beyond the grasp tolerance {self.settings.grasp_tolerance_m:g} m")
        self._begin(qpos, qvel, float(time_s), holding_hand, holder, palm, None, "resume: shoulder", 1e-6)
        self._seat_begin(holding_hand, holder, palm)
        mujoco.mj_forward(self.model, self.data)

    def _begin(self, qpos, qvel, time_s: float, hand: str, holder: int, anchor_xz,
               target: Optional[int], what: str, range_tol: float) -> None:
        """The one way a run starts (``reset`` and ``resume``): ``hand`` holds ``holder`` with its
        grip anchored at ``anchor_xz``; ``target`` None means the holder after ``holder``."""
        lo, hi = self.params.shoulder_range_rad
        for h, qv in zip(HANDS, qpos[3:5]):
            if not lo - range_tol <= qv <= hi + range_tol:
                raise ValueError(
                    f"{what} {h} = {math.degrees(qv):.1f} deg is outside the shoulder range "
                    f"{self.params.shoulder_min_deg:.0f}..{self.params.shoulder_max_deg:.0f} deg")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.time_s = float(time_s)
        d.time = self.time_s
        self.events: List[Event] = []
        self.holding: Dict[str, Optional[int]] = {h: None for h in HANDS}
        self.target: Optional[int] = target if target is not None else (
            holder + 1 if holder + 1 < self.holders.count else None)
        self._miss_latched = {h: False for h in HANDS}
        self.impact_loss_j = 0.0
        self.grip_work_j = 0.0
        # seating grips: hand -> (anchor where the palm closed, holder centre, steps done, steps)
        self._seats: Dict[str, tuple] = {}
        self.flights: List[Flight] = []
        self.airborne = False
        self.fall_level_m = -math.inf
        self.fallen: Optional[Event] = None
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        for h in HANDS:
            d.eq_active[self.index.grip_eq[h]] = 0
        self._close_grip(hand, holder, anchor_xz=anchor_xz)
        self.primary_hand = hand
        self.last_holder = holder
        mujoco.mj_forward(m, d)

    def save_state(self) -> tuple:
        """Everything :meth:`restore_state` needs to put this simulator back where it is now
        (physics state, the constraint solver's warm start, grips, target, time, events, losses).

        The warm start is part of it: the solver's answer depends on it within its tolerance and
        a swing amplifies that, so a run restored without it parts from the original in the last
        bits (the live cache restored after a grasp inside a chunk differed from the bake by
        2e-9 rad over a 10 s clip)."""
        d = self.data
        return (d.qpos.copy(), d.qvel.copy(), d.eq_active.copy(), d.mocap_pos.copy(), float(d.time),
                dict(self.holding), self.target, self.time_s, list(self.events), self.primary_hand,
                self.last_holder, dict(self._miss_latched), self.impact_loss_j,
                list(self.flights), self.airborne, self.fallen, self.fall_level_m,
                d.qacc_warmstart.copy(), dict(self._seats), self.grip_work_j)

    def clone(self) -> "Simulator":
        """An independent Simulator in the same state as this one (grips, target, time); its
        events empty."""
        c = Simulator(self.params, self.holders, self.settings)
        c.restore_state(self.save_state())
        c.events = []
        return c

    def restore_state(self, saved: tuple) -> None:
        """Back to a :meth:`save_state` (of this simulator or one with the same model)."""
        (qp, qv, eq, mp, t_data, holding, target, t, events, ph, lh, latch, loss,
         flights, airborne, fallen, fall_level, warm, seats, grip_work) = saved
        d = self.data
        d.qpos[:] = qp; d.qvel[:] = qv; d.eq_active[:] = eq; d.mocap_pos[:] = mp; d.time = t_data
        d.qacc_warmstart[:] = warm
        self.holding, self.target, self.time_s, self.events = dict(holding), target, t, list(events)
        self.primary_hand, self.last_holder, self._miss_latched = ph, lh, dict(latch)
        self.impact_loss_j = loss
        self._seats, self.grip_work_j = dict(seats), grip_work
        self.flights, self.airborne, self.fallen = list(flights), airborne, fallen
        self.fall_level_m = fall_level
        mujoco.mj_forward(self.model, d)

    def _close_grip(self, hand: str, holder: int, anchor_xz) -> None:
        self.data.mocap_pos[self.index.grip_mocap[hand]] = (anchor_xz[0], 0.0, anchor_xz[1])
        self.data.eq_active[self.index.grip_eq[hand]] = 1
        self.holding[hand] = holder
        self._seats.pop(hand, None)

    # -- grip seating (SimSettings.grip_seat_s) ------------------------------------------------
    def _seat_begin(self, hand: str, holder: int, anchor_xz) -> None:
        """With seating on, start moving ``hand``'s grip anchor from ``anchor_xz`` to the centre of
        ``holder``: only for a grip that closed within the grasp tolerance of it (a grip forced
        elsewhere stays where it closed) and not already on the centre."""
        seat_s = self.settings.grip_seat_s
        if seat_s <= 0.0:
            return
        start = np.array(anchor_xz, dtype=float)
        end = self.holder_xz[holder].copy()
        gap = float(np.hypot(*(end - start)))
        if gap < 1e-12 or gap > self.settings.grasp_tolerance_m + 1e-3:
            return
        n = max(1, int(round(seat_s / self.settings.timestep_s)))
        self._seats[hand] = (start, end, 0, n)

    @property
    def seating_hands(self) -> List[str]:
        """The hands whose grip anchor is still moving onto its holder's centre."""
        return [h for h, (_s, _e, j, n) in self._seats.items() if j < n]

    def grip_anchor_xz(self, hand: str) -> np.ndarray:
        """Where ``hand``'s grip is anchored now (the mocap grip body)."""
        return self.data.mocap_pos[self.index.grip_mocap[hand]][[0, 2]].copy()

    def _seat_anchors(self, j_ahead: int = 0) -> Dict[str, tuple]:
        """hand -> the anchor (x, z) of the seating step ``j_ahead`` steps from now."""
        out = {}
        for hand, (start, end, j, n) in self._seats.items():
            if j + j_ahead + 1 >= n:
                out[hand] = (end[0], end[1])  # (exactly on the centre at the end)
                continue
            f = seat_fraction(j + j_ahead, n)
            out[hand] = (start[0] + f * (end[0] - start[0]), start[1] + f * (end[1] - start[1]))
        return out

    def _seat_advance(self, steps: int) -> None:
        """``steps`` seating steps done: a seating ends ``SEAT_TAIL_STEPS`` after its anchor reached
        the centre (the palm has caught up with it by then)."""
        for hand, (start, end, j, n) in list(self._seats.items()):
            if j + steps >= n + SEAT_TAIL_STEPS:
                del self._seats[hand]
            else:
                self._seats[hand] = (start, end, j + steps, n)

    def _grip_step_work(self, q0, v0, q1, ctrl, mocap, eq_active, hands) -> float:
        """Work (J) the grips of ``hands`` did on the body over one step from (q0, v0) to q1
        under ``ctrl`` with the anchors at ``mocap``: the grips' generalised constraint force
        averaged over the step as the integrator applied it (RK4: its four stages, weights
        1/6, 1/3, 1/3, 1/6, recomputed on a scratch MjData; other integrators: the force at the
        step's start) against the step's displacement, the rule the actuator work follows
        (torque held over a step times the step's angle change).  The stiff grip's force varies
        within a step as the palm follows the anchor; the power Q . qdot at the stages instead
        books 5 % short on a lift.  A zero warm start, so every run path books the same number
        from the same states."""
        m = self.model
        s = self._scratch_data()
        s.mocap_pos[:] = mocap
        s.eq_active[:] = eq_active
        s.ctrl[:] = ctrl
        q0, v0 = np.array(q0, dtype=float), np.array(v0, dtype=float)

        def stage(q, v):
            s.qpos[:] = q
            s.qvel[:] = v
            s.qacc_warmstart[:] = 0.0
            mujoco.mj_forward(m, s)
            force = sum(grip_force_generalised(m, s, self.index.grip_eq[hand]) for hand in hands)
            return s.qacc.copy(), force

        h = self.settings.timestep_s
        a1, f1 = stage(q0, v0)
        if self.settings.integrator != "RK4":
            return float(f1 @ (np.asarray(q1) - q0))
        v2 = v0 + 0.5 * h * a1
        a2, f2 = stage(q0 + 0.5 * h * v0, v2)
        v3 = v0 + 0.5 * h * a2
        a3, f3 = stage(q0 + 0.5 * h * v2, v3)
        _, f4 = stage(q0 + h * v3, v0 + h * a3)
        return float((f1 + 2.0 * f2 + 2.0 * f3 + f4) / 6.0 @ (np.asarray(q1) - q0))

    def _seat_pre_step(self) -> tuple:
        """Per-step path, before a step: the seating anchors of this step into ``data``; returns
        what :meth:`_seat_post_step` needs."""
        d = self.data
        for hand, (x, z) in self._seat_anchors().items():
            d.mocap_pos[self.index.grip_mocap[hand]] = (x, 0.0, z)
        return d.qpos.copy(), d.qvel.copy(), d.ctrl.copy(), d.mocap_pos.copy(), d.eq_active.copy()

    def _seat_post_step(self, pre: tuple) -> None:
        """Per-step path, after a step: book the seating grips' work and advance the seatings."""
        q0, v0, ctrl, mocap, eq = pre
        d = self.data
        self.grip_work_j += self._grip_step_work(q0, v0, d.qpos, ctrl, mocap, eq, list(self._seats))
        self._seat_advance(1)

    def state_lists(self):
        """``(qpos, qvel)`` of the current state as lists of floats (the values of
        ``data.qpos.tolist()``, ``data.qvel.tolist()``): a closed-loop controller's per-step read."""
        return self._qpos_view.tolist(), self._qvel_view.tolist()

    def holding_hands(self) -> List[str]:
        return [h for h in HANDS if self.holding[h] is not None]

    @property
    def holding_hand(self) -> str:
        """The hand that holds ("" if none).  With both holding, the one that grasped last."""
        holding = self.holding
        if holding.get(self.primary_hand) is not None:
            return self.primary_hand
        for h in HANDS:
            if holding[h] is not None:
                return h
        return ""

    @property
    def grasping_hand(self) -> str:
        return kin.other_hand(self.primary_hand)

    def palm_xz(self, hand: str) -> np.ndarray:
        return kin.palm_pos(self.data.qpos, self.params, hand)

    def palm_vel_xz(self, hand: str) -> np.ndarray:
        return kin.palm_vel(self.data.qpos, self.data.qvel, self.params, hand)

    # -- grip switching -----------------------------------------------------------------------
    def release(self, hand: str, controller=None) -> None:
        """Open ``hand``'s grip (no-op if it holds nothing).  With no other hand holding, this
        is a release into flight (``airborne``, a new :class:`Flight` in ``flights``)."""
        holder = self.holding[hand]
        if holder is None:
            return
        self.data.eq_active[self.index.grip_eq[hand]] = 0
        self.holding[hand] = None
        self._seats.pop(hand, None)
        if not self.holding_hands():
            self._take_off(hand, holder)
        self._emit(Event(self.time_s, "release", hand, holder), controller)

    def com_state(self):
        """Centre of mass ((x, z), (vx, vz)) of the current state."""
        d, m_tot = self.data, self.params.total_mass_kg
        pos, vel = np.zeros(2), np.zeros(2)
        for link, r, v, _w in body.link_states(d.qpos, d.qvel, self.params):
            pos += link.mass_kg * r
            vel += link.mass_kg * v
        return pos / m_tot, vel / m_tot

    def _take_off(self, hand: str, holder: int) -> None:
        com, vel = self.com_state()
        self.airborne = True
        if self.fall_z_m is not None:
            self.fall_level_m = float(self.fall_z_m)
        else:
            lowest = min(float(self.holder_xz[:, 1].min()), float(self.palm_xz(hand)[1]))
            self.fall_level_m = lowest - (self.params.trunk_length_m + self.params.arm_length_m)
        self.flights.append(Flight(self.time_s, hand, holder, (float(com[0]), float(com[1])),
                                   (float(vel[0]), float(vel[1])), float(self.holder_xz[holder, 1])))

    def _check_fall(self, controller) -> bool:
        """While airborne: the centre of mass below ``fall_level_m`` is a fall (one event)."""
        if self.fallen is not None:
            return True
        x, z = kin.com_pos_scalar(self.data.qpos, self.params)
        if z >= self.fall_level_m:
            return False
        self.fallen = Event(self.time_s, "fall", "", -1, position_m=(x, z))
        if self.flights and self.flights[-1].catch_time_s is None:
            self.flights[-1] = replace(self.flights[-1], fall_time_s=self.time_s)
        self._emit(self.fallen, controller)
        return True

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
        if self.airborne:
            self.airborne = False
            self.flights[-1] = replace(self.flights[-1], catch_time_s=self.time_s, catch_hand=hand,
                                       catch_holder=holder)
        self._close_grip(hand, holder, anchor)
        self._seat_begin(hand, holder, anchor)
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
        """Grasp or miss test for the free hand(s) against the target; called every step.  The rule
        is :func:`physics.body.grasp_test_scalar`; the miss latch re-arms once the palm is two
        tolerances away."""
        target = self.target
        if target is None:
            return
        holding = self.holding
        q = None
        for hand in HANDS:
            if holding[hand] is not None:
                continue
            # the distance part of body.grasp_test_scalar, inlined (every step, mostly far away)
            if q is None:
                q = self._qpos_view.tolist()
                la = self.params.arm_length_m
                tx, tz = target_xz = self._holder_list[target]
                tol = self.settings.grasp_tolerance_m
                tol2 = tol ** 2
            a = q[2] + q[3 if hand == "L" else 4]  # kin.SHOULDER_QPOS[hand]
            gx = q[0] + la * math.sin(a) - tx
            gz = q[1] - la * math.cos(a) - tz
            dist2 = gx * gx + gz * gz
            if dist2 > tol2:  # outside the tolerance
                if dist2 > 4.0 * tol2:
                    self._miss_latched[hand] = False
                continue
            d = self.data
            dist2, speed, grasps = body.grasp_test_scalar(d.qpos, d.qvel, self.params, hand, target_xz, tol,
                                                          self.settings.grasp_max_speed_m_s)
            if grasps:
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
        qvel = d.qvel.tolist()
        if not all(map(math.isfinite, d.qpos.tolist() + qvel)):
            raise SimulationDiverged(self.time_s, "non-finite joint positions or velocities")
        speed = max(map(abs, qvel[2:]))
        if speed > self.settings.max_speed_rad_s:
            raise SimulationDiverged(self.time_s, f"angular speed {speed:.3g} rad/s exceeds "
                                     f"{self.settings.max_speed_rad_s:.3g} rad/s")
        if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
            raise SimulationDiverged(self.time_s, "MuJoCo reported non-finite accelerations")
        if d.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number > 0:
            # MuJoCo zeroes a ctrl above 1e10 (or NaN) and steps on: the torque was not applied
            raise SimulationDiverged(self.time_s, "MuJoCo rejected a huge or non-finite torque")

    def run(self, torque: TorqueSource = None, duration_s: float = 1.0,
            sample_dt_s: Optional[float] = None,
            stop: Optional[Callable[["Simulator"], bool]] = None,
            sample_phase_s: float = 0.0, release: Optional[tuple] = None,
            clock: Optional[Tuple[float, int]] = None,
            sample_at: Optional[np.ndarray] = None) -> Trajectory:
        """Simulate ``duration_s`` from the current state and return the recorded Trajectory.

        ``torque``: None (zero), ``f(t_s, sim) -> (tau_L, tau_R)`` called every step, a
        :class:`SampledTorque`, or an array (nsteps, 2) in N m.  Torques are clipped to the limit.
        ``sample_dt_s``: output sample spacing (default every step); samples fall on the nearest
        step.  ``stop(sim)`` is checked at each sample and ends the run early when true.
        ``sample_phase_s`` (within half a step): the samples after the first fall on the steps
        nearest ``start + sample_phase_s + k * sample_dt_s`` (a run resumed at a frame whose
        time is off the step grid keeps sampling the frames' own times).
        ``release``: ``(time_s, hand)``, the schedule form of ``sim.release(hand)`` for any
        source (open-loop ones included): at the first step at or after ``time_s``, before the
        torque of that step is taken, ``hand`` lets go (a release into flight when it is the only
        one holding).  A run with a release, or started airborne, takes the per-step path.
        ``clock``: ``(t0_s, k0)``, this run continues one that started at ``t0_s`` and has taken
        ``k0`` steps: step ``k`` of this run is at ``t0_s + (k0 + k) * dt``, the continuous run's
        time to the last bit (a run paused at a sample and resumed, physics/live.py; resuming
        from ``sim.time_s`` instead sums the pieces' durations and parts in the last bits).
        Per-step path only (a callable torque source).
        ``sample_at``: the steps to sample, given (ascending step indices from this run's start,
        the first 0, none beyond the run), instead of ``sample_dt_s``'s grid (a run over several
        frames of a clip whose frame steps are known, physics/live.py).

        Open-loop sources (None, SampledTorque, arrays) without ``stop`` run through MuJoCo's
        native ``rollout`` in chunks, with the grasp test vectorised over each chunk; callables
        run a per-step loop, since their torque depends on the state.
        """
        if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be a positive number, got {duration_s!r}")
        dt = self.settings.timestep_s
        nsteps = int(round(duration_s / dt))
        t0, k0 = (self.time_s, 0) if clock is None else (float(clock[0]), int(clock[1]))
        plan = self._torque_plan(torque, nsteps, t0)
        if clock is not None and plan is not None:
            raise ValueError("clock: the per-step path only (a callable torque source)")
        if release is not None:
            if not (isinstance(release, tuple) and len(release) == 2 and release[1] in HANDS
                    and isinstance(release[0], (int, float)) and math.isfinite(release[0])):
                raise ValueError(f"release must be (time_s, 'L' or 'R'), got {release!r}")
        if sample_at is not None:
            raw = np.asarray(sample_at)
            if not np.issubdtype(raw.dtype, np.integer) or sample_dt_s is not None or sample_phase_s:
                raise ValueError("sample_at must be integer steps, and not given with sample_dt_s "
                                 "or sample_phase_s")
            sample_steps = raw.astype(int)
            if not (sample_steps.ndim == 1 and sample_steps.size and sample_steps[0] == 0
                    and sample_steps[-1] <= nsteps and np.all(np.diff(sample_steps) > 0)):
                raise ValueError("sample_at must be ascending steps from 0 within the run")
        elif sample_dt_s is None:
            sample_steps = np.arange(nsteps + 1)
        else:
            if not (isinstance(sample_dt_s, (int, float)) and math.isfinite(sample_dt_s) and sample_dt_s > 0):
                raise ValueError(f"sample_dt_s must be a positive number, got {sample_dt_s!r}")
            # the samples span duration_s less the phase (a run resumed a fraction of a step
            # after its frame's time still reaches the clip's last frame)
            n_samples = int(math.floor((duration_s - min(sample_phase_s, 0.0)) / sample_dt_s + 1e-9)) + 1
            if not (math.isfinite(sample_phase_s) and abs(sample_phase_s) <= 0.5 * dt + 1e-12):
                raise ValueError(f"sample_phase_s must lie within half a step, got {sample_phase_s!r}")
            sample_steps = np.unique(np.clip(
                np.round((sample_phase_s + np.arange(n_samples) * sample_dt_s) / dt).astype(int), 0, nsteps))
        rec = StepRecord(self, sample_steps, nsteps)
        if plan is not None:
            plan = np.clip(plan, -self.params.torque_limit_nm, self.params.torque_limit_nm)
        if plan is not None and stop is None and not self.airborne and release is None:
            k_end = self._run_rollout(plan, nsteps, t0, rec)
        else:
            try:
                k_end = self._run_loop(torque if plan is None else None, plan, nsteps, t0, rec, stop,
                                       release, k0)
            except (SimulationDiverged, ValueError) as err:
                err.samples = rec  # (the samples recorded before the failure: rec.i of them)
                raise
        self._check_finite()
        return rec.trajectory(t0, k_end, self.events, self.flights, k0)

    def rollout_steps(self, plan: np.ndarray, sample_steps: np.ndarray,
                      end_at_grasp: bool = False) -> "StepRecord":
        """Exactly ``len(plan) - 1`` open-loop steps from the current state through the same
        path as :meth:`run` (MuJoCo's ``rollout`` in chunks, the grasp test vectorised; ``plan``
        (n + 1, 2) in N m, clipped to the torque limit), recording the states at
        ``sample_steps`` (step indices from now, 0 first); with ``end_at_grasp`` it stops right
        after the first grasp instead (where :meth:`run`'s chunk ends too).  For a caller that
        runs a clip chunk by chunk and must match :meth:`run` to the bit (physics/live.py); no
        trajectory built."""
        nsteps = len(plan) - 1
        if nsteps < 1 or self.airborne:
            raise ValueError("rollout_steps needs at least one step and a hand on a holder")
        lim = self.params.torque_limit_nm
        rec = StepRecord(self, np.asarray(sample_steps, dtype=int), nsteps)
        self._run_rollout(np.clip(plan, -lim, lim), nsteps, self.time_s, rec, end_at_grasp)
        self._check_finite()
        return rec

    def _clip_torque(self, uL: float, uR: float):
        """A torque source's output clipped to the limit; NaN refused (ValueError)."""
        lim = self.params.torque_limit_nm
        uL = min(max(uL, -lim), lim)
        uR = min(max(uR, -lim), lim)
        if uL != uL or uR != uR:
            raise ValueError(f"torque source returned NaN at t={self.time_s:.4f} s")
        return uL, uR

    def _run_loop(self, fn, plan, nsteps, t0, rec, stop, release=None, k0: int = 0) -> int:
        """Per-step loop (closed-loop controllers).  Returns the last step index simulated.
        Step ``k`` is at ``t0 + (k0 + k) * dt`` (``k0``: see ``run``'s ``clock``)."""
        m, d = self.model, self.data
        dt = self.settings.timestep_s
        lim = self.params.torque_limit_nm
        nlim = -lim
        controller = fn
        ctrl, q_sh = d.ctrl, d.qpos[3:5]  # (q_sh: the shoulders' angles, a view)
        is_sample = rec.is_sample.tolist()
        # the per-step shoulder angles and torques, as plain floats, written into
        # rec.step_q / rec.step_u once at the end (the same values as a row per step)
        step_vals: List[float] = []
        put = step_vals.extend
        check_grasp = self._check_grasp
        mj_step = mujoco.mj_step
        k = -1
        try:
            for k in range(nsteps + 1):
                self.time_s = time_s = t0 + (k0 + k) * dt
                if release is not None and time_s >= release[0] - 1e-9:
                    self.release(release[1], controller)
                    release = None
                if fn is None:
                    uL, uR = plan[k]
                else:
                    u = fn(time_s, self)
                    uL, uR = float(u[0]), float(u[1])
                    if not (nlim <= uL <= lim and nlim <= uR <= lim):  # (a torque within is kept)
                        uL, uR = self._clip_torque(uL, uR)
                ctrl[0] = uL
                ctrl[1] = uR
                put(q_sh.tolist())
                put((uL, uR))
                if self.airborne and self._check_fall(controller):
                    mujoco.mj_forward(m, d)
                    self._check_finite()
                    rec.record(k, d, str(getattr(controller, "state", "")))
                    return k
                if is_sample[k]:
                    mujoco.mj_forward(m, d)
                    self._check_finite()
                    rec.record(k, d, str(getattr(controller, "state", "")))
                    if stop is not None and stop(self):
                        return k
                if k == nsteps:
                    break
                if self._seats:
                    pre = self._seat_pre_step()
                    mj_step(m, d)
                    self._seat_post_step(pre)
                else:
                    mj_step(m, d)
                self.time_s = t0 + (k0 + k + 1) * dt
                check_grasp(controller)
            return nsteps
        finally:
            if step_vals:
                vals = np.asarray(step_vals, dtype=float).reshape(-1, 4)
                rec.step_q[:len(vals)] = vals[:, 0:2]
                rec.step_u[:len(vals)] = vals[:, 2:4]

    def _scratch_data(self) -> mujoco.MjData:
        """The MjData for evaluations beside the run's own (the open-loop path's samples, the
        seating grips' work), made once per simulator (a new one costs about 1 ms, per call of
        the chunked live cache).  Each use sets the state it evaluates (qpos, qvel, ctrl, the
        grips' anchors and activity) before ``mj_forward``, and the solver's warm start stays
        zero (``mj_forward`` never writes it, only a step does; the grip work zeroes it itself),
        so a reused one evaluates exactly as a new one."""
        if self._scratch is None:
            self._scratch = mujoco.MjData(self.model)
        return self._scratch

    def _run_rollout(self, plan, nsteps, t0, rec, end_at_grasp: bool = False) -> int:
        """Open-loop run through ``mujoco.rollout`` in chunks; grasp test vectorised per chunk.
        Returns the number of steps run (``nsteps``, or fewer: ``end_at_grasp``)."""
        m, d = self.model, self.data
        dt = self.settings.timestep_s
        state_spec, control_spec = STATE_SPEC, CONTROL_SPEC
        nstate = mujoco.mj_stateSize(m, state_spec)
        ncontrol = mujoco.mj_stateSize(m, control_spec)
        qadr = QPOS_ADR
        vadr = QPOS_ADR + m.nq
        scratch = self._scratch_data()
        x0 = np.empty((1, nstate))
        ctl_now = np.empty(ncontrol)
        rec.step_u[:] = plan
        rec.step_q[0] = d.qpos[3:5]
        d.ctrl[:] = plan[0]
        mujoco.mj_forward(m, d)
        self._check_finite()
        rec.record(0, d, "")
        chunk = ROLLOUT_CHUNK
        out = np.empty((1, chunk, nstate))
        sens = np.empty((1, chunk, 0))
        control = np.empty((1, chunk, ncontrol))
        k = 0
        with mj_rollout.Rollout(nthread=0) as roller:
            while k < nsteps:
                n = min(chunk, nsteps - k)
                mujoco.mj_getState(m, d, x0[0], state_spec)
                mujoco.mj_getState(m, d, ctl_now, control_spec)
                control[0, :n] = ctl_now
                control[0, :n, :2] = plan[k:k + n]
                seating = bool(self._seats)
                if seating:  # the seating anchors move with the steps (mocap is in the control spec)
                    self._seat_controls(control[0, :n])
                if n < chunk:
                    out = np.empty((1, n, nstate)); sens = np.empty((1, n, 0))
                    control = np.ascontiguousarray(control[:, :n])
                # the solver's warm start carried into the chunk (FULLPHYSICS leaves it out): the
                # chunks then step bit for bit like the per-step loop (without, they part from it
                # in the last bits at the first chunk boundary, and a swing amplifies that)
                warm = d.qacc_warmstart.copy()
                roller.rollout([m], [d], x0, control, control_spec=control_spec, skip_checks=True,
                               nstep=n, initial_warmstart=warm[None],
                               state=out, sensordata=sens, chunk_size=None)
                states = out[0, :n]
                qpos_c = states[:, qadr:qadr + m.nq]
                qvel_c = states[:, vadr:vadr + m.nv]
                bad = ~(np.isfinite(qpos_c).all(axis=1) & np.isfinite(qvel_c).all(axis=1)
                        & (np.abs(qvel_c[:, 2:]).max(axis=1) <= self.settings.max_speed_rad_s))
                n_acc, hit = self._scan_chunk(qpos_c, qvel_c, k, t0)
                if n_acc < n:  # (a grasp cut the chunk: the warm start as of its step)
                    mujoco.mj_setState(m, d, x0[0], state_spec)
                    d.qacc_warmstart[:] = warm
                    roller.rollout([m], [d], x0, control[:, :n_acc], control_spec=control_spec,
                                   skip_checks=True, nstep=n_acc, initial_warmstart=warm[None],
                                   state=np.empty((1, n_acc, nstate)),
                                   sensordata=np.empty((1, n_acc, 0)), chunk_size=None)
                if bad[:n_acc].any():
                    j = int(np.argmax(bad))
                    self.time_s = t0 + (k + j + 1) * dt
                    mujoco.mj_setState(m, d, states[j], state_spec)
                    self._check_finite()
                    raise SimulationDiverged(self.time_s, "non-finite or runaway state")
                rec.step_q[k + 1:k + 1 + n_acc] = qpos_c[:n_acc, 3:5]
                mujoco.mj_setState(m, d, states[n_acc - 1], state_spec)
                if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
                    raise SimulationDiverged(t0 + (k + n_acc) * dt, "MuJoCo reported non-finite accelerations")
                if d.warning[mujoco.mjtWarning.mjWARN_BADCTRL].number > 0:
                    raise SimulationDiverged(t0 + k * dt, "MuJoCo rejected a huge or non-finite torque")
                k_new = k + n_acc
                self.time_s = t0 + k_new * dt
                self._record_chunk(rec, scratch, x0[0], states, control[0], ctl_now, plan, k, n_acc, seating)
                if hit is not None:
                    self.grasp(hit, self.target)
                d.ctrl[:] = plan[k_new]
                if rec.is_sample[k_new]:
                    mujoco.mj_forward(m, d)
                    rec.record(k_new, d, "")
                k = k_new
                if hit is not None and end_at_grasp:
                    break
        return k

    def _record_chunk(self, rec, scratch, x0, states, rows, ctl_now, plan, k, n_acc, seating) -> None:
        """Open-loop path, after a chunk's first ``n_acc`` steps (from step ``k``) are accepted:
        the samples strictly inside them, from the chunk's states (with the grip work booked up
        to each), and with seating, the grip work, the anchors and the seatings' progress as of
        the chunk's end."""
        m, d = self.model, self.data
        k_new = k + n_acc
        work0 = self.grip_work_j
        grip_cum = self._seat_chunk_work(x0, states, rows, plan[k:k_new], n_acc) if seating else None
        sample_steps = rec.sample_steps
        lo = np.searchsorted(sample_steps, k, side="right")
        hi = np.searchsorted(sample_steps, k_new, side="left")
        for s in sample_steps[lo:hi]:
            mujoco.mj_setState(m, scratch, states[s - k - 1], STATE_SPEC)
            mujoco.mj_setState(m, scratch, rows[s - k - 1] if seating else ctl_now, CONTROL_SPEC)
            scratch.ctrl[:] = plan[s]
            mujoco.mj_forward(m, scratch)
            if seating:
                self.grip_work_j = work0 + grip_cum[s - k - 1]
            rec.record(int(s), scratch, "")
        if seating:
            self.grip_work_j = work0 + grip_cum[n_acc - 1]
            mujoco.mj_setState(m, d, rows[n_acc - 1], CONTROL_SPEC)
            self._seat_advance(n_acc)

    def _seat_controls(self, rows: np.ndarray) -> None:
        """Open-loop path: the seating anchors of the next ``len(rows)`` steps into the mocap
        columns of the control rows (CTRL | EQ_ACTIVE | MOCAP_POS)."""
        m = self.model
        off = mujoco.mj_stateSize(m, int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_EQ_ACTIVE))
        for hand, (start, end, j, n) in self._seats.items():
            col = off + 3 * self.index.grip_mocap[hand]
            f = np.array([seat_fraction(j + i, n) for i in range(len(rows))])
            done = np.arange(len(rows)) + j + 1 >= n
            rows[:, col] = np.where(done, end[0], start[0] + f * (end[0] - start[0]))
            rows[:, col + 2] = np.where(done, end[1], start[1] + f * (end[1] - start[1]))

    def _seat_chunk_work(self, x0, states, rows, ctrls, n_acc) -> np.ndarray:
        """Open-loop path: the seating grips' cumulative work after each of the chunk's first
        ``n_acc`` steps (the same per-step rule as the per-step path, :meth:`_grip_step_work`)."""
        m = self.model
        qadr, vadr = QPOS_ADR, QPOS_ADR + m.nq
        off = mujoco.mj_stateSize(m, int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_EQ_ACTIVE))
        eq = self.data.eq_active.copy()
        work = np.zeros(n_acc)
        for i in range(n_acc):
            hands = [h for h, (_s, _e, j, n) in self._seats.items() if j + i < n + SEAT_TAIL_STEPS]
            if not hands:
                break
            before = x0 if i == 0 else states[i - 1]
            mocap = rows[i, off:off + 3 * m.nmocap].reshape(-1, 3)
            work[i] = self._grip_step_work(before[qadr:qadr + m.nq], before[vadr:vadr + m.nv],
                                           states[i, qadr:qadr + m.nq], ctrls[i], mocap, eq, hands)
        return np.cumsum(work)

    def _scan_chunk(self, qpos_c, qvel_c, k, t0):
        """Vectorised grasp/miss test over a chunk of states (after steps k+1 .. k+n).

        The grasp rule is :func:`physics.body.grasp_test` (the vectorised form of what
        :meth:`_check_grasp` applies).  Emits the misses before the first grasp; returns
        (number of steps accepted, the hand that grasps after the last accepted step, or None).
        """
        n = qpos_c.shape[0]
        target = self.target
        if target is None:
            return n, None
        tol = self.settings.grasp_tolerance_m
        dt = self.settings.timestep_s
        scans = {}
        cut, grasp_hand = n, None
        for hand in HANDS:
            if self.holding[hand] is not None:
                continue
            dist, speed_all, grasps = body.grasp_test(qpos_c, qvel_c, self.params, hand, self.holder_xz[target],
                                                      tol, self.settings.grasp_max_speed_m_s)
            inside = np.flatnonzero(dist <= tol)
            first = np.flatnonzero(grasps)
            if first.size and first[0] < cut:
                cut, grasp_hand = int(first[0]), hand
            scans[hand] = (dist, inside, speed_all[inside])
        n_acc = cut + 1 if grasp_hand is not None else n
        for hand, (dist, inside, speed) in scans.items():
            far_cum = np.cumsum(dist > 2.0 * tol)
            prev_far = 0
            for j, v in zip(inside, speed):
                if j >= n_acc or (hand == grasp_hand and j == cut):
                    break
                if far_cum[j] > prev_far:  # the palm left the zone since the last miss
                    self._miss_latched[hand] = False
                prev_far = far_cum[j]
                if not self._miss_latched[hand]:
                    self._miss_latched[hand] = True
                    self.events.append(Event(t0 + (k + j + 1) * dt, "miss", hand, target, float(v), 0.0))
            if far_cum[n_acc - 1] > prev_far:
                self._miss_latched[hand] = False
        return n_acc, grasp_hand


SEAT_TAIL_STEPS = 25  # steps after a seating anchor stops that still book the grip's work (the palm catching up)
ROLLOUT_CHUNK = 250  # open-loop steps per mujoco.rollout call (each carries the warm start in)


class StepRecord:
    """Per-sample buffers of one run, and per-step shoulder angles and torques for the work.

    Filled samples ``0 .. i - 1``: ``step`` (the step index from the run's start), ``qpos``,
    ``qvel``, ``qacc``, ``u``, ``energy`` (MuJoCo's potential, kinetic), ``hold`` (the holding
    hand, "" in flight), ``holder``, ``state`` (the controller's state label)."""

    def __init__(self, sim: "Simulator", sample_steps: np.ndarray, nsteps: int):
        self.sim = sim
        self.sample_steps = sample_steps
        self.is_sample = np.zeros(nsteps + 1, dtype=bool)
        self.is_sample[sample_steps] = True
        ns = sample_steps.size + 1  # room for the sample at a fall, off the sample grid
        self.qpos = np.empty((ns, 5)); self.qvel = np.empty((ns, 5)); self.qacc = np.empty((ns, 5))
        self.u = np.empty((ns, 2)); self.energy = np.empty((ns, 2))
        self.hold: List[str] = []; self.ref_hand: List[str] = []; self.state: List[str] = []
        self.holder = np.empty(ns, dtype=int); self.ref_holder = np.empty(ns, dtype=int)
        self.target = np.empty(ns, dtype=int); self.impact = np.empty(ns); self.grip = np.empty(ns)
        self.step = np.empty(ns, dtype=int)
        self.step_q = np.empty((nsteps + 1, 2))
        self.step_u = np.empty((nsteps + 1, 2))
        self.i = 0

    def record(self, k: int, data: mujoco.MjData, state: str) -> None:
        """Record sample at step ``k`` from ``data`` (mj_forward done) and the simulator's grip state."""
        sim, i = self.sim, self.i
        self.qpos[i] = data.qpos; self.qvel[i] = data.qvel; self.qacc[i] = data.qacc
        self.u[i] = data.ctrl; self.energy[i] = data.energy
        hh = sim.holding_hand
        self.hold.append(hh)
        self.ref_hand.append(hh or sim.primary_hand)
        self.holder[i] = sim.holding[hh] if hh else -1
        self.ref_holder[i] = sim.last_holder
        self.target[i] = -1 if sim.target is None else sim.target
        self.impact[i] = sim.impact_loss_j
        self.grip[i] = sim.grip_work_j
        self.state.append(state)
        self.step[i] = k
        self.i += 1

    def trajectory(self, t0: float, k_end: int, events: List[Event],
                   flights: Optional[List[Flight]] = None, k0: int = 0) -> Trajectory:
        """The run's Trajectory; its step ``k`` at ``t0 + (k0 + k) * dt`` (see ``run``'s ``clock``)."""
        sim, ns = self.sim, self.i
        dt = sim.settings.timestep_s
        if k0:  # (a run continued: the times on the continuous run's clock, the rest as usual)
            tr = self.trajectory(t0, k_end, [], [])
            tr.time_s = t0 + (k0 + self.step[:ns][np.argsort(self.step[:ns], kind="stable")]) * dt
            tr.step_time_s = t0 + (k0 + np.arange(k_end + 1)) * dt
            t_a, t_b = t0 + k0 * dt, t0 + (k0 + k_end) * dt
            tr.events = [e for e in events if t_a - 1e-12 <= e.time_s <= t_b + 1e-12]
            tr.flights = [f for f in (flights or []) if f.release_time_s <= t_b + 1e-12]
            return tr
        # Actuator work: torque is held over each step, so W = sum tau_k . (q_{k+1} - q_k).
        dq = np.diff(self.step_q[:k_end + 1], axis=0)
        step_work = np.concatenate([[0.0], np.cumsum(np.sum(self.step_u[:k_end] * dq, axis=1))])
        b = sim.params.joint_damping_nms
        step_damp = np.concatenate([[0.0], np.cumsum(-b * np.sum(dq * dq, axis=1) / dt)])
        steps = self.step[:ns]
        order = np.argsort(steps, kind="stable")
        pick = lambda a: a[:ns][order]
        pick_list = lambda a: [a[j] for j in order]
        steps = steps[order]
        return Trajectory(
            params=sim.params, holders=sim.holders, timestep_s=dt,
            time_s=t0 + steps * dt, qpos=pick(self.qpos), qvel=pick(self.qvel), qacc=pick(self.qacc),
            torque_nm=pick(self.u), total_energy_j=pick(self.energy).sum(axis=1),
            kinetic_energy_j=pick(self.energy)[:, 1].copy(),
            holding_hand=pick_list(self.hold), reference_hand=pick_list(self.ref_hand),
            holding_holder=pick(self.holder), reference_holder=pick(self.ref_holder),
            target_holder=pick(self.target), state=pick_list(self.state),
            actuator_work_j=step_work[steps], damping_work_j=step_damp[steps], impact_loss_j=pick(self.impact),
            grip_work_j=pick(self.grip),
            events=[e for e in events if t0 - 1e-12 <= e.time_s <= t0 + k_end * dt + 1e-12],
            step_time_s=t0 + np.arange(k_end + 1) * dt, step_torque_nm=self.step_u[:k_end + 1].copy(),
            flights=[f for f in (flights or []) if f.release_time_s <= t0 + k_end * dt + 1e-12
                     and f.end_time_s(math.inf) >= t0 - 1e-12],
        )
