"""physics.live.LiveRun: the per-frame cache is the bake's run, bit for bit, however it is filled
(frame by frame, by jumps, after edits), keeps what an edit cannot affect, and survives a
failed step."""
import numpy as np
import pytest

import physics
from failing import FailsAt
from physics.live import LiveClosedLoop, LiveRun, frame_steps
from physics.midlevel import MidLevelController, MidLevelParams
from physics.simulator import ROLLOUT_CHUNK
from physics.traverse import run_traverse, settle_stop

PARAMS = physics.PrimateParams()
START = physics.StartState(theta_h_deg=-40.0)
# holder 1 where this torque brings the right palm to rest: the run grasps at t = 2.644 s
HOLDERS = physics.HolderLayout(((0.0, 0.0), (0.861, -0.794), (1.761, -0.794), (2.66, -0.794)))
FPS = 24.0
N_FRAMES = 96  # 4 s
SETTINGS = physics.SimSettings()


def _close(a, b):
    """Live frames against a fresh bake: equal to the bit (the issue asks within 1e-9 in the joint
    coordinates; a tolerance hid a restore that dropped the solver's warm start after a grasp
    inside a chunk, 2e-9 rad off after 10 s and growing with the swing)."""
    np.testing.assert_array_equal(a, b)

def _plan(scale=1.0):
    nsteps, _ = frame_steps(N_FRAMES, FPS, SETTINGS.timestep_s)
    t = np.arange(nsteps + 1) * SETTINGS.timestep_s
    return t, scale * np.stack([1.5 * np.sin(3 * t), -1.2 * np.sin(2 * t)], axis=1)


def _bake(plan):
    t, _ = _plan()
    torque = physics.SampledTorque(t, plan)
    return physics.Simulator(PARAMS, HOLDERS, SETTINGS, START).run(
        torque, N_FRAMES / FPS, sample_dt_s=1 / FPS)


@pytest.fixture(scope="module")
def reference():
    _t, plan = _plan()
    ref = _bake(plan)
    assert [e.type for e in ref.events][:1] == ["grasp"]  # the clip crosses a grasp
    return plan, ref


def test_frame_steps_are_the_bakes_samples(reference):
    _plan_, ref = reference
    nsteps, steps = frame_steps(N_FRAMES, FPS, SETTINGS.timestep_s)
    assert steps.size == N_FRAMES + 1 == ref.time_s.size
    np.testing.assert_array_equal(steps, np.round(ref.time_s / SETTINGS.timestep_s).astype(int))
    assert nsteps == steps[-1]


def test_frame_by_frame_equals_the_bake(reference):
    plan, ref = reference
    live = LiveRun(PARAMS, HOLDERS, SETTINGS, START, N_FRAMES, FPS, plan)
    for j in range(N_FRAMES + 1):
        assert live.ensure(j)
    assert live.complete and live.error is None
    _close(live.qpos, ref.qpos)   # (the rollout chunks of a bake carry the solver warm start)
    _close(live.qvel, ref.qvel)
    assert live.holding_hand == list(ref.holding_hand)
    np.testing.assert_array_equal(live.holding_holder, ref.holding_holder)
    # one chunk per bake chunk (plus the one the grasp cuts short), not one per frame
    assert live.chunks_run <= N_FRAMES / FPS / SETTINGS.timestep_s / ROLLOUT_CHUNK + 2


def test_a_jump_simulates_only_up_to_the_frame(reference):
    plan, ref = reference
    live = LiveRun(PARAMS, HOLDERS, SETTINGS, START, N_FRAMES, FPS, plan)
    assert live.ensure(30)
    assert 31 <= live.valid < N_FRAMES + 1
    _close(live.qpos[:live.valid], ref.qpos[:live.valid])
    assert np.isnan(live.qpos[live.valid:]).all()
    assert live.frame_state(30)["holding_hand"] == ref.holding_hand[30]
    with pytest.raises(IndexError):
        live.frame_state(live.valid)


