"""The continuous gait of the mid level (physics/gait.py, issue 11): a holder per forward swing,
a mid-run state resumed continues the same way, and the pumping gait still crosses its rows."""
import math

import numpy as np
import pytest

import physics
from physics import gait
from physics.curve_fit import fit_torques, keys_to_sampled_torque
from physics.midlevel import MidLevelController, MidLevelParams
from physics.swing_states import angular_momentum
from physics.traverse import row_of_holders, run_traverse

PARAMS = physics.PrimateParams()
SETTINGS = physics.SimSettings()


@pytest.fixture(scope="module")
def flowing():
    """8 holders 0.9 m apart from rest with the continuous gait, every step."""
    holders = row_of_holders(8, 0.9)
    ctrl = MidLevelController(PARAMS, holders, MidLevelParams(gait=gait.CONTINUOUS))
    traj, st = run_traverse(PARAMS, holders, None, ctrl.mid, SETTINGS, max_duration_s=60.0,
                            sample_dt_s=SETTINGS.timestep_s, controller=ctrl)
    return holders, traj, st, ctrl


def test_the_default_gait_is_continuous_and_pumping_is_a_choice():
    assert MidLevelParams().gait == gait.CONTINUOUS
    assert MidLevelParams(gait=gait.PUMPING).gait == gait.PUMPING
    with pytest.raises(ValueError, match="gait must be one of"):
        MidLevelParams(gait="ricochet")


def test_a_row_is_crossed_a_holder_per_forward_swing(flowing):
    holders, traj, st, ctrl = flowing
    assert st["success"], st["failure"]
    assert st["holders_reached"] == list(range(1, 8))
    # from the second holder on: one forward swing each, at a gibbon's swing period
    # (0.83-0.95 s measured, Preuschoft & Demes via Bertram et al. 1999)
    assert st["forward_swings_later"] == [1] * 6
    times = [e.time_s for e in traj.grasp_events()]
    per_holder = np.diff(times)
    assert np.all((per_holder > 0.8) & (per_holder < 1.0)), per_holder
    # the body keeps moving forward through every catch: the angular momentum about the new
    # holder, which the grip passes on, is positive a few steps after it
    for e in traj.grasp_events()[1:]:
        k = int(np.searchsorted(traj.time_s, e.time_s)) + 5
        assert angular_momentum(traj.qpos[k], traj.qvel[k], PARAMS, traj.holder_xz[e.holder]) > 0.0
        assert e.palm_speed_m_s < 1.0 and e.kinetic_energy_lost_j < 1.0
    # limits held (the shoulder stop is a soft constraint: within 0.02 rad)
    lo, hi = PARAMS.shoulder_range_rad
    assert traj.qpos[:, 3:5].min() >= lo - 0.02 and traj.qpos[:, 3:5].max() <= hi + 0.02
    assert ctrl.peak_joint_speed_rad_s <= PARAMS.max_joint_speed_rad_s
    assert np.abs(traj.torque_nm).max() <= PARAMS.torque_limit_nm + 1e-9
    # it brakes and hangs at the last holder
    assert traj.state[-1] == "HANG" and traj.holding_holder[-1] == 7
    assert ctrl.flow_swings >= 7
    assert ctrl.flow_fallbacks == 0  # every flat holder's goal is within the flow's reach


def test_the_released_arm_is_under_control(flowing):
    """After each release the free arm is driven (aimed at the next holder), not left limp:
    it never runs faster than the commanded joint-speed cap allows."""
    _holders, traj, _st, ctrl = flowing
    first = traj.grasp_events()[0].time_s
    after = traj.time_s > first
    assert np.abs(traj.qvel[after, 3:5]).max() <= ctrl.mid.max_joint_speed_rad_s + 1.0


