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
pose), where ``theta_0`` is the holding arm's angle when the swing began (the catch at the held
holder) and ``theta_c`` that of the grasp pose for the next holder
(:func:`physics.midlevel.grasp_pose`).  The holding shoulder's target is
``q_hold = theta_h + pi - phi_d(u)`` with its rate fed forward; the free arm is aimed at the next
holder throughout (the paper's alpha -> 0 of GRP, from the start of the swing).  Reading the
profile from the geometry of the next holder (``theta_0``, ``theta_c``) makes it adapt to the
spacing and the height of each holder; the trunk angles themselves (``FLOW_TABLE``) depend on
the spacing in arm lengths and were found by a CMA-ES search on flat rows of this body, one
spacing at a time (each row a start at the mirrored catch pose, the score the holders caught in
one forward swing each, the palm speed and the impact loss): see ``bench/bench_gait.py`` for
what they do on the sweep's rows.
"""
from __future__ import annotations

import math
from typing import Sequence, Tuple

GAITS = ("continuous", "pumping")
CONTINUOUS, PUMPING = GAITS

#: Progress points of the trunk profile (u = 0 at the start of the swing, 1 at the catch pose).
FLOW_PROGRESS = (0.0, 0.25, 0.5, 0.75, 1.0)

#: (spacing / arm length, trunk angles phi_d at FLOW_PROGRESS in deg).  Negative: the hip
#: trails the shoulder.  Interpolated linearly in the spacing, held beyond the ends.
FLOW_TABLE: Tuple[Tuple[float, Tuple[float, ...]], ...] = (
    (1.5, (-7.7, 5.5, -19.9, 1.7, -27.6)),
    (1.6667, (-8.3, 2.9, -4.0, -3.5, -14.7)),
)


def flow_knots(distance_m: float, arm_length_m: float,
               table: Sequence[Tuple[float, Sequence[float]]] = FLOW_TABLE) -> Tuple[float, ...]:
    """The trunk profile (radians at FLOW_PROGRESS) for a holder ``distance_m`` away."""
    r = distance_m / arm_length_m
    if r <= table[0][0]:
        return tuple(math.radians(v) for v in table[0][1])
    for (r0, k0), (r1, k1) in zip(table[:-1], table[1:]):
        if r <= r1:
            f = (r - r0) / (r1 - r0)
            return tuple(math.radians(a + f * (b - a)) for a, b in zip(k0, k1))
    return tuple(math.radians(v) for v in table[-1][1])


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
