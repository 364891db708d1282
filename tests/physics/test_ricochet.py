"""Ricochetal brachiation (issue 12, item 2): the mid level with flight (physics/ricochet.py).

A release into flight and a catch across a 1.6 m gap with the controller (the predicted catch is
the one that happens, the limits hold), a chosen release that cannot catch and falls (the run
ends at the fall, no hang), and a holder beyond the ballistic reach refused with the reach in
the message.
"""
import math

import numpy as np
import pytest

import physics
from physics.midlevel import MidLevelParams, UnreachableHolder
from physics.ricochet import (FlightParams, RicochetController, ballistic_reach_m, flies_to,
                              make_controller)
from physics.trajectory import Event
from physics.traverse import run_traverse

PARAMS = physics.PrimateParams()
#: a forward swing under holder 0 (about 10 J relative to it): the release comes in its first
#: up-swing, so the test takes one flight, not the pumping from rest
def swinging(rate_deg_s):
    return physics.StartState(theta_h_deg=-30.0, shoulder_deg=(180.0, 90.0), theta_h_rate_deg_s=rate_deg_s)



def _row(*gaps, rise_m=0.0):
    pts = [(0.0, 0.0)]
    for g in gaps:
        pts.append((pts[-1][0] + g, pts[-1][1] + rise_m))
    return physics.HolderLayout(tuple(pts))


def _caught_once(ctrl):
    return lambda sim: any(e.type == "grasp" for e in sim.events) and ctrl.state != "FLIGHT"


@pytest.mark.parametrize("gap_m,rate_deg_s", [(1.4, 300.0), (1.6, 290.0)])
def test_release_into_flight_then_catch(gap_m, rate_deg_s):
    """From a forward swing on holder 0, the controller releases into flight on a predicted catch
    and the R hand catches holder 1 (1.4 / 1.6 m away) in the air: the events are release then
    grasp, the catch is the predicted one (same time, palm speed and loss), within the catch's
    palm-speed goal; the body was airborne (no hand) between them, the shoulders stayed in
    range and the joint speeds under the model's cap."""
    holders = _row(gap_m, 1.0)
    mid = MidLevelParams(gait="ricochetal")
    ctrl = make_controller(PARAMS, holders, mid)
    assert isinstance(ctrl, RicochetController)
    sim = physics.Simulator(PARAMS, holders, start=swinging(rate_deg_s))
    traj = sim.run(ctrl, 3.0, sample_dt_s=0.002,
                   stop=lambda s: any(e.type == "grasp" for e in s.events))
    types = [e.type for e in traj.events]
    assert types[:2] == ["release", "grasp"], types
    rel, grasp = traj.events[0], traj.events[1]
    assert rel.hand == "L" and rel.holder == 0 and grasp.hand == "R" and grasp.holder == 1
    (log,) = ctrl.flight_log
    pred = log["predicted"]
    assert pred["time_s"] == pytest.approx(grasp.time_s, abs=1e-9)
    assert pred["palm_speed_m_s"] == pytest.approx(grasp.palm_speed_m_s, rel=1e-9)
    assert pred["kinetic_energy_lost_j"] == pytest.approx(grasp.kinetic_energy_lost_j, rel=1e-9)
    assert grasp.palm_speed_m_s <= ctrl.flight.catch_palm_speed_m_s
    # the state after the catch, as predicted and as it happened (the same physics)
    after = log["after_catch"]
    assert ctrl.catch_energy_j == [after["energy_j"]]
    for key in ("energy_j", "angular_momentum_kgm2_s", "joint_speed_rad_s"):
        assert pred[key] == pytest.approx(after[key], rel=1e-9, abs=1e-12), key
    assert after["joint_speed_rad_s"] <= mid.max_joint_speed_rad_s
    (flight,) = traj.flights
    assert flight.catch_holder == 1 and flight.catch_time_s == grasp.time_s
    airborne = (traj.time_s > rel.time_s + 1e-9) & (traj.time_s < grasp.time_s - 1e-9)
    assert airborne.sum() > 50 and all(traj.holding_hand[k] == "" for k in np.flatnonzero(airborne))
    assert all(traj.state[k] == "FLIGHT" for k in np.flatnonzero(airborne))
    lo, hi = PARAMS.shoulder_range_rad
    q = traj.qpos[:, 3:5]
    assert q.min() >= lo - math.radians(1.0) and q.max() <= hi + math.radians(1.0)
    assert np.abs(traj.qvel[:, 3:5]).max() <= PARAMS.max_joint_speed_rad_s
    print(f"\n{gap_m} m gap: release at {rel.time_s:.3f} s ({log['release_energy_j']:.1f} J), "
          f"catch at {grasp.time_s:.3f} s after {grasp.time_s - rel.time_s:.3f} s airborne, palm "
          f"{grasp.palm_speed_m_s:.2f} m/s, {grasp.kinetic_energy_lost_j:.2f} J lost; "
          f"{ctrl.predictions} predictions in {ctrl.prediction_s:.2f} s")


