"""Ricochetal brachiation (issue 12, item 2): flight from holder to holder over wide gaps.

Gibbons at speed let go and fly to the next handhold.  :class:`RicochetController` is the
mid-level controller (:class:`physics.midlevel.MidLevelController`, whose swing-state machine
it reuses while a hand holds) with a flight phase for the holders it flies to:

1. **Pump** on the held holder toward a release energy (kinetic + potential relative to the
   held holder): the mid level's pumping (its energy regulation with the flight's target, the
   free arm aimed at the next holder in the forward swing).  The target starts at
   :meth:`FlightParams.release_energy_j` (a linear function of the gap and the height step) and
   is raised by ``energy_step_j`` after every forward swing that reached the release window
   without letting go (never above ``max_release_energy_j``; with ``target_below_brake`` nor
   above the over-the-top brake less ``energy_slack_j``, which the pump cannot get past).
   With ``adapt_to_ceiling`` (the default) the target follows what the swings and the
   predictions show: a forward swing that the over-the-top brake cut (the swing past
   ``over_top_theta_deg`` or the energy above ``over_top_energy_j``) caps the target at the
   highest energy the release window read in it (the pump's ceiling on this holder, measured
   afresh by every such swing), and a tried swing in which a prediction caught too fast (palm
   or impact joint speed) or passed the palm within the grasp tolerance too fast to grip lowers
   the target by ``energy_step_j`` instead of raising it.  Measured (bench/diag_flight.py, the
   4 bench rows, seed 12): with the fixed target rows 0, 1 and 2 stopped on a rising holder
   (+0.39, +0.27, +0.28 m) whose linear target (27-35 J) sat above the ceiling (about 22 J in
   the window, the swing braked at 120 degrees): 31, 5 (the run's clock) and 30 forward swings
   there without a single prediction.  On flight holders the mid level's brake band, over-the-top brake and
   swing budget are ``brake_band_j``, ``over_top_energy_j`` / ``over_top_theta_deg`` and
   ``swing_budget``.  A forward swing within ``energy_slack_j`` of the target is held in the
   neutral posture (body extended, free arm aimed at the target).
   Like the mid level, the controller picks up a run resumed from a recorded holding state
   (``Simulator.resume``: the target and the swing are read afresh); a run cannot be resumed
   in mid-air.
2. **Release by prediction.**  On each forward up-swing, past ``release_min_theta_deg`` and
   within ``energy_slack_j`` of the target, every ``plan_every_steps`` physics steps the
   controller simulates *releasing now* on a shadow copy of the simulator (the same model, the
   state restored from ``sim.save_state()``) under the flight policy of step 3, once for each
   posture of the released arm in ``other_arm_deg``.  The first prediction that catches the
   target with the palm at most ``catch_palm_speed_m_s`` (and the impact leaving both shoulders
   within ``catch_joint_speed_rad_s``, by default the mid level's joint-speed cap) lets go now
   with that posture; the prediction records the state after the catch (energy relative to the
   new holder, angular momentum about it, the faster shoulder's rate).  The
   flight policy is deterministic and the shadow steps the identical physics, so the real
   flight is the predicted one.  No release is ever made without a predicted catch, so the
   gait hangs on (and pumps on) rather than jumping blind; a forward swing budget ends in
   :class:`physics.midlevel.UnreachableHolder` as for the contact gaits.
3. **Aim in flight** (closed-loop posture control while airborne): the catching (free) arm is
   driven onto the line from its shoulder to the target with the line's rate fed forward (the
   paper's GRP alpha -> 0, in the air), the released arm to a fixed shoulder angle.  Torques
   come from the free-floating chain's own dynamics (MuJoCo's inertia and bias of the current
   state; collocated partial feedback linearisation with the trunk's position and angle
   passive), clipped to the torque limit with the commanded joint speed capped at the mid
   level's ``max_joint_speed_rad_s``; targets stay inside the shoulder range.  The arms' motion
   turns the body through its conserved angular momentum; the COM's parabola is fixed at the
   release.  The palm reaches the target as the shoulder crosses the arm-length circle
   around it, at the shoulder's radial speed.
4. **Catch or fall.**  The simulator's grasp rule closes the grip; after a catch the arms swap
   roles and the swing goes on under the new holder (the next flight's pump starts from the
   energy it brought).  The body usually arrives rotated forward, the catching shoulder well
   below the hanging posture's 180 degrees (the angular momentum of the swing turns it in the
   air); until the holding shoulder is back within ``unfold_done_deg`` of the extended posture
   (or the swing turns back) its speed cap is ``unfold_speed_rad_s`` and it may only brake (no positive work: an active
   unfold pumped some 30 J into the swing on a measured row and whirled the body over the
   bar), or, with ``unfold_max_work_j``, do at most that much positive work per unfold (off by
   default: it chains flights from a swing on flat rows, not on the bench's rows; see there).
   An unfold that ends with the swing turning back while the trunk is still folded hands over
   (``settle_after_unfold``) to the neutral posture with the free arm held still until the
   trunk is extended or the next forward swing starts: the energy regulation there pumped the
   trunk round toward the extended posture and then braked it, taking 25-38 J out of the swing
   in one back swing (bench row 0, seed 12; 10-14 forward swings of pumping to get it back).
   The energy just after each catch is kept (``catch_energy_j``, ``flight_log``'s
   ``after_catch``).  A flight that does not catch ends in the simulator's fall event (the run ends
   there): it never hangs in the air.  ``release_theta_deg`` replaces the predicted release by
   a chosen one (let go at that holding-arm angle, caught or not).

Which holders are flown to: ``gait="ricochetal"`` every one; ``gait="auto"`` those farther
from the held one (or from the holding palm, which may have closed up to the grasp tolerance
off it) than two arm lengths plus the mid level's ``reach_tolerance_m`` (beyond contact
reach); nearer ones are taken in continuous contact by the mid level's pumping gait.
A holder beyond :func:`ballistic_reach_m` is refused (UnreachableHolder naming the reach).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, fields, replace
from typing import Dict, Optional, Tuple

import mujoco
import numpy as np

from . import body
from . import gait as gait_mod
from .midlevel import FLIGHT_GAITS, MidLevelController, MidLevelParams, _wrap
from .params import GRAVITY_M_S2, HolderLayout, PrimateParams, SimSettings
from .simulator import Simulator
from .swing_states import SBD, SFD, SFU

RICOCHETAL, AUTO = FLIGHT_GAITS
#: Every mid-level gait: the contact gaits of physics/gait.py and the two with flight.
GAITS = tuple(gait_mod.GAITS) + FLIGHT_GAITS
FLIGHT = "FLIGHT"
#: a prediction ends once the catching shoulder is this much beyond an arm length from the
#: target and moving away (see FlightPolicy.passed)
PASSED_MARGIN_M = 0.25


@dataclass(frozen=True)
class FlightParams:
    """Settings of the flight phase (units in the names).

    With the defaults, bench/bench_flight.py's 4 rows (seed 12, 12 holders 1.2-2.0 m apart,
    +-15 deg, from rest, 120 s each) take 43 of 44 holders and cross 3 rows (without the mid
    level's whirl brake 36 and 2; with the mid level's pump as well, ``pump_up_lean_deg=None``,
    32 and none; the fixed release target of before too, ``adapt_to_ceiling=False,
    settle_after_unfold=False``: 22); the catches within the palm-speed, impact joint-speed and
    shoulder limits, the peak joint speed 13.0 rad/s.  bench/diag_flight.py gives the per-swing
    reasons."""

    #: release energy target (E_K + E_P relative to the held holder):
    #: energy_base_j + energy_per_m_j * (gap - 1.6 m) + m g (target height - held height)
    energy_base_j: float = 8.0
    energy_per_m_j: float = 15.0
    energy_step_j: float = 2.0        # raised after each forward swing without a release
    energy_slack_j: float = 2.0       # predictions start this far below the target
    max_release_energy_j: float = 35.0  # the target is never above this (also the reach)
    over_top_energy_j: float = 25.0   # the mid level's over-the-top brake, on flight holders
    over_top_theta_deg: float = 120.0
    #: cap the release target at the over-the-top brake less the energy slack (a target above
    #: the brake is never reached).  Off by default: on the 4-row bench it took 32 of 44 holders
    #: (16 without) but a joint reached 21 rad/s, over the model's 15 rad/s cap; that was before
    #: the catch's joint-speed check: with it, 32/44 and 1/4 rows, peak 13.2 rad/s (the fixed
    #: target 22/44).  adapt_to_ceiling measures the cap instead of guessing it
    target_below_brake: bool = False
    #: the target adapts to what the swing and the predictions show: a forward swing that the
    #: over-the-top brake cut caps the target at the energy the release window read in it (the
    #: pump's ceiling on this holder, measured afresh by each such swing), and a tried swing
    #: in which a prediction caught too fast (palm or impact joint speed) or passed the palm
    #: within the grasp tolerance too fast to grip lowers the target by ``energy_step_j``
    #: instead of raising it.  bench_flight --rows 4 (seed 12): 31/44 holders, 1/4 rows with it
    #: alone (22/44, 0/4 without); with settle_after_unfold as well, see there
    adapt_to_ceiling: bool = True
    brake_band_j: float = 12.0        # the mid level's brake band, on flight holders
    #: the pump's lean on flight holders (degrees; None: the mid level's, its
    #: ``pump_up_lean_deg``): in the
    #: up-swings (SFU, SBU) the trunk leans *against* the swing direction by the mid level's
    #: ``pump_gain_rad_per_j x (target - E - energy_band_j)`` clipped to this, in the
    #: down-swings not at all (the mid level leans toward the swing by up to
    #: ``pump_lean_max_deg`` in all four).  Measured (bench/probe_pump.py, from rest, the
    #: forward swings to the release window's energy gate): a 1.9 m flat gap 23 with the mid
    #: level's lean, 15 with no lean, 11 / 9 / 8 / 7 with 30 / 45 / 60 / 90 degrees against the
    #: swing in the up-swings only; the mid level's lean toward the swing at 45 or 60 degrees
    #: never reached it in 60 s
    pump_up_lean_deg: Optional[float] = 60.0
    swing_budget: int = 60            # ... and its swing budget (from rest the pumping alone
    # takes about 25 forward swings to the release energy of a 1.9 m gap)
    release_min_theta_deg: float = 10.0  # predictions only with the holding arm past this
    release_max_theta_deg: float = 120.0
    plan_every_steps: int = 10        # predictions every this many steps ...
    close_m: float = 0.1              # ... and every close_every_steps once one came this close
    close_every_steps: int = 2
    swing_prediction_budget: int = 90  # at most this many predictions per forward swing
    other_arm_deg: Tuple[float, ...] = (180.0, 90.0, 0.0)  # released arm's shoulder angle in flight
    catch_palm_speed_m_s: float = 1.9  # a predicted catch faster than this is not taken
    catch_shoulder_min_deg: float = -60.0  # nor one with the catching shoulder below this
    #: nor one whose impact leaves a shoulder turning faster than this (None: the mid level's
    #: max_joint_speed_rad_s, 12 rad/s).  The plastic impact sets the joint rates at once; a
    #: catch with the catching shoulder driven toward its stop at 15 rad/s whipped the free arm
    #: to 19 rad/s (bench_flight --chain, 1.6 m at 320 deg/s, with unfold_max_work_j unbounded;
    #: peak 13.1 rad/s with this check).  On the 4 bench rows (seed 12): 22/44 holders with it,
    #: 16/44 without; palm speed per catch median 1.31 m/s (1.62 without), energy lost median
    #: 1.79 J (3.49); the chaining probe the same (23/50)
    catch_joint_speed_rad_s: Optional[float] = None
    unfold_speed_rad_s: float = 5.0   # after a catch: the joint-speed cap until the trunk hangs
    unfold_done_deg: float = 20.0     # ... within this of the extended posture
    #: the positive work (J) the holding shoulder may do in the unfold after a catch (0: it only
    #: brakes).  bench_flight --chain (10 flat rows of 6 holders 1.3-1.9 m from a swing, 20 s):
    #: holders reached 23/50 at 0, 30/50 at 4 J, 40/50 at 10 J, 42/50 unbounded (releases within
    #: 2 forward swings of a catch: 4 of 14 at 0, 19 of 30 at 10 J); the 4 bench rows from rest
    #: (with the catch's joint-speed check): 22/44 at 0, 17/44 at 10 J.  Off by default.
    unfold_max_work_j: float = 0.0
    #: an unfold that ends with the swing turning back while the trunk is still folded (more
    #: than ``unfold_done_deg`` off the extended posture) hands over to a neutral posture (no
    #: pump, no energy brake; the over-the-top brake still acts) until the trunk is extended or
    #: the next forward swing starts.  bench_flight --rows 4 (seed 12) with adapt_to_ceiling:
    #: 32/44 holders (31 without the settle), peak joint speed 13.0 rad/s
    settle_after_unfold: bool = True
    #: ... with the free arm held where it is: aimed at the target (the neutral posture's arm)
    #: it took 33/44 holders and 2/4 rows on the bench but whipped the holding shoulder to
    #: 17.4 rad/s on two of bench_gait's 20 N m rows with flight (13.3 / 13.0 held still)
    settle_free_arm_still: bool = True
    max_flight_s: float = 1.0         # the prediction's horizon
    #: skip the shadow flight when the COM's parabola (fixed at the release) never comes within
    #: the catch's reach of the target (see RicochetController._out_of_reach): the same
    #: outcome, a miss, without simulating it
    parabola_screen: bool = True
    #: a chosen release instead of the predicted one: let go at the first forward swing whose
    #: holding arm passes this angle (deg), with the first posture of ``other_arm_deg``, caught
    #: or not (a flight that does not catch ends in the fall)
    release_theta_deg: Optional[float] = None
    aim_kp_1_s2: float = 400.0
    aim_kd_1_s: float = 40.0
    other_kp_1_s2: float = 150.0
    other_kd_1_s: float = 25.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in ("release_theta_deg", "catch_joint_speed_rad_s", "pump_up_lean_deg"):
                continue
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                if not (isinstance(x, (int, float)) and math.isfinite(x)):
                    raise ValueError(f"{f.name} must be finite numbers, got {v!r}")
        if not self.other_arm_deg:
            raise ValueError("other_arm_deg needs at least one posture")
        if not isinstance(self.plan_every_steps, int) or self.plan_every_steps < 1:
            raise ValueError(f"plan_every_steps must be a positive integer, got {self.plan_every_steps!r}")
        if self.pump_up_lean_deg is not None and not 0.0 < self.pump_up_lean_deg <= 90.0:
            raise ValueError(f"pump_up_lean_deg must be None (the mid level's lean) or within "
                             f"(0, 90] degrees, got {self.pump_up_lean_deg!r}")
        for name in ("max_flight_s", "catch_palm_speed_m_s", "aim_kd_1_s", "other_kd_1_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")

    def release_energy_j(self, params: PrimateParams, held_xz, target_xz) -> float:
        gap = float(np.hypot(*(np.asarray(target_xz, float) - np.asarray(held_xz, float))))
        dz = float(target_xz[1]) - float(held_xz[1])
        e = (self.energy_base_j + self.energy_per_m_j * (gap - 1.6)
             + params.total_mass_kg * GRAVITY_M_S2 * dz)
        return min(e, self.max_release_energy_j)

    def as_dict(self) -> Dict[str, object]:
        return asdict(self)


def ballistic_reach_m(params: PrimateParams, flight: Optional[FlightParams] = None,
                      rise_m: float = 0.0) -> float:
    """How far (straight-line distance) the flight gait can reach: two arm lengths (one to let
    go, one to catch) plus the range of the COM thrown from the held holder's height at the
    speed of the release energy cap (all of it kinetic, E = 1/2 m v^2, at the best angle:
    v^2/g on the level), for a target ``rise_m`` higher reduced to the range at that height
    (the 45 degree throw's reach along the line, ``v^2/g - rise`` as a first-order bound)."""
    flight = flight or FlightParams()
    v2 = 2.0 * flight.max_release_energy_j / params.total_mass_kg
    return 2.0 * params.arm_length_m + max(v2 / GRAVITY_M_S2 - max(rise_m, 0.0), 0.0)


def flies_to(gait: str, params: PrimateParams, mid: MidLevelParams, held_xz, target_xz) -> bool:
    """Whether ``gait`` flies from the holder at ``held_xz`` to the one at ``target_xz``."""
    if gait == RICOCHETAL:
        return True
    if gait != AUTO:
        return False
    gap = float(np.hypot(*(np.asarray(target_xz, float) - np.asarray(held_xz, float))))
    return gap > 2.0 * params.arm_length_m + mid.reach_tolerance_m


def _solve(A, b):
    """Solve the small dense system ``A x = b`` (lists) by Gaussian elimination with partial
    pivoting.  Plain Python: for 3x3 and 4x4 systems it is much faster than
    numpy.linalg.solve's call overhead (and needs no BLAS threads).  (It runs at every step of
    every predicted flight, so its loops are written out: the pivot is the first row with the
    largest magnitude, as ``max`` with a key picks it; the eliminated column itself is not
    updated, as nothing reads it.)"""
    n = len(A)
    a = [[float(v) for v in row] + [float(b[i])] for i, row in enumerate(A)]
    for c in range(n):
        p, best = c, abs(a[c][c])
        for r in range(c + 1, n):
            v = abs(a[r][c])
            if v > best:
                p, best = r, v
        if p != c:
            a[c], a[p] = a[p], a[c]
        row_c = a[c]
        piv = row_c[c]
        for r in range(c + 1, n):
            row_r = a[r]
            f = row_r[c] / piv
            if f:
                for k in range(c + 1, n + 1):
                    row_r[k] -= f * row_c[k]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        row = a[r]
        x[r] = (row[n] - sum([row[k] * x[k] for k in range(r + 1, n)])) / row[r]
    return x


class FlightPolicy:
    """The airborne torque source: the catching arm aimed at the target, the other arm held at
    ``other_q_rad`` (see the module docstring, step 3).  Deterministic: the prediction and the
    real flight run the same one."""

    def __init__(self, params: PrimateParams, model, flight: FlightParams, catch_hand: str,
                 target_xz, other_q_rad: float, vcap_rad_s: float, q_lo: float, q_hi: float):
        self.params, self.flight = params, flight
        self.catch_hand = catch_hand
        self.ic, self.io = (3, 4) if catch_hand == "L" else (4, 3)
        self.target = np.asarray(target_xz, dtype=float)
        self.other_q = other_q_rad
        self.vcap, self.q_lo, self.q_hi = vcap_rad_s, q_lo, q_hi
        self.model = model
        self.scratch = mujoco.MjData(model)
        self.M = np.zeros((model.nv, model.nv))
        self.caught = False
        self.caught_q = None
        self.dmin = math.inf
        self.state = FLIGHT

    def on_event(self, event, sim) -> None:
        if event.type == "grasp":
            self.caught = True
            self.caught_q = math.degrees(float(sim.data.qpos[self.ic]))

    def passed(self, sim) -> bool:
        """The prediction's early end: airborne, the catching shoulder farther from the target
        than an arm length plus ``PASSED_MARGIN_M`` and moving away from it (the shoulder sits
        within 0.2 m of the COM on this body, so its distance no longer comes back)."""
        if sim.holding_hand:
            return False
        qp, qv = sim.data.qpos, sim.data.qvel
        rx, rz = float(qp[0]) - self.target[0], float(qp[1]) - self.target[1]
        far = self.params.arm_length_m + PASSED_MARGIN_M
        return rx * rx + rz * rz > far * far and rx * float(qv[0]) + rz * float(qv[1]) > 0.0

    def in_range(self, target: float, current: float) -> float:
        target = current + _wrap(target - current)
        lo, hi = self.q_lo, self.q_hi
        if target > hi and target - 2.0 * math.pi >= lo:
            target -= 2.0 * math.pi
        elif target < lo and target + 2.0 * math.pi <= hi:
            target += 2.0 * math.pi
        return min(max(target, lo), hi)

    def pd(self, q_t, q, qd, ff, kp, kd) -> float:
        v = ff + kp / kd * (q_t - q)
        v = min(max(v, -self.vcap), self.vcap)
        return kd * (v - qd)

    def __call__(self, t_s, sim):
        if self.caught or sim.holding_hand:
            return 0.0, 0.0
        qp, qv = sim.data.qpos, sim.data.qvel
        phi, phid = float(qp[2]), float(qv[2])
        rx, rz = self.target[0] - float(qp[0]), self.target[1] - float(qp[1])
        svx, svz = float(qv[0]), float(qv[1])
        aim = math.atan2(rx, -rz)
        aim_rate = (rz * svx - rx * svz) / (rx * rx + rz * rz)
        ic, io = self.ic, self.io
        f = self.flight
        a_c = phi + float(qp[ic])
        la = self.params.arm_length_m
        dm = math.hypot(float(qp[0]) + la * math.sin(a_c) - self.target[0],
                        float(qp[1]) - la * math.cos(a_c) - self.target[1])
        if dm < self.dmin:
            self.dmin = dm
        acc_c = self.pd(self.in_range(aim - phi, float(qp[ic])), float(qp[ic]), float(qv[ic]),
                        aim_rate - phid, f.aim_kp_1_s2, f.aim_kd_1_s)
        acc_o = self.pd(self.in_range(self.other_q, float(qp[io])), float(qp[io]), float(qv[io]),
                        0.0, f.other_kp_1_s2, f.other_kd_1_s)
        d = self.scratch
        d.qpos[:] = qp
        d.qvel[:] = qv
        # the mass matrix and the bias forces only (mj_forward's position and velocity stages)
        mujoco.mj_fwdPosition(self.model, d)
        mujoco.mj_fwdVelocity(self.model, d)
        mujoco.mj_fullM(self.model, d, self.M)
        h = d.qfrc_bias
        M = self.M.tolist()
        h = h.tolist()
        acc = [0.0, 0.0]
        acc[ic - 3], acc[io - 3] = acc_c, acc_o
        # collocated partial feedback linearisation: x, z and the trunk angle passive:
        # a_p = -M_pp^-1 (M_pa acc + h_p), tau = M_ap a_p + M_aa acc + h_a
        Mpp = [row[:3] for row in M[:3]]
        rhs = [-(M[i][3] * acc[0] + M[i][4] * acc[1] + h[i]) for i in range(3)]
        a_p = _solve(Mpp, rhs)
        tau = [sum([M[j][0] * a_p[0], M[j][1] * a_p[1], M[j][2] * a_p[2]])
               + M[j][3] * acc[0] + M[j][4] * acc[1] + h[j] for j in (3, 4)]
        lim = self.params.torque_limit_nm
        if abs(tau[0]) > lim or abs(tau[1]) > lim:
            # the catching arm first: clip the other arm's torque and solve for the catching
            # arm's torque that still gives its commanded acceleration under the coupling
            # (unknowns: the passive accelerations and the other arm's)
            t_o = min(max(tau[io - 3], -lim), lim)
            A = [M[i][:3] + [M[i][io]] for i in range(3)] + [M[io][:3] + [M[io][io]]]
            b = [-h[i] - M[i][ic] * acc_c for i in range(3)] + [t_o - h[io] - M[io][ic] * acc_c]
            sol = _solve(A, b)
            t_c = (sum([M[ic][0] * sol[0], M[ic][1] * sol[1], M[ic][2] * sol[2]])
                   + M[ic][io] * sol[3] + M[ic][ic] * acc_c + h[ic])
            tau = [0.0, 0.0]
            tau[io - 3], tau[ic - 3] = t_o, min(max(t_c, -lim), lim)
        return float(tau[0]), float(tau[1])


class RicochetController(MidLevelController):
    """The mid-level controller with flight to the holders ``gait`` flies to (module docstring).

    ``RicochetController(params, holders, mid=None, settings=None, flight=None)``; ``mid.gait``
    is ``"ricochetal"`` or ``"auto"`` (any other gait: the plain mid level, no flight).  After a
    run: ``flight_log`` (one dict per release: the holder let go and the target, release time,
    energy and energy target, the released arm's posture, and the predicted catch: time, palm
    speed, impact loss, catching shoulder angle; None for a chosen release), ``predictions``
    (count), ``prediction_s`` (wall time spent predicting)."""

    def __init__(self, params: PrimateParams, holders: HolderLayout, mid: Optional[MidLevelParams] = None,
                 settings: Optional[SimSettings] = None, flight: Optional[FlightParams] = None,
                 record_torques: bool = False, gait: Optional[str] = None):
        mid = mid or MidLevelParams()
        self.gait = gait or mid.gait
        super().__init__(params, holders, mid, settings, record_torques=record_torques)
        self.flight = flight or FlightParams()
        f = self.flight
        self._unfold_done_rad = math.radians(f.unfold_done_deg)
        self._release_window_rad = (math.radians(f.release_min_theta_deg), math.radians(f.release_max_theta_deg))
        self._mid_contact = self.mid
        self._mid_flight = replace(self.mid, over_top_energy_j=self.flight.over_top_energy_j,
                                   over_top_theta_deg=self.flight.over_top_theta_deg,
                                   brake_band_j=self.flight.brake_band_j,
                                   swing_budget=max(self.mid.swing_budget, self.flight.swing_budget))
        self._mid_unfold = replace(self._mid_flight, max_joint_speed_rad_s=self.flight.unfold_speed_rad_s)
        self._unfold = False       # after a catch in flight, until the trunk hangs again
        self._unfold_work_j = 0.0  # the holding shoulder's positive work in this unfold
        self._settle = False       # after an unfold that ended folded: neutral until extended
        self._fly = False          # the current target is flown to
        self._policy: Optional[FlightPolicy] = None
        self._shadow: Optional[Simulator] = None
        self._step_k = 0
        self._flight_raise_j = 0.0
        self._flight_base_j = 0.0
        self._swing_tried = False
        self._swing_fast_catch = False  # a catch refused as too fast in this forward swing
        self._swing_over_top = False    # the over-the-top brake fired in this forward swing
        self._swing_e_win = -math.inf   # the highest energy the release window read in it
        self._ceiling_j = math.inf      # the pump's measured ceiling on this holder
        self._last_other = None
        self._close = False
        self._swing_predictions = 0
        self.flight_log = []
        #: per catch in flight: the energy just after it (E_K + E_P relative to the holder caught)
        self.catch_energy_j = []
        self.predictions = 0
        self.predictions_screened = 0
        self.prediction_s = 0.0
        self._screen_data = None
        #: set to a list to record every prediction: (time, posture, the predicted catch's
        #: dict, or {"miss_m": closest palm distance, "energy": the release energy})
        self.debug = None

    # -- per target ---------------------------------------------------------------------------
    def _new_target(self, sim, target, held) -> None:
        self._policy = None
        fly = target is not None and flies_to(self.gait, self.params, self._mid_contact,
                                              self.holder_xz[held], self.holder_xz[target])
        if (target is not None and not fly and self.gait == AUTO and sim.holding_hand
                and flies_to(AUTO, self.params, self._mid_contact, sim.palm_xz(sim.holding_hand),
                             self.holder_xz[target])):
            # the grip closed up to the grasp tolerance off the held holder: from the palm the
            # next holder is beyond contact reach (the contact gaits would refuse it), so fly
            fly = True
        self._fly = fly
        self.mid = self._mid_flight if fly else self._mid_contact
        if self._unfold:
            self.mid = self._mid_unfold
        if not fly:
            super()._new_target(sim, target, held)
            return
        # the contact bookkeeping with a far target: set what the pumping reads
        self._reset_for_target(target, flow_tried=True)
        self._flow_knots = None
        hxz, txz = self.holder_xz[held], self.holder_xz[target]
        dist = float(np.hypot(*(txz - hxz)))
        reach = ballistic_reach_m(self.params, self.flight, float(txz[1] - hxz[1]))
        self._cur = {"holder": int(target), "from_holder": int(held), "distance_m": dist,
                     "start_s": float(sim.time_s), "forward_swings": 0, "misses_short": 0,
                     "misses_fast": 0, "min_d_gt_m": math.inf, "grasp_s": None,
                     "energy_target_j": None, "flight": True}
        self.swings.append(self._cur)
        self._swing_min_d = math.inf
        self._swing_fast = False
        self._flight_raise_j = 0.0
        self._ceiling_j = math.inf
        self._swing_over_top = False
        self._swing_e_win = -math.inf
        self._swing_fast_catch = False
        self._grasp_theta = 0.0
        self._flow_theta0 = 0.0
        if dist > reach:
            self._fail(sim, target, dist, reach, "farther than the flight's ballistic reach")
            return
        self._flight_base_j = self.flight.release_energy_j(self.params, hxz, txz)
        self._grasp_pe = self._flight_base_j - self.mid.energy_margin_j - self._raise_j
        self._set_flight_target()

    def _target_cap_j(self) -> float:
        """The highest release target: ``max_release_energy_j``, with ``target_below_brake`` the
        over-the-top brake less the energy slack, with ``adapt_to_ceiling`` the energy the
        release window read in the last forward swing that the over-the-top brake cut."""
        f = self.flight
        cap = f.max_release_energy_j
        if f.target_below_brake:
            cap = min(cap, f.over_top_energy_j - f.energy_slack_j)
        if f.adapt_to_ceiling:
            cap = min(cap, self._ceiling_j)
        return cap

    def _set_flight_target(self) -> None:
        cap = self._target_cap_j()
        # the raise never takes the target past the cap (so a lowering acts at once)
        self._flight_raise_j = min(self._flight_raise_j, cap - self._flight_base_j)
        self.energy_target_j = min(self._flight_base_j + self._flight_raise_j, cap)
        self._cur["energy_target_j"] = self.energy_target_j

    def _decide_mode(self, s) -> None:
        """The mid level's energy regulation, except that on a flight holder a forward swing
        within the energy slack of the release target is held in the neutral posture (body
        extended, the free arm aimed at the target): the release posture the predictions
        start from."""
        super()._decide_mode(s)
        if self._settle:
            if self._extended(s) or s.state == SFD or s.hanging:
                self._settle = False
            elif self.mode != "brake" or not self._over_top(s):
                # the trunk swings back to the extended posture without the energy regulation
                # (a pump toward the target then a brake against the trunk's own rotation
                # took some 40 J out of the swing on a measured row)
                self.mode = "neutral"
                self.lean_rad = 0.0
        if self._fly and not s.hanging and s.direction > 0:
            if self._over_top(s):
                self._swing_over_top = True  # (the mid level's over-the-top brake fired)
            lo, hi = self._release_window_rad
            if (s.thetad > 0.0 and lo <= s.theta <= hi
                    and self.energy_j > self._swing_e_win):
                self._swing_e_win = self.energy_j
        if (self._fly and not s.hanging and s.direction > 0 and self.mode != "brake"
                and self.energy_j >= self.energy_target_j - self.flight.energy_slack_j):
            self.mode = "neutral"
            self.lean_rad = 0.0

    def _pump_up_lean_deg(self) -> float:
        """On a flight holder the pump leans against the swing in the up-swings by up to
        ``FlightParams.pump_up_lean_deg`` (None: the mid level's setting)."""
        up_deg = self.flight.pump_up_lean_deg
        if self._fly and up_deg is not None:
            return up_deg
        return super()._pump_up_lean_deg()

    def _posture_targets(self, s):
        out = super()._posture_targets(s)
        if self._settle and self.mode == "neutral" and self.flight.settle_free_arm_still:
            # the free arm held where it is while the trunk settles (its swing toward the
            # target whipped the holding shoulder past the model's joint-speed cap at 20 N m)
            qh_t, ff_h, _qf, _ff, ratio_f, kd_f = out
            return qh_t, ff_h, s.q_f, 0.0, ratio_f, kd_f
        return out

    def _extended(self, s) -> bool:
        """The holding shoulder within ``unfold_done_deg`` of the extended posture (of the
        parameters in force now: ``_book_swing`` runs before the step's figures are renewed)."""
        return abs(_wrap(s.q_h - math.radians(self.mid.extended_shoulder_deg))) < self._unfold_done_rad

    def _book_swing(self, sim, s) -> None:
        prev = self._prev_state
        super()._book_swing(sim, s)
        if self._unfold and (self._extended(s) or s.direction < 0):
            # back near the extended posture, or the swing turned back (the passive unfold may
            # stop short of it: the pumping takes over then)
            if self.flight.settle_after_unfold and s.direction < 0 and not self._extended(s):
                self._settle = True  # the trunk is still folded: settle it (see _decide_mode)
            self._unfold = False
            self.mid = self._mid_flight if self._fly else self._mid_contact
        if self._fly and self.failure is None:
            f = self.flight
            if prev == SFU and s.state == SBD and self._swing_tried:
                # a forward swing that reached the release window ended without a release:
                # a higher release energy, or a lower one if a predicted catch was refused as
                # too fast (palm or impact joint speed)
                if f.adapt_to_ceiling and self._swing_fast_catch:
                    self._flight_raise_j -= f.energy_step_j
                else:
                    self._flight_raise_j += f.energy_step_j
            if prev == SFU and s.state == SBD:
                if f.adapt_to_ceiling and self._swing_over_top and math.isfinite(self._swing_e_win):
                    # the over-the-top brake cut this swing: the pump can bring no more than
                    # the energy the release window read in it
                    self._ceiling_j = self._swing_e_win
                self._swing_tried = False
                self._swing_fast_catch = False
                self._swing_over_top = False
                self._swing_e_win = -math.inf
                self._swing_predictions = 0
            self._set_flight_target()

    # -- the torque source --------------------------------------------------------------------
    def __call__(self, t_s: float, sim):
        if self._policy is not None and not sim.holding_hand:
            self.state = self.substate = FLIGHT
            out = self._policy(t_s, sim)
            self._log(t_s, out)
            sp = max(abs(float(sim.data.qvel[3])), abs(float(sim.data.qvel[4])))
            self.peak_joint_speed_rad_s = max(self.peak_joint_speed_rad_s, sp)
            return out
        if not sim.holding_hand:
            return 0.0, 0.0
        out = super().__call__(t_s, sim)
        if self._unfold and sim.holding_hand:
            # after a catch in flight the trunk swings back under the holding arm passively:
            # the holding shoulder only brakes it (no positive work; an active unfold from a
            # flipped catch pumped some 30 J into the swing and whirled the body over the bar)
            j = 0 if sim.holding_hand == "L" else 1
            qd = float(sim.data.qvel[3 + j])
            work = out[j] * qd * self.settings.timestep_s
            if work > 0.0 and self._unfold_work_j + work <= self.flight.unfold_max_work_j:
                self._unfold_work_j += work  # within the unfold's positive-work bound
            elif work > 0.0:
                out = list(out)
                out[j] = 0.0
                if self.record_torques:
                    self._log_u[-1] = tuple(out)
                self._tau_prev = list(out)
        if self._fly and self.failure is None and self._target is not None and sim.holding_hand:
            self._step_k += 1
            every = self.flight.close_every_steps if self._close else self.flight.plan_every_steps
            forced = self.flight.release_theta_deg
            if forced is not None:
                if self._forced_release_due(sim, forced):
                    self._release(sim, self.flight.other_arm_deg[0], None)
                    out = self._policy(t_s, sim)
                    self.state = self.substate = FLIGHT
                    if self.record_torques:
                        self._log_t.pop()
                        self._log_u.pop()
                        self._log(t_s, out)
            elif not self._release_window(sim):
                self._close = False
            elif self._step_k % every == 0 and self._swing_predictions < self.flight.swing_prediction_budget:
                self._swing_tried = True
                pick = self._predict(sim)
                if pick is not None:
                    self._release(sim, *pick)
                    out = self._policy(t_s, sim)
                    self.state = self.substate = FLIGHT
                    if self.record_torques:  # the parent logged the torque it would have used
                        self._log_t.pop()
                        self._log_u.pop()
                        self._log(t_s, out)
        return out

    def _log(self, t_s, out) -> None:
        if self.record_torques:
            lim = self.params.torque_limit_nm
            self._log_t.append(t_s)
            self._log_u.append((min(max(out[0], -lim), lim), min(max(out[1], -lim), lim)))

    def _release_window(self, sim) -> bool:
        """Forward up-swing (or forward past the vertical) within the release angles and the
        energy slack of the target."""
        hand = sim.holding_hand
        qp, qv = sim.data.qpos, sim.data.qvel
        ih = 3 if hand == "L" else 4
        theta = _wrap(float(qp[2]) + float(qp[ih]) + math.pi)
        thetad = float(qv[2]) + float(qv[ih])
        f = self.flight
        return (thetad > 0.0 and math.radians(f.release_min_theta_deg) <= theta
                <= math.radians(f.release_max_theta_deg)
                and self.energy_j >= self.energy_target_j - f.energy_slack_j)

    def _forced_release_due(self, sim, theta_deg: float) -> bool:
        hand = sim.holding_hand
        qp, qv = sim.data.qpos, sim.data.qvel
        ih = 3 if hand == "L" else 4
        theta = _wrap(float(qp[2]) + float(qp[ih]) + math.pi)
        return float(qv[2]) + float(qv[ih]) > 0.0 and theta >= math.radians(theta_deg)

    def _make_policy(self, sim, catch_hand: str, other_deg: float) -> FlightPolicy:
        return FlightPolicy(self.params, sim.model, self.flight, catch_hand,
                            self.holder_xz[self._target], math.radians(other_deg),
                            self._mid_contact.max_joint_speed_rad_s, self._q_lo, self._q_hi)

    def _predict(self, sim):
        """Simulate releasing now for each released-arm posture; the first that catches the
        target slowly enough: ``(other_deg, predicted catch dict)``, else None."""
        t0 = time.perf_counter()
        if self._shadow is None:
            self._shadow = Simulator(self.params, self.holders, self.settings)
        sh = self._shadow
        saved = sim.save_state()
        hand = sim.holding_hand
        catch_hand = "R" if hand == "L" else "L"
        target = self._target
        close = False
        try:
            order = sorted(self.flight.other_arm_deg, key=lambda o: o != self._last_other)
            if self.flight.parabola_screen and self._out_of_reach(sim):
                # no posture can catch: counted against the swing's budget as the simulated
                # misses would be, so the releases are those of the unscreened predictions
                self._swing_predictions += len(order)
                self.predictions_screened += len(order)
                if self.debug is not None:
                    for other in order:
                        self.debug.append((float(sim.time_s), other, {"miss_m": math.inf, "energy": self.energy_j}))
                return None
            for other in order:
                sh.fall_z_m = sim.fall_z_m
                sh.restore_state(saved)
                pol = self._make_policy(sh, catch_hand, other)
                sh.release(hand, pol)
                self.predictions += 1
                self._swing_predictions += 1
                grasps = self._fly_shadow(sh, pol)
                if not (grasps and grasps[0].holder == target):
                    if self.debug is not None:
                        self.debug.append((float(sim.time_s), other, {"miss_m": pol.dmin, "energy": self.energy_j}))
                    if pol.dmin < self.flight.close_m:
                        close = True
                    if pol.dmin <= self.settings.grasp_tolerance_m:
                        # the palm passed within the grip's tolerance, too fast to close it
                        self._swing_fast_catch = True
                    continue
                g = grasps[0]
                close = True
                ic = 3 if catch_hand == "L" else 4
                q_catch = math.degrees(float(sh.data.qpos[ic])) if pol.caught_q is None else pol.caught_q
                pred = {"time_s": float(g.time_s), "palm_speed_m_s": float(g.palm_speed_m_s),
                        "kinetic_energy_lost_j": float(g.kinetic_energy_lost_j),
                        "catch_shoulder_deg": q_catch, **self._catch_state(sh, target)}
                if self.debug is not None:
                    self.debug.append((float(sim.time_s), other, pred))
                fast = (g.palm_speed_m_s > self.flight.catch_palm_speed_m_s
                        or pred["joint_speed_rad_s"] > self._catch_joint_speed())
                if not fast and q_catch >= self.flight.catch_shoulder_min_deg:
                    return other, pred
                if fast:
                    self._swing_fast_catch = True
            return None
        finally:
            self._close = close
            self.prediction_s += time.perf_counter() - t0

    def _catch_joint_speed(self) -> float:
        cap = self.flight.catch_joint_speed_rad_s
        return self._mid_contact.max_joint_speed_rad_s if cap is None else cap

    def _catch_state(self, sim, holder: int) -> Dict[str, float]:
        """The state just after a catch of ``holder`` (the impact applied): the energy relative
        to it (E_K + E_P), the whole-body angular momentum about it (positive swinging on toward
        +x; the grip's impulse passes it on unchanged) and the faster shoulder's rate."""
        qp, qv = sim.data.qpos, sim.data.qvel
        hxz = self.holder_xz[holder]
        return {"energy_j": (body.kinetic_energy_j_scalar(qp, qv, self.params)
                             + body.potential_energy_j_scalar(qp, self.params, hxz[1])),
                "angular_momentum_kgm2_s": body.angular_momentum_scalar(qp, qv, self.params, hxz),
                "joint_speed_rad_s": max(abs(float(qv[3])), abs(float(qv[4])))}

    def _out_of_reach(self, sim) -> bool:
        """Whether releasing now cannot catch the target (nor come within ``close_m`` of it)
        under any flight policy: in flight the COM follows the parabola of its position and
        velocity now (the arms' torques are internal), the shoulder stays within
        ``(m_t c_t + 2 m_a c_a) / m`` of the COM (every posture), and the palm within an arm
        length of the shoulder; so if the parabola stays farther from the target than an arm
        length plus that radius plus the larger of the grasp tolerance and ``close_m`` for the
        whole horizon (``max_flight_s``), every simulated flight would miss it."""
        m = sim.model
        if self._screen_data is None:
            self._screen_data = mujoco.MjData(m)
        d = self._screen_data
        d.qpos[:] = sim.data.qpos
        d.qvel[:] = sim.data.qvel
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        root = int(m.jnt_bodyid[0])
        c = np.array([d.subtree_com[root][0], d.subtree_com[root][2]])
        v = np.array([d.subtree_linvel[root][0], d.subtree_linvel[root][2]])
        p = self.params
        t, a = p.trunk, p.arm
        r_com = (t.mass_kg * t.com_m + 2.0 * a.mass_kg * a.com_m) / p.total_mass_kg
        reach = p.arm_length_m + r_com + max(self.settings.grasp_tolerance_m, self.flight.close_m)
        ts = np.arange(0.0, self.flight.max_flight_s + 1e-9, 0.002)
        rel = c - self.holder_xz[self._target]
        x = rel[0] + v[0] * ts
        z = rel[1] + v[1] * ts - 0.5 * GRAVITY_M_S2 * ts * ts
        return bool(np.min(x * x + z * z) > reach * reach)

    def _fly_shadow(self, sh: Simulator, pol: FlightPolicy):
        """The flight on the shadow simulator under ``pol``, step by step as
        :meth:`Simulator.run` steps an airborne body (torque, fall test, MuJoCo step, grasp
        test) without recording: until a catch, the fall, the catching shoulder passing the
        target (:meth:`FlightPolicy.passed`, tested every 5 steps) or ``max_flight_s``.
        Returns the grasp events."""
        m, d = sh.model, sh.data
        dt = sh.settings.timestep_s
        t0 = sh.time_s
        lim = self.params.torque_limit_nm
        n = int(round(self.flight.max_flight_s / dt))
        n_events = len(sh.events)
        for k in range(n):
            sh.time_s = t0 + k * dt
            u = pol(sh.time_s, sh)
            d.ctrl[0] = min(max(float(u[0]), -lim), lim)
            d.ctrl[1] = min(max(float(u[1]), -lim), lim)
            if sh._check_fall(pol):
                break
            mujoco.mj_step(m, d)
            sh.time_s = t0 + (k + 1) * dt
            sh._check_grasp(pol)
            if pol.caught or (k % 5 == 0 and pol.passed(sh)):
                break
        return [e for e in sh.events[n_events:] if e.type == "grasp"]

    def _release(self, sim, other_deg: float, predicted) -> None:
        hand = sim.holding_hand
        catch_hand = "R" if hand == "L" else "L"
        self._policy = self._make_policy(sim, catch_hand, other_deg)
        self._last_other = other_deg
        self.flight_log.append({"from_holder": int(sim.holding[hand]), "holder": int(self._target),
                                "release_s": float(sim.time_s), "release_energy_j": float(self.energy_j),
                                "energy_target_j": float(self.energy_target_j),
                                "other_arm_deg": float(other_deg), "predicted": predicted})
        self._cur["release_s"] = float(sim.time_s)
        self._cur["release_energy_j"] = float(self.energy_j)
        sim.release(hand, self)
        self._tau_prev = None

    def on_event(self, event, sim) -> None:
        if self._policy is not None:
            self._policy.on_event(event, sim)
        if event.type == "grasp":
            if self._policy is not None:
                after = self._catch_state(sim, event.holder)
                self.catch_energy_j.append(after["energy_j"])
                if self.flight_log:
                    self.flight_log[-1]["after_catch"] = after
                self._unfold = True
                self._unfold_work_j = 0.0
            self._settle = False   # (a contact grasp while settling too: the new arm holds)
            self._policy = None
            self._step_k = 0
        super().on_event(event, sim)


def make_controller(params: PrimateParams, holders: HolderLayout, mid: Optional[MidLevelParams] = None,
                    settings: Optional[SimSettings] = None, record_torques: bool = False,
                    cls=None) -> MidLevelController:
    """The mid-level controller for ``mid.gait``: a :class:`RicochetController` for the gaits
    with flight, else the plain :class:`MidLevelController` (``cls``: a subclass of either to
    use instead, e.g. one that records; it must accept the same arguments)."""
    mid = mid or MidLevelParams()
    if mid.gait in FLIGHT_GAITS:
        return (cls or RicochetController)(params, holders, mid, settings, record_torques=record_torques)
    return (cls or MidLevelController)(params, holders, mid, settings, record_torques=record_torques)
