"""Seeded random rows of holders, as in a canopy (issue 12): each gap uniform in a spacing range
(the distance along the line joining two holders), each step rising or falling at an angle
uniform within +-``max_step_deg``.  The ricochetal bench's rows (spacing 1.2-2.0 m, +-15 deg, the
ranges of Reda et al. 2022's test terrains) and *Add Brachiation Holders*' Canopy preset are
made here.  No bpy.
"""
from __future__ import annotations

import math
from typing import List, Tuple

import numpy as np

#: the ricochetal bench's ranges (Reda et al. 2022: handholds 1-2 m apart, heights within 15 deg)
SPACING_M = (1.2, 2.0)
MAX_STEP_DEG = 15.0


def canopy_points(rng: np.random.Generator, count: int, spacing_m: Tuple[float, float] = SPACING_M,
                  max_step_deg: float = MAX_STEP_DEG
                  ) -> Tuple[List[Tuple[float, float]], np.ndarray, np.ndarray]:
    """``count`` holder centres from (0, 0) along +x: ``(points, gaps_m, step_angles_deg)``.
    ValueError for a range that is not ``0 < min <= max`` or an angle outside 0..89 deg."""
    lo, hi = (float(v) for v in spacing_m)
    if not (int(count) >= 1 and math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise ValueError(f"canopy: need count >= 1 and 0 < spacing min <= max, got {count}, "
                         f"{spacing_m}")
    if not (math.isfinite(max_step_deg) and 0.0 <= max_step_deg < 90.0):
        raise ValueError(f"canopy: max_step_deg must lie in 0..89, got {max_step_deg!r}")
    gaps = rng.uniform(lo, hi, size=int(count) - 1)
    angles = rng.uniform(-max_step_deg, max_step_deg, size=int(count) - 1)
    pts = [(0.0, 0.0)]
    for d, a in zip(gaps, np.radians(angles)):
        x, z = pts[-1]
        pts.append((x + d * math.cos(a), z + d * math.sin(a)))
    return pts, gaps, angles
