"""physics/canopy.py: the seeded canopy rows (the ricochetal bench's and Add Holders' Canopy)."""
import math

import numpy as np
import pytest

from physics.canopy import canopy_points


def test_gaps_and_steps_within_their_ranges_and_seeded():
    pts, gaps, angles = canopy_points(np.random.default_rng(12), 40, (1.2, 2.0), 15.0)
    assert len(pts) == 40 and pts[0] == (0.0, 0.0)
    for (a, b), g, s in zip(zip(pts, pts[1:]), gaps, angles):
        assert math.dist(a, b) == pytest.approx(g) and 1.2 <= g <= 2.0
        assert math.degrees(math.atan2(b[1] - a[1], b[0] - a[0])) == pytest.approx(s)
        assert abs(s) <= 15.0 and b[0] > a[0]
    assert gaps.std() > 0.1 and np.abs(angles).max() > 10.0  # random, not constant
    again, _, _ = canopy_points(np.random.default_rng(12), 40, (1.2, 2.0), 15.0)
    assert again == pts


@pytest.mark.parametrize("count, spacing, step, words", [
    (0, (1.2, 2.0), 15.0, "count >= 1"), (5, (2.0, 1.2), 15.0, "spacing min <= max"),
    (5, (0.0, 1.0), 15.0, "0 < spacing"), (5, (1.0, 2.0), 90.0, "max_step_deg must lie"),
    (5, (1.0, float("nan")), 15.0, "spacing min <= max"),
])
def test_bad_ranges_are_refused(count, spacing, step, words):
    with pytest.raises(ValueError, match=words):
        canopy_points(np.random.default_rng(0), count, spacing, step)
