"""Whole-body quantities (physics/body.py, physics/kinematics.py): the vectorised and the scalar
form of each agree on random states, and both agree with MuJoCo's own quantities (energies from
mj_energyPos / mj_energyVel, subtree_com, subtree_angmom, the palm site) on the same states."""
import math

import mujoco
import numpy as np
import pytest

import physics
from physics import body, optimise
from physics import kinematics as kin
from physics.grip import mass_matrix

PARAMS = physics.PrimateParams()
HOLDERS = physics.HolderLayout(positions_m=((0.0, 0.0), (0.9, 0.0)))
N = 200


@pytest.fixture(scope="module")
def states():
    """Random states over (and beyond) the shoulder range, with brisk velocities."""
    rng = np.random.default_rng(7)
    qpos = np.column_stack([rng.uniform(-1.0, 1.0, (N, 2)), rng.uniform(-4.0, 4.0, N),
                            rng.uniform(-1.5, 4.5, (N, 2))])
    qvel = np.column_stack([rng.uniform(-3.0, 3.0, (N, 2)), rng.uniform(-12.0, 12.0, (N, 3))])
    return qpos, qvel


@pytest.fixture(scope="module")
def mujoco_side(states):
    """MuJoCo's quantities at each state: E_P, E_K, 1/2 v^T M v, COM (x, z), angular momentum
    about the world origin (+ toward +x below it, i.e. about -y), palm sites (x, z)."""
    bm = physics.build_model(PARAMS, HOLDERS, physics.SimSettings())
    m, d = bm.model, mujoco.MjData(bm.model)
    assert m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_ENERGY
    trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    out = {k: [] for k in ("pe", "ke", "ke_m", "com", "L0", "palm")}
    for q, v in zip(*states):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        mujoco.mj_energyPos(m, d)
        mujoco.mj_energyVel(m, d)
        mujoco.mj_subtreeVel(m, d)
        out["pe"].append(d.energy[0])
        out["ke"].append(d.energy[1])
        out["ke_m"].append(body.kinetic_energy_mass_matrix_j(mass_matrix(m, d), d.qvel.copy()))
        c, vc = d.subtree_com[trunk], d.subtree_linvel[trunk]
        mass = PARAMS.total_mass_kg
        # about the origin: L_com + M c x v_c; the model's hinges turn about -y
        l_y = d.subtree_angmom[trunk][1] + mass * (c[2] * vc[0] - c[0] * vc[2])
        out["com"].append(c[[0, 2]].copy())
        out["L0"].append(-l_y)
        out["palm"].append([d.site_xpos[bm.index.palm_site[h]][[0, 2]].copy() for h in physics.HANDS])
    return {k: np.asarray(v) for k, v in out.items()}


def test_kinetic_energy_forms_agree_with_mujoco(states, mujoco_side):
    qpos, qvel = states
    vec = body.kinetic_energy_j(qpos, qvel, PARAMS)
    scalar = np.array([body.kinetic_energy_j_scalar(q, v, PARAMS) for q, v in zip(qpos, qvel)])
    assert vec.shape == (N,) and vec.min() > 0.1
    np.testing.assert_allclose(scalar, vec, rtol=1e-12)
    np.testing.assert_allclose(mujoco_side["ke"], vec, rtol=1e-9)
    np.testing.assert_allclose(mujoco_side["ke_m"], vec, rtol=1e-9)


def test_potential_energy_forms_agree_with_mujoco(states, mujoco_side):
    qpos, _ = states
    for ref in (0.0, 0.37):
        vec = body.potential_energy_j(qpos, PARAMS, ref)
        scalar = np.array([body.potential_energy_j_scalar(q, PARAMS, ref) for q in qpos])
        np.testing.assert_allclose(scalar, vec, rtol=1e-12, atol=1e-11)
        # MuJoCo's E_P is world-referenced: sum m g z over the bodies
        mg_ref = PARAMS.total_mass_kg * physics.GRAVITY_M_S2 * ref
        np.testing.assert_allclose(mujoco_side["pe"] - mg_ref, vec, rtol=1e-9, atol=1e-9)
    # per-sample references broadcast (the trajectory's held holder changes along a run)
    refs = np.linspace(-1.0, 1.0, N)
    np.testing.assert_allclose(body.potential_energy_j(qpos, PARAMS, refs),
                               [body.potential_energy_j_scalar(q, PARAMS, r) for q, r in zip(qpos, refs)],
                               rtol=1e-12, atol=1e-11)


def test_centre_of_mass_forms_agree_with_mujoco(states, mujoco_side):
    qpos, _ = states
    vec = kin.com_pos(qpos, PARAMS)
    np.testing.assert_allclose(vec, mujoco_side["com"], atol=1e-12)
    origin = (0.3, -0.2)
    scalar = np.array([kin.com_pos_scalar(q, PARAMS, origin) for q in qpos])
    np.testing.assert_allclose(scalar, vec - np.array(origin), atol=1e-12)
    assert kin.com_pos_scalar(qpos[0], PARAMS) == pytest.approx(tuple(vec[0]), abs=1e-12)


