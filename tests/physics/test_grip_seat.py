"""Grip seating (``SimSettings.grip_seat_s``): after a catch the grip anchor moves from where the
palm closed (up to the grasp tolerance short of the holder) onto the holder's centre.

Checked here: the anchor reaches the centre within the set time and the palm follows; the
per-step and the open-loop (``mujoco.rollout``) paths give the same run to the bit; a rewind in
the middle of a seating continues to the bit; the work the moving anchor does is booked
(``grip_work_j``) and equals an independent figure (a hanging body lifted by its grip:
m g dz); the energy ledger closes with seating on; seating off changes nothing.
"""
import numpy as np
import pytest

import physics
from physics import kinematics as kin
from physics.midlevel import MidLevelParams
from physics.traverse import row_of_holders, run_traverse
from test_impact import BAR, GENERIC, slow_point

PARAMS = physics.PrimateParams()
DT = physics.SimSettings().timestep_s
SEAT_S = 0.15


@pytest.fixture(scope="module")
def scene():
    """A swing whose R palm passes holder 1 slowly (placed on the palm's free path a little
    after the point where it first comes within the tolerance, so the grasp closes short of it);
    an open-loop torque on both shoulders."""
    t_star, xz, _ = slow_point(PARAMS, GENERIC, "R", (0.3, 2.0), (0.4, 1.2))
    holders = physics.HolderLayout(positions_m=(BAR, xz, (xz[0] + 0.9, xz[1])))
    n = int(round((t_star + 0.8) / DT))
    t = np.arange(n + 1) * DT
    plan = np.stack([0.3 * np.sin(3 * t), -0.2 * np.sin(2 * t)], axis=1)
    return holders, plan, t_star


def _sim(holders, seat_s=SEAT_S):
    return physics.Simulator(PARAMS, holders, physics.SimSettings(grip_seat_s=seat_s), start=GENERIC)


def _closed_loop(plan):
    return lambda t, sim: plan[int(round(t / DT))]


def test_the_anchor_moves_onto_the_holder_centre_within_the_seat_time(scene):
    holders, plan, _ = scene
    sim = _sim(holders)
    traj = sim.run(plan, (len(plan) - 1) * DT)
    grasps = traj.grasp_events()
    assert len(grasps) == 1 and grasps[0].holder == 1
    t_g = grasps[0].time_s
    palm = kin.palm_pos(traj.qpos, PARAMS, "R")
    gap = np.linalg.norm(palm - np.asarray(holders.positions_m[1]), axis=1)
    k_g = int(np.argmin(np.abs(traj.time_s - t_g)))
    print(f"\nseating {SEAT_S} s: palm {1000 * gap[k_g]:.1f} mm from the holder at the catch, "
          f"{1000 * gap[k_g + int(SEAT_S / DT / 2)]:.1f} mm half way, "
          f"{1e6 * gap[k_g + int(SEAT_S / DT) + 10]:.2f} um after; grip work {traj.grip_work_j[-1]:+.4f} J")
    assert gap[k_g] > 0.02  # the catch closes short of the holder (grasp tolerance 0.03 m)
    assert np.all(np.diff(gap[k_g:k_g + int(SEAT_S / DT)]) < 1e-4)  # pulled onto it, no overshoot
    assert gap[k_g + int(SEAT_S / DT) + 10] < 2e-5  # seated within the set time (+ 20 ms)
    assert np.array_equal(sim.grip_anchor_xz("R"), np.asarray(holders.positions_m[1]))
    assert sim.seating_hands == []
    # and the grip without seating stays where the palm closed
    off = physics.Simulator(PARAMS, holders, start=GENERIC).run(plan, (len(plan) - 1) * DT)
    assert np.linalg.norm(kin.palm_pos(off.qpos[-1], PARAMS, "R") - holders.positions_m[1]) > 0.02
    assert not off.grip_work_j.any()


def test_open_loop_and_closed_loop_runs_agree_to_the_bit(scene):
    holders, plan, _ = scene
    duration = (len(plan) - 1) * DT
    a = _sim(holders).run(plan, duration)  # mujoco.rollout in chunks
    b = _sim(holders).run(_closed_loop(plan), duration)  # per step
    assert a.grasp_events() and a.grip_work_j[-1] != 0.0
    assert np.array_equal(a.qpos, b.qpos) and np.array_equal(a.qvel, b.qvel)
    assert np.array_equal(a.grip_work_j, b.grip_work_j)
    assert np.array_equal(a.total_energy_j, b.total_energy_j)


@pytest.mark.parametrize("path", ["open-loop", "closed-loop"])
def test_a_rewind_in_the_middle_of_a_seating_continues_to_the_bit(scene, path):
    holders, plan, _ = scene
    probe = _sim(holders).run(plan, (len(plan) - 1) * DT)
    t_g = probe.grasp_events()[0].time_s
    k_mid = int(round((t_g + 0.4 * SEAT_S) / DT))
    sim = _sim(holders)
    src = plan if path == "open-loop" else _closed_loop(plan)
    sim.run(src if path == "closed-loop" else plan[:k_mid + 1], k_mid * DT)
    assert sim.seating_hands == ["R"]
    saved = sim.save_state()
    rest = (len(plan) - 1 - k_mid) * DT
    tail_src = plan[k_mid:] if path == "open-loop" else src
    first = sim.run(tail_src, rest)
    sim.restore_state(saved)
    again = sim.run(tail_src, rest)
    other = _sim(holders)
    other.restore_state(saved)
    third = other.run(tail_src, rest)
    for t in (again, third):
        assert np.array_equal(first.qpos, t.qpos) and np.array_equal(first.grip_work_j, t.grip_work_j)
    # and the same as the run that never stopped
    k0 = int(np.argmin(np.abs(probe.time_s - first.time_s[0])))
    assert np.array_equal(first.qpos, probe.qpos[k0:k0 + len(first)])