def test_a_resumed_mid_run_state_continues_the_same_way(flowing):
    holders, traj, st, _ctrl = flowing
    grasps = traj.grasp_events()
    k = int(np.searchsorted(traj.time_s, grasps[2].time_s + 0.3))  # mid-swing under holder 3
    hand, holder = traj.holding_hand[k], int(traj.holding_holder[k])
    assert holder == 3
    sim = physics.Simulator(PARAMS, holders, SETTINGS)
    sim.resume(traj.qpos[k], traj.qvel[k], traj.time_s[k], hand, holder)
    ctrl = MidLevelController(PARAMS, holders, MidLevelParams(gait=gait.CONTINUOUS))
    tail = sim.run(ctrl, traj.time_s[-1] - traj.time_s[k], sample_dt_s=SETTINGS.timestep_s)
    later = [(e.holder, e.hand) for e in grasps if e.time_s > traj.time_s[k]]
    assert [(e.holder, e.hand) for e in tail.grasp_events()] == later
    # the same catches at the same times (within 10 ms: the fresh controller's torque filter
    # starts from the first torque, not from the last step's)
    t_ref = [e.time_s for e in grasps if e.time_s > traj.time_s[k]]
    np.testing.assert_allclose([e.time_s for e in tail.grasp_events()], t_ref, atol=0.01)
    n = min(tail.time_s.size, traj.time_s.size - k, int(0.5 / SETTINGS.timestep_s))
    assert np.abs(tail.qpos[:n, :2] - traj.qpos[k:k + n, :2]).max() < 0.01


def test_the_pumping_gait_still_crosses_its_rows():
    mid = MidLevelParams(gait=gait.PUMPING)
    for offsets in ((), (15.0, -15.0, 15.0, -15.0, 15.0)):
        traj, st = run_traverse(PARAMS, row_of_holders(6, 0.9, offsets), None, mid, SETTINGS,
                                max_duration_s=90.0, sample_dt_s=0.02)
        assert st["success"], (offsets, st["failure"])
        assert all(n <= 7 for n in st["forward_swings_later"])
        # the paper's catch at the top of the swing: the body swings back after most catches
        assert max(st["forward_swings_later"]) >= 2


def test_a_flow_out_of_reach_pumps_instead_and_crosses_what_pumping_crosses():
    """The fallback (physics/midlevel.py addition 7): on a +15 deg staircase at 0.8 m (6 holders
    from rest, the default 240 deg range) every up-step after an up-step asks more energy than a
    flowing swing brings (the shortfall against its goal above ``flow_max_shortfall_j``).  After
    those catches the controller pumps with the paper's states from the catch on, and the row is
    crossed sooner than by the pumping gait (measured with the 240 deg profile of 2026-12-17 and
    the shoulder kept off its stop: last grasp at 34.1 s, 4 fallbacks, 4 forward swings per later
    holder; pumping 42.6 s, 5 each).  Trying the flow at every catch is slower here (36.0 s,
    4 / 5 / 4 / 4); both take 0.00 J at the shoulder stops (before the stop was kept off, 37.1 s
    with 12.7 J and 35.1 s with 26.5 J)."""
    holders = row_of_holders(6, 0.8, (15.0,) * 5)
    last = {}
    for name, mid in (("pumping", MidLevelParams(gait=gait.PUMPING)),
                      ("continuous", MidLevelParams(gait=gait.CONTINUOUS)),
                      ("always flow", MidLevelParams(gait=gait.CONTINUOUS, flow_max_shortfall_j=0.0))):
        ctrl = MidLevelController(PARAMS, holders, mid)
        traj, st = run_traverse(PARAMS, holders, None, mid, SETTINGS, max_duration_s=50.0,
                                sample_dt_s=0.02, controller=ctrl)
        assert st["success"], (name, st["failure"])
        assert st["holders_reached"] == [1, 2, 3, 4, 5]
        assert max(st["palm_speeds_m_s"]) < SETTINGS.grasp_max_speed_m_s
        last[name] = traj.grasp_events()[-1].time_s
        if name == "continuous":
            assert ctrl.flow_fallbacks >= 2, ctrl.flow_fallbacks
            assert max(st["forward_swings_later"]) <= 5, st["forward_swings_later"]
        elif name == "always flow":
            assert ctrl.flow_fallbacks == 0
        assert -traj.energy_unaccounted_j() < 0.05, (name, traj.energy_unaccounted_j())
    assert last["continuous"] < last["pumping"] and last["always flow"] < last["pumping"], last


