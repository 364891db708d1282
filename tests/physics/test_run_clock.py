"""``Simulator.run(..., clock=(t0_s, k0))``: a run paused and continued on the continuous run's
clock gives the uninterrupted run's states and times to the bit (physics/live.py relies on it),
and an open-loop source with ``clock`` is refused."""
import numpy as np
import pytest

import physics
from physics.traverse import row_of_holders

PARAMS = physics.PrimateParams()
HOLDERS = row_of_holders(3, 0.9, start_xz=(0.0, 2.0))
START = physics.StartState(theta_h_deg=-50.0, shoulder_deg=(180.0, 120.0))


def _pd(t_s, sim):
    """A memoryless source (the same torque whenever it is asked at the same state and time)."""
    q, qd = sim.data.qpos[3:5], sim.data.qvel[3:5]
    return (30.0 * (2.8 - q[0]) - 3.0 * qd[0] + 2.0 * np.sin(3.0 * t_s),
            30.0 * (1.2 - q[1]) - 3.0 * qd[1])


def test_a_paused_run_continued_on_the_clock_is_the_whole_run():
    whole = physics.Simulator(PARAMS, HOLDERS, start=START).run(_pd, 2.0)
    sim = physics.Simulator(PARAMS, HOLDERS, start=START)
    first = sim.run(_pd, 1.2)
    k0 = len(first.time_s) - 1
    rest = sim.run(_pd, 0.8, clock=(0.0, k0))
    assert np.array_equal(first.time_s, whole.time_s[:k0 + 1])
    assert np.array_equal(rest.time_s, whole.time_s[k0:])          # the continuous clock
    assert np.array_equal(rest.qpos, whole.qpos[k0:])
    assert np.array_equal(rest.qvel, whole.qvel[k0:])


def test_clock_is_refused_for_an_open_loop_source():
    sim = physics.Simulator(PARAMS, HOLDERS, start=START)
    with pytest.raises(ValueError, match="clock"):
        sim.run(np.zeros((101, 2)), 0.2, clock=(0.0, 10))


def test_sample_at_takes_integer_steps_alone():
    """``sample_at``: the states at those steps exactly; non-integer steps (which would be
    truncated) and a sample_dt_s beside it (which would be ignored) are refused."""
    sim = physics.Simulator(PARAMS, HOLDERS, start=START)
    whole = physics.Simulator(PARAMS, HOLDERS, start=START).run(_pd, 0.1)
    tr = sim.run(_pd, 0.1, sample_at=np.array([0, 7, 30, 50]))
    assert np.array_equal(tr.qpos, whole.qpos[[0, 7, 30, 50]])
    for kwargs in ({"sample_at": [0, 1.9]}, {"sample_at": [0, 2], "sample_dt_s": 0.01}):
        with pytest.raises(ValueError, match="sample_at must be integer steps"):
            physics.Simulator(PARAMS, HOLDERS, start=START).run(_pd, 0.1, **kwargs)