def test_an_edit_keeps_the_frames_before_and_equals_a_fresh_bake_after(reference):
    plan, ref = reference
    live = LiveRun(PARAMS, HOLDERS, SETTINGS, START, N_FRAMES, FPS, plan)
    live.ensure(N_FRAMES)
    edited = plan.copy()
    m = 50                                   # frame of the edit
    p = int(round(m / FPS / SETTINGS.timestep_s))
    edited[p:] += 0.8
    assert live.set_plan(edited) == p
    first = live.first_frame_after_step(p)
    assert first == m + 1                      # frame m's state is from before the change
    assert live.valid <= first                 # everything after is stale ...
    before = live.qpos[:live.valid].copy()
    _close(before, ref.qpos[:live.valid])  # ... and before is kept
    assert live.valid >= first - ROLLOUT_CHUNK * SETTINGS.timestep_s * FPS - 1
    live.ensure(N_FRAMES)
    fresh = _bake(edited)
    _close(live.qpos, fresh.qpos)
    _close(live.qpos[:first], ref.qpos[:first])
    assert np.abs(live.qpos[first + 5:] - ref.qpos[first + 5:]).max() > 1e-3  # it did change
    assert live.set_plan(edited) is None       # the same torques again: nothing to redo


def test_set_plan_from_a_step_and_an_edit_before_the_grasp(reference):
    plan, ref = reference
    live = LiveRun(PARAMS, HOLDERS, SETTINGS, START, N_FRAMES, FPS, plan)
    live.ensure(N_FRAMES)
    p = 700                                   # 1.4 s, before the grasp at 2.644 s
    tail = plan[p:] * 0.9
    assert live.set_plan(tail, from_step=p) == p
    live.ensure(N_FRAMES)
    edited = plan.copy()
    edited[p:] = tail
    fresh = _bake(edited)
    _close(live.qpos, fresh.qpos)
    assert [g.hand for g in fresh.grasp_events()] == ["R"] or not fresh.grasp_events()


def test_a_failed_step_keeps_the_good_frames(reference):
    plan, ref = reference
    live = LiveRun(PARAMS, HOLDERS, SETTINGS, START, N_FRAMES, FPS, plan)
    bad = plan.copy()
    bad[1200:] = np.nan                        # MuJoCo refuses a NaN torque
    live.set_plan(bad)
    assert not live.ensure(N_FRAMES)
    assert live.error and "torque" in live.error
    good = live.valid
    assert 0 < good <= live.first_frame_after_step(1200)
    assert live.error_frame is not None and live.error_frame >= good - 1
    _close(live.qpos[:good], ref.qpos[:good])
    assert not live.ensure(N_FRAMES) and live.valid == good   # stays stopped until a change
    live.set_plan(plan)                                          # fixed: runs on
    assert live.ensure(N_FRAMES) and live.error is None
    _close(live.qpos, ref.qpos)


def test_free_swing_without_plan():
    live = LiveRun(PARAMS, HOLDERS, SETTINGS, START, 24, FPS)
    live.ensure(24)
    ref = physics.Simulator(PARAMS, HOLDERS, SETTINGS, START).run(None, 1.0, sample_dt_s=1 / FPS)
    _close(live.qpos, ref.qpos)
    with pytest.raises(ValueError, match="plan must have shape"):
        LiveRun(PARAMS, HOLDERS, SETTINGS, START, 24, FPS, np.zeros((3, 2)))


