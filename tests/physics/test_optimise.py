"""High-level controller (physics/optimise/): determinism, constraints, a small solve, callbacks."""
import threading

import numpy as np
import pytest

import physics
from physics import batch_eval as be
from physics import optimise as op

PARAMS = physics.PrimateParams()
HOLDERS = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0)))
SETUP = op.single_swing_setup()
TINY = op.OptimiserConfig(population=8, max_generations=3, grp_max_generations=3, grp_extra_generations=0,
                          stall_generations=3, max_forward_swings=1)


@pytest.fixture(scope="module")
def solved():
    """A small-budget single-swing solve (the acceptance setup), 2 threads."""
    cfg = op.OptimiserConfig(max_forward_swings=1, time_budget_s=80.0)
    return op.optimise(SETUP.params, SETUP.holders, start=SETUP.start, config=cfg, seed=0, nthread=2)


def test_free_swing_falls_short():
    traj = physics.Simulator(SETUP.params, SETUP.holders, start=SETUP.start).run(None, 4.0)
    assert not traj.grasp_events()
    assert np.nanmin(traj.d_gt_m) > 0.3


def test_small_budget_single_swing_grasps(solved):
    r = solved
    assert r.success, r.message
    assert [e.holder for e in r.grasps] == [1]
    # the real Simulator's grasp rule fired, within every constraint
    assert r.constraints["feasible"], r.constraints
    assert r.grasps[0].palm_speed_m_s <= physics.SimSettings().grasp_max_speed_m_s
    # replaying the returned torque reproduces the grasp
    traj = physics.Simulator(SETUP.params, SETUP.holders, start=SETUP.start).run(
        r.torque, float(r.torque.times_s[-1]))
    assert [e.holder for e in traj.grasp_events()] == [1]
    assert abs(traj.grasp_events()[0].time_s - r.grasps[0].time_s) < 1e-9
    hist = r.objective_history()
    assert hist and hist[-1]["state"] == "GRP" and hist[-1]["grasped"]
    assert {"SFD", "SFU"} <= {h["state"] for h in hist}
    assert all(len(h["history"]) == h["generations"] for h in hist)



def test_the_ending_holds_the_released_arm(solved):
    """After the grasp the keys go on (8 HANG keys, tests/physics/test_optimise_hang.py): the
    verification from the start applies them and the released arm stays under the speed cap and
    off its stops (the old ending, torques eased to zero, took 0.9 J at the stops in 0.6 s here
    at 15.5 rad/s, bench/bench_hang.py)."""
    r = solved
    n = len(op.OptimiserConfig().hang_key_times_s)
    assert r.keys.states[-n:] == ["HANG"] * n and r.keys.states[-n - 1] == "GRP"
    assert r.keys.times_s[-n - 1] >= r.grasps[-1].time_s
    h = r.hang
    assert h["from_s"] == r.grasps[-1].time_s and h["until_s"] == pytest.approx(r.keys.times_s[-1])
    assert h["peak_joint_speed_rad_s"] <= PARAMS.max_joint_speed_rad_s
    assert h["stop_energy_j"] < 0.01 and h["time_at_joint_limits_s"] == 0.0
    assert h["max_abs_torque_nm"] <= PARAMS.torque_limit_nm + 1e-9
    assert r.report()["hang"] == h

def test_deterministic_across_threads(monkeypatch):
    """The seed alone fixes the search: every candidate CMA-ES asks for, and the result, are the same
    with 1 and 2 threads; another seed asks for other candidates.  (Comparing candidates, not only
    the best: with this tiny budget the warm start may stay the best for every seed.)"""
    asked = []
    ask = op.CMAES.ask

    def recording_ask(self):
        x = ask(self)
        asked[-1].append(x.copy())
        return x

    monkeypatch.setattr(op.CMAES, "ask", recording_ask)

    def run(seed, k):
        asked.append([])
        return op.optimise(SETUP.params, SETUP.holders, start=SETUP.start, config=TINY, seed=seed, nthread=k)

    runs = [run(3, k) for k in (1, 2, 1)]
    ref = runs[0]
    trace = lambda r: [(s.state, s.history, s.key_values_nm, s.metric_value) for s in r.states]
    assert len(ref.states) >= 3
    for i, r in enumerate(runs[1:], start=1):
        np.testing.assert_array_equal(r.keys.times_s, ref.keys.times_s)
        np.testing.assert_array_equal(r.keys.values_nm, ref.keys.values_nm)
        assert trace(r) == trace(ref)
        assert len(asked[i]) == len(asked[0]) > 0
        for a, b in zip(asked[i], asked[0]):
            np.testing.assert_array_equal(a, b)
    run(4, 2)
    first = lambda xs: np.concatenate([x.ravel() for x in xs[:2]])
    assert not np.array_equal(first(asked[-1]), first(asked[0]))