class _UnfoldPower(RicochetController):
    """Records the holding shoulder's power (torque x rate) on every step of an unfold."""

    def __call__(self, t_s, sim):
        u = super().__call__(t_s, sim)
        hand = sim.holding_hand
        if self._unfold and hand:
            j = 0 if hand == "L" else 1
            self.unfold_power.append(float(u[j]) * float(sim.data.qvel[3 + j]))
        return u


def _unfold_positive_work(max_work_j):
    holders = _row(1.3, 1.3, 1.0)
    ctrl = _UnfoldPower(PARAMS, holders, MidLevelParams(gait="ricochetal"),
                        flight=FlightParams(unfold_max_work_j=max_work_j))
    ctrl.unfold_power = []
    sim = physics.Simulator(PARAMS, holders, start=swinging(290.0))
    catches = lambda s: sum(e.type == "grasp" for e in s.events)  # noqa: E731
    traj = sim.run(ctrl, 2.0, sample_dt_s=0.01, stop=lambda s: catches(s) >= 2)
    assert traj.flights and traj.flights[0].catch_holder == 1
    assert np.abs(traj.qvel[:, 3:5]).max() <= PARAMS.max_joint_speed_rad_s
    dt = ctrl.settings.timestep_s
    return sum(p for p in ctrl.unfold_power if p > 0.0) * dt


def test_unfold_positive_work_is_bounded():
    """After a catch in flight (1.3 m gap, from a swing) the holding shoulder does no positive
    work by default, at most ``unfold_max_work_j`` with it set; unbounded it does more than that
    bound in the same unfold (so the bound is what holds it)."""
    assert _unfold_positive_work(0.0) == 0.0
    bounded = _unfold_positive_work(1.0)
    assert 0.0 < bounded <= 1.0 + 1e-9
    assert _unfold_positive_work(1e9) > 1.0


def test_missed_flight_falls_and_ends_the_run():
    """A chosen release (``release_theta_deg``) with too little energy for the 1.7 m gap: no
    catch, the body falls, the run ends at the fall (long before the requested 10 s) with the
    fall in the traverse's statistics; never a hang in the air."""
    holders = _row(1.7, 1.0)
    mid = MidLevelParams(gait="ricochetal")
    ctrl = RicochetController(PARAMS, holders, mid, flight=FlightParams(release_theta_deg=5.0))
    traj, stats = run_traverse(PARAMS, holders, physics.hanging_start("L", -20.0), mid,
                               max_duration_s=10.0, controller=ctrl, raise_on_unreachable=False)
    types = [e.type for e in traj.events]
    assert "release" in types and "grasp" not in types and types[-1] == "fall", types
    fall = traj.events[-1]
    assert traj.time_s[-1] == pytest.approx(fall.time_s) and fall.time_s < 5.0
    assert stats["fall"] is not None and stats["fall"]["time_s"] == fall.time_s
    assert not stats["success"] and not stats["timed_out"]
    (flight,) = traj.flights
    assert flight.fall_time_s == fall.time_s and flight.catch_time_s is None
    assert ctrl.flight_log[0]["predicted"] is None


def test_holder_beyond_the_ballistic_reach_is_refused():
    """A holder farther than the ballistic reach: UnreachableHolder naming the holder and the
    reach; the reach is two arm lengths plus the throw of the release energy cap."""
    flight = FlightParams()
    reach = ballistic_reach_m(PARAMS, flight)
    v2 = 2.0 * flight.max_release_energy_j / PARAMS.total_mass_kg
    assert reach == pytest.approx(2.0 * PARAMS.arm_length_m + v2 / physics.GRAVITY_M_S2)
    assert ballistic_reach_m(PARAMS, flight, rise_m=0.3) == pytest.approx(reach - 0.3)
    holders = _row(reach + 0.1)
    with pytest.raises(UnreachableHolder, match=rf"holder 1 is unreachable: farther than the "
                                                rf"flight's ballistic reach .*reach {reach:.3f} m"):
        run_traverse(PARAMS, holders, None, MidLevelParams(gait="auto"), max_duration_s=1.0)


