"""physics.live.LiveHandback: the live cache of an edited key-synchronous mid-level bake is the
hand-back re-simulation (physics.handback.resimulate) of the edit, bit for bit, however it is
filled; unedited it is the bake; a further edit keeps the frames up to the first step it can
change."""

import numpy as np
import pytest

import physics
from failing import FailsAt
from physics.handback import resimulate, run_keyed
from physics.live import LiveHandback
from physics.traverse import row_of_holders

PARAMS = physics.PrimateParams()
HOLDERS = row_of_holders(3, 0.9, start_xz=(0.0, 2.0))
START = physics.StartState(theta_h_deg=-50.0, shoulder_deg=(180.0, 120.0))
SETTINGS = physics.SimSettings()
FPS, N_FRAMES, SETTLE = 24.0, 96, 0.2   # a 4 s clip, as tests/physics/test_handback.py's bake


@pytest.fixture(scope="module")
def bake():
    return run_keyed(PARAMS, HOLDERS, START, max_duration_s=N_FRAMES / FPS, settle_s=SETTLE)


def _live(bake):
    return LiveHandback(bake, PARAMS, HOLDERS, SETTINGS, START, N_FRAMES, FPS, settle_s=SETTLE)


def _resim(bake, edited):
    return resimulate(bake, edited, PARAMS, HOLDERS, SETTINGS, max_duration_s=N_FRAMES / FPS,
                      sample_dt_s=1 / FPS, settle_s=SETTLE)


def _edited(curves, k, dv, hand):
    c = list(curves)
    c[hand] = c[hand].with_key_value(k, float(np.float32(c[hand].values[k] + dv)))
    return tuple(c)


def _key_after_first_grasp(bake, after_s=1.0):
    """(the first grasp at 0.75 s; a later edit keeps the re-simulations short)"""
    g1 = bake.trajectory.grasp_events()[0].time_s
    return int(np.flatnonzero(bake.curves[0].times_s > g1 + after_s)[0])


def _assert_is(live, bake, res):
    """Frames before the re-simulation's first sample: the bake's; from it: the re-simulation's
    (to the bit: qpos, qvel, grip)."""
    tr = res.trajectory
    j = np.rint(tr.time_s * FPS).astype(int)
    assert np.array_equal(j, np.arange(j[0], j[0] + j.size))      # (its samples are frames)
    assert live.error is None and live.valid == min(j[-1] + 1, N_FRAMES + 1)  # (both end together)
    n = live.valid - j[0]
    np.testing.assert_array_equal(live.qpos[:j[0]], bake.trajectory.qpos[:j[0]])
    np.testing.assert_array_equal(live.qvel[:j[0]], bake.trajectory.qvel[:j[0]])
    np.testing.assert_array_equal(live.qpos[j[0]:live.valid], tr.qpos[:n])
    np.testing.assert_array_equal(live.qvel[j[0]:live.valid], tr.qvel[:n])
    assert live.holding_hand[j[0]:live.valid] == list(tr.holding_hand[:n])
    assert live.state[j[0]:live.valid] == list(tr.state[:n])


def test_unedited_the_cache_is_the_bake(bake):
    live = _live(bake)
    assert live.ensure(N_FRAMES) and live.chunks_run == 0          # nothing simulated
    n = len(bake.trajectory.time_s)
    np.testing.assert_array_equal(live.qpos[:n], bake.trajectory.qpos)
    assert live.set_edit(bake.curves) is None and live.setup is None


def test_an_edit_is_the_handback_resimulation_bit_for_bit(bake):
    k = _key_after_first_grasp(bake)
    edited = _edited(bake.curves, k, 1.0, 1)
    live = _live(bake)
    first = live.set_edit(edited)
    res = _resim(bake, edited)
    assert res.handback_key == k + 1 and live.handback_time_s == res.handback_time_s
    # the frames up to the resume key stay the bake's
    assert first == int(np.searchsorted(live.steps, round(res.info["resume_time_s"] / live.dt), "right"))
    live.ensure(60)                      # a jump ahead
    chunks = live.chunks_run
    live.ensure(10)                      # scrubbing back reads the cache
    assert live.chunks_run == chunks and live.valid == 61
    live.ensure(N_FRAMES)
    _assert_is(live, bake, res)
    assert live.recomputed == [0, 0]
    # (the edit moved the motion after the hand-back)
    j = int(np.ceil(res.handback_time_s * FPS)) + 12
    assert np.abs(live.qpos[j] - bake.trajectory.qpos[j]).max() > 1e-3