def test_profiles_from_the_geometry():
    k9 = gait.flow_knots(0.9, PARAMS)
    assert k9 == pytest.approx([math.radians(v) for v in gait.flow_table(240.0)[0][1]])
    assert gait.flow_knots(0.8, PARAMS) == k9  # held below the first entry
    assert gait.flow_knots(1.0, PARAMS) == k9  # the 0.9 m profile serves up to 1.02 m at 240 deg
    assert gait.flow_knots(1.05, PARAMS) is None  # beyond: the pumping gait
    wide = PARAMS.with_overrides(shoulder_max_deg=270.0)
    assert gait.flow_knots(1.2, wide) is None
    mid = gait.flow_knots(0.95, wide)
    assert all(min(a, b) - 1e-12 <= m <= max(a, b) + 1e-12
               for a, b, m in zip(gait.flow_knots(0.9, wide), gait.flow_knots(1.0, wide), mid))
    # the swing under a holder starts where the catch pose left the holding arm: on a flat row
    # the mirror image of the next catch
    xz = np.array(row_of_holders(3, 0.9).positions_m)
    th_c = physics.midlevel.grasp_pose(PARAMS, xz[1], xz[2])[0]
    assert gait.swing_start_angle(PARAMS, xz, 1, th_c) == pytest.approx(-th_c)
    q, rate = gait.flow_trunk_target(0.0, 1.0, -th_c, th_c, k9)
    assert q == pytest.approx(math.pi - k9[2])


def test_the_profile_is_raised_per_holder_off_the_shoulder_stop():
    """Issue 11 at 240 deg: on a rising holder (0.9 m, +15 deg) the grasp pose's holding
    shoulder is past the stop when upright (243.6 deg), so the flat profile's last angle
    (-8.6 deg, the trunk trailing) would drive it into the stop; the per-holder profile raises
    the knots so that the shoulder's target stays at most the mid level's ``joint_margin_deg`` inside the
    stop all along the swing.  On a flat 0.9 m row it is unchanged."""
    q_max = PARAMS.shoulder_range_rad[1] - math.radians(MidLevelParams().joint_margin_deg)
    k9 = gait.flow_knots(0.9, PARAMS)
    flat = np.array(row_of_holders(3, 0.9).positions_m)
    th_c = gait.grasp_pose(PARAMS, flat[1], flat[2])[0]
    assert gait.flow_stop_knots(k9, -th_c, th_c, q_max) == k9
    rising = np.array(row_of_holders(3, 0.9, (-15.0, 15.0)).positions_m)
    th_c = gait.grasp_pose(PARAMS, rising[1], rising[2])[0]
    assert math.degrees(th_c) + 180.0 > PARAMS.shoulder_max_deg  # upright would be past the stop
    th_0 = gait.swing_start_angle(PARAMS, rising, 1, th_c)
    raised = gait.flow_stop_knots(k9, th_0, th_c, q_max)
    assert raised[-1] > k9[-1] and raised[-1] > 0.0  # the trunk forward of upright at the catch
    assert all(r >= k for r, k in zip(raised, k9))
    for th in np.linspace(th_0, th_c, 50):  # all the way to the catch pose
        assert gait.flow_trunk_target(th, 1.0, th_0, th_c, raised)[0] <= q_max + 1e-9


def _stop_energy_j(traj):
    return max(0.0, -traj.energy_unaccounted_j())