def test_auto_flies_only_beyond_contact_reach():
    mid = MidLevelParams(gait="auto")
    assert not flies_to("auto", PARAMS, mid, (0.0, 0.0), (1.2, 0.0))
    assert flies_to("auto", PARAMS, mid, (0.0, 0.0), (1.3, 0.0))
    assert flies_to("ricochetal", PARAMS, mid, (0.0, 0.0), (0.9, 0.0))
    assert not flies_to("pumping", PARAMS, mid, (0.0, 0.0), (1.9, 0.0))
    assert type(make_controller(PARAMS, _row(0.9), MidLevelParams())) is physics.MidLevelController


def test_parabola_screen_skips_only_flights_that_cannot_catch():
    """The screen (FlightParams.parabola_screen) skips predictions whose COM parabola never comes
    within the catch's reach of the target: on a 1.6 m gap from a slow swing (a first up-swing
    too weak, the release in a later one) some predictions are screened, and the releases, the
    catch and its time are those of the unscreened controller."""
    runs = {}
    for screen in (False, True):
        holders = _row(1.6, 1.0)
        ctrl = RicochetController(PARAMS, holders, MidLevelParams(gait="ricochetal"),
                                  flight=FlightParams(parabola_screen=screen))
        sim = physics.Simulator(PARAMS, holders, start=swinging(280.0))
        traj = sim.run(ctrl, 3.0, sample_dt_s=0.01,
                       stop=lambda s: any(e.type == "grasp" for e in s.events))
        runs[screen] = (ctrl, [(e.type, e.time_s) for e in traj.events])
    off, on = runs[False][0], runs[True][0]
    assert on.predictions_screened > 0 and off.predictions_screened == 0
    assert on.predictions + on.predictions_screened == off.predictions
    assert runs[True][1] == runs[False][1] and ("grasp", runs[True][1][-1][1]) == runs[True][1][-1]
    assert [f["release_s"] for f in on.flight_log] == [f["release_s"] for f in off.flight_log]


def test_release_target_stays_below_the_over_the_top_brake():
    """A rising step (1.5 m on, 0.4 m up): the linear release energy (about 31 J) is above the
    over-the-top brake on flight holders, which the pump cannot pass; with
    ``target_below_brake`` the target is capped at the brake less the energy slack (without it,
    not), and the holder is still flown to (within the reach)."""
    holders = physics.HolderLayout(((0.0, 0.0), (1.5, 0.4), (2.5, 0.4)))
    flight = FlightParams(target_below_brake=True)
    ctrl = RicochetController(PARAMS, holders, MidLevelParams(gait="auto"), flight=flight)
    sim = physics.Simulator(PARAMS, holders)
    ctrl(0.0, sim)
    plain = RicochetController(PARAMS, holders, MidLevelParams(gait="auto"))
    plain(0.0, physics.Simulator(PARAMS, holders))
    assert plain.energy_target_j == pytest.approx(min(flight.release_energy_j(PARAMS, (0.0, 0.0), (1.5, 0.4)),
                                                      flight.max_release_energy_j))
    raw = flight.release_energy_j(PARAMS, (0.0, 0.0), (1.5, 0.4))
    assert raw > flight.over_top_energy_j
    assert ctrl.failure is None and ctrl._fly
    assert ctrl.energy_target_j == pytest.approx(flight.over_top_energy_j - flight.energy_slack_j)


def _rising_step(adapt):
    """A 1.78 m gap rising 9 degrees (bench_flight's row 2, holder 2, where the row timed out):
    the linear release target (about 29 J) is above what the pump brings under the over-the-top
    brake (about 22 J in the release window) with the mid level's pump (``pump_up_lean_deg=None``;
    with the flight's pump against the up-swings the window opens there: 3 predictions, no
    catch, in the 20 s with the fixed target)."""
    a = math.radians(9.0)
    tx, tz = 1.78 * math.cos(a), 1.78 * math.sin(a)
    holders = physics.HolderLayout(((0.0, 0.0), (tx, tz), (tx + 1.0, tz)))
    flight = FlightParams(adapt_to_ceiling=adapt, settle_after_unfold=adapt, pump_up_lean_deg=None)
    ctrl = RicochetController(PARAMS, holders, MidLevelParams(gait="ricochetal"), flight=flight)
    sim = physics.Simulator(PARAMS, holders, start=swinging(290.0))
    traj = sim.run(ctrl, 20.0, sample_dt_s=0.01,
                   stop=lambda s: any(e.type in ("grasp", "fall") for e in s.events))
    return ctrl, traj, flight.release_energy_j(PARAMS, (0.0, 0.0), (tx, tz))


