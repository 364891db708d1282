"""Grasp impact: the simulator's post-switch state against the analytic plastic impact.

The analytic side is derived here and in oracle.py, not with physics.grip: a grip impulse acts
at the grasping palm only, so with the palm's (x, z) and the three absolute link angles as
coordinates it changes only the palm's momenta; the three angle momenta p_j (oracle.momenta_about_palm)
are conserved, and after the impact the palm is at rest, so thd+ = M'(th)^-1 p with M' the mass
matrix of the tree hanging from the NEW holder.  Angular momentum about the new holder is
1^T p (checked here against sum m r x v + I w computed from the link data).
"""
import math

import mujoco
import numpy as np

import physics
from oracle import HangingTree, momenta_about_palm, tree_state

BAR = (0.0, 2.0)
GENERIC = physics.StartState(theta_h_deg=-30.0, shoulder_deg=(200.0, -20.0), theta_h_rate_deg_s=80.0,
                             shoulder_rate_deg_s=(40.0, 40.0))


def _u(a):
    return np.array([math.sin(a), -math.cos(a)])


def _du(a):
    return np.array([math.cos(a), math.sin(a)])


def first_principles(params, qpos, qvel, point):
    """(kinetic energy, angular momentum about ``point`` (about -y, + with the angles)) from the
    link data and qpos/qvel = [x, z, phi, q_L, q_R]."""
    s, sd = np.asarray(qpos[:2], float), np.asarray(qvel[:2], float)
    links = [(params.trunk, qpos[2], qvel[2]), (params.arm, qpos[2] + qpos[3], qvel[2] + qvel[3]),
             (params.arm, qpos[2] + qpos[4], qvel[2] + qvel[4])]
    ke, h = 0.0, 0.0
    for link, a, w in links:
        r = s + link.com_m * _u(a) - np.asarray(point, float)
        v = sd + link.com_m * w * _du(a)
        ke += 0.5 * link.mass_kg * v @ v + 0.5 * link.inertia_kgm2 * w * w
        # about -y (the angles' sense): h = -(r x m v)_y = m (r_x v_z - r_z v_x), plus I w
        h += link.mass_kg * (r[0] * v[1] - r[1] * v[0]) + link.inertia_kgm2 * w
    return ke, h


def analytic_impact(params, qpos, qvel, hand):
    """Post-impact (KE, H about the grasping palm, thd+) from the pre-impact state, for a grasp by
    ``hand`` with the old grip released at the same instant."""
    a = qpos[2] + qpos[3 if hand == "L" else 4]
    ad = qvel[2] + qvel[3 if hand == "L" else 4]
    palm = np.asarray(qpos[:2]) + params.arm_length_m * _u(a)
    palm_vel = np.asarray(qvel[:2]) + params.arm_length_m * ad * _du(a)
    tree = HangingTree.from_params(params, palm)
    th, thd = tree_state(qpos, qvel, hand)
    p = momenta_about_palm(tree, th, thd, palm_vel)
    thd_after = np.linalg.solve(tree.mass_matrix(th), p)
    ke_after = 0.5 * thd_after @ tree.mass_matrix(th) @ thd_after
    return ke_after, float(np.sum(p)), th, thd_after, tree, palm, float(np.linalg.norm(palm_vel))


# For the direct grasp: the R palm moving at about 1.6 m/s; after the switch both shoulders stay
# well inside their range for the 0.4 s checked (asserted: a joint limit would end the comparison).
DIRECT = physics.StartState(theta_h_deg=10.0, shoulder_deg=(130.0, 170.0), theta_h_rate_deg_s=-60.0,
                            shoulder_rate_deg_s=(60.0, -80.0))


def _grasp_now_setup():
    params = physics.PrimateParams()
    probe = physics.Simulator(params, physics.HolderLayout(positions_m=(BAR, (9.0, 9.0))), start=DIRECT)
    palm_r = probe.palm_xz("R")
    holders = physics.HolderLayout(positions_m=(BAR, tuple(palm_r)))
    return params, holders, physics.Simulator(params, holders, start=DIRECT)