def test_rising_holders_at_240_deg_are_taken_off_the_shoulder_stop():
    """Issue 11 at the default 240 deg range: holders alternating +-15 deg from rest with the
    continuous gait.  At 0.85 m (the row ``FLOW_DROP_SHARES`` was fitted on) every later holder
    is taken in one forward swing and the stops take nothing (measured 0.00 J; before the
    per-holder profile and brake of 2026-12-17 the rising holders drove the holding shoulder
    into its stop, 3-19 J per row of the sweep); at 0.9 m (a row of bench/bench_gait.py's sweep,
    10 holders, 40 N m) the stops take nothing either (measured 0.00 J, before 8.06 J) and
    half the later holders take one swing (measured 2 1 1 2 2 1 1 2; before 1 2 1 2 1 2 1 2)."""
    lo, hi = PARAMS.shoulder_range_rad
    mid = MidLevelParams(gait=gait.CONTINUOUS)
    for spacing, count in ((0.85, 8), (0.9, 10)):
        steps = [15.0 if i % 2 == 0 else -15.0 for i in range(count - 1)]
        holders = row_of_holders(count, spacing, steps)
        traj, st = run_traverse(PARAMS, holders, None, mid, SETTINGS, max_duration_s=40.0,
                                sample_dt_s=0.02)
        assert st["success"], (spacing, st["failure"])
        assert _stop_energy_j(traj) < 0.05, (spacing, _stop_energy_j(traj))
        assert traj.qpos[:, 3:5].max() <= hi + 0.005
        later = st["forward_swings_later"]
        if spacing == 0.85:
            assert later == [1] * (count - 2), later
        else:
            assert sum(1 for n in later if n == 1) >= 4 and max(later) <= 2, later
        assert max(st["palm_speeds_m_s"]) < 2.0


def test_the_continuous_gaits_torque_keys_replay_its_first_swing():
    """M-L: the torque keys fitted to the continuous gait (0.05 N m) replayed open loop follow
    the controller's palm paths within 3 mm up to the first catch, which comes at the same
    holder within one physics step (measured: 2.8 mm, one step late; an open-loop replay
    drifts apart after a catch, as the pumping gait's does)."""
    start = physics.StartState(theta_h_deg=-40.0, shoulder_deg=(180.0, 120.0))
    holders = row_of_holders(3, 0.9)
    traj, st = run_traverse(PARAMS, holders, start, max_duration_s=3.0, sample_dt_s=1 / 24,
                            record_torques=True, raise_on_unreachable=False)
    curves = fit_torques(st["step_times_s"], st["step_torques_nm"], 0.05)
    replay = physics.Simulator(PARAMS, holders, SETTINGS, start).run(
        keys_to_sampled_torque(curves, st["step_times_s"]), traj.time_s[-1], sample_dt_s=1 / 24)
    first = traj.grasp_events()[0]
    again = replay.grasp_events()[0]
    assert again.holder == first.holder and abs(again.time_s - first.time_s) <= SETTINGS.timestep_s + 1e-9
    n = min(len(traj), len(replay))
    before = traj.time_s[:n] < first.time_s
    err = np.linalg.norm(traj.palm_pos_m[:n] - replay.palm_pos_m[:n], axis=2).max(axis=1)
    assert err[before].max() < 0.003


def _layout(spacings_m, steps_deg):
    pts = [(0.0, 0.0)]
    for s, a in zip(spacings_m, steps_deg):
        x, z = pts[-1]
        pts.append((x + s * math.cos(math.radians(a)), z + s * math.sin(math.radians(a))))
    return physics.HolderLayout(tuple(pts))


def test_spacing_and_height_changes_are_crossed_a_holder_per_swing():
    """Per-holder adaptation (issue 11 item 3): a row whose spacing (0.85-0.95 m) and height
    (+-15 deg steps) change at every holder, from rest, at a gibbon's 270 deg shoulder range:
    with the lean toward each holder's energy goal every later holder takes one forward swing
    (measured 0.66-0.77 s each); without it (gain 0) the up-steps after a wider or narrower
    step fall short and pump a second swing."""
    wide = PARAMS.with_overrides(shoulder_max_deg=270.0)
    holders = _layout((0.9, 0.85, 0.9, 0.95, 0.9, 0.85, 0.9), (15, -15, 15, -15, 15, -15, 15))
    runs = {}
    for gain in (MidLevelParams().flow_energy_gain_rad_per_j, 0.0):
        mid = MidLevelParams(gait=gait.CONTINUOUS, flow_energy_gain_rad_per_j=gain)
        runs[gain] = run_traverse(wide, holders, None, mid, SETTINGS, max_duration_s=40.0,
                                  sample_dt_s=0.02, raise_on_unreachable=False)
    traj, st = runs[MidLevelParams().flow_energy_gain_rad_per_j]
    assert st["success"], st["failure"]
    assert st["forward_swings_later"] == [1] * 6
    per_holder = np.diff([e.time_s for e in traj.grasp_events()])[1:]
    assert np.all((per_holder > 0.6) & (per_holder < 1.0)), per_holder
    assert max(e.palm_speed_m_s for e in traj.grasp_events()) < 2.0
    assert max(runs[0.0][1]["forward_swings_later"]) >= 2


