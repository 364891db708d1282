"""The continuous gait of the mid-level controller: one forward swing per holder (issue 11).

Gibbons in slow, continuous-contact brachiation take one handhold per swing, with a swing
period of 0.83-0.95 s (Preuschoft & Demes 1984, as cited by Bertram, Ruina, Cannon & Chang
1999, J Exp Biol 202); point-mass and five-link models have such gaits at (nearly) zero energy
cost, the catch coming while the body still moves forward (Bertram et al. 1999; Gomes & Ruina
2005).  The paper's mid level (Zhang & Wong, section 4.2) pumps a fresh swing for every holder
instead: its GRP turns the trunk upright and the catch comes at the top of the swing, so the
body arrives at rest or moving back and swings back under the new holder.

What decides whether the body flows on is the angular momentum about the NEW holder at the
catch: the grip's impulse acts at that holder, so it passes that momentum on unchanged; positive
(toward +x) and the body swings on under the new holder, negative and it swings back.  On this
three-link body the swing carries its forward momentum through the catch when the trunk trails
the holding arm and is still rotating forward as the palm arrives: the shoulder is slow near the
top of its arc (at spacings under two arm lengths the shoulder's arc about the held holder heads
almost straight at the new one, so a fast shoulder means a hard catch), the trunk's rotation
carries the momentum.

The forward swing is therefore a *virtual constraint* on the trunk: the trunk's absolute angle
phi follows a profile of the swing's progress
``u = (theta_h - theta_0) / (theta_c - theta_0)`` (0 at the start of the swing, 1 at the catch
pose), where ``theta_0`` is the holding arm's angle at the grasp pose by which the held holder
was caught (:func:`swing_start_angle`, from the geometry alone, so that a run resumed mid-swing
follows the same profile) and ``theta_c`` that of the grasp pose for the next holder
(:func:`physics.midlevel.grasp_pose`).  The holding shoulder's target is
``q_hold = theta_h + pi - phi_d(u)`` with its rate fed forward; the free arm is aimed at the next
holder throughout (the paper's alpha -> 0 of GRP, from the start of the swing).  Reading the
profile from the geometry of the next holder (``theta_0``, ``theta_c``) makes it adapt to the
spacing and the height of each holder; the trunk angles themselves (``FLOW_TABLES``) depend on
the spacing in arm lengths and were found by a CMA-ES search on flat rows of this body, one
spacing at a time (each row a start at the mirrored catch pose, the score the holders caught in
one forward swing each, the palm speed and the impact loss): see ``bench/bench_gait.py`` for
what they do on the sweep's rows.

Per-holder adaptation (issue 11 item 3): the profiles are flat-row profiles, and a higher
holder or another spacing asks another energy.  :func:`flow_start_energy` gives the energy a
flowing swing toward a holder should start with (the grasp pose's, minus the flat rows' offset
``FLOW_START_OFFSETS``, plus ``FLOW_RISE_SHARES`` of the rise's m g dz); the mid level leans the
trunk back off the profile in proportion to the shortfall (``physics.midlevel`` addition 8);
toward a lower holder ``FLOW_DROP_SHARES`` of the drop's m g |dz| is added (240 deg).  The
tables are measured offline by ``bench/fit_flow_energy.py``.  The profile itself is adapted to
each holder's geometry where it would drive the holding shoulder into its stop
(:func:`flow_stop_knots`: on a rising holder at 240 deg the grasp pose's shoulder is at or past
the stop, so the catch comes with the trunk turned forward of upright), and the mid level
brakes the shoulder with its own torque before the stop (``FLOW_STOP_BRAKE_RAD_S2``).

When the flow cannot reach the next holder (a flowing swing turns back without a catch, or
after a catch the energy is more than ``MidLevelParams.flow_max_shortfall_j`` short of
:func:`flow_start_energy`), the mid level pumps with the paper's states for that holder and
flows again after its catch (``physics.midlevel`` addition 7).
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np

from .params import GRAVITY_M_S2, PrimateParams

GAITS = ("continuous", "pumping")
CONTINUOUS, PUMPING = GAITS

#: Progress points of the trunk profile (u = 0 at the start of the swing, 1 at the catch pose).
FLOW_PROGRESS = (0.0, 0.25, 0.5, 0.75, 1.0)

#: Per shoulder range (its upper end, deg): (spacing / arm length, trunk angles phi_d at
#: FLOW_PROGRESS in deg), found by a CMA-ES search on flat rows of this body at that range
#: (0.8 - 1.1 m with arms of 0.6 m).  Negative: the hip trails the shoulder.  Interpolated
#: linearly in the spacing, held below the first entry; beyond the last entry plus
#: FLOW_EXTRAPOLATIONS there is no profile (the pumping gait).  The 240 deg profile (2026-12-17)
#: is ``bench/search_flow_profile.py --spacing 0.9 --second-spacing 0.85 --seed 1
#: --generations 16 --popsize 10 --sigma-deg 8 --init=-7.7,5.5,-19.9,1.7,-10``: flat rows of 6
#: holders at 0.9 and 0.85 m from the mirrored catch pose, scored on the holders from the 2nd
#: caught in one forward swing, the palm speed, the energy the shoulder stops take and the
#: joint-speed cap; best score -80.0 (the most it gives: every later holder in one swing, 0.00 J
#: at the stops, palm at most 1.09 m/s).  The profile before it (-7.7, 5.5, -19.9, 1.7, -27.6)
#: leaned on the holding shoulder's stop before every catch (its last angle puts the shoulder
#: past 240 deg at the 0.9 m grasp pose, whose shoulder is at 228.6 deg); this one's last angle
#: keeps the shoulder's target at the catch inside the stop (within 11.4 deg of upright).  On
#: the rising holders of the bench's +-15 deg rows the grasp pose's shoulder moves toward (at
#: 0.9 m +15 deg: past) the stop, and the stops took 3-19 J per row there; since 2026-12-17 the
#: profile is raised per holder where it would reach the stop (:func:`flow_stop_knots`, the
#: mid level's brake ``FLOW_STOP_BRAKE_RAD_S2``), and the stops take 0.00 J on every row of the
#: sweep (docs/controllers.md item 8).
#: Four such searches at 1.0 m (``--spacing 1.0 --second-spacing 0.95``, seeds 1, 3, 4, 5;
#: docs/controllers.md item 8) found no profile taking the holders in one swing (two or three
#: forward swings per holder; a fifth with the shoulder kept off its stop, FLOW_STOP_BRAKE_RAD_S2,
#: 2026-12-17, the same: best score 10.0, 0.00 J at the stops), so none beyond 0.9 m at 240 deg (the 0.9 m one serves up
#: to 1.02 m in two swings, FLOW_EXTRAPOLATIONS); at 270 deg the profiles stay
#: off the stop up to 1.1 m.  Neither range gave one at 1.2 m (two arm lengths: both arms
#: straight at the catch).
FLOW_TABLES: Tuple[Tuple[float, Tuple[Tuple[float, Tuple[float, ...]], ...]], ...] = (
    (240.0, ((1.5, (-19.3, 2.1, -23.5, -15.1, -8.6)),)),
    (270.0, ((1.3333, (-4.9, 5.1, -5.9, -10.7, -6.7)),
             (1.5, (1.8, 14.5, -22.2, -12.5, -10.2)),
             (1.6667, (-8.3, 2.9, -4.0, -3.5, -14.7)),
             (1.8333, (-6.4, 13.0, 9.5, -7.0, -22.7)))),
)

#: The pace (seconds per holder, catch to catch) this body's continuous gait was measured to do
#: on flat rows of 8 holders at a 270 deg shoulder range, 40 N m, the goal raised by 0-12 J
#: (physics.midlevel: flow_pace_s_per_holder): 0.8 m 0.60-0.84 s, 0.9 m 0.62-0.82 s, 1.0 m
#: 0.76-0.87 s (its lean at the limit from 8 J on); the band is their union.
PACE_BAND_S = (0.60, 0.87)
#: The pace setting needs at least this shoulder range (the default body's).  Measured at 240 deg
#: with the present profile (``bench/bench_pace.py``, 2026-12-17: flat rows of 8 holders from rest,
#: 40 N m, the 3rd holder on): 0.8 m, pace 0.60 / 0.70 / 0.75 s -> 0.62 / 0.70 / 0.75 s per holder, 0.80 and 0.87 s ->
#: 0.77 s (the gait's own there); 0.9 m, 0.70 / 0.75 / 0.80 s -> 0.74 / 0.76 / 0.80 s, 0.87 s ->
#: 0.82 s (its own), 0.60 s lost the flow at two of the six holders (two swings; 1.6 s mean); one
#: swing per holder and 0.00 J at the stops everywhere else.  On the 16 rows of
#: bench/bench_gait.py at 0.8-0.9 m a pace of 0.75 s took 71 of 128 later holders in one swing
#: (none: 69), 0.00 J at the stops.  Before this profile (which keeps the shoulder off its stop)
#: the pace did not follow the energy at 240 deg (0.93-0.94 s on a flat 0.9 m row with 0 or 12 J
#: extra), so the setting needed 270 deg until then; below 240 deg it is not measured.
PACE_SHOULDER_MAX_DEG = 240.0

#: Per shoulder range (deg): how far (in arm lengths) past the table's widest spacing its last
#: profile still serves.  At 240 deg the 0.9 m profile serves up to 1.02 m (0.2 arm lengths):
#: no one-swing profile exists at 1.0 m there (FLOW_TABLES), but the 0.9 m one takes a 1.0 m
#: holder in two forward swings (the flowing swing falls short, the next one catches) where the
#: pumping took three.  ``bench/bench_gait.py --no-long-row --spacing 1.0`` (2026-12-17; 0.05 ->
#: 0.2): s per holder flat 4.66 -> 2.65 (40 N m) and 4.61 -> 2.65 (20 N m), alternating +-15 deg
#: 4.80 -> 2.60 and 5.02 -> 3.29, random +-15 deg 6.42 -> 4.91 and 7.16 -> 6.28; the staircases
#: still fail (6 -> 7 of 9 holders); mean 6.42 -> 4.98 s per holder, 2 of 60 later holders in
#: one swing (0 of 58), 0.00 J at the stops on every row.  A lower start-energy offset at 1.0 m
#: (-3 J, more energy) gave the same two swings.  At 270 deg 0.05 (its table reaches 1.1 m).
FLOW_EXTRAPOLATIONS: Tuple[Tuple[float, float], ...] = ((240.0, 0.2), (270.0, 0.05))

#: Keeping the holding shoulder off its stop in a flowing swing (``physics.midlevel`` addition
#: 8, issue 11): its target at most the mid level's ``joint_margin_deg`` (2 deg, which already
#: clips every target there) inside the upper end of the shoulder range, reached by the
#: per-holder profile of :func:`flow_stop_knots`, with no rate fed forward toward the stop;
#: and the rate the PD commands toward the stop at most ``sqrt(2 A d)``, A this
#: deceleration (rad/s^2), d the distance to the stop less what the shoulder's rate covers in the
#: velocity loop's lag (``1 / trunk_kd_1_s + torque_filter_s``, 50 ms).  Measured on the 16 rows
#: of bench/bench_gait.py at 0.8-0.9 m, 240 deg (2026-12-17; forward swings per holder from the
#: 2nd / energy the stops take per row): before (d817f1e) 66 of 128 in one swing, 0.00-19.07 J;
#: the profile clamp alone 63 / 128, 0.00-11.01 J (12 rows above 0.05 J; the stop was still hit
#: where the shoulder came up to the clamped target at about 4.5 rad/s and ran 2-4.5 deg past
#: it); with this brake (A = 100) 58 / 128 and 0.00 J on all 16 rows, every flat holder still in
#: one swing (with ``FLOW_DROP_SHARES`` as shipped: 69 / 128, 0.00 J).  Variants tried on the
#: way (with the lean's fade rate also fed forward, dropped because it slowed the 270 deg pace to
#: 0.74 s per holder against an asked 0.70 s, and partly a searched rising-holder profile, not
#: kept): A = 50 with the lag's allowance 0.00 J, but the flat 0.9 m rows took two swings at 10
#: of their 16 later holders; without the allowance A = 50 / 150 left up to 3.2 / 5.0 J per row.
FLOW_STOP_BRAKE_RAD_S2 = 100.0
#: The shoulder ranges (upper end, deg) at which the two above apply: up to this one.  At 270 deg
#: they took the stops' energy to 0.00 J on all 32 rows of the sweep (before: 6 rows, up to
#: 31.9 J), but crossed 21 of the 32 rows (before 24) with 99 of 203 later holders in one swing
#: (before 116 of 212): the 1.0 m rows, whose catches come near the stop, took 2-3 swings per
#: holder and two staircases were no longer crossed (bench/bench_gait.py --shoulder-max-deg 270,
#: 2026-12-17), so the wider range keeps its profiles as they were.
FLOW_STOP_GUARD_MAX_DEG = 240.0


def flow_stop_guarded(params) -> bool:
    """Whether a flowing swing of the body ``params`` keeps its holding shoulder off the stop
    (the margin, ``FLOW_STOP_BRAKE_RAD_S2``): shoulder ranges up to
    ``FLOW_STOP_GUARD_MAX_DEG``."""
    return params.shoulder_max_deg <= FLOW_STOP_GUARD_MAX_DEG + 1e-9


def flow_table(shoulder_max_deg: float):
    """The profile table for a shoulder range up to ``shoulder_max_deg``: the one found for the
    widest range not beyond it (the narrowest one below every range searched)."""
    fits = [t for smax, t in FLOW_TABLES if smax <= shoulder_max_deg + 1e-9]
    return fits[-1] if fits else FLOW_TABLES[0][1]


def flow_knots(distance_m: float, params) -> Optional[Tuple[float, ...]]:
    """The trunk profile (radians at FLOW_PROGRESS) for a holder ``distance_m`` away from the
    held one, for the body ``params`` (a PrimateParams), or None when the holder is farther
    than its table covers (no one-swing profile was found there)."""
    table = flow_table(params.shoulder_max_deg)
    r = distance_m / params.arm_length_m
    if r > table[-1][0] + _table_for(FLOW_EXTRAPOLATIONS, params):
        return None
    if r <= table[0][0]:
        return tuple(math.radians(v) for v in table[0][1])
    for (r0, k0), (r1, k1) in zip(table[:-1], table[1:]):
        if r <= r1:
            f = (r - r0) / (r1 - r0)
            return tuple(math.radians(a + f * (b - a)) for a, b in zip(k0, k1))
    return tuple(math.radians(v) for v in table[-1][1])


#: Per shoulder range (its upper end, deg): (spacing / arm length, the grasp pose's potential
#: energy minus the body's energy, J, both relative to the held holder, at the start of a flowing
#: swing on a flat row), the median over the steady flowing swings (holders 3-7 of a flat row of
#: 8 from rest, 40 N m, measured by ``bench/fit_flow_energy.py``; 240 deg re-measured 2026-12-17
#: with that day's profile: 0.8 m +0.81 J (+0.46..+0.83), 0.9 m +0.83 J (+0.56..+0.85); its rise
#: share re-fitted the same day stays 0.25, every share 0-0.5 taking the same holders in one
#: swing; re-measured again with the shoulder kept off its stop, FLOW_STOP_BRAKE_RAD_S2:
#: 0.8 m +0.82, 0.9 m +0.78 J, the rise share still 0.25, every share all one swing).  A flowing swing that starts
#: with less energy than that, for its own holder's grasp pose, is short by the difference:
#: :func:`flow_start_energy`.
FLOW_START_OFFSETS: Tuple[Tuple[float, Tuple[Tuple[float, float], ...]], ...] = (
    (240.0, ((1.3333, 0.82), (1.5, 0.78))),
    (270.0, ((1.3333, 0.86), (1.5, 0.70), (1.6667, -8.27), (1.8333, -1.84))),
)


#: Per shoulder range (deg): (spacing / arm length, share of the rise's potential energy
#: m g dz added to the goal of a flowing swing toward a higher holder), fitted on rows not in
#: the sweep (``bench/fit_flow_energy.py``: 8 holders alternating +-15 deg steps at 0.85, 0.95
#: and 1.05 m, 40 N m; per spacing the middle of the shares, 0-0.5 in steps of 0.1, that took
#: the most holders in one forward swing).
FLOW_RISE_SHARES: Tuple[Tuple[float, Tuple[Tuple[float, float], ...]], ...] = (
    (240.0, ((1.4167, 0.25),)),
    (270.0, ((1.4167, 0.3), (1.5833, 0.25), (1.75, 0.0))),
)


#: Per shoulder range (deg): (spacing / arm length, share of the drop's potential energy
#: m g |dz| added to the goal of a flowing swing toward a LOWER holder).  At 240 deg the catch of
#: a rising holder has the trunk turned forward to keep the shoulder off its stop
#: (:func:`flow_stop_knots`), the body leaves it slowly, and the flat profile toward the next,
#: lower holder then lost 2-3 J and fell short (0.9 m alternating rows: two swings at every
#: holder); with the drop's share in the goal that swing leans and pumps.  Fitted like the rise
#: shares (``bench/fit_flow_energy.py --drop``: 8 holders alternating +-15 deg at 0.85 m, 40 N m,
#: not in the sweep, 2026-12-17; forward swings per later holder, share 0.0: 1 1 2 2 1 1, 0.1:
#: 1 1 1 2 2 2, 0.2-0.5: all 1 -> 0.35).  At 270 deg not fitted (0: the goal as before).  Applied
#: only where the stop guard is (:func:`flow_stop_guarded`), whose forward-turned catch it
#: makes up for.
FLOW_DROP_SHARES: Tuple[Tuple[float, Tuple[Tuple[float, float], ...]], ...] = (
    (240.0, ((1.4167, 0.35),)),
    (270.0, ((1.4167, 0.0),)),
)


def _table_for(tables, params):
    fits = [t for smax, t in tables if smax <= params.shoulder_max_deg + 1e-9]
    return fits[-1] if fits else tables[0][1]


def _interp(table, r: float) -> float:
    return float(np.interp(r, [a for a, _ in table], [b for _, b in table]))


def flow_start_energy(distance_m: float, rise_m: float, grasp_pe_j: float, params) -> float:
    """The energy (relative to the held holder) a flowing swing toward a holder ``distance_m``
    away and ``rise_m`` higher, whose grasp pose has the potential energy ``grasp_pe_j``,
    should start with: as the flat rows' flowing swings of that spacing start, that pose's
    energy minus ``FLOW_START_OFFSETS``, plus for a higher holder ``FLOW_RISE_SHARES`` of
    ``m g rise_m`` (both interpolated linearly in the spacing, held beyond their ends)."""
    r = distance_m / params.arm_length_m
    goal = grasp_pe_j - _interp(_table_for(FLOW_START_OFFSETS, params), r)
    if rise_m > 0.0:
        goal += (_interp(_table_for(FLOW_RISE_SHARES, params), r)
                 * GRAVITY_M_S2 * params.total_mass_kg * rise_m)
    elif rise_m < 0.0 and flow_stop_guarded(params):  # (the share makes up for the guard)
        goal -= (_interp(_table_for(FLOW_DROP_SHARES, params), r)
                 * GRAVITY_M_S2 * params.total_mass_kg * rise_m)
    return goal


def _wrap(a: float) -> float:
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _vector_angle(vx: float, vz: float) -> float:
    return math.atan2(vx, -vz)


def grasp_pose(params: PrimateParams, held_xz, target_xz):
    """The reference grasp pose: shoulder at the lower intersection of the two arm circles,
    trunk upright (or as near as the shoulder range allows), at rest.

    Returns ``(theta_h_rad, phi_rad, potential_energy_j)`` with the potential energy relative to
    the held holder, or ``None`` when the holders are more than two arm lengths apart.
    """
    la = params.arm_length_m
    hx, hz = float(held_xz[0]), float(held_xz[1])
    dx, dz = float(target_xz[0]) - hx, float(target_xz[1]) - hz
    d = math.hypot(dx, dz)
    if d > 2.0 * la or d == 0.0:
        return None
    mx, mz = dx / 2.0, dz / 2.0
    depth = math.sqrt(max(la * la - d * d / 4.0, 0.0))
    # unit normal to H->T, pick the one pointing down
    nx, nz = -dz / d, dx / d
    if nz > 0:
        nx, nz = -nx, -nz
    sx, sz = mx + depth * nx, mz + depth * nz
    theta = _vector_angle(sx, sz)
    lo, hi = params.shoulder_range_rad
    q_h = min(max(theta + math.pi, lo), hi)
    phi = _wrap(theta - q_h - math.pi)
    a_free = _vector_angle(dx - sx, dz - sz)
    t, a = params.trunk, params.arm
    zc = (a.mass_kg * (-(la - a.com_m) * math.cos(theta))  # holding arm com
          + t.mass_kg * (sz - t.com_m * math.cos(phi))
          + a.mass_kg * (sz - a.com_m * math.cos(a_free)))
    return theta, phi, GRAVITY_M_S2 * zc


def swing_start_angle(params, holder_xz, held: int, theta_c: float) -> float:
    """``theta_0`` of the swing under holder ``held``: the holding arm's angle (about ``held``)
    at the grasp pose by which it was caught from the holder before it, read from the geometry
    alone (so that a run resumed mid-swing picks up the same profile); the mirror image of the
    next catch (``-theta_c``) for the first holder of a row or a previous holder out of reach."""
    if held < 1:
        return -theta_c
    prev, here = np.asarray(holder_xz[held - 1], float), np.asarray(holder_xz[held], float)
    pose = grasp_pose(params, prev, here)
    if pose is None:
        return -theta_c
    la = params.arm_length_m
    sx = prev[0] + la * math.sin(pose[0]) - here[0]
    sz = prev[1] - la * math.cos(pose[0]) - here[1]
    return math.atan2(sx, -sz)


def flow_stop_knots(knots: Sequence[float], theta_0: float, theta_c: float,
                    q_max: float) -> Tuple[float, ...]:
    """The trunk profile ``knots`` (rad at FLOW_PROGRESS) for one holder's swing (``theta_0`` to
    ``theta_c``, the geometry of :func:`flow_trunk_target`) with every knot raised (the trunk
    turned forward) to at least the angle that puts the holding shoulder's target at ``q_max``
    there, ``theta(u) + pi - q_max`` with ``theta(u) = theta_0 + u (theta_c - theta_0)``.  That
    bound is linear in u, as the profile is between its knots, so the profile keeps the
    shoulder's target at or under ``q_max`` all the way to the catch pose, and where a knot is
    raised the target's rate eases off to 0 instead of running on into the stop.  On a rising
    holder the grasp pose's shoulder is near or past the stop (0.9 m, +15 deg: upright at
    243.6 deg), so the catch then has the trunk turned forward of upright; where the shoulder
    stays under ``q_max`` (the flat rows at 0.8-0.9 m, 240 deg) the profile is unchanged."""
    n = len(knots) - 1
    span = theta_c - theta_0
    return tuple(max(k, theta_0 + span * i / n + math.pi - q_max) for i, k in enumerate(knots))


def flow_trunk_target(theta: float, theta_dot: float, theta_0: float, theta_c: float,
                      knots: Sequence[float]) -> Tuple[float, float]:
    """Holding-shoulder target and its rate for the trunk profile ``knots`` (rad):
    ``q = theta + pi - phi_d(u)``, ``q_dot = theta_dot (1 - dphi_d/dtheta)``."""
    span = theta_c - theta_0
    if abs(span) < 1e-6:
        return theta + math.pi - knots[-1], theta_dot
    u = (theta - theta_0) / span
    n = len(knots) - 1
    uc = min(max(u, 0.0), 1.0)
    i = min(int(uc * n), n - 1)
    f = uc * n - i
    phi_d = knots[i] + (knots[i + 1] - knots[i]) * f
    slope = (knots[i + 1] - knots[i]) * n / span if 0.0 < u < 1.0 else 0.0
    return theta + math.pi - phi_d, theta_dot * (1.0 - slope)