def test_direct_grasp_matches_plastic_impact():
    params, holders, sim = _grasp_now_setup()
    qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
    ke_before, _ = first_principles(params, qpos, qvel, (0, 0))
    ke_an, h_an, th, thd_an, tree, palm, speed = analytic_impact(params, qpos, qvel, "R")
    _, h_before = first_principles(params, qpos, qvel, palm)
    ev = sim.grasp("R", 1)
    ke_sim, h_sim = first_principles(params, sim.data.qpos, sim.data.qvel, palm)
    traj = sim.run(None, 0.4)
    lo, hi = params.shoulder_range_rad
    assert lo + 0.1 < traj.qpos[:, 3:5].min() and traj.qpos[:, 3:5].max() < hi - 0.1, "hit a joint limit"
    ke_mj = traj.kinetic_energy_j[0]
    err_ke = abs(ke_sim - ke_an) / ke_an
    err_h = abs(h_sim - h_an) / abs(h_an)
    print(f"\ndirect grasp at {speed:.2f} m/s: KE {ke_before:.4f} -> {ke_an:.4f} J analytic, {ke_sim:.4f} J "
          f"simulated (err {100 * err_ke:.2g} %, MuJoCo's energy {ke_mj:.4f} J); H about the new holder "
          f"{h_before:.5f} analytic {h_an:.5f} simulated {h_sim:.5f} (err {100 * err_h:.2g} %)")
    assert speed > 0.5 and ke_before - ke_an > 0.2  # a real impact
    assert abs(h_before - h_an) < 1e-9 * abs(h_an)  # 1^T p is the angular momentum about the palm
    assert err_ke < 0.01 and err_h < 0.01
    assert abs(ke_mj - ke_an) < 0.01 * ke_an
    assert abs(ev.kinetic_energy_lost_j - (ke_before - ke_an)) < 0.01 * (ke_before - ke_an)
    assert abs(ev.palm_speed_m_s - speed) < 1e-9
    # no spurious impulse afterwards: the post-impact state then swings like the oracle's tree
    th_end, _ = tree.simulate(th, thd_an, 0.4)
    traj_palm_l = traj.palm_pos_m[-1, 0]
    err = float(np.linalg.norm(tree.free_palm(th_end) - traj_palm_l))
    print(f"  0.4 s after the switch: free (L) palm vs oracle {err * 1e3:.4f} mm")
    assert err < 1e-3
    assert traj.holding_hand[0] == "R" and traj.holding_holder[0] == 1


class Recorder:
    """Zero torque; remembers the state before every step to reconstruct the pre-impact state."""

    def __init__(self):
        self.pre_step = None
        self.pre_impact = None

    def __call__(self, t, sim):
        self.pre_step = (sim.data.qpos.copy(), sim.data.qvel.copy(), sim.data.eq_active.copy(),
                         sim.data.mocap_pos.copy())
        return (0.0, 0.0)

    def on_event(self, event, sim):
        if event.type == "grasp" and self.pre_impact is None:
            qpos, qvel, eq, mocap = self.pre_step
            d = mujoco.MjData(sim.model)
            d.qpos[:], d.qvel[:], d.eq_active[:], d.mocap_pos[:] = qpos, qvel, eq, mocap
            mujoco.mj_step(sim.model, d)  # the same step the simulator just took
            self.pre_impact = (d.qpos.copy(), d.qvel.copy(), sim.data.qpos.copy(), sim.data.qvel.copy())


def slow_point(params, start, hand, t_range, speed_range):
    """(time, palm xz, speed) of a point on the free swing's ``hand`` palm path within the ranges."""
    traj = physics.Simulator(params, physics.HolderLayout(positions_m=(BAR, (9.0, 9.0))), start=start).run(None, t_range[1])
    h = 0 if hand == "L" else 1
    speed = np.linalg.norm(traj.palm_vel_m_s[:, h], axis=1)
    ok = np.nonzero((traj.time_s >= t_range[0]) & (speed >= speed_range[0]) & (speed <= speed_range[1]))[0]
    assert ok.size, "no such point on the path"
    k = ok[0]
    return float(traj.time_s[k]), tuple(traj.palm_pos_m[k, h]), float(speed[k])


def test_grasp_during_run_matches_plastic_impact():
    params = physics.PrimateParams()
    t_star, xz, _ = slow_point(params, GENERIC, "R", (0.3, 2.0), (1.0, 1.6))
    sim = physics.Simulator(params, physics.HolderLayout(positions_m=(BAR, xz)), start=GENERIC)
    rec = Recorder()
    traj = sim.run(rec, t_star + 0.2)
    grasps = traj.grasp_events()
    assert len(grasps) == 1 and rec.pre_impact is not None
    qpos, qvel, qpos_after, qvel_after = rec.pre_impact
    ke_before, _ = first_principles(params, qpos, qvel, (0, 0))
    ke_an, h_an, *_rest, palm, speed = analytic_impact(params, qpos, qvel, "R")
    ke_sim, h_sim = first_principles(params, qpos_after, qvel_after, palm)
    err_ke = abs(ke_sim - ke_an) / ke_an
    err_h = abs(h_sim - h_an) / abs(h_an)
    print(f"\ngrasp in a run at {speed:.2f} m/s: KE lost {ke_before - ke_an:.4f} J analytic, "
          f"{grasps[0].kinetic_energy_lost_j:.4f} J reported; post-impact KE err {100 * err_ke:.2g} %, "
          f"H err {100 * err_h:.2g} %")
    assert err_ke < 0.01 and err_h < 0.01
    assert abs(grasps[0].kinetic_energy_lost_j - (ke_before - ke_an)) < 0.01 * (ke_before - ke_an)