def test_the_closed_loop_cache_is_the_mid_level_traverse():
    """LiveClosedLoop fills frame by frame and gives the continuous run's states exactly."""
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (1.8, 0.0)))
    n_frames, settle = 24 * 8, 1.0
    ref, stats = run_traverse(PARAMS, holders, START, MidLevelParams(), SETTINGS,
                              max_duration_s=n_frames / FPS, sample_dt_s=1 / FPS, settle_s=settle)
    assert stats["success"] and ref.time_s[-1] < n_frames / FPS - 1.0   # it ends by settling
    ctrl = MidLevelController(PARAMS, holders, MidLevelParams(), SETTINGS)
    done_at = [None]

    def stop(sim, time_s):              # run_traverse's stop test (its run's clock: time_s)
        if ctrl.failure is not None:
            return True
        if ctrl.done or sim.target is None:
            if done_at[0] is None:
                done_at[0] = time_s
            return time_s - done_at[0] >= settle
        return False
    live = LiveClosedLoop(PARAMS, holders, SETTINGS, START, n_frames, FPS, ctrl, stop)
    assert live.ensure(40) and live.valid == 41
    live.ensure(n_frames)
    assert live.ended and live.complete
    n = len(ref.time_s)
    assert live.valid == n
    _close(live.qpos[:n], ref.qpos)
    assert live.state[:n] == list(ref.state)
    assert live.holding_hand[:n] == list(ref.holding_hand)


@pytest.mark.parametrize("asks", [None, (40, 41, 95, 10, 24 * 8)], ids=["frame-by-frame", "jumps"])
def test_the_closed_loop_cache_is_the_same_however_it_is_filled(asks):
    """Played frame by frame (a run per frame) or jumped ahead (the missing frames in one run):
    the same states, bit for bit, those of the continuous traverse, ending at its stop frame;
    a jump is one run."""
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (1.8, 0.0)))
    n_frames, settle = 24 * 8, 1.0
    ref, _stats = run_traverse(PARAMS, holders, START, MidLevelParams(), SETTINGS,
                               max_duration_s=n_frames / FPS, sample_dt_s=1 / FPS, settle_s=settle)
    ctrl = MidLevelController(PARAMS, holders, MidLevelParams(), SETTINGS)
    stop_test = settle_stop(ctrl, settle)
    live = LiveClosedLoop(PARAMS, holders, SETTINGS, START, n_frames, FPS, ctrl,
                          lambda sim, _t: stop_test(sim))
    for f in (range(n_frames + 1) if asks is None else asks):
        live.ensure(f)
        assert live.valid > min(f, len(ref.time_s) - 1)
    if asks is not None:
        assert live.chunks_run == 4      # 0 -> 40, 41, 95 and the rest (10: from the cache)
    n = len(ref.time_s)
    assert live.ended and live.valid == n
    assert np.array_equal(live.qpos[:n], ref.qpos) and np.array_equal(live.qvel[:n], ref.qvel)
    assert live.state[:n] == list(ref.state)


@pytest.mark.parametrize("asks", [None, (59,), (10, 59)], ids=["frame-by-frame", "one-jump", "two-jumps"])
def test_a_failure_inside_a_jump_keeps_the_frames_before_it(asks):
    """A run that fails inside a jump ahead keeps the frames before the failure and names the
    frame that failed, as playing forward frame by frame does (a jump used to keep none of them
    and name its first frame)."""
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (1.8, 0.0)))
    n_frames = 60

    def filled(asks):
        ctrl = FailsAt(MidLevelController(PARAMS, holders, MidLevelParams(), SETTINGS), 1.0)
        live = LiveClosedLoop(PARAMS, holders, SETTINGS, START, n_frames, FPS, ctrl)
        for f in asks:
            live.ensure(f)
        return live

    ref = filled(range(n_frames))
    # frames 0 .. 23 are before 1 s; frame 24's step is the first NaN torque
    assert ref.error is not None and ref.valid == ref.error_frame == round(1.0 * FPS)
    live = filled(range(n_frames) if asks is None else asks)
    assert live.error is not None
    assert (live.valid, live.error_frame) == (ref.valid, ref.error_frame)
    n = ref.valid
    assert np.array_equal(live.qpos[:n], ref.qpos[:n]) and np.array_equal(live.qvel[:n], ref.qvel[:n])