def test_constraint_violation_is_infeasible_even_when_grasping(solved):
    """The grasping solution, scored with a joint-speed cap below its peak speed, is not a
    success (and ranks below every feasible candidate) although its D_gt is tiny."""
    r = solved
    t_grasp = r.grasps[0].time_s
    peak = r.constraints["max_joint_speed_rad_s"]
    for cap, expect in ((PARAMS.max_joint_speed_rad_s, True), (0.5 * peak, False)):
        params = PARAMS.with_overrides(max_joint_speed_rad_s=cap)
        sim = physics.Simulator(params, HOLDERS, start=SETUP.start)
        snap = be.snapshot(sim)
        n = int(round(t_grasp / sim.settings.timestep_s)) + 5
        u = r.torque.at(np.arange(n) * sim.settings.timestep_s)[None]
        with be.BatchEvaluator(sim.model, 1) as ev:
            qpos, qvel, _ = ev.run(snap, u)
            prob = op._Problem(params, HOLDERS, sim.settings, op.OptimiserConfig(grasp_tolerance_margin=1.0,
                                                                                 grasp_speed_margin=1.0),
                               ev, np.random.default_rng(0), None, None, 0.0)
            fit, feas, succ, info = prob.grasp_score(snap)(u, qpos, qvel, np.zeros((1, 1, 2)), np.zeros(2))
        assert info["grasp"][0] >= 0 and info["metric"][0] <= 0.03  # the grasp rule fires
        assert bool(feas[0]) is expect and bool(succ[0]) is expect
        if not expect:
            assert info["violation"][0] > 0


def test_joint_limit_time_is_a_violation():
    sim = physics.Simulator(PARAMS, HOLDERS, start=SETUP.start)
    with be.BatchEvaluator(sim.model, 1) as ev:
        prob = op._Problem(PARAMS, HOLDERS, sim.settings, op.OptimiserConfig(), ev, np.random.default_rng(0),
                           None, None, 0.0)
        n = 50
        qpos = np.zeros((2, n, 5)); qvel = np.zeros((2, n, 5)); u = np.zeros((2, n, 2))
        qpos[:, :, 3] = np.pi
        qpos[1, 10:20, 4] = PARAMS.shoulder_range_rad[1]  # leaning on the stop for 10 steps
        viol = prob.violations(qpos, qvel, u, np.array([n - 1, n - 1]))
    assert viol[0] == 0 and viol[1] > 0


def test_progress_and_cancel():
    calls = []
    op.optimise(SETUP.params, SETUP.holders, start=SETUP.start, config=TINY, seed=0, nthread=2,
                progress=lambda state, gen, best: calls.append((state, gen, best)))
    assert calls and calls[0][0] == "SFD" and calls[0][1] == 0
    assert all(isinstance(c[2], float) for c in calls)
    flag = threading.Event()

    def progress(state, gen, best):
        if gen >= 1:
            flag.set()

    with pytest.raises(op.OptimisationCancelled):
        op.optimise(SETUP.params, SETUP.holders, start=SETUP.start, config=TINY, seed=0, nthread=2,
                    progress=progress, cancel=flag)
    with pytest.raises(op.OptimisationCancelled):
        op.optimise(SETUP.params, SETUP.holders, start=SETUP.start, config=TINY, cancel=lambda: True)


def test_fcurve_keys_reproduce_the_curve():
    keys = op.TorqueKeys(np.array([0.0, 0.2, 0.5, 0.6]), np.array([[0, 1], [10, -5], [-3, 2], [4, 4.0]]),
                         ["start", "SFD", "SFD", "SFU"])
    t = np.linspace(0.0, 0.6, 241)
    ref = keys(t)
    for j, hand in enumerate("LR"):
        fk = keys.fcurve_keys(hand)
        out = np.empty_like(t)
        for a, b in zip(fk[:-1], fk[1:]):
            # Bezier in (t, v) with handles at 1/3: t(s) is linear, so s = (t - t0) / h
            sel = (t >= a["time_s"]) & (t <= b["time_s"])
            s = (t[sel] - a["time_s"]) / (b["time_s"] - a["time_s"])
            p0, p1, p2, p3 = a["value_nm"], a["handle_right"][1], b["handle_left"][1], b["value_nm"]
            out[sel] = (1 - s) ** 3 * p0 + 3 * (1 - s) ** 2 * s * p1 + 3 * (1 - s) * s ** 2 * p2 + s ** 3 * p3
            assert abs(a["handle_right"][0] - (a["time_s"] + (b["time_s"] - a["time_s"]) / 3)) < 1e-12
        np.testing.assert_allclose(out, ref[:, j], atol=1e-9)
    # within the limit whenever the keys are
    assert np.abs(ref).max() <= 10.0 + 1e-12


def _fake_swings(monkeypatch, fail_calls):
    """Replace the per-swing search with a stand-in: a swing is 0.25 s of zero torque, then a
    grasp event; the calls numbered in ``fail_calls`` fail.  Returns the list of calls, each
    (simulator time, qpos, target holder) as the swing saw them."""
    calls = []

    def one_swing(prob, sim, snap, committed, warm):
        calls.append((sim.time_s, sim.data.qpos.copy(), sim.target))
        if len(calls) - 1 in fail_calls:
            return False, committed, "stand-in failure"
        target = sim.target
        sim.run(None, 0.25)
        sim.events.append(physics.Event(sim.time_s, "grasp", "R", target))
        sim.target = target + 1 if target + 1 < sim.holders.count else None
        return True, committed.extended([sim.time_s], np.zeros((1, 2)), "GRP"), ""

    monkeypatch.setattr(op.search, "_optimise_one_swing", one_swing)
    return calls


