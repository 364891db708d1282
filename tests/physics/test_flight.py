"""Flight (issue 12, item 1): a release with no other hand holding, the free three-link chain
under gravity, a catch in flight by the grasp rule, a miss that falls.

The references are computed here from first principles (test_impact.first_principles: the
link data, not physics.body), the analytic parabola of the centre of mass, and the analytic
plastic impact (test_impact.analytic_impact) for the catch.  Every flight keeps the shoulders
off their limits (asserted): a limit is a dissipative constraint.
"""
import math

import mujoco
import numpy as np
import pytest

import physics
from test_impact import BAR, GENERIC, analytic_impact, first_principles

PARAMS = physics.PrimateParams()
DT = physics.SimSettings().timestep_s
G = physics.GRAVITY_M_S2
NOWHERE = (9.0, 9.0)  # a target out of reach: nothing is caught


def com_first_principles(qpos, qvel):
    """Centre of mass (x, z) and its velocity from the link data."""
    s, sd = np.asarray(qpos[:2], float), np.asarray(qvel[:2], float)
    pos, vel, m = np.zeros(2), np.zeros(2), 0.0
    for link, a, w in ((PARAMS.trunk, qpos[2], qvel[2]), (PARAMS.arm, qpos[2] + qpos[3], qvel[2] + qvel[3]),
                       (PARAMS.arm, qpos[2] + qpos[4], qvel[2] + qvel[4])):
        pos += link.mass_kg * (s + link.com_m * np.array([math.sin(a), -math.cos(a)]))
        vel += link.mass_kg * (sd + link.com_m * w * np.array([math.cos(a), math.sin(a)]))
        m += link.mass_kg
    return pos / m, vel / m


def assert_off_limits(traj, margin=0.1):
    lo, hi = PARAMS.shoulder_range_rad
    q = traj.qpos[:, 3:5]
    assert lo + margin < q.min() and q.max() < hi - margin, (np.degrees(q.min(0)), np.degrees(q.max(0)))


class Releaser:
    """Lets the L hand go at ``release_s`` (from ``__call__``); small sinusoidal torques (or none)
    throughout.  Remembers the state before every step, to rebuild the pre-impact state."""

    def __init__(self, release_s, amp_nm=0.0):
        self.release_s, self.amp = release_s, amp_nm
        self.state = "swing"
        self.pre_step = None
        self.pre_impact = None
        self.seen = []

    def __call__(self, t, sim):
        if self.state == "swing" and t >= self.release_s - 1e-9:
            sim.release("L", self)
            self.state = "flight"
        self.pre_step = (sim.data.qpos.copy(), sim.data.qvel.copy(), sim.data.eq_active.copy(),
                         sim.data.mocap_pos.copy())
        return (self.amp * math.sin(7.0 * t), -self.amp * math.cos(5.0 * t))

    def on_event(self, event, sim):
        self.seen.append(event.type)
        if event.type == "grasp" and self.pre_impact is None:
            qpos, qvel, eq, mocap = self.pre_step
            d = mujoco.MjData(sim.model)
            d.qpos[:], d.qvel[:], d.eq_active[:], d.mocap_pos[:] = qpos, qvel, eq, mocap
            d.ctrl[:] = sim.data.ctrl
            mujoco.mj_step(sim.model, d)  # the step the simulator just took
            self.pre_impact = (d.qpos.copy(), d.qvel.copy())
        if event.type == "grasp":
            self.state = "caught"


