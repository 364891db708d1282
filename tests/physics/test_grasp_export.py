"""Grasp and miss semantics (both the open-loop rollout path and the closed-loop per-step
path), and the MJCF export."""

import mujoco
import numpy as np
import pytest

import physics
from test_impact import BAR, GENERIC, slow_point

PARAMS = physics.PrimateParams()


def zero_controller(t, sim):
    return (0.0, 0.0)


@pytest.fixture(scope="module")
def slow_target():
    return slow_point(PARAMS, GENERIC, "R", (0.3, 2.0), (0.4, 1.2))


@pytest.fixture(scope="module")
def fast_target():
    return slow_point(PARAMS, GENERIC, "R", (0.1, 2.0), (3.0, 10.0))


@pytest.mark.parametrize("source", [None, zero_controller], ids=["open-loop", "callable"])
def test_slow_approach_grasps(slow_target, source):
    t_star, xz, speed_star = slow_target
    holders = physics.HolderLayout(positions_m=(BAR, xz))
    sim = physics.Simulator(PARAMS, holders, start=GENERIC)
    traj = sim.run(source, t_star + 0.3, sample_dt_s=1 / 24)
    types = [(e.type, e.hand, e.holder) for e in traj.events]
    assert types == [("grasp", "R", 1), ("release", "L", 0)], traj.events
    g, r = traj.events
    assert g.time_s == r.time_s and g.time_s <= t_star + 1e-9
    assert 0.0 < g.palm_speed_m_s <= sim.settings.grasp_max_speed_m_s
    assert g.kinetic_energy_lost_j > 0.0
    after = traj.time_s > g.time_s
    assert set(traj.holding_hand[i] for i in np.flatnonzero(after)) == {"R"}
    assert np.all(traj.holding_holder[after] == 1) and np.all(traj.holding_holder[~after] == 0)
    assert np.all(traj.target_holder[after] == -1)  # no holder after holder 1
    # the grip closed where the palm was, within the tolerance of the holder, and holds it there
    palm_r = traj.palm_pos_m[after, 1]
    assert np.linalg.norm(palm_r - np.array(xz), axis=1).max() <= sim.settings.grasp_tolerance_m + 1e-6
    assert np.ptp(palm_r, axis=0).max() < 1e-5
    print(f"\ngrasp ({'open-loop' if source is None else 'callable'}) at t={g.time_s:.3f} s, "
          f"{g.palm_speed_m_s:.2f} m/s, lost {g.kinetic_energy_lost_j:.3f} J")


def test_both_paths_agree(slow_target):
    t_star, xz, _ = slow_target
    holders = physics.HolderLayout(positions_m=(BAR, xz))
    a = physics.Simulator(PARAMS, holders, start=GENERIC).run(None, t_star + 0.3, sample_dt_s=1 / 24)
    b = physics.Simulator(PARAMS, holders, start=GENERIC).run(zero_controller, t_star + 0.3, sample_dt_s=1 / 24)
    assert [(e.type, e.time_s) for e in a.events] == [(e.type, e.time_s) for e in b.events]
    assert np.abs(a.qpos - b.qpos).max() < 1e-9 and np.abs(a.total_energy_j - b.total_energy_j).max() < 1e-9


@pytest.mark.parametrize("source", [None, zero_controller], ids=["open-loop", "callable"])
def test_fast_pass_is_one_miss(fast_target, source):
    t_star, xz, speed_star = fast_target
    holders = physics.HolderLayout(positions_m=(BAR, xz))
    sim = physics.Simulator(PARAMS, holders, start=GENERIC)
    traj = sim.run(source, t_star + 0.1, sample_dt_s=1 / 24)
    assert [(e.type, e.hand, e.holder) for e in traj.events] == [("miss", "R", 1)]
    miss = traj.events[0]
    assert miss.palm_speed_m_s > sim.settings.grasp_max_speed_m_s
    assert abs(miss.time_s - t_star) < 0.03 and abs(miss.palm_speed_m_s - speed_star) < 0.3 * speed_star
    assert miss.kinetic_energy_lost_j == 0.0
    assert set(traj.holding_hand) == {"L"} and np.all(traj.holding_holder == 0)
    assert np.all(traj.target_holder == 1)  # still the target
    print(f"\nmiss ({'open-loop' if source is None else 'callable'}) at t={miss.time_s:.3f} s, "
          f"{miss.palm_speed_m_s:.2f} m/s")


