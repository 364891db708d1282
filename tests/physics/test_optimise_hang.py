"""The high level's ending after its last grasp (physics/optimise/hang.py): the released arm is
brought under control by a few keys tracking the mid-level controller's hang, not left limp.

The state is recorded from a high-level solve (bench/bench_hang.py --scene row3: the single
swing's start, holders at 0, 0.9 and 1.8 m, warm start "previous", seed 0): the simulator at
the last committed key, 2 ms after the grasp of holder 2 by the left hand, so no solve runs here.
"""
import numpy as np
import pytest

import physics
from physics import optimise as op
from physics.optimise.search import _ending

PARAMS = physics.PrimateParams()
HOLDERS = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (1.8, 0.0)), start_hand="L")
#: the simulator at the last committed key (t 3.624 s), and that key's torques (L, R)
T0 = 3.624
QPOS = [1.336299254740114, -0.4228380069551657, 0.06668934731765333, 2.226947355086799, 3.922592248507063]
QVEL = [-0.09502738469481672, 0.10772487525899564, 2.540274201338896, -2.779687637418339, -2.843875081173441]
U0 = [4.714687747562855, -7.430591995961995]


def _after_grasp():
    sim = physics.Simulator(PARAMS, HOLDERS)
    sim.resume(QPOS, QVEL, T0, "L", 2)
    assert sim.target is None  # the last holder
    return sim


def _run(keys, duration_s):
    sim = _after_grasp()
    traj = sim.run(keys.sampled(T0, T0 + duration_s, sim.settings.timestep_s), duration_s)
    return op.hang_report(traj, op.OptimiserConfig().joint_limit_margin_deg, from_s=T0)


def test_the_released_arm_is_brought_under_control_where_the_limp_one_flails():
    """Over hang_s (0.6 s) after the last key: with the ending's keys (8 per shoulder) the
    released arm peaks at 12.5 rad/s, under the 15 rad/s cap, the stops take nothing and no
    shoulder comes within the 3 deg margin of a stop; the old ending (torques eased to zero over
    0.3 s) from the same state whirls the arm to 19.5 rad/s into its stop, which takes 12.6 J."""
    cfg = op.OptimiserConfig()
    sim = _after_grasp()
    tail = op.hang_keys(sim, T0, U0, cfg.hang_key_times_s)
    assert sim.time_s == T0  # untouched
    assert tail.states == ["HANG"] * 8 and tail.times_s.size == len(cfg.hang_key_times_s)
    assert np.abs(tail.values_nm).max() <= PARAMS.torque_limit_nm
    keys = op.TorqueKeys.single(T0, U0, "GRP").extended(tail.times_s, tail.values_nm, "HANG")
    new = _run(keys, cfg.hang_s)
    cap = PARAMS.max_joint_speed_rad_s
    assert new["peak_joint_speed_rad_s"] <= cap and new["free_arm_peak_speed_rad_s"] < 13.5
    assert new["stop_energy_j"] < 0.01
    assert new["time_at_joint_limits_s"] == 0.0
    assert new["max_abs_torque_nm"] <= PARAMS.torque_limit_nm + 1e-9
    limp = op.TorqueKeys.single(T0, U0, "GRP").extended([T0 + 0.3], np.zeros((1, 2)), "HANG")
    old = _run(limp, cfg.hang_s)
    assert old["free_arm_peak_speed_rad_s"] > cap and old["stop_energy_j"] > 5.0
    assert old["time_at_joint_limits_s"] > 0.0


def test_hang_key_times_are_checked():
    with pytest.raises(ValueError, match="hang_key_times_s"):
        op.OptimiserConfig(hang_key_times_s=(0.1, 0.1, 0.2))
    with pytest.raises(ValueError, match="hang_key_times_s"):
        op.OptimiserConfig(hang_key_times_s=(0.0, 0.2))
    assert op.OptimiserConfig(hang_key_times_s=()).hang_key_times_s == ()


def test_an_ending_with_no_key_time_within_hang_s_eases_to_zero():
    """With no ending key within ``hang_s`` (none given, or all later) the torques ease to zero
    over 0.3 s, as without hang_control: the last committed torque is never held open loop."""
    committed = op.TorqueKeys.single(T0, U0, "GRP")
    for cfg in (op.OptimiserConfig(hang_key_times_s=()), op.OptimiserConfig(hang_s=0.03)):
        out = _ending(PARAMS, HOLDERS, physics.SimSettings(), None, committed, cfg)
        assert list(out.times_s) == [T0, T0 + 0.3] and out.states[-1] == "HANG"
        assert np.array_equal(out.values_nm[-1], [0.0, 0.0])


def test_hang_keys_closer_than_a_step_are_refused_before_the_search():
    """Keys closer than a physics step are refused when the solve starts, naming the field, not
    after the whole search (where hang_keys used to raise)."""
    cfg = op.OptimiserConfig(hang_key_times_s=(0.05, 0.0505))
    with pytest.raises(ValueError, match="hang_key_times_s must be at least a physics step"):
        op.optimise(PARAMS, HOLDERS, physics.SimSettings(), config=cfg)