def test_the_pace_is_honoured_and_a_pace_outside_the_band_refused():
    """Pace (issue 11 item 2): 0.70 s per holder on a flat 0.9 m row at 270 deg (the gait's own
    pace there is 0.81-0.85 s): from the fifth holder on every catch-to-catch time within
    0.03 s of it (measured 0.69-0.71 s); paces outside the measured band are refused."""
    wide = PARAMS.with_overrides(shoulder_max_deg=270.0)
    mid = MidLevelParams(gait=gait.CONTINUOUS, flow_pace_s_per_holder=0.70)
    traj, st = run_traverse(wide, row_of_holders(8, 0.9), None, mid, SETTINGS, max_duration_s=40.0,
                            sample_dt_s=0.02)
    assert st["success"]
    assert st["forward_swings_later"][1:] == [1] * 5
    per_holder = np.diff([e.time_s for e in traj.grasp_events()])
    assert np.all(np.abs(per_holder[3:] - 0.70) < 0.03), per_holder
    lo, hi = gait.PACE_BAND_S
    for pace in (lo - 0.05, hi + 0.1, 0.3, 1.2):
        with pytest.raises(ValueError, match="flow_pace_s_per_holder must be 0"):
            MidLevelParams(flow_pace_s_per_holder=pace)
    assert MidLevelParams(flow_pace_s_per_holder=0.0).flow_pace_s_per_holder == 0.0
    # below the default 240 deg shoulder range the pace is not measured: refused
    with pytest.raises(ValueError, match="needs a shoulder range"):
        MidLevelController(PARAMS.with_overrides(shoulder_max_deg=220.0), row_of_holders(3, 0.9), mid)


def test_the_pace_is_honoured_at_the_default_shoulder_range():
    """At the default 240 deg (the profile kept off the shoulder stop since 2026-12-17) a pace of
    0.75 s on a flat 0.9 m row, whose own pace is 0.82 s: one swing per holder, from the fourth
    catch-to-catch time on within 0.03 s of it (measured 0.75-0.76 s), nothing at the stops."""
    mid = MidLevelParams(gait=gait.CONTINUOUS, flow_pace_s_per_holder=0.75)
    traj, st = run_traverse(PARAMS, row_of_holders(8, 0.9), None, mid, SETTINGS, max_duration_s=40.0,
                            sample_dt_s=0.02)
    assert st["success"]
    assert st["forward_swings_later"] == [1] * 6
    per_holder = np.diff([e.time_s for e in traj.grasp_events()])
    assert np.all(np.abs(per_holder[3:] - 0.75) < 0.03), per_holder
    assert -st["summary"]["energy_unaccounted_j"] < 0.05
    # the stats' pace (REPORT.json's midlevel.pace): catch to catch, and 6 x 0.9 m over that time
    assert st["seconds_per_holder"] == pytest.approx(list(per_holder))
    assert st["forward_speed_m_s"] == pytest.approx(6 * 0.9 / sum(per_holder))
    # without the pace the same row is slower (its own 0.81-0.83 s)
    own, _ = run_traverse(PARAMS, row_of_holders(8, 0.9), None, MidLevelParams(gait=gait.CONTINUOUS),
                          SETTINGS, max_duration_s=40.0, sample_dt_s=0.02)
    assert np.all(np.diff([e.time_s for e in own.grasp_events()])[3:] > 0.79)
