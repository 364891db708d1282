"""Mid-level controller (physics/midlevel.py), swing states, traverse, Bezier torque keys and the
M-L replay (issue 4)."""
import math

import mujoco
import numpy as np
import pytest

import physics
from physics import swing_states as ss
from physics.curve_fit import BezierKeys, evaluate_bezier, fit_torques, keys_to_sampled_torque
from physics.midlevel import MidLevelController, MidLevelParams, UnreachableHolder, pinned_dynamics
from physics.traverse import row_of_holders, run_traverse

PARAMS = physics.PrimateParams()
SETTINGS = physics.SimSettings()
SWINGING = physics.StartState(theta_h_deg=-40.0, shoulder_deg=(180.0, 120.0))


@pytest.fixture(scope="module")
def demo():
    """The demo row from rest: 6 holders 0.9 m apart."""
    holders = row_of_holders(6, 0.9)
    return run_traverse(PARAMS, holders, None, MidLevelParams(), SETTINGS, max_duration_s=90.0,
                        sample_dt_s=0.01)


#: The paper's gait alone: the M-L replay tests below measure the curve fit on it (the
#: continuous gait's replay, whose catch comes one step later, is in test_gait.py).
PUMPING = MidLevelParams(gait="pumping")


@pytest.fixture(scope="module")
def one_swing():
    """From a swinging start, per physics step, until just after the first grasp."""
    holders = row_of_holders(3, 0.9)
    sim = physics.Simulator(PARAMS, holders, SETTINGS, SWINGING)
    traj = sim.run(MidLevelController(PARAMS, holders, PUMPING), 3.0)
    return holders, traj


def test_demo_row_every_holder_grasped(demo):
    traj, st = demo
    assert st["success"], st["failure"]
    assert st["holders_reached"] == [1, 2, 3, 4, 5]
    for ev in traj.grasp_events():
        assert ev.palm_speed_m_s < SETTINGS.grasp_max_speed_m_s
        assert ev.kinetic_energy_lost_j < 5.0
    # grasps happen within the grasp tolerance: the grip closes where the palm is, so the
    # holding palm sits that close to its holder afterwards
    palms = traj.palm_pos_m
    for ev in traj.grasp_events():
        k = int(np.searchsorted(traj.time_s, ev.time_s))
        h = "LR".index(ev.hand)
        assert np.linalg.norm(palms[k, h] - traj.holder_xz[ev.holder]) <= SETTINGS.grasp_tolerance_m + 1e-4
    assert st["peak_joint_speed_rad_s"] <= PARAMS.max_joint_speed_rad_s
    assert np.abs(traj.torque_nm).max() <= PARAMS.torque_limit_nm + 1e-9
    lo, hi = PARAMS.shoulder_range_rad
    assert traj.qpos[:, 3:5].min() >= lo - 0.02 and traj.qpos[:, 3:5].max() <= hi + 0.02
    # it stops (hangs) at the last holder
    assert traj.state[-1] == ss.HANG and traj.holding_holder[-1] == 5


def test_from_rest_pumps_up(demo):
    traj, st = demo
    assert st["forward_swings_first"] <= 20
    assert all(n <= 7 for n in st["forward_swings_later"])
    e = traj.kinetic_energy_j + traj.potential_energy_j
    first = traj.grasp_events()[0].time_s
    assert e[0] < -40.0  # hanging at rest
    assert e[traj.time_s < first].max() > e[0] + 10.0


def test_swing_states_cycle_without_chatter(demo):
    traj, st = demo
    ivs = ss.state_intervals(traj.time_s, traj.state)
    names = [iv.state for iv in ivs]
    assert set(names) <= {ss.SFD, ss.SFU, ss.SBD, ss.SBU, ss.GRP, ss.HANG}
    grasp_times = [e.time_s for e in traj.grasp_events()]
    for a, b in zip(ivs[:-1], ivs[1:]):
        after_grasp = any(abs(b.start_s - t) < 0.02 for t in grasp_times)
        if a.state == ss.GRP:
            assert b.state in (ss.SBD, ss.HANG) or after_grasp, (a, b)
        elif b.state == ss.GRP:
            assert a.state == ss.SFU, (a, b)
        elif not after_grasp and b.state != ss.HANG:
            assert b.state == ss.NEXT_STATE[a.state], (a, b)
    # no chatter: every swing state lasts a good part of a quarter swing
    inner = [iv for iv in ivs[1:-1] if iv.state in ss.SWING_STATES
             and not any(abs(iv.end_s - t) < 0.02 or abs(iv.start_s - t) < 0.02 for t in grasp_times)]
    assert min(iv.duration_s for iv in inner) > 0.1
    assert names[:4] == [ss.SFD, ss.SFU, ss.SBD, ss.SBU]


def test_classifier_matches_vectorised(one_swing):
    holders, traj = one_swing
    cls = ss.classify_trajectory(traj, grp_from_recorded=False)
    rec = np.asarray(traj.state)
    swing = np.isin(rec, ss.SWING_STATES)
    assert swing.sum() > 500
    assert np.array_equal(cls["state"][swing], rec[swing])
    subs = set(cls["substate"][cls["state"] == ss.SFD])
    assert subs <= {"SFD-U", "SFD-L"} and subs