def test_angular_momentum_forms_agree_with_mujoco(states, mujoco_side):
    qpos, qvel = states
    vec0 = body.angular_momentum(qpos, qvel, PARAMS, (0.0, 0.0))
    np.testing.assert_allclose(vec0, mujoco_side["L0"], rtol=1e-9, atol=1e-9)
    pivots = np.random.default_rng(3).uniform(-1.0, 1.0, (N, 2))
    vec = body.angular_momentum(qpos, qvel, PARAMS, pivots)
    scalar = np.array([body.angular_momentum_scalar(q, v, PARAMS, p) for q, v, p in zip(qpos, qvel, pivots)])
    np.testing.assert_allclose(scalar, vec, rtol=1e-12, atol=1e-11)
    # moving the reference point by p changes L by - p x (M v_com) (transfer rule)
    vcom = sum(link.mass_kg * v for link, _r, v, _w in body.link_states(qpos, qvel, PARAMS))
    shift = -(pivots[:, 0] * vcom[:, 1] - pivots[:, 1] * vcom[:, 0])
    np.testing.assert_allclose(vec, vec0 + shift, rtol=1e-10, atol=1e-10)
    # a body hanging still below the pivot and moving toward +x has L > 0
    hang = np.array([0.0, -1.0, 0.0, 0.0, 0.0])
    assert body.angular_momentum_scalar(hang, [1.0, 0.0, 0.0, 0.0, 0.0], PARAMS, (0.0, 0.0)) > 0


def test_wrap_angle_forms_agree():
    rng = np.random.default_rng(11)
    a = np.concatenate([rng.uniform(-30.0, 30.0, 500),
                        [0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 1e-300]])
    vec = kin.wrap_angle(a)
    scalar = np.array([kin.wrap_angle_scalar(float(x)) for x in a])
    np.testing.assert_array_equal(scalar, vec)
    assert np.all((vec > -math.pi) & (vec <= math.pi))
    np.testing.assert_allclose(np.cos(vec), np.cos(a), atol=1e-12)
    assert kin.wrap_angle_scalar(-math.pi) == math.pi


def test_grasp_rule_forms_agree_with_mujoco_palm(states, mujoco_side):
    """Targets placed near each palm: about half the palms fall inside the tolerance, and the
    speed limit is set at the median speed, so all four outcomes occur."""
    qpos, qvel = states
    rng = np.random.default_rng(5)
    tol = 0.03
    for j, hand in enumerate(physics.HANDS):
        palms = kin.palm_pos(qpos, PARAMS, hand)
        np.testing.assert_allclose(palms, mujoco_side["palm"][:, j], atol=1e-12)
        speeds = np.linalg.norm(kin.palm_vel(qpos, qvel, PARAMS, hand), axis=1)
        vmax = float(np.median(speeds))
        ang = rng.uniform(0.0, 2 * math.pi, N)
        gap = rng.uniform(0.0, 2.0 * tol, N)
        targets = palms + gap[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        for q, v, t, g in zip(qpos, qvel, targets, gap):
            d, speed, ok = body.grasp_test(q, v, PARAMS, hand, t, tol, vmax)
            gap2, s_speed, s_ok = body.grasp_test_scalar(q, v, PARAMS, hand, tuple(t), tol, vmax)
            assert math.sqrt(gap2) == pytest.approx(float(d), abs=1e-12) == pytest.approx(g, abs=1e-12)
            if abs(d - tol) < 1e-12 or abs(speed - vmax) < 1e-12:
                continue  # too close to a threshold for rounding to agree
            assert bool(ok) == s_ok == (g <= tol and speed <= vmax)
            assert (s_speed is None) == (g > tol)
            if s_speed is not None:
                assert s_speed == pytest.approx(float(speed), rel=1e-12)
        # the vectorised form over a whole batch equals its per-state calls
        d_all, speed_all, ok_all = body.grasp_test(qpos, qvel, PARAMS, hand, targets[0], tol, vmax)
        one = [body.grasp_test(q, v, PARAMS, hand, targets[0], tol, vmax) for q, v in zip(qpos, qvel)]
        np.testing.assert_array_equal(d_all, [o[0] for o in one])
        np.testing.assert_array_equal(ok_all, [o[2] for o in one])
    outcomes = set()
    for q, v, t in zip(qpos, qvel, targets):
        _g2, s, ok = body.grasp_test_scalar(q, v, PARAMS, "R", tuple(t), tol, vmax)
        outcomes.add((s is not None, ok))
    assert outcomes == {(False, False), (True, False), (True, True)}


def test_step_torques_are_the_controllers_commands():
    """The simulator records every step's torque once (Trajectory.step_torque_nm): equal to what
    the mid-level controller logs itself, and to the clipped plan of an open-loop run."""
    setup = optimise.single_swing_setup()
    sim = physics.Simulator(setup.params, setup.holders, start=setup.start)
    ctrl = physics.MidLevelController(setup.params, setup.holders, record_torques=True)
    traj = sim.run(ctrl, 1.5, sample_dt_s=1 / 24)
    t_log, u_log = ctrl.torque_log()
    np.testing.assert_array_equal(traj.step_time_s, t_log)
    np.testing.assert_array_equal(traj.step_torque_nm, u_log)
    assert len(traj) < traj.step_time_s.size and np.abs(u_log).max() > 1.0
    lim = setup.params.torque_limit_nm
    t = np.linspace(0.0, 1.0, 11)
    torque = physics.SampledTorque(t, np.column_stack([np.linspace(-2 * lim, 2 * lim, 11), np.zeros(11)]))
    sim2 = physics.Simulator(setup.params, setup.holders, start=setup.start)
    traj2 = sim2.run(torque, 1.0, sample_dt_s=0.1)
    dt = sim2.settings.timestep_s
    steps = np.arange(int(round(1.0 / dt)) + 1) * dt
    np.testing.assert_array_equal(traj2.step_time_s, steps)
    np.testing.assert_array_equal(traj2.step_torque_nm, np.clip(torque.at(steps), -lim, lim))