def test_a_second_edit_keeps_the_frames_before_its_first_affected_step(bake):
    k = _key_after_first_grasp(bake, after_s=1.5)
    e1 = _edited(bake.curves, k, 1.0, 1)
    live = _live(bake)
    live.set_edit(e1)
    live.ensure(N_FRAMES)
    before = live.qpos.copy()
    h = live.setup.handback_key
    k_h = live.setup.k_h
    # a later key (after the first edit's hand-back): the run is the same up to that hand-back
    e2 = _edited(e1, h + 2, -0.5, 0)
    first = live.set_edit(e2)
    assert first == int(np.searchsorted(live.steps, k_h, side="right"))
    assert live.valid == first
    np.testing.assert_array_equal(live.qpos[:first], before[:first])
    live.ensure(N_FRAMES)
    _assert_is(live, bake, _resim(bake, e2))
    equal, different = live.recomputed
    assert equal > 0 and different == 0     # (the frames re-run below the kept ones: the same)
    # an earlier key: from its own resume key
    e3 = _edited(e2, k - 2, 0.3, 1)
    first = live.set_edit(e3)
    assert first == int(np.searchsorted(live.steps, live.setup.k_r, side="right"))
    live.ensure(N_FRAMES)
    _assert_is(live, bake, _resim(bake, e3))
    # the edits undone: the bake again, from the earliest resume key on
    assert live.set_edit(bake.curves) == first and live.setup is None
    n = len(bake.trajectory.time_s)
    np.testing.assert_array_equal(live.qpos[:n], bake.trajectory.qpos)


def test_an_edit_of_the_last_key_plays_the_animators_curves_to_the_end(bake):
    n = len(bake.curves[0])
    edited = _edited(bake.curves, n - 1, 0.5, 0)
    live = _live(bake)
    live.set_edit(edited)
    assert live.handback_time_s is None            # no key after it: no hand-back
    live.ensure(N_FRAMES)
    res = _resim(bake, edited)
    assert res.handback_time_s is None
    _assert_is(live, bake, res)


def test_the_preview_of_a_frame_in_the_animators_stretch_is_the_runs_frame(bake):
    """preview_qpos: the open-loop rollout of the animator's torques gives, bit for bit, the
    frame the run reaches later, from the resume key and from a run part-way through the
    stretch; past the hand-back (the controller plans there) it declines."""
    k = _key_after_first_grasp(bake)
    edited = _edited(bake.curves, k, 1.0, 1)
    live = _live(bake)
    first = live.set_edit(edited)
    s = live.setup
    stretch = [j for j in range(first, live.steps.size) if live.steps[j] <= s.k_h]
    assert len(stretch) >= 8
    previews = {j: live.preview_qpos(j) for j in stretch}
    assert live.valid == first and live.chunks_run == 0      # (nothing of the run moved)
    live.ensure(stretch[3])
    later = {j: live.preview_qpos(j) for j in stretch[4:]}   # (from where the run stands)
    beyond = int(np.searchsorted(live.steps, s.k_h, side="right"))
    assert live.preview_qpos(beyond) is None
    live.ensure(stretch[-1])
    for j, q in list(previews.items()) + list(later.items()):
        np.testing.assert_array_equal(q, live.qpos[j])
    assert np.abs(previews[stretch[-1]] - bake.trajectory.qpos[stretch[-1]]).max() > 1e-4


def test_played_frame_by_frame_or_in_jumps_the_handback_is_the_same(bake):
    """A run per frame (playing forward) and the missing frames in one run (jumps): the same
    cache, bit for bit, that of the hand-back re-simulation."""
    k = _key_after_first_grasp(bake)
    edited = _edited(bake.curves, k, 1.0, 1)
    res = _resim(bake, edited)
    played, jumped = _live(bake), _live(bake)
    played.set_edit(edited)
    jumped.set_edit(edited)
    for f in range(N_FRAMES + 1):
        played.ensure(f)
    for f in (30, 31, 75, N_FRAMES):
        jumped.ensure(f)
    assert jumped.chunks_run < 10 < played.chunks_run
    for live in (played, jumped):
        _assert_is(live, bake, res)
    assert played.valid == jumped.valid
    assert np.array_equal(played.qpos[:played.valid], jumped.qpos[:jumped.valid])


def test_a_failure_inside_a_jump_keeps_the_handbacks_frames_before_it(bake):
    """A hand-back run that fails inside a jump ahead keeps the frames before the failure and
    names the frame that failed, as playing forward frame by frame does."""
    k = _key_after_first_grasp(bake)
    edited = _edited(bake.curves, k, 1.0, 1)
    t_fail = float(bake.curves[0].times_s[k]) + 0.5

    def filled(asks):
        live = _live(bake)
        first = live.set_edit(edited)
        live._replay.controller = FailsAt(live._replay.controller, t_fail)
        for f in asks:
            live.ensure(f)
        return live, first

    ref, first = filled(range(N_FRAMES + 1))
    assert ref.error is not None and ref.error_frame == ref.valid
    assert first < ref.valid < N_FRAMES and abs(ref.valid / FPS - t_fail) <= 1.0 / FPS + 1e-9
    live, _ = filled((N_FRAMES,))
    assert live.error is not None and (live.valid, live.error_frame) == (ref.valid, ref.error_frame)
    assert np.array_equal(live.qpos[:ref.valid], ref.qpos[:ref.valid])