def test_release_on_request_then_free_flight():
    holders = physics.HolderLayout(positions_m=(BAR, (5.0, 2.0)))
    sim = physics.Simulator(PARAMS, holders, start=GENERIC)
    sim.run(None, 0.2)
    sim.release("L")
    assert sim.holding_hand == "" and sim.events[-1].type == "release"
    traj = sim.run(None, 0.2)
    assert set(traj.holding_hand) == {""}
    com_z = traj.com_pos_m[:, 1]
    # in flight the centre of mass falls ballistically: z'' = -g
    acc = np.diff(com_z, 2) / traj.timestep_s ** 2
    assert np.allclose(acc, -physics.GRAVITY_M_S2, atol=1e-3)


def test_mjcf_export_reloads_with_the_same_dynamics():
    holders = physics.HolderLayout(positions_m=(BAR, (5.0, 2.0)))
    sim = physics.Simulator(PARAMS, holders, start=GENERIC)
    qpos0, qvel0 = sim.data.qpos.copy(), sim.data.qvel.copy()
    xml = physics.build_model(PARAMS, holders, sim.settings).mjcf_xml()
    model = mujoco.MjModel.from_xml_string(xml)
    for name in ("body_mass", "body_inertia", "body_ipos", "jnt_range", "dof_damping", "actuator_ctrlrange",
                 "eq_solref", "eq_solimp", "eq_active0"):
        assert np.array_equal(getattr(model, name), getattr(sim.model, name)), name
    assert model.opt.timestep == sim.model.opt.timestep and model.opt.integrator == sim.model.opt.integrator
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = qpos0, qvel0
    t = np.linspace(0, 1.0, 11)
    torque = physics.SampledTorque(t, np.stack([np.sin(3 * t), np.cos(2 * t)], axis=1))
    n = 500
    plan = torque.at(np.arange(n) * model.opt.timestep)
    for k in range(n):
        d.ctrl[:] = plan[k]
        mujoco.mj_step(model, d)
    traj = sim.run(torque, n * model.opt.timestep)
    err = float(np.abs(d.qpos - traj.qpos[-1]).max())
    print(f"\nMJCF reload: max |qpos| difference after {n} steps = {err:.2g}")
    assert err < 1e-9


def test_each_fast_pass_is_one_miss(fast_target):
    """Over 6 s the palm passes the holder three times, always fast: three misses, one per pass,
    at the entries into the tolerance seen on the same swing without a target in reach."""
    _, xz, _ = fast_target
    probe = physics.Simulator(PARAMS, physics.HolderLayout(positions_m=(BAR, (9.0, 9.0))), start=GENERIC).run(None, 6.0)
    dist = np.linalg.norm(probe.palm_pos_m[:, 1] - np.array(xz), axis=1)
    speed = np.linalg.norm(probe.palm_vel_m_s[:, 1], axis=1)
    inside = dist <= physics.SimSettings().grasp_tolerance_m
    entries = np.flatnonzero(np.diff(inside.astype(int)) == 1) + 1
    assert speed[inside].min() > 2.0 and entries.size >= 2
    traj = physics.Simulator(PARAMS, physics.HolderLayout(positions_m=(BAR, xz)), start=GENERIC).run(None, 6.0)
    misses = [e for e in traj.events if e.type == "miss"]
    assert len(traj.events) == len(misses) == entries.size
    assert np.allclose([e.time_s for e in misses], probe.time_s[entries], atol=1e-9)
    assert np.allclose([e.palm_speed_m_s for e in misses], speed[entries], rtol=1e-6)
