"""The MuJoCo simulator against the independent reduced-coordinate Lagrangian (oracle.py)."""
import math

import numpy as np
import pytest

import physics
from oracle import HangingTree, hand_torques, tree_state

BAR = (0.0, 2.0)
# A generic swing: holding arm 30 deg behind the bar, both shoulders off their rests and moving;
# it stays 20+ deg inside the -60..240 deg shoulder range for the whole run (asserted).
GENERIC = physics.StartState(theta_h_deg=-30.0, shoulder_deg=(200.0, -20.0), theta_h_rate_deg_s=80.0,
                             shoulder_rate_deg_s=(40.0, 40.0))
DURATION_S = 2.0
TOL_M = 1e-3


def _run_both(params, torque=None):
    holders = physics.HolderLayout(positions_m=(BAR, (5.0, 2.0)))
    sim = physics.Simulator(params, holders, start=GENERIC)
    th0, thd0 = tree_state(sim.data.qpos, sim.data.qvel, "L")
    dt = sim.settings.timestep_s
    nsteps = int(round(DURATION_S / dt))
    if isinstance(torque, physics.SampledTorque):
        held = torque.at(np.arange(nsteps) * dt)  # the simulator's zero-order hold on its step grid
    else:
        held = torque
    traj = sim.run(torque, DURATION_S)
    lo, hi = params.shoulder_range_rad
    assert lo + 0.1 < traj.qpos[:, 3:5].min() and traj.qpos[:, 3:5].max() < hi - 0.1, "hit a joint limit"
    assert not traj.events
    tree = HangingTree.from_params(params, BAR)
    th, thd = tree.simulate(th0, thd0, DURATION_S,
                            torque=None if held is None else hand_torques(held, "L"), dt_hold=dt)
    err_palm = float(np.linalg.norm(tree.free_palm(th) - traj.palm_pos_m[-1, 1]))
    err_shoulder = float(np.linalg.norm(tree.shoulder(th) - traj.qpos[-1, 0:2]))
    # the holding palm must stay on the bar (the grip's constraint slack)
    slack = float(np.abs(traj.palm_pos_m[:, 0] - np.array(BAR)).max())
    return err_palm, err_shoulder, slack, traj


def test_free_swing_matches_oracle():
    err, err_s, slack, _ = _run_both(physics.PrimateParams())
    print(f"\noracle, torque-free: free palm error after {DURATION_S} s = {err * 1e3:.4f} mm, "
          f"shoulder {err_s * 1e3:.4f} mm, grip slack {slack * 1e3:.4f} mm")
    assert err < TOL_M
    assert slack < 1e-4


def test_torque_profile_with_damping_matches_oracle():
    t = np.linspace(0.0, DURATION_S, 401)
    torque = physics.SampledTorque(t, np.stack([3.0 * np.sin(2 * math.pi * 0.7 * t),
                                                1.0 + 2.0 * np.cos(2 * math.pi * 1.3 * t)], axis=1))
    params = physics.PrimateParams(joint_damping_nms=0.05)
    err, err_s, slack, traj = _run_both(params, torque)
    print(f"\noracle, sinusoidal torques + damping 0.05 N m s: free palm error = {err * 1e3:.4f} mm, "
          f"shoulder {err_s * 1e3:.4f} mm, grip slack {slack * 1e3:.4f} mm")
    assert err < TOL_M
    assert traj.actuator_work_j[-1] != 0.0


def test_torque_array_matches_oracle():
    rng = np.random.default_rng(7)
    nsteps = int(round(DURATION_S / 0.002))
    # a smooth but irregular profile: a few random Fourier modes
    tt = np.arange(nsteps) * 0.002
    arr = np.zeros((nsteps, 2))
    for j in range(2):
        for f in (0.4, 1.1, 2.3):
            arr[:, j] += rng.uniform(-0.8, 0.8) * np.sin(2 * math.pi * f * tt + rng.uniform(0, 6.28))
    err, err_s, slack, _ = _run_both(physics.PrimateParams(), arr)
    print(f"\noracle, array torques: free palm error = {err * 1e3:.4f} mm")
    assert err < TOL_M
