"""The mid-level tailored controller (paper section 4.2): swing-up and grasping control.

The controller is a torque source for :class:`physics.Simulator`: ``ctrl(t_s, sim) -> (tau_L,
tau_R)`` every physics step, ``ctrl.on_event(event, sim)`` for grasps and misses, and
``ctrl.state`` (the current state name, recorded per sample).

What the paper specifies, and how it is implemented
---------------------------------------------------
* **States** SFD (SFD-U / SFD-L), SFU, SBD, SBU (section 4.2.1, Fig. 2) and GRP (4.2.2).  The
  swing phase comes from :mod:`physics.swing_states` (whole-body angular momentum about the
  holding hand and the COM's side of the vertical, latched; the paper does not say how it reads
  the phase).
* **Joint-space PD to each state's target posture** (4.2.1; targets of Table 1): the holding
  shoulder drives the trunk "parallel to the holding arm" in SFD and SBD (holding shoulder angle
  pi, the extended body lowers the COM going down) and "perpendicular to the ground" in SFU and
  SBU (trunk vertical, the contracted body raises the COM going up).
* **Grasping control** (4.2.2): GRP fires when both alarms reach their thresholds, D_gt <=
  ``grp_d_gt_m`` and theta_h >= ``grp_theta_h_deg`` (the shoulder past the held holder, toward
  the target), while the body swings forward.  In GRP, PD reduces alpha (angle GST, from the
  grasping arm SG to the target ST: the free arm turns onto the line S->T) and gamma (trunk to
  vertical: the holding shoulder turns the trunk upright).  The Simulator closes the grip when
  the palm is within its tolerance and slower than its speed limit.

Additions the body needs (not in the paper; the need was measured on a prototype of this
body, the figures here are from this model)
------------------------------------------------------------------------------------------------
1. **Free-arm schedule.**  The trunk's two targets coincide at the bottom of the swing, so the
   paper's trunk schedule alone pumps only to second order in amplitude (measured: Table 1
   with the free arm down except for a reach in SFU gained under 5 J in 10 s from a 5 degree
   swing; the grasp at 0.9 m needs about 16 J).  The free arm *reaches toward the next holder through the forward swing* (SFD and
   SFU: it is then already aimed when GRP fires), goes *beside the holding arm in the backward
   up-swing* (SBU) and *hangs along the trunk in the backward down-swing* (SBD).  Its mass then
   rides high going forward and low coming back, which pumps to first order (from rest the
   swing starts by itself: raising the arm shifts the COM ahead of the hand).
2. **Pumping lean.**  On top of the Table 1 target the trunk leans toward the swing direction
   by ``lean`` (holding shoulder target ``table_target - lean * direction``): a first-order
   pump, like a child leaning on a swing.  ``lean = pump_gain_rad_per_j * (E_target - E)``
   clipped to ``pump_lean_max_deg``.  With both, 6 forward swings take the body from rest to
   the first grasp at 0.9 m.
3. **Stiff aiming with velocity feed-forward and bias compensation.**  3 cm at 0.6 m is 2.9
   degrees.  The PD is written in acceleration form on the shoulders (``kp`` in 1/s^2, ``kd``
   in 1/s) and turned into torques through the body's own dynamics with the holding hand as a
   passive pivot (collocated partial feedback linearisation with the inertia and the gravity /
   Coriolis bias of the pinned three-link chain, :func:`pinned_dynamics`, checked against
   MuJoCo).  The aim's rate (the direction S->T turns as the shoulder moves) is fed forward.
   When one shoulder saturates, the other gets the torque that still gives its commanded
   acceleration under the actual coupling.
4. **Energy regulation.**  The energy relative to the held holder (kinetic + potential) is
   driven toward a target: the grasp pose's potential energy (shoulder where both straight arms
   meet the two holders, trunk upright, at rest; :func:`grasp_pose`) plus
   ``energy_margin_j``.  Decided at each change of swing state (latched for the quarter swing):
   below ``target - energy_band_j`` it *pumps* (items 1 and 2); up to ``target + brake_band_j``
   it is *neutral* (body extended, free arm held toward the target); above it *brakes* (body
   extended and leaning against the swing, the arm schedule reversed), and at once whenever
   the swing passes ``over_top_theta_deg`` or the energy ``over_top_energy_j`` (keeping the
   trunk upright through a high, fast swing otherwise pumps tens of joules into a whirl over
   the top; the upright target also stops at ``upright_max_theta_deg``).  A swing that goes on
   past ``whirl_theta_deg`` is a whirl over the holder: the swing state then stays latched (the
   direction never turns), so the brake's fixed posture would take nothing out (measured: it
   pumped a whirl from 84 to 97 J in 10 s); until the swing turns back the brake reverses
   Table 1's pump by the swing's geometry (trunk upright on the way down, extended on the way
   up).  The target's offset is
   raised by ``miss_energy_step_j`` after a forward swing that ended short at its target
   energy, lowered after a grasp faster than ``grasp_palm_speed_goal_m_s`` or a pass too fast
   to grasp, and carried from holder to holder.
5. **Limits.**  Torques are clipped to the model's limit, targets to the shoulder range (minus
   ``joint_margin_deg``), and the commanded joint speed to ``max_joint_speed_rad_s`` (at most
   the model's ``PrimateParams.max_joint_speed_rad_s``).  The output torques pass a first-order
   low-pass of ``torque_filter_s`` (10 ms: the PD's jumps at state changes become short ramps,
   and the Bezier fit of the baked curves needs a third fewer keys).
6. **Continuous brachiation.**  After a grasp the Simulator releases the old grip and advances
   the target; the controller swaps the arms' roles, re-reads the phase about the new holder
   and goes on.  With no target left it hangs (``HANG``: trunk along the arm, the swing braked
   by the lean and, while ``|L|`` exceeds ``hang_arm_brake_min_kgm2_s``, by the free arm, which
   then hangs down).  A holder farther from the held one than two arm lengths plus
   ``reach_tolerance_m`` (the palm cannot get within the grasp tolerance: both arms straight
   span 2 * arm length; tested from the held holder and from the holding palm, where the grip
   closed, up to the grasp tolerance short of it), or not grasped within ``swing_budget`` forward swings, is reported as
   :class:`UnreachableHolder` (``ctrl.failure``); the controller then hangs and the driver
   (:mod:`physics.traverse`) stops and raises it.
7. **The continuous gait** (``gait="continuous"``, the default; :mod:`physics.gait`).  The
   paper's GRP turns the trunk upright and catches at the top of the swing, so the body arrives
   at rest or moving back and pumps afresh under every holder (measured on this model: 3 to 4
   forward swings and 4.5 s per holder at 0.9 m).  Gibbons take one handhold per swing
   (Preuschoft & Demes 1984, via Bertram et al. 1999).  With the continuous gait a forward
   swing *flows*: the holding shoulder keeps the trunk on a profile of the swing's progress
   between the catch pose by which the held holder was taken and the grasp pose of the next
   one (both from the geometry: the profile adapts to each holder's spacing and height), the
   free arm aims at the next holder from the start of the swing (GRP's alpha -> 0 throughout;
   the state reads GRP once the paper's alarms fire), and the energy modes are off.  The trunk
   trails and still rotates forward when the palm arrives, so the angular momentum about the
   new holder, which the grip passes on, is positive and the body swings on under it.  A swing
   flows after a catch that turns forward before the body swings back ``flow_turn_back_deg``;
   from rest once the pumping has brought the energy within ``flow_energy_slack_j`` of the
   grasp pose's (once per holder); a run started or resumed mid-swing flows when its posture is
   on the profile within ``flow_resume_tolerance_deg`` (a resumed flowing swing).  A flowing swing that turns
   back short of the holder hands over to the states above (pumping) for the rest of that
   holder, and so does a catch after which the next holder's energy goal (8) is out of the
   flow's reach: more than ``flow_max_shortfall_j`` short (the lean at its limit brings 5-8 J,
   a +15 deg step after a +15 deg step asks 12-15 J), the body pumps from the catch on
   instead of spending a flowing swing that falls short (``flow_fallbacks`` counts them); the
   pumped holder still flows once its energy is within ``flow_energy_slack_j`` of the grasp
   pose's, and the swing after its catch flows again.  At the last holder the body brakes and
   hangs as in 6.  ``gait="pumping"`` is the
   state machine of 1-6 alone.
8. **Per-holder adaptation of the continuous gait** (issue 11 item 3).  The profile (7) is
   found on flat rows; a higher holder needs more energy than the swing brings (a +15 deg
   step at 0.9 m: m g dz = 13.7 J), a different spacing another start energy.  At the start of
   each flowing swing the controller compares the body's energy with the goal for the next
   holder's geometry (:func:`physics.gait.flow_start_energy`: the grasp pose's energy minus the
   flat rows' offset at that spacing, plus a fitted share of m g dz for a higher holder) and
   leans the trunk back off its profile (hip trailing further: the centre of mass stays
   behind the hand longer, so gravity turns the body forward longer; measured on a flat
   0.9 m row: about 0.2 J more at the catch per degree) by ``flow_energy_gain_rad_per_j`` per
   joule short, up to ``flow_lean_max_deg``, faded out from ``flow_lean_fade_progress`` of
   the swing to the catch so that the catch keeps the profile's posture.  It only pumps: a
   forward lean (a brake) made the flat rows' catches swing back (measured: +10 deg, two
   swings per holder at 0.9 m), so a swing with energy to spare flows on the profile alone.
   A run resumed mid-swing reads the lean back from its posture (the holding shoulder's
   offset from the profile over the lean's weight), so it continues the same way.  Toward a
   lower holder the goal adds a share of the drop's m g |dz| (``gait.FLOW_DROP_SHARES``, at
   240 deg: the body leaves a rising holder's catch slowly, see below).  The holding shoulder
   is kept off its stop: the profile's knots are raised per holder where they would put the
   shoulder's target within ``joint_margin_deg`` of the range's upper end at that
   progress (:func:`physics.gait.flow_stop_knots`: on a rising holder at 240 deg the grasp
   pose's shoulder is at or past the stop, the catch then has the trunk forward of upright),
   the target with the lean is held there with no rate toward the stop, and the commanded
   rate toward the stop is capped at ``sqrt(2 A d)`` (``gait.FLOW_STOP_BRAKE_RAD_S2``, d the
   distance to the stop less the rate times the velocity loop's lag), so the shoulder's own
   torque, not the stop, brakes it.  This applies up to a 240 deg shoulder range
   (``gait.FLOW_STOP_GUARD_MAX_DEG``; at 270 deg it cost rows, see there).
9. **Pace of the continuous gait** (issue 11 item 2, ``flow_pace_s_per_holder``; 0 = the gait's
   own, 0.80-0.87 s per holder on flat 0.8-1.0 m rows at 270 deg).  More energy at the start
   of a flowing swing makes it faster (flat 0.9 m row, 270 deg: 0 / 2 / 4 / 8 / 12 J more,
   0.82 / 0.76 / 0.71 / 0.65 / 0.62 s per holder); after each holder taken in one flowing
   swing the catch-to-catch time against the pace raises or lowers an extra energy goal by
   ``flow_pace_gain_j_per_s`` per second (0 to ``flow_pace_max_energy_j``, carried from holder
   to holder; a run resumed mid-row starts it afresh).  The lean only pumps, so a pace slower
   than the gait's own at a spacing is not reached.  Paces outside ``gait.PACE_BAND_S`` (the
   measured band, 0.60-0.87 s) are refused, and any pace below a 270 deg shoulder range
   (:meth:`MidLevelParams.check_against`).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Dict, List, Optional

import numpy as np

from . import gait as gait_mod
from .gait import _vector_angle, _wrap, grasp_pose  # noqa: F401 (grasp_pose: midlevel's API, defined in gait)
from .params import GRAVITY_M_S2, HolderLayout, PrimateParams, SimSettings
from .swing_states import GRP, HANG, SBD, SBU, SFD, SFU, SwingClassifier, SwingStateParams

PUMP, NEUTRAL, BRAKE, FLOW = "pump", "neutral", "brake", "flow"
#: The gaits with flight (physics/ricochet.py, whose RicochetController runs them; this
#: controller alone treats them as the pumping gait)
FLIGHT_GAITS = ("ricochetal", "auto")
TWO_PI = 2.0 * math.pi
PI = math.pi


class UnreachableHolder(RuntimeError):
    """A holder the primate cannot reach: ``holder`` (index), ``distance_m`` (from the held
    holder), ``reach_m`` (the geometric limit) and ``reason``."""

    def __init__(self, holder: int, distance_m: float, reach_m: float, reason: str,
                 time_s: float = 0.0, min_d_gt_m: Optional[float] = None):
        self.holder = holder
        self.distance_m = distance_m
        self.reach_m = reach_m
        self.reason = reason
        self.time_s = time_s
        self.min_d_gt_m = min_d_gt_m
        extra = "" if min_d_gt_m is None else f", closest palm approach {min_d_gt_m:.3f} m"
        super().__init__(f"holder {holder} is unreachable: {reason} (distance {distance_m:.3f} m from "
                         f"the held holder, reach {reach_m:.3f} m{extra}, t={time_s:.2f} s)")

    def as_dict(self) -> Dict[str, object]:
        return {"holder": self.holder, "distance_m": self.distance_m, "reach_m": self.reach_m,
                "reason": self.reason, "time_s": self.time_s, "min_d_gt_m": self.min_d_gt_m}


@dataclass(frozen=True)
class MidLevelParams:
    """Every gain, target and threshold of the mid-level controller (units in the names).

    PD gains are in acceleration form (the torque is computed through the body's dynamics):
    ``kp`` in 1/s^2, ``kd`` in 1/s.
    """

    # the gait (physics/gait.py): "continuous" (one forward swing per holder once moving) or
    # "pumping" (a fresh pumped swing for every holder, the paper's state machine alone)
    # The default is "continuous" (issue 11): on the bench's 32 rows of 10 holders
    # (bench/bench_gait.py, 240 deg) it crosses every row the pumping gait crosses and two more
    # (22 against 20), takes 35 % of the later holders in one forward swing (pumping: 1 %) and
    # is about twice as fast at 0.8-0.9 m (1.0 m: 4.98 against 6.42 s per holder), no row losing
    # energy at the shoulder stops; where it has no profile (wider than 1.02 m at 240 deg) or the
    # flow is out of reach it pumps.
    gait: str = gait_mod.CONTINUOUS
    flow_turn_back_deg: float = 5.0  # a catch flows on unless the body swings back this far
    flow_energy_slack_j: float = 2.5  # from rest (or resumed): flow within this of the grasp pose's energy
    flow_resume_tolerance_deg: float = 10.0  # a run resumed mid-swing flows if on the profile within this
    # per-holder adaptation of a flowing swing (physics/gait.py, flow_energy_goal): the trunk
    # leans off its profile by gain x (goal - energy), clipped, faded out toward the catch
    flow_energy_gain_rad_per_j: float = 0.09
    flow_lean_max_deg: float = 30.0
    flow_lean_fade_progress: float = 0.6  # the lean fades linearly to 0 from this progress to the catch
    # pace of the continuous gait (seconds from catch to catch; 0 = the gait's own, about 0.8 s):
    # the energy goal of the flowing swings rises by flow_pace_gain_j_per_s per second a one-swing
    # holder took longer than the pace (falls per second shorter; never below 0, at most
    # flow_pace_max_energy_j), carried from holder to holder
    flow_pace_s_per_holder: float = 0.0
    flow_pace_gain_j_per_s: float = 25.0
    flow_pace_max_energy_j: float = 12.0
    # a catch after which the next holder's energy goal is more than this out of reach pumps
    # (the paper's states) instead of flowing (0 = always flow on)
    flow_max_shortfall_j: float = 10.0
    # joint-space PD (paper 4.2.1): holding shoulder (trunk posture) and free arm
    trunk_kp_1_s2: float = 150.0
    trunk_kd_1_s: float = 25.0
    free_arm_kp_1_s2: float = 400.0
    free_arm_kd_1_s: float = 40.0
    # posture targets (Table 1): trunk parallel to the holding arm = holding shoulder at pi
    extended_shoulder_deg: float = 180.0
    upright_max_theta_deg: float = 60.0  # the trunk is held vertical only within this swing angle
    free_arm_down_deg: float = 0.0       # free arm along the trunk
    free_arm_up_deg: float = 180.0       # free arm overhead (braking, backward swing)
    # grasp control (4.2.2)
    grp_d_gt_m: float = 0.25
    grp_theta_h_deg: float = 0.0
    grp_kp_1_s2: float = 400.0
    grp_kd_1_s: float = 40.0
    # energy regulation
    energy_margin_j: float = 2.5
    energy_band_j: float = 0.25          # pump below target - band
    brake_band_j: float = 2.0            # brake above target + band; neutral in between
    over_top_theta_deg: float = 110.0    # brake at once beyond this swing angle
    over_top_energy_j: float = 15.0      # or above this energy (relative to the held holder)
    #: a swing past this angle is a whirl over the top (the swing state stays latched: the
    #: brake's fixed posture takes nothing out); until the swing turns back the brake
    #: reverses the pump's Table 1 postures by the swing's geometry: trunk upright on the way
    #: down, extended on the way up (0: off, the fixed brake posture)
    whirl_theta_deg: float = 170.0
    miss_energy_step_j: float = 0.5
    max_energy_raise_j: float = 8.0
    grasp_palm_speed_goal_m_s: float = 1.2  # a faster grasp lowers the next energy targets
    stop_pump_at_target: bool = True     # in SFU, pumping stops as soon as the target is reached
    # energy regulation: pumping lean of the trunk toward the swing direction
    pump_gain_rad_per_j: float = 0.15
    pump_lean_max_deg: float = 30.0
    #: 0: the pump leans toward the swing in every quarter swing (up to pump_lean_max_deg);
    #: above 0: against the swing in the up-swings (SFU, SBU) up to this many degrees and not
    #: at all in the down-swings.  The flight gaits' default on flight holders
    #: (FlightParams.pump_up_lean_deg), off for contact: bench/bench_gait.py --spacing 0.9
    #: --spacing 1.2 with 60 deg crossed 9 of 16 rows (8 with 0; the 1.2 m rows 3 against 0,
    #: the 0.9 m rows 6 against 8), later holders in one swing 16 of 104 (29 of 79), and every
    #: row drove a shoulder into its stop (up to 47 J; none with 0)
    pump_up_lean_deg: float = 0.0
    brake_lean_max_deg: float = 30.0
    # limits
    torque_filter_s: float = 0.01        # time constant of a low-pass on the output torques
    max_joint_speed_rad_s: float = 12.0
    joint_margin_deg: float = 2.0
    # hanging at the last holder
    hang_brake: bool = True
    hang_arm_brake_min_kgm2_s: float = 1.0  # hanging: the arm brakes too while |L| is above this
    # unreachable holders
    reach_tolerance_m: float = 0.03
    swing_budget: int = 30
    # phase classifier dead bands
    angular_momentum_deadband_kgm2_s: float = 0.02
    com_offset_deadband_m: float = 0.005

    def __post_init__(self) -> None:
        if self.gait not in gait_mod.GAITS + FLIGHT_GAITS:
            raise ValueError(f"gait must be one of {gait_mod.GAITS + FLIGHT_GAITS}, got {self.gait!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or f.name == "gait":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"{f.name} must be a finite number, got {v!r}")
            if f.name not in ("grp_theta_h_deg", "free_arm_down_deg", "free_arm_up_deg",
                              "extended_shoulder_deg", "over_top_energy_j") and v < 0:
                raise ValueError(f"{f.name} must not be negative, got {v!r}")
        for name in ("trunk_kd_1_s", "free_arm_kd_1_s", "grp_kd_1_s", "max_joint_speed_rad_s",
                     "grp_d_gt_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        pace = self.flow_pace_s_per_holder
        lo, hi = gait_mod.PACE_BAND_S
        if pace != 0.0 and not lo <= pace <= hi:
            raise ValueError(
                f"flow_pace_s_per_holder must be 0 (the continuous gait's own pace) or within the "
                f"band this body's continuous gait was measured to do, {lo:.2f}-{hi:.2f} s per holder "
                f"(flat rows of 0.8-1.0 m at a 270 deg shoulder range), got {pace!r}")
        if self.whirl_theta_deg != 0.0 and not 90.0 < self.whirl_theta_deg < 180.0:
            # (the swing angle is wrapped to +-180 degrees: 180 would never be passed)
            raise ValueError(f"whirl_theta_deg must be 0 (off) or within (90, 180) degrees, "
                             f"got {self.whirl_theta_deg!r}")
        if self.pump_up_lean_deg > 90.0:
            raise ValueError(f"pump_up_lean_deg must be within 0..90 degrees, got {self.pump_up_lean_deg!r}")
        if not isinstance(self.swing_budget, int) or self.swing_budget < 1:
            raise ValueError(f"swing_budget must be a positive integer, got {self.swing_budget!r}")

    def with_overrides(self, **overrides) -> "MidLevelParams":
        names = {f.name for f in fields(self)}
        for key in overrides:
            if key not in names:
                raise ValueError(f"unknown mid-level parameter {key!r}; known: {sorted(names)}")
        return replace(self, **overrides)

    def as_dict(self) -> Dict[str, object]:
        return asdict(self)

    def check_against(self, params: PrimateParams) -> None:
        if self.max_joint_speed_rad_s > params.max_joint_speed_rad_s:
            raise ValueError(
                f"max_joint_speed_rad_s ({self.max_joint_speed_rad_s!r}) exceeds the model's joint-speed "
                f"limit PrimateParams.max_joint_speed_rad_s ({params.max_joint_speed_rad_s!r})")
        if (self.flow_pace_s_per_holder > 0.0
                and params.shoulder_max_deg < gait_mod.PACE_SHOULDER_MAX_DEG - 1e-9):
            raise ValueError(
                f"flow_pace_s_per_holder needs a shoulder range up to at least "
                f"{gait_mod.PACE_SHOULDER_MAX_DEG:.0f} deg (this body's is {params.shoulder_max_deg:g}): "
                "the pace is measured only from that range up")


# -- dynamics of the body pinned at the holding hand --------------------------------------------
#: ``id(params) -> (params, constants)``: the per-body constants of :func:`pinned_dynamics` and
#: :meth:`MidLevelController._potential`, computed once per PrimateParams (frozen), outside the
#: controller so that its attributes stay what they were
_PINNED_CONSTS: Dict[int, tuple] = {}


def _pinned_consts(params: PrimateParams) -> tuple:
    entry = _PINNED_CONSTS.get(id(params))
    if entry is None or entry[0] is not params:
        t, a = params.trunk, params.arm
        la = params.arm_length_m
        ma, ca, ia = a.mass_kg, a.com_m, a.inertia_kgm2
        mt, ct, it = t.mass_kg, t.com_m, t.inertia_kgm2
        r1 = la - ca
        g = GRAVITY_M_S2
        m22 = mt * ct * ct + it
        m33 = ma * ca * ca + ia
        # (the same expressions, in the same order, as evaluated per step before)
        consts = (mt * la * ct, ma * la * ca, ma * r1 * r1 + ia + (mt + ma) * la * la, m22, m33,
                  g * (ma * r1 + (mt + ma) * la), g * mt * ct, g * ma * ca,
                  -(-m22) - (-m33), -0.0 - m33, mt, ct, ma, ca)
        if len(_PINNED_CONSTS) >= 256:
            _PINNED_CONSTS.clear()
        entry = (params, consts)
        _PINNED_CONSTS[id(params)] = entry
    return entry[1]


def pinned_dynamics(params: PrimateParams, theta, q_h, q_f, theta_dot, q_h_dot, q_f_dot):
    """Inertia ``M`` (3x3 list) and bias ``h`` (3 list) of the body hanging from its holding hand.

    Coordinates x = (theta_h, q_hold, q_free): the holding arm's angle about the hand (passive)
    and the two shoulder angles.  ``M x_ddot + h = (0, tau_hold, tau_free)``.  Derived with
    absolute link angles b = (theta_h, phi, a_free), phi = theta_h - q_hold - pi,
    a_free = phi + q_free, where the chain's inertia has entries K cos(b_i - b_j) and the
    velocity terms K sin(b_i - b_j) b_j_dot^2; ``M_x = A^T M_b A``, ``h_x = A^T h_b``.
    """
    return _pinned_dynamics(_pinned_consts(params), theta, q_h, q_f, theta_dot, q_h_dot, q_f_dot)


def _pinned_dynamics(consts, theta, q_h, q_f, theta_dot, q_h_dot, q_f_dot):
    """:func:`pinned_dynamics` with the body's constants (:func:`_pinned_consts`) given."""
    f = _pinned_step(consts, theta, q_h, q_f, theta_dot, q_h_dot, q_f_dot, 0.0, 1.0, 1.0, 1.0)
    return [list(f[0:3]), list(f[3:6]), list(f[6:9])], list(f[9:12])


def _pinned_step(consts, theta, q_h, q_f, theta_dot, q_h_dot, q_f_dot, sz_p, cos_t, cos_l, cos_r):
    """:func:`_pinned_dynamics` as one flat tuple, ``M`` row by row and ``h`` (12 floats), and
    13th the body's energy relative to the held holder: ``1/2 v^T M v`` plus the potential
    (:meth:`MidLevelController._potential`) from the shoulder's height over the holder
    ``sz_p`` and the cosines of the trunk's and the arms' absolute angles."""
    k12, k13, m11, m22, m33, g1, g2, g3, m1_1, m2_1, mt, ct, ma, ca = consts
    phi = theta - q_h - math.pi
    af = phi + q_f
    phi_dot = theta_dot - q_h_dot
    af_dot = phi_dot + q_f_dot
    c12 = k12 * math.cos(theta - phi)
    c13 = k13 * math.cos(theta - af)
    s12 = k12 * math.sin(theta - phi)
    s13 = k13 * math.sin(theta - af)
    hb1 = s12 * phi_dot * phi_dot + s13 * af_dot * af_dot + g1 * math.sin(theta)
    hb2 = -s12 * theta_dot * theta_dot + g2 * math.sin(phi)
    hb3 = -s13 * theta_dot * theta_dot + g3 * math.sin(af)
    # A = [[1,0,0],[1,-1,0],[1,-1,1]] maps x_dot to b_dot
    # M_b = [[m11,c12,c13],[c12,m22,0],[c13,0,m33]]
    # M_b A columns: col0 = (m11 + c12 + c13, c12 + m22, c13 + m33), col1 = (-c12 - c13, -m22,
    # -m33), col2 = (c13, 0, m33); M's column j is A^T col_j = (c0 + c1 + c2, -c1 - c2, c2)
    a1, a2 = c12 + m22, c13 + m33
    m00, m01, m02 = m11 + c12 + c13 + a1 + a2, (-c12 - c13) + -m22 + -m33, c13 + 0.0 + m33
    m10, m20, m21 = -a1 - a2, a2, -m33
    # 1/2 v^T M v, summed in the order (and from the 0 start) that sum() over i, j used
    td, qh, qf = theta_dot, q_h_dot, q_f_dot
    ke = 0.5 * (0.0 + m00 * td * td + m01 * td * qh + m02 * td * qf
                + m10 * qh * td + m1_1 * qh * qh + m2_1 * qh * qf
                + m20 * qf * td + m21 * qf * qh + m33 * qf * qf)
    zc = ((mt * (sz_p - ct * cos_t)) + ma * (sz_p - ca * cos_l) + ma * (sz_p - ca * cos_r))
    return (m00, m01, m02, m10, m1_1, m2_1, m20, m21, m33,
            hb1 + hb2 + hb3, -hb2 - hb3, hb3, ke + GRAVITY_M_S2 * zc)


@dataclass(frozen=True)
class _Figures:
    """What the per-step path reads of a :class:`MidLevelParams` in the form it uses (the
    degree settings in radians, the PD's ``kp / kd`` ratios, the output low-pass's step
    weight), made once per parameter set (:meth:`MidLevelController._figures`; the same values
    as computed per step before)."""

    over_top_theta_rad: float
    brake_lean_max_rad: float
    pump_lean_max_rad: float
    grp_theta_h_rad: float
    upright_max_theta_rad: float
    extended_rad: float
    free_arm_down_rad: float
    free_arm_up_rad: float
    flow_turn_back_rad: float
    trunk_ratio: float  # trunk_kp_1_s2 / trunk_kd_1_s
    free_arm_ratio: float
    grp_ratio: float
    filter_weight: float  # dt / (torque_filter_s + dt): the low-pass's weight of the new torque
    whirl_theta_rad: float  # 0: the whirl brake off

    @staticmethod
    def of(mid: MidLevelParams, dt: float) -> "_Figures":
        r = math.radians
        return _Figures(r(mid.over_top_theta_deg), r(mid.brake_lean_max_deg), r(mid.pump_lean_max_deg),
                        r(mid.grp_theta_h_deg), r(mid.upright_max_theta_deg), r(mid.extended_shoulder_deg),
                        r(mid.free_arm_down_deg), r(mid.free_arm_up_deg), r(mid.flow_turn_back_deg),
                        mid.trunk_kp_1_s2 / mid.trunk_kd_1_s, mid.free_arm_kp_1_s2 / mid.free_arm_kd_1_s,
                        mid.grp_kp_1_s2 / mid.grp_kd_1_s, dt / (mid.torque_filter_s + dt),
                        r(mid.whirl_theta_deg))


#: the brake's smallest lean
_BRAKE_LEAN_MIN_RAD = math.radians(5.0)


class _Step:
    """What one control step reads from the body (see :meth:`MidLevelController._read_step`)."""

    __slots__ = ("hand", "q_h", "q_f", "qd_h", "qd_f", "theta", "thetad", "pivot",
                 "palm", "state", "substate", "direction", "L", "dyn", "hanging", "d_gt", "aim_q",
                 "aim_qd")


class MidLevelController:
    """The mid-level controller as a Simulator torque source (see the module docstring).

    ``MidLevelController(params, holders, mid=None, settings=None)``; then
    ``sim.run(ctrl, duration)``.  Attributes after (or during) a run: ``state`` (SFD, SFU, SBD,
    SBU, GRP, HANG), ``substate`` (SFD-U, SFD-L, ...), ``mode`` (pump / neutral / brake),
    ``failure`` (an :class:`UnreachableHolder` or None), ``done`` (hanging at the last holder),
    ``swings`` (per target holder: forward swings, misses, closest approach, energy target),
    ``peak_joint_speed_rad_s``.
    """

    def __init__(self, params: PrimateParams, holders: HolderLayout, mid: Optional[MidLevelParams] = None,
                 settings: Optional[SimSettings] = None, record_torques: bool = False):
        self.record_torques = record_torques
        self._log_t: List[float] = []
        self._log_u: List[tuple] = []
        self.params = params
        self.holders = holders
        self.mid = mid or MidLevelParams()
        self.mid.check_against(params)
        self.settings = settings or SimSettings()
        self.holder_xz = np.asarray(holders.positions_m, dtype=float)
        self.classifier = SwingClassifier(params, SwingStateParams(
            self.mid.angular_momentum_deadband_kgm2_s, self.mid.com_offset_deadband_m))
        lo, hi = params.shoulder_range_rad
        margin = math.radians(self.mid.joint_margin_deg)
        self._q_lo, self._q_hi = lo + margin, hi - margin
        self.state = SFD
        self.substate = "SFD-L"
        self.mode = None
        self.lean_rad = 0.0
        self._mode_state = None
        self.failure: Optional[UnreachableHolder] = None
        self.done = False
        self.swings: List[Dict[str, object]] = []
        self.peak_joint_speed_rad_s = 0.0
        self._tau_prev = None
        self.energy_j = 0.0
        self.energy_target_j = 0.0
        self._target: Optional[int] = -2  # unknown: read from the simulator on the first call
        self._raise_j = 0.0  # learned energy-target offset, carried from holder to holder
        self._in_grp = False
        self._last_dir = None
        self._prev_state = None
        # continuous gait (physics/gait.py): flowing through this forward swing, its start
        # angle theta_0 and trunk profile; a catch just happened; the last phase seen
        self._flow = False
        self._flow_theta0 = 0.0
        self._flow_knots = None
        # the holding shoulder's highest target in a flowing swing (None: not kept off the
        # stop, the wider ranges), and its stop
        self._q_stop = params.shoulder_range_rad[1]
        self._flow_q_max = self._q_hi if gait_mod.flow_stop_guarded(params) else None
        self._flow_goal_j = None
        self._flow_lean_rad = 0.0
        self._resume_lean = 0.0
        self._whirl_dir = 0        # the swing's direction in a whirl over the top, 0 if none
        self.pace_energy_j = 0.0  # the pace's extra energy goal, carried from holder to holder
        self._last_catch_s = None
        self._after_catch = False
        self._catch_theta = None
        self._flow_prev_state = None
        self.flow_swings = 0  # forward swings run with the continuous gait's profile
        self.flow_fallbacks = 0  # catches after which the flow was out of reach (pumped instead)
        self._pin = _pinned_consts(params)  # those of the pinned dynamics and the potential
        self._pending_new_target = False
        self._fig_mid: Optional[MidLevelParams] = None  # the parameters _fig was made of
        self._fig: Optional[_Figures] = None
        self._figures()

    def _figures(self) -> "_Figures":
        """The figures of ``self.mid`` the per-step path reads (:class:`_Figures`), made again
        when ``mid`` is another parameter set than they were made of (the flight gaits swap it)."""
        if self._fig_mid is not self.mid:
            self._fig_mid = self.mid
            self._fig = _Figures.of(self.mid, self.settings.timestep_s)
        return self._fig

    # -- bookkeeping per target ---------------------------------------------------------------
    def _reset_for_target(self, target: Optional[int], flow_tried: bool = False) -> None:
        """The per-target bookkeeping reset when a new target is taken (also the flight gait's)."""
        self._target = target
        self.classifier.reset()
        self._in_grp = False
        self._prev_state = None
        self._flow = False
        self._flow_prev_state = None
        self._flow_tried = flow_tried

    def _new_target(self, sim, target: Optional[int], held: int) -> None:
        self._reset_for_target(target)
        if target is None:
            self.done = True
            self._grasp_pe = None
            return
        hxz, txz = self.holder_xz[held], self.holder_xz[target]
        dist = float(np.hypot(*(txz - hxz)))
        reach = 2.0 * self.params.arm_length_m + self.mid.reach_tolerance_m
        self._cur = {"holder": int(target), "from_holder": int(held), "distance_m": dist,
                     "start_s": float(sim.time_s), "forward_swings": 0, "misses_short": 0,
                     "misses_fast": 0, "min_d_gt_m": math.inf, "grasp_s": None,
                     "energy_target_j": None}
        self.swings.append(self._cur)
        if dist > reach:
            self._fail(sim, target, dist, reach, "farther than two arm lengths plus the grasp tolerance")
            return
        # the grip is anchored where the palm closed (up to the grasp tolerance short of the
        # holder), so the palm's own distance decides as well
        palm = sim.palm_xz(sim.holding_hand)
        dist_palm = float(np.hypot(*(txz - palm)))
        self._cur["palm_distance_m"] = dist_palm
        if dist_palm > reach + 1e-9:
            self._fail(sim, target, dist, reach,
                       f"the holding palm, which closed {float(np.hypot(*(palm - hxz))):.3f} m off holder "
                       f"{held}, is {dist_palm:.3f} m from it: farther than two arm lengths plus the "
                       "grasp tolerance")
            return
        pose = grasp_pose(self.params, hxz, txz)
        if pose is None:  # between 2 la and 2 la + tolerance: treat as arms straight out
            pose = grasp_pose(self.params, hxz, hxz + (txz - hxz) * (2.0 * self.params.arm_length_m - 1e-6) / dist)
        self._grasp_pe = pose[2]
        self._grasp_theta = pose[0]
        self._flow_knots = gait_mod.flow_knots(dist, self.params)
        self._flow_goal_j = gait_mod.flow_start_energy(dist, float(txz[1] - hxz[1]), pose[2],
                                                       self.params)
        self._flow_theta0 = gait_mod.swing_start_angle(self.params, self.holder_xz, held, pose[0])
        if self._flow_knots is not None and self._flow_q_max is not None:
            # this holder's profile: raised where it would drive the holding shoulder into its
            # stop (addition 8)
            self._flow_knots = gait_mod.flow_stop_knots(self._flow_knots, self._flow_theta0,
                                                        self._grasp_theta, self._flow_q_max)
        self._swing_min_d = math.inf
        self._swing_fast = False
        self.energy_target_j = self._grasp_pe + self.mid.energy_margin_j
        self._cur["energy_target_j"] = self.energy_target_j

    def _pace_update(self, time_s: float) -> None:
        """The pace (``flow_pace_s_per_holder``): after a holder taken in one forward swing by a
        flowing swing, the time since the previous catch against the pace raises (slower) or
        lowers (faster) the extra energy of the next flowing swings' goal; more energy, a faster
        swing (measured on a flat 0.9 m row at 270 deg: 0 / 2 / 4 / 8 J extra, 0.82 / 0.76 /
        0.71 / 0.65 s per holder)."""
        mid = self.mid
        last, self._last_catch_s = self._last_catch_s, time_s
        if (mid.flow_pace_s_per_holder <= 0.0 or last is None or not self.swings
                or self._cur.get("forward_swings") != 1 or not self._flow):
            return
        err = (time_s - last) - mid.flow_pace_s_per_holder
        self.pace_energy_j = min(max(self.pace_energy_j + mid.flow_pace_gain_j_per_s * err, 0.0),
                                 mid.flow_pace_max_energy_j)

    def _fail(self, sim, target, dist, reach, reason) -> None:
        md = self._cur.get("min_d_gt_m") if self.swings else None
        md = None if md is None or not math.isfinite(md) else float(md)
        self.failure = UnreachableHolder(int(target), dist, reach, reason, float(sim.time_s), md)
        self._cur["failure"] = reason

    def on_event(self, event, sim) -> None:
        if event.type == "grasp":
            if self.swings:
                self._cur["grasp_s"] = float(event.time_s)
                self._cur["palm_speed_m_s"] = float(event.palm_speed_m_s)
                self._cur["kinetic_energy_lost_j"] = float(event.kinetic_energy_lost_j)
                self._cur["energy_at_grasp_j"] = float(self.energy_j)
            self._pace_update(float(event.time_s))
            # a hard arrival lowers the energy target of the next holders
            if event.palm_speed_m_s > self.mid.grasp_palm_speed_goal_m_s:
                self._raise_j = max(self._raise_j - self.mid.miss_energy_step_j,
                                    -self.mid.energy_margin_j + self.mid.energy_band_j)
            self._pending_new_target = True
            self._after_catch = True
            self._catch_theta = None
            self._whirl_dir = 0
        elif event.type == "miss":
            self._swing_fast = True

    # -- the torque source --------------------------------------------------------------------
    def __call__(self, t_s: float, sim):
        """One control step: read the body, book-keep the swing, decide the energy mode and the
        grasp alarm, set the posture targets, turn them into torques."""
        # sim.holding_hand, its common case first: the hand that grasped last holds
        hand = sim.primary_hand
        held = sim.holding[hand]
        if held is None:
            hand = sim.holding_hand
            if not hand:
                return 0.0, 0.0
            held = sim.holding[hand]
        # (an unknown target, -2 before the first call, is never the simulator's)
        if self._pending_new_target or (self._target is not None and sim.target != self._target):
            self._pending_new_target = False
            self._new_target(sim, sim.target, held)
        s = self._read_step(sim, hand, held)
        self._book_swing(sim, s)
        # the figures of mid for the rest of the step (a flight gait may have swapped the
        # parameters in the two calls above)
        if self._fig_mid is not self.mid:
            self._figures()
        self._update_flow(s)
        self._decide_mode(s)
        self._grasp_alarm(s)
        qh_t, ff_h, qf_t, ff_f, ratio_f, kd_f = self._posture_targets(s)
        out = self._torques(s, qh_t, ff_h, qf_t, ff_f, ratio_f, kd_f)
        u = (out[0], out[1])
        if self.record_torques:
            self._log_t.append(t_s)
            self._log_u.append(u)  # clipped to the limit by torque_log
        return u

    def _read_step(self, sim, hand: str, held: int) -> "_Step":
        """The body's state this step: joint angles and rates, theta_h, the swing phase about
        the holding palm, the pinned dynamics, the energy and the free palm's distance to the
        target (D_gt) with the aim S -> T."""
        # the state as Python floats (the same values as float(qpos[i]), read in one call)
        (sx, sz, phi, q_l, q_r), (svx, svz, phid, qd_l, qd_r) = sim.state_lists()
        # the sines and cosines of the trunk's and the arms' absolute angles, shared by the
        # palms, the phase and the potential (each computed from the same angle as before)
        a_l, a_r = phi + q_l, phi + q_r
        sin, cos = math.sin, math.cos
        trig = (sin(phi), cos(phi), sin(a_l), cos(a_l), sin(a_r), cos(a_r))
        s = _Step()
        s.hand = hand
        if hand == "L":
            q_h, q_f, qd_h, qd_f, i_h, i_f = q_l, q_r, qd_l, qd_r, 2, 4
        else:
            q_h, q_f, qd_h, qd_f, i_h, i_f = q_r, q_l, qd_r, qd_l, 4, 2
        s.q_h, s.q_f, s.qd_h, s.qd_f = q_h, q_f, qd_h, qd_f
        pk = self.peak_joint_speed_rad_s
        if qd_h > pk or qd_f > pk or -qd_h > pk or -qd_f > pk:  # (a new peak needs one of these)
            sp = abs(qd_h) if abs(qd_h) > abs(qd_f) else abs(qd_f)
            if sp > pk:
                self.peak_joint_speed_rad_s = sp
        s.theta = theta = math.pi - (math.pi - (phi + q_h + math.pi)) % TWO_PI  # _wrap(phi + q_h + pi)
        s.thetad = thetad = phid + qd_h
        # the held holder (x, z) as floats: holder_xz's row (holder_xz is holders.positions_m)
        s.pivot = pivot = self.holders.positions_m[held]
        # the phase is read about the holding palm (the grip's anchor, within the grasp
        # tolerance of the holder), as classify_trajectory does
        la = self.params.arm_length_m
        s.palm = px, pz = sx + la * trig[i_h], sz - la * trig[i_h + 1]
        s.state, s.substate, s.direction, s.L = self.classifier.update_links(
            hand, sx - px, sz - pz, svx, svz, phid, qd_l, qd_r, trig, phi, theta)
        s.dyn = dyn = _pinned_step(self._pin, theta, q_h, q_f, thetad, qd_h, qd_f, sz - pivot[1],
                                   trig[1], trig[3], trig[5])
        self.energy_j = dyn[12]
        s.hanging = self._target is None or self.failure is not None
        if s.hanging:
            s.d_gt = math.inf
            s.aim_q = s.aim_qd = None
            return s
        # the free palm's distance to the target (D_gt, kept as the holder's and the swing's
        # closest approach) and the aim S -> T (alpha = 0) as the free shoulder's angle and rate
        tx, tz = self.holders.positions_m[self._target]
        s.d_gt = d_gt = math.hypot(sx + la * trig[i_f] - tx, sz - la * trig[i_f + 1] - tz)
        cur = self._cur
        if d_gt < cur["min_d_gt_m"]:
            cur["min_d_gt_m"] = d_gt
        if d_gt < self._swing_min_d:
            self._swing_min_d = d_gt
        rx, rz = tx - sx, tz - sz
        s.aim_q = math.atan2(rx, -rz) - phi  # _vector_angle(rx, rz) - phi
        s.aim_qd = (rz * svx - rx * svz) / (rx * rx + rz * rz) - phid  # d/dt atan2(rx, -rz) (r_dot = -S_dot) - phi_dot
        return s

    def _book_swing(self, sim, s: "_Step") -> None:
        """Forward swings per holder, misses and the energy target (addition 4), booked when
        the swing state changes; the swing budget (addition 6)."""
        mid = self.mid
        state = s.state
        target = self._target
        if state != self._prev_state:
            self._book_transition(state, self._prev_state, target)
            self._prev_state = state
        if (target is not None and self.failure is None
                and self._cur["forward_swings"] > mid.swing_budget):
            la = self.params.arm_length_m
            self._fail(sim, target, self._cur["distance_m"], 2.0 * la + mid.reach_tolerance_m,
                       f"not grasped within the swing budget of {mid.swing_budget} forward swings")
            s.hanging = True

    def _book_transition(self, state: str, prev: Optional[str], target: Optional[int]) -> None:
        """:meth:`_book_swing` at a change of swing state from ``prev`` (None: the first step
        with this target) to ``state``."""
        mid = self.mid
        if state == SFD and prev not in (SFD, None) and target is not None:
            self._cur["forward_swings"] += 1
        if prev in (SFU,) and state == SBD and target is not None and self.failure is None:
            # a forward swing ended without a grasp
            if self._swing_fast:
                self._cur["misses_fast"] += 1
                self._raise_j = max(self._raise_j - mid.miss_energy_step_j,
                                    -mid.energy_margin_j + mid.energy_band_j)
            elif (self.energy_j >= self.energy_target_j - mid.energy_band_j
                  and self._swing_min_d > self.settings.grasp_tolerance_m):
                # the energy was at its target yet the palm fell short: raise the target
                self._cur["misses_short"] += 1
                self._raise_j = min(self._raise_j + mid.miss_energy_step_j, mid.max_energy_raise_j)
            self.energy_target_j = self._grasp_pe + mid.energy_margin_j + self._raise_j
            self._cur["energy_target_j"] = self.energy_target_j
            self._swing_min_d = math.inf
            self._swing_fast = False
        if prev is None and target is not None:
            self._cur["forward_swings"] += 1 if state in (SFD, SFU) else 0

    def _update_flow(self, s: "_Step") -> None:
        """The continuous gait (addition 7): a forward swing flows (the trunk profile of
        :mod:`physics.gait`, the free arm aimed at the next holder) when it starts from a catch
        with the body moving forward, or, from rest, once the pumping has brought the energy to
        that of the grasp pose and a forward swing begins.  A flowing swing that turns back short of the
        target (or runs over the top) hands over to the pumping gait for the rest of that
        holder."""
        mid = self.mid
        state = s.state
        prev, self._flow_prev_state = self._flow_prev_state, state
        if mid.gait != gait_mod.CONTINUOUS or s.hanging or self._flow_knots is None:
            self._flow = self._after_catch = False
            return
        if prev is None and not self._after_catch:
            # the first step with this holder and not after a catch (a run started or resumed
            # mid-swing): a forward swing with the grasp pose's energy whose posture is on the
            # profile (a resumed flowing swing) flows; any other start is the pumping's
            if (s.direction > 0 and self.energy_j >= self._grasp_pe - mid.flow_energy_slack_j
                    and self._on_profile(s)):
                self._start_flow(s, self._resume_lean)
            return
        if self._after_catch:
            # right after a catch the body hangs behind the new holder, so gravity turns even a
            # slightly backward motion forward within milliseconds: the swing flows on if it
            # turns forward before swinging back ``flow_turn_back_deg``
            if self._catch_theta is None:
                self._catch_theta = self._flow_theta_min = s.theta
            if s.theta < self._flow_theta_min:  # (min(theta_min, theta))
                self._flow_theta_min = s.theta
            if self._catch_theta - self._flow_theta_min > self._fig.flow_turn_back_rad:
                self._after_catch = False
            elif s.direction > 0:
                self._after_catch = False
                if self._flow_within_reach():
                    self._start_flow(s)
                else:
                    self.flow_fallbacks += 1
            return
        if self._flow:
            # the swing may turn back just before the palm arrives (the shoulder at the top of
            # its arc, the trunk still rotating forward): it has failed once the holding arm
            # has swung back by ``flow_turn_back_deg`` from the farthest it reached
            if s.theta > self._flow_theta_max:  # (max(theta_max, theta))
                self._flow_theta_max = s.theta
            fig = self._fig
            if ((s.direction < 0 and s.theta < self._flow_theta_max - fig.flow_turn_back_rad)
                    or abs(s.theta) > fig.over_top_theta_rad
                    or self.energy_j > mid.over_top_energy_j):
                self._flow = False
                self.mode = None  # the energy regulation decides afresh
            return
        # from rest: a forward swing flows once the body has about the energy of the grasp
        # pose (within ``flow_energy_slack_j``: the profile's catch, with the trunk trailing,
        # sits lower than the upright grasp pose); once per holder (a holder the profile
        # misses is left to the pumping)
        if (state == SFD and prev == SBU and self.energy_j >= self._grasp_pe - mid.flow_energy_slack_j
                and not self._flow_tried):
            self._flow_tried = True
            self._start_flow(s)

    def _flow_within_reach(self) -> bool:
        """Whether a flowing swing starting now can bring the energy its holder asks: the
        shortfall against :func:`physics.gait.flow_start_energy` (plus the pace's extra) at most
        ``flow_max_shortfall_j`` (0 = always try)."""
        lim = self.mid.flow_max_shortfall_j
        if lim <= 0.0 or self._flow_goal_j is None:
            return True
        return self._flow_goal_j + self.pace_energy_j - self.energy_j <= lim

    def _on_profile(self, s: "_Step") -> bool:
        """Both shoulders within ``flow_resume_tolerance_deg`` of the flowing swing's targets.
        The swing's lean is read back from the posture (the trunk tracks its target closely):
        the holding shoulder's offset from the profile over the lean's weight at this progress,
        within the lean's range; it is kept in ``_resume_lean`` for the resumed swing."""
        mid = self.mid
        tol = math.radians(mid.flow_resume_tolerance_deg)
        q_h, _ = gait_mod.flow_trunk_target(s.theta, s.thetad, self._flow_theta0,
                                            self._grasp_theta, self._flow_knots)
        q_h = self._in_range(q_h, s.q_h)
        w = self._flow_weight(s)
        lean = 0.0
        if mid.flow_energy_gain_rad_per_j > 0.0 and w > 0.05:
            lean = min(max((q_h - s.q_h) / w, -math.radians(mid.flow_lean_max_deg)), 0.0)
        self._resume_lean = lean
        q_h -= w * lean
        if self._flow_q_max is not None and q_h > self._flow_q_max:
            q_h = self._flow_q_max
        q_f = self._in_range(s.aim_q, s.q_f)
        return abs(q_h - s.q_h) <= tol and abs(q_f - s.q_f) <= tol

    def _start_flow(self, s: "_Step", lean: Optional[float] = None) -> None:
        self._flow = True
        self._flow_theta_max = s.theta
        self.flow_swings += 1
        self._whirl_dir = 0
        self._flow_lean_rad = self._flow_lean_amplitude(s) if lean is None else lean
        self.mode = FLOW
        self.lean_rad = 0.0

    def _decide_mode(self, s: "_Step") -> None:
        """Energy regulation (addition 4): pump / neutral / brake, decided when the phase
        changes (latched for the quarter swing, so the posture does not flip mid-swing), except
        that a swing past ``over_top_theta_deg`` or above ``over_top_energy_j`` brakes at once.
        A flowing swing (addition 7) has no energy mode of its own."""
        if self._flow:
            return
        mid = self.mid
        state = s.state
        if s.hanging:
            etarget = self._hang_energy(s.pivot, s.palm) if mid.hang_brake else self.energy_j
        else:
            etarget = self.energy_target_j
        err = etarget - self.energy_j
        if state != self._mode_state or self.mode is None:
            self._mode_state = state
            band = mid.energy_band_j if s.hanging else mid.brake_band_j
            if err > mid.energy_band_j:
                self.mode = PUMP
                self.lean_rad = self._pump_lean(state, err - mid.energy_band_j)
            elif err < -band:
                self.mode = BRAKE
                self.lean_rad = -min(max(mid.pump_gain_rad_per_j * (-err - band), _BRAKE_LEAN_MIN_RAD),
                                     self._fig.brake_lean_max_rad)
            else:
                self.mode = NEUTRAL
                self.lean_rad = 0.0
        elif (mid.stop_pump_at_target and self.mode == PUMP and state == SFU
              and not s.hanging and err <= 0.0):
            # the forward up-swing reached the target energy: stop pumping now, not at the
            # next phase change, so the palm does not arrive with the surplus
            self.mode = NEUTRAL
            self.lean_rad = 0.0
        if self._over_top(s):
            self.mode = BRAKE
            self.lean_rad = -self._fig.brake_lean_max_rad
        self._track_whirl(s)

    def _over_top(self, s: "_Step") -> bool:
        """The over-the-top brake's condition: the swing past ``over_top_theta_deg`` or the
        energy above ``over_top_energy_j``."""
        th, th_max = s.theta, self._fig.over_top_theta_rad
        return th > th_max or th < -th_max or self.energy_j > self.mid.over_top_energy_j

    def _track_whirl(self, s: "_Step") -> None:
        """A whirl starts when the swing passes ``whirl_theta_deg`` and ends when the swing
        turns back (or a new hand holds, :meth:`on_event`)."""
        if self._whirl_dir and s.direction != self._whirl_dir:
            self._whirl_dir = 0
        w = self._fig.whirl_theta_rad
        if w > 0.0 and abs(s.theta) > w:
            self._whirl_dir = s.direction

    def _pump_up_lean_deg(self) -> float:
        """The pump's lean against the swing in the up-swings (degrees; 0: toward the swing
        in every quarter swing); a subclass may set it per holder."""
        return self.mid.pump_up_lean_deg

    def _pump_lean(self, state: str, short_j: float) -> float:
        """The pump's lean for a quarter swing in ``state`` ``short_j`` joules short of the
        target (set at the swing state's change, latched for the quarter swing)."""
        gain = self.mid.pump_gain_rad_per_j * short_j
        up_deg = self._pump_up_lean_deg()
        if up_deg > 0.0:
            return -min(gain, math.radians(up_deg)) if state in (SFU, SBU) else 0.0
        return min(gain, self._fig.pump_lean_max_rad)

    def _grasp_alarm(self, s: "_Step") -> None:
        """GRP's alarms (4.2.2): D_gt and theta_h at their thresholds while swinging forward."""
        if s.hanging:
            self._in_grp = False
        elif s.direction > 0 and s.d_gt <= self.mid.grp_d_gt_m and s.theta >= self._fig.grp_theta_h_rad:
            self._in_grp = True
        elif s.direction < 0:
            self._in_grp = False

    def _upright(self, s: "_Step"):
        """Holding shoulder angle (and rate) that puts the trunk vertical; beyond
        +-upright_max_theta_deg of swing the trunk only follows to that angle (keeping it
        vertical through a high, fast swing pumps tens of joules into a whirl over the top)."""
        th_max = self._fig.upright_max_theta_rad
        if -th_max <= s.theta <= th_max:
            return s.theta + math.pi, s.thetad
        return math.copysign(th_max, s.theta) + math.pi, 0.0

    def _posture_targets(self, s: "_Step"):
        """The pumping gait's targets (Table 1 + additions 1 and 2): ``(q_hold, rate_hold,
        q_free, rate_free, kp_free / kd_free, kd_free)``; sets ``state`` and ``substate``."""
        if self._flow:
            return self._flow_targets(s)
        mid, fig = self.mid, self._fig
        state = s.state
        mode, lean, d = self.mode, self.lean_rad, s.direction
        ext, down, up = fig.extended_rad, fig.free_arm_down_rad, fig.free_arm_up_rad
        aim = s.aim_q
        ratio_f, kd_f = fig.free_arm_ratio, mid.free_arm_kd_1_s
        if self._in_grp and mode != BRAKE:
            self.state = GRP
            qh_t, ff_h = self._upright(s)    # gamma -> 0
            qf_t, ff_f = aim, s.aim_qd  # alpha -> 0
            ratio_f, kd_f = fig.grp_ratio, mid.grp_kd_1_s
        else:
            self.state = HANG if s.hanging else state
            forward = state in (SFD, SFU)
            if mode == PUMP:
                # Table 1 posture, leaning toward the swing; arm reaches ahead going forward
                if state in (SFD, SBD):
                    qh_t, ff_h = ext, 0.0
                else:
                    qh_t, ff_h = self._upright(s)
                qh_t -= lean * d
                if forward and aim is not None:
                    qf_t, ff_f = aim, s.aim_qd
                elif forward:
                    qf_t, ff_f = up, 0.0
                elif state == SBU:
                    qf_t, ff_f = s.q_h, s.qd_h  # beside the holding arm
                else:
                    qf_t, ff_f = down, 0.0
            elif mode == NEUTRAL:
                # fixed posture: body extended, free arm held toward the target
                qh_t, ff_h = ext, 0.0
                if aim is not None:
                    qf_t, ff_f = aim, s.aim_qd
                else:
                    qf_t, ff_f = down, 0.0
            else:
                # brake: body extended, leaning against the swing; the arm's schedule reversed
                qh_t, ff_h = ext - lean * d, 0.0
                if self._whirl_dir:
                    # a whirl over the top: Table 1's pump reversed, by the swing's geometry
                    # (upright on the way down, extended on the way up)
                    qh_t, ff_h = self._upright(s) if s.theta * s.thetad < 0.0 else (ext, 0.0)
                if forward or (s.hanging and abs(s.L) < mid.hang_arm_brake_min_kgm2_s):
                    qf_t, ff_f = down, 0.0
                else:
                    qf_t, ff_f = up, 0.0
        self.substate = s.substate if self.state == state else self.state
        return qh_t, ff_h, qf_t, ff_f, ratio_f, kd_f

    def _flow_targets(self, s: "_Step"):
        """The continuous gait's targets (addition 7): the holding shoulder on the trunk
        profile of the next holder's geometry, the free arm aimed at that holder (alpha -> 0)
        with GRP's gains.  The state is GRP once its alarms fire, the swing phase before."""
        qh_t, ff_h = gait_mod.flow_trunk_target(s.theta, s.thetad, self._flow_theta0,
                                                self._grasp_theta, self._flow_knots)
        qh_t -= self._flow_lean(s)
        if self._flow_q_max is not None:
            qh_t, ff_h = self._off_the_stop(s, qh_t, ff_h)
        qf_t, ff_f = s.aim_q, s.aim_qd
        self.state = GRP if self._in_grp else s.state
        self.substate = s.substate if self.state == s.state else self.state
        return qh_t, ff_h, qf_t, ff_f, self._fig.grp_ratio, self.mid.grp_kd_1_s

    def _flow_lean(self, s: "_Step") -> float:
        """The per-holder adaptation of a flowing swing: the trunk leans off its profile by the
        swing's lean (set at its start, :meth:`_start_flow`), faded out linearly from
        ``flow_lean_fade_progress`` of the swing to the catch pose, so the catch keeps the
        profile's posture."""
        if self._flow_lean_rad == 0.0:
            return 0.0
        return self._flow_weight(s) * self._flow_lean_rad

    def _off_the_stop(self, s: "_Step", qh_t: float, ff_h: float):
        """The holding shoulder's target and rate of a flowing swing kept off its stop
        (addition 8): the target at most ``joint_margin_deg`` inside the range's upper
        end with no rate toward it there (the lean, or the profile past the catch pose), and
        the rate the PD commands toward the stop at most ``sqrt(2 A d)``, A =
        ``gait.FLOW_STOP_BRAKE_RAD_S2``, d the distance to the stop less what the shoulder's
        rate covers in the velocity loop's lag (``1 / trunk_kd_1_s + torque_filter_s``): the
        shoulder is braked by its own torque before the stop, not by the stop."""
        q_max = self._flow_q_max
        if qh_t > q_max:
            qh_t = q_max
            if ff_h > 0.0:
                ff_h = 0.0
        mid = self.mid
        lag = 1.0 / mid.trunk_kd_1_s + mid.torque_filter_s
        d = self._q_stop - s.q_h - max(s.qd_h, 0.0) * lag
        v_max = math.sqrt(2.0 * gait_mod.FLOW_STOP_BRAKE_RAD_S2 * max(d, 0.0))
        v = ff_h + self._fig.trunk_ratio * (qh_t - s.q_h)
        if v > v_max:
            ff_h -= v - v_max
        return qh_t, ff_h

    def _flow_weight(self, s: "_Step") -> float:
        """The lean's weight at the swing's progress u: 1 up to ``flow_lean_fade_progress``,
        then linearly down to 0 at the catch pose (u = 1)."""
        span = self._grasp_theta - self._flow_theta0
        u = (s.theta - self._flow_theta0) / span if abs(span) > 1e-6 else 1.0
        u0 = min(self.mid.flow_lean_fade_progress, 1.0)
        return 1.0 if u <= u0 else max(0.0, (1.0 - u) / max(1.0 - u0, 1e-6))

    def _flow_lean_amplitude(self, s: "_Step") -> float:
        """The lean of a flowing swing starting now (radians, positive = hip ahead): by
        ``flow_energy_gain_rad_per_j`` per joule the body's energy differs from the energy with
        which the flat rows' flowing swings of this spacing start, for this holder's grasp pose
        (:func:`physics.gait.flow_start_energy`): back (hip trailing further, which pumps: the
        centre of mass stays behind the hand longer, gravity turns the body forward longer)
        when short, forward (a brake) when above; clipped to ``flow_lean_max_deg``."""
        mid = self.mid
        if mid.flow_energy_gain_rad_per_j <= 0.0 or self._flow_goal_j is None:
            return 0.0
        lim = math.radians(mid.flow_lean_max_deg)
        lean = -mid.flow_energy_gain_rad_per_j * (self._flow_goal_j + self.pace_energy_j - self.energy_j)
        return min(max(lean, -lim), 0.0)

    def _torques(self, s: "_Step", qh_t, ff_h, qf_t, ff_f, ratio_f, kd_f):
        """Targets -> torques (L, R): the speed-capped PD in acceleration form (the free arm's
        ``kp / kd`` is ``ratio_f``), collocated partial feedback linearisation (theta_h
        passive), saturation handled per shoulder, the output low-pass (additions 3 and 5)."""
        mid = self.mid
        q_h, q_f = s.q_h, s.q_f
        qh_t = self._in_range(qh_t, q_h)
        qf_t = self._in_range(qf_t, q_f)
        vcap = mid.max_joint_speed_rad_s
        # self._pd(q_t, q, qd, ff, kp, kd, vcap) for both shoulders, written out (the rate
        # clipped to +-vcap by comparisons: the values min(max(v, -vcap), vcap) gives)
        v_h = ff_h + self._fig.trunk_ratio * (qh_t - q_h)
        if v_h > vcap:
            v_h = vcap
        elif v_h < -vcap:
            v_h = -vcap
        acc_h = mid.trunk_kd_1_s * (v_h - s.qd_h)
        v_f = ff_f + ratio_f * (qf_t - q_f)
        if v_f > vcap:
            v_f = vcap
        elif v_f < -vcap:
            v_f = -vcap
        acc_f = kd_f * (v_f - s.qd_f)
        mpp, m01, m02, m10, m11, m12, m20, m21, m22, hb0, hb1, hb2, _e = s.dyn
        tau_h = ((m11 - m10 * m01 / mpp) * acc_h + (m12 - m10 * m02 / mpp) * acc_f
                 + hb1 - m10 * hb0 / mpp)
        tau_f = ((m21 - m20 * m01 / mpp) * acc_h + (m22 - m20 * m02 / mpp) * acc_f
                 + hb2 - m20 * hb0 / mpp)
        lim = self.params.torque_limit_nm
        if tau_h > lim or tau_h < -lim or tau_f > lim or tau_f < -lim:  # (abs(tau) > lim)
            # one shoulder saturates: keep its clipped torque and give the other the torque that
            # still produces its own commanded acceleration under the actual coupling
            # (the free arm first: it aims and carries the speed cap)
            dyn = s.dyn
            M, hb = (dyn[0:3], dyn[3:6], dyn[6:9]), dyn[9:12]
            if abs(tau_h) > lim:
                tau_h = math.copysign(lim, tau_h)
                tau_f = self._other_torque(M, hb, 1, tau_h, 2, acc_f)
            else:
                tau_f = math.copysign(lim, tau_f)
                tau_h = self._other_torque(M, hb, 2, tau_f, 1, acc_h)
            tau_h = min(max(tau_h, -lim), lim)
            tau_f = min(max(tau_f, -lim), lim)
        if s.hand == "L":
            u_l, u_r = tau_h, tau_f
        else:
            u_l, u_r = tau_f, tau_h
        if mid.torque_filter_s > 0.0:
            # first-order low-pass on the output (smoother torque curves, fewer Bezier keys)
            prev = self._tau_prev
            if prev is not None:
                a = self._fig.filter_weight
                p_l, p_r = prev
                u_l, u_r = p_l + a * (u_l - p_l), p_r + a * (u_r - p_r)
            self._tau_prev = out = [u_l, u_r]
            return out
        return [u_l, u_r]

    def torque_log(self):
        """``(times_s (n,), torques_nm (n, 2))``: every physics step's torques (L, R) as applied,
        when constructed with ``record_torques=True``; fit these (physics.curve_fit) for the
        torque F-curves, so that an open-loop replay reads the controller's exact values."""
        lim = self.params.torque_limit_nm
        # clipped here, all at once (np.clip gives the values min(max(tau, -lim), lim) gives)
        u = np.clip(np.asarray(self._log_u, dtype=float).reshape(-1, 2), -lim, lim)
        return np.asarray(self._log_t, dtype=float), u

    @staticmethod
    def _other_torque(M, hb, i_fixed: int, tau_fixed: float, i_free: int, acc_free: float) -> float:
        """Torque at joint ``i_free`` giving acceleration ``acc_free`` there when joint
        ``i_fixed`` gets ``tau_fixed`` (rows 0 and ``i_fixed`` solved for the other two
        accelerations)."""
        a00, a01 = M[0][0], M[0][i_fixed]
        a10, a11 = M[i_fixed][0], M[i_fixed][i_fixed]
        b0 = -hb[0] - M[0][i_free] * acc_free
        b1 = tau_fixed - hb[i_fixed] - M[i_fixed][i_free] * acc_free
        det = a00 * a11 - a01 * a10
        acc_p = (b0 * a11 - a01 * b1) / det
        acc_fx = (a00 * b1 - a10 * b0) / det
        return M[i_free][0] * acc_p + M[i_free][i_fixed] * acc_fx + M[i_free][i_free] * acc_free + hb[i_free]

    # -- helpers ------------------------------------------------------------------------------
    def _potential(self, qpos, pivot) -> float:
        mt, ct, ma, ca = _pinned_consts(self.params)[10:]
        sz = float(qpos[1]) - float(pivot[1])
        phi = float(qpos[2])
        zc = ((mt * (sz - ct * math.cos(phi)))
              + ma * (sz - ca * math.cos(phi + float(qpos[3])))
              + ma * (sz - ca * math.cos(phi + float(qpos[4]))))
        return GRAVITY_M_S2 * zc

    def _hang_energy(self, pivot, palm) -> float:
        """Energy of hanging still from the holding palm (the grip's anchor, which may sit up to
        the grasp tolerance off the holder), relative to the held holder: the HANG brake's
        target."""
        t, a = self.params.trunk, self.params.arm
        la = self.params.arm_length_m
        return GRAVITY_M_S2 * (self.params.total_mass_kg * (float(palm[1]) - float(pivot[1]))
                               - (a.mass_kg * (la - a.com_m) + t.mass_kg * (la + t.com_m)
                                  + a.mass_kg * (la + a.com_m)))

    def _in_range(self, target: float, current: float) -> float:
        """The representative of ``target`` (mod 2 pi) nearest ``current``, clipped to the range."""
        target = current + (PI - (PI - (target - current)) % TWO_PI)  # _wrap(target - current)
        hi = self._q_hi
        if target > hi:
            lo = self._q_lo
            if target - TWO_PI >= lo:
                target -= TWO_PI
            return hi if target > hi else target  # (min(max(target, lo), hi): lo <= target here)
        lo = self._q_lo
        if target < lo:
            if target + TWO_PI <= hi:
                target += TWO_PI
            return lo if target < lo else target  # (target <= hi here)
        return target

    @staticmethod
    def _pd(q_t, q, qd, ff, kp, kd, vcap) -> float:
        """PD in acceleration form with a speed cap: the commanded rate
        ``ff + (kp/kd) (q_t - q)`` is clipped to +-vcap, then tracked with gain kd."""
        v_cmd = ff + kp / kd * (q_t - q)
        v_cmd = min(max(v_cmd, -vcap), vcap)
        return kd * (v_cmd - qd)