def test_a_failed_swing_backtracks_to_the_previous_swing_start(monkeypatch):
    """Every try of swing 2 fails once: the optimiser restores the simulator to swing 1's start,
    redoes swing 1, then swing 2 again (which now succeeds)."""
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (1.8, 0.0)))
    cfg = op.OptimiserConfig(swing_retries=2, max_backtracks=3)
    calls = _fake_swings(monkeypatch, fail_calls={1, 2, 3})  # swing 2's three tries
    r = op.optimise(PARAMS, holders, start=SETUP.start, config=cfg, seed=0, nthread=1)
    assert r.backtracks == 1 and r.report()["backtracks"] == 1
    times = [c[0] for c in calls]
    assert times == pytest.approx([0.0, 0.25, 0.25, 0.25, 0.0, 0.25], abs=1e-9)
    assert [c[2] for c in calls] == [1, 2, 2, 2, 1, 2]
    np.testing.assert_array_equal(calls[4][1], calls[0][1])  # the same state as the first try
    np.testing.assert_allclose(calls[5][1], calls[1][1], atol=1e-12)  # and deterministic after it


def test_backtracking_is_bounded(monkeypatch):
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (1.8, 0.0)))
    cfg = op.OptimiserConfig(swing_retries=0, max_backtracks=2)
    calls = _fake_swings(monkeypatch, fail_calls={1, 3, 5})  # swing 2 fails every time
    r = op.optimise(PARAMS, holders, start=SETUP.start, config=cfg, seed=0, nthread=1)
    assert r.backtracks == 2 and not r.success
    assert r.message == "stand-in failure"
    assert len(calls) == 6


def test_prefix_feasibility_sees_a_violation_before_the_grp_alarm():
    """GRP from its alarm keeps the SFU curve before the alarm; that prefix is checked on its own:
    a curve that flings both shoulders is feasible over its first steps and infeasible from the
    step where a shoulder passes the speed cap or comes within the margin of its stop."""
    settings = physics.SimSettings()
    sim = physics.Simulator(SETUP.params, SETUP.holders, settings, start=SETUP.start)
    lim = SETUP.params.torque_limit_nm
    keys = op.TorqueKeys(np.array([0.0, 0.1, 0.2]), np.array([[0.0, 0.0], [lim, lim], [lim, lim]]),
                         ["start", "SFU", "SFU"])
    n = 400
    traj = physics.Simulator(SETUP.params, SETUP.holders, settings, start=SETUP.start).run(
        keys.sampled(0.0, n * settings.timestep_s, settings.timestep_s), n * settings.timestep_s,
        sample_dt_s=settings.timestep_s)
    lo, hi = SETUP.params.shoulder_range_rad
    margin = np.radians(TINY.joint_limit_margin_deg)
    q, qd = traj.qpos[1:, 3:5], traj.qvel[1:, 3:5]  # after step 1, 2, ...
    bad = ((q <= lo + margin) | (q >= hi - margin) | (np.abs(qd) > SETUP.params.max_joint_speed_rad_s))
    first = int(np.flatnonzero(bad.any(axis=1))[0])  # index k: after step k + 1
    assert 5 < first < n - 1
    with be.BatchEvaluator(sim.model, 1) as ev:
        prob = op._Problem(SETUP.params, SETUP.holders, settings, TINY, ev, np.random.default_rng(0),
                           None, None, 0.0)
        snap = be.snapshot(sim)
        assert prob.prefix_feasible(snap, keys, first)
        assert not prob.prefix_feasible(snap, keys, first + 1)


def test_a_broken_constraint_is_named():
    ok = {"max_joint_speed_rad_s": 14.0, "joint_speed_cap_rad_s": 15.0, "time_at_joint_limits_s": 0.0,
          "max_abs_torque_nm": 40.0, "torque_limit_nm": 40.0, "grasp_palm_speeds_m_s": [1.2, 1.9],
          "grasp_max_speed_m_s": 2.0}
    assert op._constraint_failures(ok, 3.0) == "none named"
    bad = dict(ok, time_at_joint_limits_s=0.05, max_joint_speed_rad_s=15.5, grasp_palm_speeds_m_s=[2.3])
    msg = op._constraint_failures(bad, 3.0)
    assert "0.050 s within 3 deg of a shoulder stop" in msg
    assert "15.5 rad/s over the cap 15" in msg and "2.30 m/s" in msg and "torque" not in msg


def test_an_exhausted_budget_says_so():
    cfg = op.OptimiserConfig(time_budget_s=0.05, max_forward_swings=1)
    r = op.optimise(SETUP.params, SETUP.holders, start=SETUP.start, config=cfg, seed=0, nthread=1)
    assert not r.success
    assert r.message.startswith("time budget of 0.05 s exhausted before holder 1")
    assert r.message.endswith("raise time_budget_s")