@pytest.mark.parametrize("amp_nm", [0.0, 0.5], ids=["zero-torque", "arms-driven"])
def test_free_flight_angular_momentum_and_parabola(amp_nm):
    """Released from a swing at 0.5 s (COM rising at 0.6 m/s), 0.5 s of flight, every step
    sampled.  The angular momentum about the COM stays the value at the release (first
    principles) to 1e-6 relative; the COM follows c0 + v0 t - g t^2/2 to 0.1 mm; the world
    energy (zero torque) stays within 1e-6 J.  With the arms driven the angular momentum and the
    parabola still hold (internal torques) and the energy change is the actuator work."""
    sim = physics.Simulator(PARAMS, physics.HolderLayout(positions_m=(BAR, NOWHERE)), start=GENERIC)
    sim.fall_z_m = -100.0  # no fall within the window
    ctl = Releaser(0.5, amp_nm)
    traj = sim.run(ctl, 1.0, sample_dt_s=DT)
    assert_off_limits(traj)
    rel = [e for e in traj.events if e.type == "release"]
    assert len(rel) == 1 and rel[0].hand == "L" and not traj.grasp_events()
    k0 = int(np.searchsorted(traj.time_s, rel[0].time_s - 1e-9))
    assert traj.holding_hand[k0 - 1] == "L" and all(h == "" for h in traj.holding_hand[k0 + 1:])
    assert not sim.data.eq_active.any()
    flight = slice(k0, None)
    t = traj.time_s[flight] - traj.time_s[k0]
    assert t[-1] >= 0.5 - 1e-9
    c0, v0 = com_first_principles(traj.qpos[k0], traj.qvel[k0])
    h0 = first_principles(PARAMS, traj.qpos[k0], traj.qvel[k0], c0)[1]
    h = np.array([first_principles(PARAMS, q, v, com_first_principles(q, v)[0])[1]
                  for q, v in zip(traj.qpos[flight], traj.qvel[flight])])
    h_err = float(np.abs(h - h0).max() / abs(h0))
    com = traj.com_pos_m[flight]
    parabola = c0 + np.outer(t, v0) - np.outer(0.5 * G * t * t, [0.0, 1.0])
    c_err = float(np.linalg.norm(com - parabola, axis=1).max())
    energy = traj.total_energy_j[flight] - traj.total_energy_j[k0]
    work = traj.actuator_work_j[flight] - traj.actuator_work_j[k0]
    e_err = float(np.abs(energy - work).max())
    spin = float(np.abs(traj.qvel[flight, 3:5]).max())
    print(f"\nfree flight ({amp_nm:g} N m), {t[-1]:.3f} s from a release at {traj.time_s[k0]:.3f} s (COM v "
          f"{v0[0]:+.2f}, {v0[1]:+.2f} m/s, H about COM {h0:+.4f} kg m^2/s, shoulders up to {spin:.1f} rad/s): "
          f"H err {h_err:.2g} rel, COM vs parabola {c_err * 1e3:.2g} mm, |dE - W| {e_err:.2g} J")
    assert abs(h0) > 0.1 and spin > 1.0  # a turning, moving body, not a still one
    assert h_err < 1e-6
    assert c_err < 1e-4
    assert e_err < 1e-6
    # the simulator's own figures: the flight record and the summary
    (f,) = traj.flights
    assert f.hand == "L" and f.holder == 0 and f.catch_time_s is None and f.fall_time_s is None
    np.testing.assert_allclose(f.com_m, c0, atol=1e-12)
    np.testing.assert_allclose(f.com_vel_m_s, v0, atol=1e-12)
    (s,) = traj.summary()["flights"]
    assert s["catch_time_s"] is None and abs(s["airborne_s"] - t[-1]) < 1e-9
    apex_sampled = float(traj.com_height_m[flight].max())
    assert abs(s["apex_com_height_m"] - apex_sampled) < 1e-4  # the sampled peak, 2 ms apart
    assert s["apex_com_height_m"] > traj.com_height_m[k0] + 0.01  # it did rise


def test_open_loop_run_while_airborne_stays_in_flight():
    """A release between runs, then an open-loop (zero-torque) run: the per-step path keeps the
    flight (the native rollout is used only with a hand holding); the same motion as a closed
    loop returning zero."""
    holders = physics.HolderLayout(positions_m=(BAR, NOWHERE))
    out = []
    for source in (None, lambda t, s: (0.0, 0.0)):
        sim = physics.Simulator(PARAMS, holders, start=GENERIC)
        sim.fall_z_m = -100.0
        sim.run(None, 0.5)
        sim.release("L")
        assert sim.airborne and sim.holding_hand == ""
        out.append(sim.run(source, 0.3, sample_dt_s=DT))
    assert np.array_equal(out[0].qpos, out[1].qpos)
    c0, v0 = com_first_principles(out[0].qpos[0], out[0].qvel[0])
    t = out[0].time_s - out[0].time_s[0]
    parabola = c0 + np.outer(t, v0) - np.outer(0.5 * G * t * t, [0.0, 1.0])
    assert np.linalg.norm(out[0].com_pos_m - parabola, axis=1).max() < 1e-4


def _palm_path(release_s, amp_nm):
    """The R palm's flight path (times, positions, speeds) of a release with nothing to catch."""
    sim = physics.Simulator(PARAMS, physics.HolderLayout(positions_m=(BAR, NOWHERE)), start=GENERIC)
    sim.fall_z_m = -100.0
    traj = sim.run(Releaser(release_s, amp_nm), release_s + 0.5, sample_dt_s=DT)
    return traj.time_s, traj.palm_pos_m[:, 1], np.linalg.norm(traj.palm_vel_m_s[:, 1], axis=1)


