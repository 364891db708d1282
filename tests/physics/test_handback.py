"""Key-synchronous bake and hand-back re-simulation (physics/handback.py, issue 9)."""
import numpy as np
import pytest

import physics
from physics.curve_fit import keys_to_sampled_torque
from physics.handback import MIN_GAP_S, edited_keys, resimulate, run_keyed
from physics.traverse import row_of_holders

PARAMS = physics.PrimateParams()
HOLDERS = row_of_holders(3, 0.9, start_xz=(0.0, 2.0))
START = physics.StartState(theta_h_deg=-50.0, shoulder_deg=(180.0, 120.0))
DT = physics.SimSettings().timestep_s


@pytest.fixture(scope="module")
def bake():
    return run_keyed(PARAMS, HOLDERS, START, max_duration_s=4.0, settle_s=0.2)


def _replay(curves, duration, start=START):
    steps = np.arange(int(round(duration / DT)) + 1) * DT
    sim = physics.Simulator(PARAMS, HOLDERS, start=start)
    return sim.run(keys_to_sampled_torque(curves, steps), duration, sample_dt_s=1 / 24)


def test_keys_are_sparse_and_shared(bake):
    kt = bake.curves[0].times_s
    assert np.array_equal(kt, bake.curves[1].times_s)
    gaps = np.diff(kt)
    assert gaps.min() >= 0.5 * MIN_GAP_S - 1e-9  # (a catch may come half a gap early)
    assert bake.keys_per_second() <= 4.0


def test_curves_hold_what_the_physics_applied(bake):
    for j, c in enumerate(bake.curves):
        lim = PARAMS.torque_limit_nm  # (the physics clips any curve to the torque limit)
        u = np.clip(c.evaluate(bake.step_times_s), -lim, lim)
        assert np.array_equal(u, bake.step_torques_nm[:, j])
        # float32 like Blender's keys
        assert np.array_equal(c.values, c.values.astype(np.float32).astype(float))


def test_open_loop_replay_reproduces_the_bake(bake):
    tr = bake.trajectory
    rp = _replay(bake.curves, float(tr.time_s[-1]))
    n = min(len(rp.time_s), len(tr.time_s))
    # bit for bit (the bake steps one by one, the replay goes through mujoco.rollout in chunks,
    # the solver's warm start carried across them; the curves evaluate per time)
    assert np.array_equal(rp.qpos[:n], tr.qpos[:n]) and np.array_equal(rp.qvel[:n], tr.qvel[:n])
    assert [e.holder for e in rp.grasp_events()] == [e.holder for e in tr.grasp_events()]


def test_edit_detection(bake):
    c = bake.curves
    assert edited_keys(c, c) is None
    e = (c[0].with_key_value(3, c[0].values[3] + 1.0), c[1])
    assert edited_keys(c, e) == (3, 3)


def _edited(bake, k, dv, hand=0):
    c = list(bake.curves)
    c[hand] = c[hand].with_key_value(k, float(np.float32(c[hand].values[k] + dv)))
    return tuple(c)


def test_open_loop_resimulation_matches_a_replay_from_the_start(bake):
    k = len(bake.curves[0]) // 2
    edited = _edited(bake, k, 1.0)
    tr = bake.trajectory
    ol = resimulate(bake, edited, PARAMS, HOLDERS, max_duration_s=float(tr.time_s[-1]),
                    settle_s=0.2, handback=False)
    full = _replay(edited, float(tr.time_s[-1]))
    ht = ol.trajectory
    i0 = int(np.argmin(np.abs(full.time_s - ht.time_s[0])))
    assert abs(full.time_s[i0] - ht.time_s[0]) < 1e-9
    # bit for bit where both sampled the same step (a frame half way between two steps may be
    # sampled on either side of the tie)
    n = min(len(ht.time_s), len(full.time_s) - i0)
    same = np.abs(full.time_s[i0:i0 + n] - ht.time_s[:n]) < 1e-9
    assert same.sum() > 0.8 * n
    assert np.array_equal(full.qpos[i0:i0 + n][same], ht.qpos[:n][same])
    # the edit moved the palm (an open loop edit of 1 N m shows)
    j0 = int(np.argmin(np.abs(tr.time_s - ht.time_s[0])))
    m = min(len(ht.time_s), len(tr.time_s) - j0)
    assert np.abs(tr.palm_pos_m[j0:j0 + m] - ht.palm_pos_m[:m]).max() > 1e-3


def test_handback_keeps_the_edited_keys_and_bakes_the_rest(bake):
    k = len(bake.curves[0]) // 2
    edited = _edited(bake, k, 1.0, hand=1)
    hb = resimulate(bake, edited, PARAMS, HOLDERS, max_duration_s=6.0, settle_s=0.2)
    assert hb.resume_key == k - 1 and hb.handback_key == k + 1
    h = hb.handback_key
    for e, c in zip(edited, hb.curves):
        assert np.array_equal(e.times_s[:h + 1], c.times_s[:h + 1])
        assert np.array_equal(e.values[:h + 1], c.values[:h + 1])
        assert np.array_equal(e.left_handles[:h + 1], c.left_handles[:h + 1])
        assert np.array_equal(e.right_handles[:h], c.right_handles[:h])
    # what the physics applied is what the curves say, across the stretch and after
    lim = PARAMS.torque_limit_nm
    for j, c in enumerate(hb.curves):
        u = np.clip(c.evaluate(hb.step_times_s), -lim, lim)
        assert np.abs(u - hb.step_torques_nm[:, j]).max() < 1e-9
    assert hb.step_times_s[0] == pytest.approx(bake.curves[0].times_s[k - 1], abs=1e-12)


def test_unchanged_curves_are_refused(bake):
    with pytest.raises(ValueError, match="no key was edited"):
        resimulate(bake, bake.curves, PARAMS, HOLDERS)


def test_controller_memory_comparison(bake):
    import copy
    from physics.handback import _same_memory
    c = bake.controller
    twin = copy.deepcopy(c)
    assert _same_memory(c, twin)
    twin.energy_j = c.energy_j + 1e-12  # one bit of the memory differs: not the same
    assert not _same_memory(c, twin)


def test_handback_reports_how_close_it_came_to_the_bake(bake):
    k = len(bake.curves[0]) // 2
    hb = resimulate(bake, _edited(bake, k, 1.0), PARAMS, HOLDERS, max_duration_s=6.0, settle_s=0.2)
    # a 1 N m edit moves the motion for good: no key after the hand-back meets the bake's state
    assert hb.info["coincide_time_s"] is None
    assert hb.info["closest_to_bake"] > 1e-9