def test_pinned_dynamics_matches_mujoco():
    rng = np.random.default_rng(3)
    for hand in "LR":
        holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0)), start_hand=hand)
        st = physics.StartState(theta_h_deg=25.0, shoulder_deg=(150.0, 60.0) if hand == "L" else (60.0, 150.0),
                                theta_h_rate_deg_s=40.0, shoulder_rate_deg_s=(-30.0, 80.0))
        sim = physics.Simulator(PARAMS, holders, SETTINGS, st)
        tau = rng.uniform(-5, 5, 2)
        sim.data.ctrl[:] = tau
        mujoco.mj_forward(sim.model, sim.data)
        ih, jf = (3, 4) if hand == "L" else (4, 3)
        q, v, a = sim.data.qpos, sim.data.qvel, sim.data.qacc
        M, h = pinned_dynamics(PARAMS, q[2] + q[ih] + math.pi, q[ih], q[jf], v[2] + v[ih], v[ih], v[jf])
        xdd = np.linalg.solve(np.array(M), np.array([0.0, tau[ih - 3], tau[jf - 3]]) - np.array(h))
        assert np.allclose(xdd, [a[2] + a[ih], a[ih], a[jf]], atol=0.02)


def test_unreachable_holder_geometric():
    holders = physics.HolderLayout(((0.0, 0.0), (1.4, 0.0)))
    with pytest.raises(UnreachableHolder) as info:
        run_traverse(PARAMS, holders, None, max_duration_s=30.0)
    err = info.value
    assert err.holder == 1 and abs(err.distance_m - 1.4) < 1e-9
    assert "holder 1" in str(err) and "1.400 m" in str(err)
    assert err.time_s < 0.1  # reported at once, no swinging
    assert not err.trajectory.grasp_events()


def test_unreachable_holder_swing_budget():
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (2.3, 0.0)))
    traj, st = run_traverse(PARAMS, holders, SWINGING, MidLevelParams(swing_budget=3),
                            max_duration_s=60.0, raise_on_unreachable=False)
    assert st["holders_reached"] == [1]
    assert st["failure"]["holder"] == 2 and st["failure"]["reason"].startswith("farther")
    holders = physics.HolderLayout(((0.0, 0.0), (1.15, 0.25)))
    params = PARAMS.with_overrides(torque_limit_nm=6.0)
    with pytest.raises(UnreachableHolder) as info:
        run_traverse(params, holders, None, MidLevelParams(swing_budget=2), max_duration_s=60.0)
    assert "swing budget" in info.value.reason and info.value.min_d_gt_m > SETTINGS.grasp_tolerance_m
    assert not info.value.trajectory.grasp_events()


def test_bezier_fit_within_tolerance(one_swing):
    _, traj = one_swing
    t, u = traj.time_s, traj.torque_nm
    for tol in (0.2, 0.05):
        curves = fit_torques(t, u, tol)
        for j, c in enumerate(curves):
            assert c.max_error <= tol
            assert np.abs(c.evaluate(t) - u[:, j]).max() <= tol + 1e-9
            assert len(c) < t.size / 5  # sparse
            # Blender-valid handles: each handle inside its neighbouring key interval
            assert np.all(c.left_handles[1:, 0] >= c.times_s[:-1] - 1e-12)
            assert np.all(c.right_handles[:-1, 0] <= c.times_s[1:] + 1e-12)