def _holder_on_path(release_s, amp_nm, speed_range, after_s=0.05):
    """A point of the R palm's ballistic path, ``after_s`` or more into the flight, where the palm
    moves within ``speed_range``; returns (time, xz, speed)."""
    t, palm, speed = _palm_path(release_s, amp_nm)
    ok = np.flatnonzero((t >= release_s + after_s) & (speed >= speed_range[0]) & (speed <= speed_range[1]))
    assert ok.size, "no such point on the flight path"
    k = ok[0]
    return float(t[k]), tuple(palm[k]), float(speed[k])


def test_release_into_flight_then_catch():
    """Released at 0.5 s (COM rising 0.6 m/s), the shoulders driven by 0.5 N m sinusoids; holder 1
    placed on the free R palm's ballistic path, 0.2 s or more into the flight, where it moves at
    0.8-1.5 m/s.  The R hand
    catches it in flight: one grasp event, the impact loss the analytic plastic impact's, the
    flight record closed at the catch, and the energy closes: E(t) - E(0) = W - L_impact."""
    amp = 0.5
    t_star, xz, speed_path = _holder_on_path(0.5, amp, (0.8, 1.5), after_s=0.2)
    holders = physics.HolderLayout(positions_m=(BAR, xz, (xz[0] + 0.9, xz[1])))
    sim = physics.Simulator(PARAMS, holders, start=GENERIC)
    ctl = Releaser(0.5, amp)
    traj = sim.run(ctl, t_star + 0.15, sample_dt_s=DT)
    assert_off_limits(traj)
    assert ctl.seen[:2] == ["release", "grasp"] and "miss" not in ctl.seen and "fall" not in ctl.seen
    (g,) = traj.grasp_events()
    assert g.hand == "R" and g.holder == 1 and sim.holding_hand == "R" and sim.target == 2
    # caught on entering the tolerance, a little before the probe point
    assert t_star - 0.1 < g.time_s <= t_star + 1e-9 and g.palm_speed_m_s <= 2.0
    qpos, qvel = ctl.pre_impact
    ke_before, _ = first_principles(PARAMS, qpos, qvel, (0.0, 0.0))
    ke_after, h_palm, *_rest, palm, speed = analytic_impact(PARAMS, qpos, qvel, "R")
    loss = ke_before - ke_after
    assert abs(g.kinetic_energy_lost_j - loss) < 1e-6 * loss and abs(g.palm_speed_m_s - speed) < 1e-9
    k = int(np.searchsorted(traj.time_s, g.time_s - 1e-9))  # the sample at the grasp: after the impact
    _, h_sim = first_principles(PARAMS, traj.qpos[k], traj.qvel[k], palm)
    assert abs(h_sim - h_palm) < 1e-6 * abs(h_palm)  # angular momentum about the palm kept
    # the grip holds where the palm closed
    after = traj.palm_pos_m[k:, 1]
    assert np.abs(after - palm).max() < 1e-5
    # the energy bookkeeping closes over the release, the flight and the catch
    delta = traj.total_energy_j - traj.total_energy_j[0]
    booked = traj.actuator_work_j - traj.impact_loss_j
    scale = max(float(np.abs(traj.actuator_work_j).max()), loss)
    closing = float(np.abs(delta - booked).max())
    (f,) = traj.flights
    s = traj.summary()["flights"][0]
    print(f"\nrelease at {f.release_time_s:.3f} s, catch of holder 1 at {g.time_s:.3f} s after "
          f"{s['airborne_s']:.3f} s airborne (apex {s['apex_com_height_m']:+.3f} m), palm {g.palm_speed_m_s:.2f} m/s, "
          f"{g.kinetic_energy_lost_j:.4f} J lost (analytic {loss:.4f} J); energy closes to {closing:.2g} J "
          f"({100 * closing / scale:.2g} % of the larger term {scale:.3f} J)")
    assert loss > 0.05  # a real impact
    assert closing < 5e-3 * scale and closing < 1e-4
    assert f.catch_time_s == g.time_s and f.catch_hand == "R" and f.catch_holder == 1
    assert s["catch_holder"] == 1 and abs(s["airborne_s"] - (g.time_s - 0.5)) < DT
    assert traj.summary()["fall"] is None