def test_release_target_adapts_to_the_pumps_ceiling():
    """On a rising step whose linear release target the pump cannot reach (the over-the-top
    brake cuts every swing below it), the fixed target never opens the release window: no
    prediction, no release in 20 s.  With ``adapt_to_ceiling`` (the default) the swings the
    brake cut cap the target at the energy the window read, the predictions run and the body
    flies and catches the holder within the catch's limits (palm speed, impact joint speed),
    the joint speeds under the model's cap and the shoulders in range."""
    ctrl, traj, linear = _rising_step(False)
    assert ctrl.predictions == 0 and not traj.flights and not traj.grasp_events()
    assert ctrl.energy_target_j >= linear - 1e-9
    ctrl, traj, linear = _rising_step(True)
    (log,) = ctrl.flight_log
    assert log["energy_target_j"] < linear - 1.0  # capped at the measured ceiling
    (grasp,) = traj.grasp_events()
    assert grasp.holder == 1 and log["predicted"]["time_s"] == pytest.approx(grasp.time_s, abs=1e-9)
    assert grasp.palm_speed_m_s <= ctrl.flight.catch_palm_speed_m_s
    assert log["after_catch"]["joint_speed_rad_s"] <= ctrl._catch_joint_speed()
    assert np.abs(traj.qvel[:, 3:5]).max() <= PARAMS.max_joint_speed_rad_s
    lo, hi = PARAMS.shoulder_range_rad
    q = traj.qpos[:, 3:5]
    assert q.min() >= lo - math.radians(1.0) and q.max() <= hi + math.radians(1.0)


def _pumped_from_rest(up_lean_deg, seconds=15.0):
    """From hanging at rest under holder 0 of a 1.9 m flat gap, the ricochetal gait pumps for
    ``seconds`` with the predictions off (release window beyond reach): (controller, trajectory,
    the highest energy reached)."""
    holders = physics.HolderLayout(((0.0, 0.0), (1.9, 0.0), (2.9, 0.0)))
    flight = FlightParams(release_min_theta_deg=170.0, release_max_theta_deg=171.0,
                          pump_up_lean_deg=up_lean_deg)
    ctrl = RicochetController(PARAMS, holders, MidLevelParams(gait="ricochetal"), flight=flight)
    top = [-math.inf]

    def track(_sim):
        top[0] = max(top[0], ctrl.energy_j)
        return False

    traj = physics.Simulator(PARAMS, holders).run(ctrl, seconds, sample_dt_s=0.01, stop=track)
    return ctrl, traj, top[0]


def test_the_flight_pump_leans_against_the_up_swings():
    """On a flight holder the pump leans the trunk against the swing in the up-swings only
    (``FlightParams.pump_up_lean_deg``, 60 deg by default): from rest it reaches the release
    window's energy gate (target less the slack) within 15 s, where the mid level's lean toward
    the swing in every quarter swing is still more than 20 J short (it takes about 44 s); the
    joint speeds stay under the cap and the shoulders within a degree of their range."""
    ctrl, traj, top = _pumped_from_rest(60.0)
    gate = ctrl.energy_target_j - ctrl.flight.energy_slack_j
    assert top >= gate
    assert np.abs(traj.qvel[:, 3:5]).max() <= PARAMS.max_joint_speed_rad_s
    lo, hi = PARAMS.shoulder_range_rad
    q = traj.qpos[:, 3:5]
    assert q.min() >= lo - math.radians(1.0) and q.max() <= hi + math.radians(1.0)
    old, _, old_top = _pumped_from_rest(None)
    assert old.energy_target_j == pytest.approx(ctrl.energy_target_j)
    assert old_top < gate - 20.0


def test_the_pump_lean_setting_is_checked():
    with pytest.raises(ValueError, match="pump_up_lean_deg"):
        FlightParams(pump_up_lean_deg=0.0)
    with pytest.raises(ValueError, match="pump_up_lean_deg"):
        MidLevelParams(pump_up_lean_deg=120.0)


def test_a_contact_grasp_ends_the_settle():
    """The settle after an unfold (the trunk brought back to the extended posture, the energy
    regulation and the free arm's aim held off) belongs to the arm that caught in flight: a
    contact grasp while it lasts (the *Auto* gait's next holder within reach) ends it, so the
    new holding arm is regulated as usual."""
    holders = _row(1.6, 1.0)
    ctrl = RicochetController(PARAMS, holders, MidLevelParams(gait="auto"))
    sim = physics.Simulator(PARAMS, holders, start=swinging(290.0))
    ctrl._settle = True
    assert ctrl._policy is None      # (no flight under way: a contact grasp)
    ctrl.on_event(Event(1.0, "grasp", "R", 1, palm_speed_m_s=0.5), sim)
    assert ctrl._settle is False
