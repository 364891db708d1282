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


_ORACLE_CACHE = {}


class _Callable:
    def __init__(self, sampled):
        self.sampled = sampled

    def __call__(self, t, sim):
        return self.sampled.at([t])[0]


def _run_both(params, torque=None, held=None):
    holders = physics.HolderLayout(positions_m=(BAR, (5.0, 2.0)))
    sim = physics.Simulator(params, holders, start=GENERIC)
    th0, thd0 = tree_state(sim.data.qpos, sim.data.qvel, "L")
    dt = sim.settings.timestep_s
    nsteps = int(round(DURATION_S / dt))
    held = torque if held is None else held
    if isinstance(held, physics.SampledTorque):
        held = held.at(np.arange(nsteps) * dt)  # the simulator's zero-order hold on its step grid
    traj = sim.run(torque, DURATION_S)
    lo, hi = params.shoulder_range_rad
    assert lo + 0.1 < traj.qpos[:, 3:5].min() and traj.qpos[:, 3:5].max() < hi - 0.1, "hit a joint limit"
    assert not traj.events
    tree = HangingTree.from_params(params, BAR)
    key = (params, tuple(th0), tuple(thd0), None if held is None else np.asarray(held).tobytes())
    if key not in _ORACLE_CACHE:  # the sampled and callable variants share one oracle run
        _ORACLE_CACHE[key] = tree.simulate(th0, thd0, DURATION_S,
                                           torque=None if held is None else hand_torques(held, "L"), dt_hold=dt)
    th, thd = _ORACLE_CACHE[key]
    err_palm = float(np.linalg.norm(tree.free_palm(th) - traj.palm_pos_m[-1, 1]))
    err_shoulder = float(np.linalg.norm(tree.shoulder(th) - traj.qpos[-1, 0:2]))
    # the holding palm must stay on the bar (the grip's constraint slack)
    slack = float(np.abs(traj.palm_pos_m[:, 0] - np.array(BAR)).max())
    return err_palm, err_shoulder, slack, traj


def test_free_swing_matches_oracle():
    err, err_s, slack, traj = _run_both(physics.PrimateParams())
    print(f"\noracle, torque-free: free palm error after {DURATION_S} s = {err * 1e3:.4f} mm, "
          f"shoulder {err_s * 1e3:.4f} mm, grip slack {slack * 1e3:.4f} mm")
    assert err < TOL_M
    assert slack < 1e-4
    # the comparison has teeth: an oracle with a 1 % heavier arm is ~1000x further off
    wrong = HangingTree.from_params(physics.PrimateParams(arm_mass_kg=0.808), BAR)
    sim0 = physics.Simulator(physics.PrimateParams(), physics.HolderLayout(positions_m=(BAR, (5.0, 2.0))),
                             start=GENERIC)
    th, _ = wrong.simulate(*tree_state(sim0.data.qpos, sim0.data.qvel, "L"), DURATION_S)
    err_wrong = float(np.linalg.norm(wrong.free_palm(th) - traj.palm_pos_m[-1, 1]))
    print(f"  (an oracle with a 1 % heavier arm is off by {err_wrong * 1e3:.1f} mm)")
    assert err_wrong > 100 * err


@pytest.mark.parametrize("kind", ["sampled", "callable"])
def test_torque_profile_with_damping_matches_oracle(kind):
    """Sinusoidal shoulder torques with joint damping, as a SampledTorque (the open-loop rollout
    path) and as the same function called every step (the closed-loop path)."""
    t = np.linspace(0.0, DURATION_S, 401)
    torque = physics.SampledTorque(t, np.stack([3.0 * np.sin(2 * math.pi * 0.7 * t),
                                                1.0 + 2.0 * np.cos(2 * math.pi * 1.3 * t)], axis=1))
    params = physics.PrimateParams(joint_damping_nms=0.05)
    source = torque if kind == "sampled" else _Callable(torque)
    err, err_s, slack, traj = _run_both(params, source, held=torque)
    print(f"\noracle, sinusoidal torques + damping 0.05 N m s ({kind}): free palm error = {err * 1e3:.4f} mm, "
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