def test_too_fast_arrival_is_a_miss_and_the_body_falls():
    """Released at 0.5 s, holder 1 placed where the free R palm passes at 2.5 m/s or more: a miss
    (no grasp), then the body falls; the run ends at the fall (a 'fall' event with the COM
    position, a body length below the lowest holder), well before the requested 5 s."""
    t_star, xz, speed = _holder_on_path(0.5, 0.0, (2.5, 10.0), after_s=0.02)
    holders = physics.HolderLayout(positions_m=(BAR, xz))
    sim = physics.Simulator(PARAMS, holders, start=GENERIC)
    ctl = Releaser(0.5)
    traj = sim.run(ctl, 5.0, sample_dt_s=1 / 24)
    types = [e.type for e in traj.events]
    assert types == ["release", "miss", "fall"], types
    miss, fall = traj.events[1], traj.events[2]
    assert miss.holder == 1 and miss.hand == "R" and miss.palm_speed_m_s > 2.0
    body_length = PARAMS.trunk_length_m + PARAMS.arm_length_m
    floor = min(BAR[1], xz[1]) - body_length
    assert sim.fall_z_m is None and sim.fall_level_m == pytest.approx(floor)
    com_x, com_z = fall.position_m
    assert com_z < floor and com_z > floor - 0.05  # caught on the way down, within a step's drop
    assert traj.time_s[-1] == pytest.approx(fall.time_s) and traj.time_s[-1] < 2.0
    np.testing.assert_allclose(traj.com_pos_m[-1], fall.position_m, atol=1e-12)
    # the fall time is the parabola's crossing of the floor, from the release state
    (f,) = traj.flights
    (vx, vz), (cx, cz) = f.com_vel_m_s, f.com_m
    t_cross = (vz + math.sqrt(vz * vz + 2 * G * (cz - floor))) / G
    assert 0.0 <= (fall.time_s - f.release_time_s) - t_cross < DT + 1e-9
    assert abs(com_x - (cx + vx * (fall.time_s - f.release_time_s))) < 1e-4
    s = traj.summary()
    assert s["flights"][0]["catch_time_s"] is None and s["flights"][0]["fall_time_s"] == fall.time_s
    assert s["fall"]["position_m"] == [com_x, com_z] and s["misses"] == 1
    print(f"\nmiss at {miss.palm_speed_m_s:.2f} m/s, fall at {fall.time_s:.3f} s "
          f"({fall.time_s - f.release_time_s:.3f} s after the release; parabola {t_cross:.3f} s), "
          f"COM ({com_x:.3f}, {com_z:.3f}) m below the floor {floor:.3f} m")
    # a later run does not go on falling: it ends at its first sample
    more = sim.run(None, 1.0)
    assert len(more) == 1 and [e.type for e in sim.events].count("fall") == 1


def test_no_release_no_flight():
    """A run that never lets go has no flight records and the summary keys of before."""
    sim = physics.Simulator(PARAMS, physics.HolderLayout(positions_m=(BAR, NOWHERE)), start=GENERIC)
    traj = sim.run(lambda t, s: (0.5, -0.5), 0.5)
    assert traj.flights == [] and not sim.airborne
    assert "flights" not in traj.summary() and "fall" not in traj.summary()
    # releasing the one held hand while the other holds is no flight
    sim2 = physics.Simulator(PARAMS, physics.HolderLayout(positions_m=(BAR, NOWHERE)), start=GENERIC)
    sim2.grasp("R", 1)
    sim2.release("L")
    assert not sim2.airborne and sim2.flights == [] and sim2.holding_hand == "R"
    assert sim2.holding == {"L": None, "R": 1}


def test_release_schedule_on_run_matches_a_controller_release():
    """``run(..., release=(time_s, hand))``, the schedule form for open-loop sources: a zero-torque
    array run releasing L at 0.5 s is the motion of a controller calling ``sim.release`` at 0.5 s,
    bit for bit, down to the same fall; a bad schedule is refused by name."""
    holders = physics.HolderLayout(positions_m=(BAR, NOWHERE))
    a = physics.Simulator(PARAMS, holders, start=GENERIC)
    ta = a.run(np.zeros((500, 2)), 1.0, sample_dt_s=DT, release=(0.5, "L"))
    b = physics.Simulator(PARAMS, holders, start=GENERIC)
    tb = b.run(Releaser(0.5), 1.0, sample_dt_s=DT)
    assert [e.type for e in ta.events] == ["release", "fall"] and ta.events[0].time_s == pytest.approx(0.5)
    assert np.array_equal(ta.qpos, tb.qpos) and ta.flights == tb.flights and ta.events == tb.events
    with pytest.raises(ValueError, match="release"):
        physics.Simulator(PARAMS, holders, start=GENERIC).run(None, 0.1, release=(0.05, "X"))