def _hanging_lift(seat_s, drop_m=0.025):
    """A body hanging at rest from holder 0 with its palm ``drop_m`` below the holder's centre
    (resumed there): the seating lifts it onto the holder."""
    holders = physics.HolderLayout(positions_m=((0.0, 2.0), (5.0, 2.0)))
    sim = physics.Simulator(PARAMS, holders, physics.SimSettings(grip_seat_s=seat_s))
    q, v = sim.data.qpos.copy(), sim.data.qvel.copy()
    q[1] -= drop_m
    sim.resume(q, v, 0.0, "L", 0)
    return sim, sim.run(None, seat_s + 0.3)


def test_the_grip_work_is_the_lift_m_g_dz():
    """Independent figure: the hanging body rises by dz with (almost) no motion left, so the
    anchor's work is m g dz; the simulation's energy change is the same."""
    drop = 0.025
    sim, traj = _hanging_lift(SEAT_S, drop)
    mgdz = PARAMS.total_mass_kg * physics.params.GRAVITY_M_S2 * drop
    delta_e = traj.total_energy_j[-1] - traj.total_energy_j[0]
    print(f"\nlift {1000 * drop:.0f} mm in {SEAT_S} s: m g dz {mgdz:.4f} J, dE {delta_e:.4f} J, "
          f"grip work {traj.grip_work_j[-1]:.4f} J, KE left {traj.kinetic_energy_j[-1]:.1e} J")
    assert traj.kinetic_energy_j[-1] < 1e-5
    assert abs(delta_e - mgdz) < 1e-4 * mgdz
    assert abs(traj.grip_work_j[-1] - mgdz) < 5e-3 * mgdz
    assert abs(traj.energy_unaccounted_j()) < 5e-3 * mgdz


def test_the_booking_error_falls_with_the_seat_time():
    """The anchor moves in steps (a mocap body holds still over a physics step), which excites the
    stiff grip; the work booked differs from the energy change by the integrator's error there,
    which falls fast with a slower seating."""
    errs = [abs(_hanging_lift(s)[1].energy_unaccounted_j()) for s in (0.1, 0.15, 0.3)]
    print("\nunbooked after a 25 mm lift at 0.1 / 0.15 / 0.3 s: " + " / ".join(f"{e:.1e}" for e in errs) + " J")
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3


def test_resume_with_seating_seats_the_grip():
    sim, traj = _hanging_lift(SEAT_S)
    palm = kin.palm_pos(traj.qpos[-1], PARAMS, "L")
    assert np.linalg.norm(palm - np.array([0.0, 2.0])) < 2e-5


def test_a_grip_forced_away_from_its_holder_does_not_seat(scene):
    """A grip closed beyond the grasp tolerance (a controller's forced switch) stays where the
    palm closed: seating on runs such a scene exactly as seating off."""
    holders, plan, _ = scene
    far = physics.HolderLayout(positions_m=(BAR, (9.0, 9.0), (9.9, 9.0)))

    def forced(t, sim):
        if abs(t - 0.5) < 0.5 * DT:
            sim.grasp("R", 1)
        return plan[int(round(t / DT))]

    a = physics.Simulator(PARAMS, far, physics.SimSettings(grip_seat_s=SEAT_S), start=GENERIC).run(forced, 1.0)
    b = physics.Simulator(PARAMS, far, start=GENERIC).run(forced, 1.0)
    assert a.grasp_events() and np.array_equal(a.qpos, b.qpos) and not a.grip_work_j.any()


def test_settings_refuse_bad_seat_times():
    for bad in (-0.1, float("nan"), 2.0, "0.1"):
        with pytest.raises(ValueError):
            physics.SimSettings(grip_seat_s=bad)


def test_a_flat_row_at_two_arm_lengths_is_crossed_with_seating():
    """1.2 m = two arm lengths: a grip left up to 3 cm short of its holder leaves the next holder
    out of the palm's reach (zero margin); seated on the centres, the mid level's default
    (continuous) gait crosses a flat row of five (measured: 51.8 s, 6 / 5 / 6 forward swings
    for holders 2-4; without seating holders 1-2 in 60 s)."""
    holders = row_of_holders(5, 1.2)
    traj, st = run_traverse(PARAMS, holders, None, MidLevelParams(gait="continuous"),
                            physics.SimSettings(grip_seat_s=SEAT_S), max_duration_s=60.0,
                            raise_on_unreachable=False)
    print(f"\n1.2 m flat row of 5, seating {SEAT_S} s: crossed {st['success']}, holders "
          f"{st['holders_reached']}, {st['duration_s']:.1f} s, swings {st['forward_swings_later']}")
    assert st["success"] and st["holders_reached"] == [1, 2, 3, 4]
    for ev in traj.grasp_events():  # each grip seated on its holder's centre
        k = int(np.searchsorted(traj.time_s, ev.time_s + SEAT_S + 0.05))
        if k < len(traj) and traj.holding_holder[k] == ev.holder:
            palm = kin.palm_pos(traj.qpos[k], PARAMS, ev.hand)
            assert np.linalg.norm(palm - np.asarray(holders.positions_m[ev.holder])) < 1e-4