def test_bezier_evaluator_solves_for_the_parameter():
    # x-monotone handles that are not at thirds: compare with the curve sampled by parameter
    kt = np.array([0.0, 1.0, 2.5])
    kv = np.array([0.0, 2.0, -1.0])
    lh = np.array([[-0.2, 0.0], [0.5, 3.0], [2.2, -2.0]])
    rh = np.array([[0.4, 1.0], [1.9, 0.0], [3.0, 0.0]])
    u = np.linspace(0.0, 1.0, 1001)[1:-1]
    b = lambda p0, p1, p2, p3: (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * p1 + 3 * (1 - u) * u ** 2 * p2 + u ** 3 * p3
    x, y = b(0.0, 0.4, 0.5, 1.0), b(0.0, 1.0, 3.0, 2.0)
    assert np.abs(evaluate_bezier(kt, kv, lh, rh, x) - y).max() < 1e-9
    assert evaluate_bezier(kt, kv, lh, rh, [-1.0, 5.0]).tolist() == [0.0, -1.0]
    keys = BezierKeys(kt, kv, lh, rh)
    assert np.allclose(BezierKeys.from_dict(keys.as_dict()).evaluate(x), keys.evaluate(x))


def _palm_error(a, b):
    n = min(len(a), len(b))
    return np.linalg.norm(a.palm_pos_m[:n] - b.palm_pos_m[:n], axis=2).max(axis=1)


def test_ml_replay_reproduces_hand_paths(one_swing):
    holders, traj = one_swing
    curves = fit_torques(traj.time_s, traj.torque_nm, 0.05)
    src = keys_to_sampled_torque(curves, traj.time_s)
    replay = physics.Simulator(PARAMS, holders, SETTINGS, SWINGING).run(src, traj.time_s[-1])
    err = _palm_error(traj, replay)
    assert err.max() < 0.01
    assert [(e.holder, round(e.time_s, 6)) for e in replay.grasp_events()] == \
        [(e.holder, round(e.time_s, 6)) for e in traj.grasp_events()]


def test_editing_a_key_changes_the_replay(one_swing):
    holders, traj = one_swing
    curves = fit_torques(traj.time_s, traj.torque_nm, 0.05)
    base = physics.Simulator(PARAMS, holders, SETTINGS, SWINGING).run(
        keys_to_sampled_torque(curves, traj.time_s), traj.time_s[-1])
    c0 = curves[0]
    i = int(np.searchsorted(c0.times_s, 1.0))
    edited = (c0.with_key_value(i, c0.values[i] + 3.0), curves[1])
    assert np.isclose(edited[0].evaluate(c0.times_s[i]), c0.values[i] + 3.0)
    moved = physics.Simulator(PARAMS, holders, SETTINGS, SWINGING).run(
        keys_to_sampled_torque(edited, traj.time_s), traj.time_s[-1])
    err = _palm_error(base, moved)
    before = traj.time_s < c0.times_s[i - 1]
    assert err[before].max() < 1e-6
    assert err.max() > 0.01


def test_params_validation():
    with pytest.raises(ValueError, match="max_joint_speed_rad_s"):
        MidLevelController(PARAMS, row_of_holders(2, 0.9), MidLevelParams(max_joint_speed_rad_s=20.0))
    with pytest.raises(ValueError, match="unknown mid-level parameter"):
        MidLevelParams().with_overrides(nope=1)
    with pytest.raises(ValueError, match="swing_budget"):
        MidLevelParams(swing_budget=0)


def test_per_step_torque_log_when_sampling_per_frame():
    holders = row_of_holders(3, 0.9)
    traj, st = run_traverse(PARAMS, holders, SWINGING, PUMPING, max_duration_s=3.0, sample_dt_s=1 / 24,
                            record_torques=True, raise_on_unreachable=False)
    t, u = st["step_times_s"], st["step_torques_nm"]
    assert t.size == int(round(traj.time_s[-1] / SETTINGS.timestep_s)) + 1
    curves = fit_torques(t, u, 0.05)
    replay = physics.Simulator(PARAMS, holders, SETTINGS, SWINGING).run(
        keys_to_sampled_torque(curves, t), traj.time_s[-1], sample_dt_s=1 / 24)
    assert _palm_error(traj, replay).max() < 0.01


def _whirl(whirl_theta_deg, seconds=12.0):
    """The pumping gait started whirling backward over the top of holder 0 (trunk and arms in
    line, 500 deg/s at the bottom: about 84 J)."""
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0)))
    ctrl = MidLevelController(PARAMS, holders, MidLevelParams(gait="pumping", whirl_theta_deg=whirl_theta_deg))
    start = physics.StartState(theta_h_deg=0.0, shoulder_deg=(180.0, 180.0), theta_h_rate_deg_s=-500.0)
    return physics.Simulator(PARAMS, holders, start=start).run(ctrl, seconds, sample_dt_s=0.01)


def test_a_whirl_over_the_top_is_braked():
    """In a whirl the swing state stays latched (the direction never turns), so the brake's
    fixed posture took nothing out: measured, it pumped the whirl from 84 to 97 J in 10 s.  With
    the whirl brake (Table 1's pump reversed by the swing's geometry while the swing is past
    ``whirl_theta_deg``) the shoulders take the energy out (the actuators' work books it) and
    the whirl stops: no full turn of the trunk in the last 4 s."""
    def turns(traj, after_s):
        phi = traj.qpos[traj.time_s >= after_s, 2]
        return (phi.max() - phi.min()) / (2.0 * math.pi)

    braked = _whirl(170.0)
    e = braked.total_energy_j
    assert e[-1] < e[0] - 40.0
    assert braked.actuator_work_j[-1] == pytest.approx(e[-1] - e[0] - braked.damping_work_j[-1], abs=0.5)
    assert turns(braked, 8.0) < 1.0
    assert np.abs(braked.qvel[:, 3:5]).max() <= PARAMS.max_joint_speed_rad_s
    plain = _whirl(0.0)
    assert plain.total_energy_j[-1] > plain.total_energy_j[0]
    assert turns(plain, 8.0) > 2.0


def test_the_whirl_angle_is_checked():
    """The swing angle is wrapped to +-180 degrees, so a whirl angle of 180 could never fire."""
    for bad in (180.0, 90.0, -10.0):
        with pytest.raises(ValueError, match="whirl_theta_deg"):
            MidLevelParams(whirl_theta_deg=bad)
    assert MidLevelParams(whirl_theta_deg=0.0).whirl_theta_deg == 0.0
