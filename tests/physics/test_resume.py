"""Resuming a run from a recorded mid-run state (``Simulator.resume``): the continuation is the
same motion, grasps included, and bad states are refused by name."""
import numpy as np
import pytest

import physics
from physics import kinematics as kin
from test_impact import BAR, GENERIC, slow_point

PARAMS = physics.PrimateParams()
DT = physics.SimSettings().timestep_s


@pytest.fixture(scope="module")
def reference():
    """A swing that grasps holder 1 (then would go on to holder 2), torques on both shoulders,
    sampled at every step."""
    t_star, xz, _ = slow_point(PARAMS, GENERIC, "R", (0.3, 2.0), (0.4, 1.2))
    holders = physics.HolderLayout(positions_m=(BAR, xz, (xz[0] + 0.9, xz[1])))
    t = np.arange(0.0, t_star + 0.8, DT)
    torque = physics.SampledTorque(t, np.stack([0.3 * np.sin(3 * t), -0.2 * np.sin(2 * t)], axis=1))
    # the torque moves the grasp: find where this run grasps, then put holder 1 there
    probe = physics.Simulator(PARAMS, holders, start=GENERIC).run(torque, t_star + 0.8, sample_dt_s=DT)
    return holders, torque, probe


def test_resume_continues_the_same_motion(reference):
    holders, torque, ref = reference
    k = int(round(0.4 / DT))
    sim = physics.Simulator(PARAMS, holders)
    sim.resume(ref.qpos[k], ref.qvel[k], ref.time_s[k], ref.holding_hand[k], ref.holding_holder[k])
    assert sim.target == ref.holding_holder[k] + 1
    tail = sim.run(torque, ref.time_s[-1] - ref.time_s[k], sample_dt_s=DT)
    n = min(tail.time_s.size, ref.time_s.size - k)
    np.testing.assert_allclose(tail.time_s[:n], ref.time_s[k:k + n], atol=1e-9)
    # within 0.01 mm / 0.01 mrad: the resumed grip is anchored where the palm is, which the
    # stiff-but-soft grip lets sit a few tenths of a micrometre off the original anchor
    np.testing.assert_allclose(tail.qpos[:n], ref.qpos[k:k + n], atol=1e-5)
    # the events after the resume point are the reference's
    later = [(e.type, e.hand, e.holder, round(e.time_s, 6)) for e in ref.events if e.time_s > ref.time_s[k]]
    assert [(e.type, e.hand, e.holder, round(e.time_s, 6)) for e in tail.events] == later


def test_resume_after_a_grasp_holds_the_new_holder(reference):
    holders, torque, ref = reference
    grasps = ref.grasp_events()
    if not grasps:
        pytest.skip("the reference did not grasp")
    k = int(np.searchsorted(ref.time_s, grasps[0].time_s + 0.2))
    hand, holder = ref.holding_hand[k], ref.holding_holder[k]
    assert holder == 1 and hand == grasps[0].hand
    sim = physics.Simulator(PARAMS, holders)
    sim.resume(ref.qpos[k], ref.qvel[k], ref.time_s[k], hand, holder)
    assert sim.target == 2
    tail = sim.run(torque, 0.3, sample_dt_s=DT)
    np.testing.assert_allclose(tail.qpos[:-1], ref.qpos[k:k + tail.time_s.size - 1], atol=1e-5)
    palm = kin.palm_pos(tail.qpos, PARAMS, hand)
    assert np.abs(palm - palm[0]).max() < 1e-6  # the grip holds where the palm was


def test_pinned_qvel_rebuilds_the_shoulder_velocity(reference):
    _holders, _torque, ref = reference
    for k in (10, 150, 300):
        hand = ref.holding_hand[k]
        qvel = kin.pinned_qvel(ref.qpos[k], ref.qvel[k, 2:], PARAMS, hand)
        # the grip is stiff, not rigid: the held palm moves at a few micrometres per second
        np.testing.assert_allclose(qvel, ref.qvel[k], atol=1e-4)


def test_resume_refuses_a_state_that_does_not_fit(reference):
    holders, _torque, ref = reference
    sim = physics.Simulator(PARAMS, holders)
    q, v, t = ref.qpos[10], ref.qvel[10], ref.time_s[10]
    with pytest.raises(ValueError, match="palm is .* m from holder 1"):
        sim.resume(q, v, t, "L", 1)
    with pytest.raises(ValueError, match="holding_holder 7 is not one of the 3 holders"):
        sim.resume(q, v, t, "L", 7)
    with pytest.raises(ValueError, match="holding_hand must be 'L' or 'R'"):
        sim.resume(q, v, t, "X", 0)
    with pytest.raises(ValueError, match="non-finite"):
        sim.resume(np.where(np.arange(5) == 2, np.nan, q), v, t, "L", 0)
    bad = q.copy(); bad[4] = np.radians(300.0)
    with pytest.raises(ValueError, match="shoulder R = 300.0 deg is outside"):
        sim.resume(bad, v, t, "L", 0)


def test_sample_phase_puts_samples_on_the_frames_own_times(reference):
    """A run resumed at a frame whose time is off the step grid samples the frames' times."""
    holders, torque, ref = reference
    fps = 30.0                              # (frame times in thirds of a step: no rounding ties)
    frame_t = 10 / fps                      # 0.33333 s: between steps 166 and 167
    t0 = round(frame_t / DT) * DT           # the resumed state's step
    k = int(round(t0 / DT))
    sim = physics.Simulator(PARAMS, holders)
    sim.resume(ref.qpos[k], ref.qvel[k], t0, ref.holding_hand[k], ref.holding_holder[k])
    tail = sim.run(torque, 0.5, sample_dt_s=1 / fps, sample_phase_s=frame_t - t0)
    want = np.round((frame_t + np.arange(tail.time_s.size) / fps) / DT) * DT
    np.testing.assert_allclose(tail.time_s, want, atol=1e-9)
    with pytest.raises(ValueError, match="sample_phase_s must lie within half a step"):
        sim.run(torque, 0.1, sample_dt_s=1 / fps, sample_phase_s=0.01)
