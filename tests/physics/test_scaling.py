"""Isometric scaling of the body (PrimateParams.scaled): the scaling laws, and the dynamics of
geometric similarity (a torque-free swing of a body f times as long is the same swing, f times
as large and sqrt(f) times as slow: Froude scaling), checked on the simulator."""
import math

import numpy as np
import pytest

import physics
from physics.midlevel import MidLevelParams
from physics.traverse import row_of_holders, run_traverse


def test_scaled_parameters_follow_the_scaling_laws():
    base = physics.PrimateParams(joint_damping_nms=0.02)
    assert base.scaled(1.0) == base
    big = base.scaled(2.0)
    assert big.arm_length_m == pytest.approx(1.2) and big.trunk_length_m == pytest.approx(0.9)
    assert big.total_mass_kg == pytest.approx(8 * base.total_mass_kg)
    assert big.trunk.com_m == pytest.approx(2 * base.trunk.com_m)
    assert big.arm.inertia_kgm2 == pytest.approx(32 * base.arm.inertia_kgm2)
    assert big.torque_limit_nm == pytest.approx(8 * base.torque_limit_nm)
    assert big.joint_damping_nms == pytest.approx(0.02 * 2 ** 3.5)
    assert (big.shoulder_min_deg, big.shoulder_max_deg, big.max_joint_speed_rad_s) == \
        (base.shoulder_min_deg, base.shoulder_max_deg, base.max_joint_speed_rad_s)
    explicit = base.with_overrides(arm_com_m=0.25, arm_inertia_kgm2=0.03).scaled(1.5)
    assert explicit.arm_com_m == pytest.approx(0.375) and explicit.arm_inertia_kgm2 == pytest.approx(0.03 * 1.5 ** 5)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="factor must be a positive finite number"):
            base.scaled(bad)


@pytest.mark.parametrize("factor", [0.7, 1.8])
def test_torque_free_swing_scales_as_froude(factor):
    """Angles of the scaled body at time sqrt(f) t equal the base body's at t; positions are f
    times as large; energies f^4 times (m g L).  The timestep scales with sqrt(f) too, so both
    runs take the same steps and agree to rounding."""
    base = physics.PrimateParams()
    big = base.scaled(factor)
    start = physics.StartState(theta_h_deg=-35.0, shoulder_deg=(170.0, 20.0),
                               theta_h_rate_deg_s=10.0, shoulder_rate_deg_s=(5.0, -30.0))
    runs = []
    for params, f in ((base, 1.0), (big, factor)):
        holders = physics.HolderLayout(((0.0, 0.0), (4.0 * f, 0.0)))
        settings = physics.SimSettings(timestep_s=0.002 * math.sqrt(f))
        rate = 1.0 / math.sqrt(f)  # angular rates of the similar motion go as f^-1/2
        st = physics.StartState(theta_h_deg=start.theta_h_deg, shoulder_deg=start.shoulder_deg,
                                theta_h_rate_deg_s=start.theta_h_rate_deg_s * rate,
                                shoulder_rate_deg_s=tuple(r * rate for r in start.shoulder_rate_deg_s))
        traj = physics.Simulator(params, holders, settings, st).run(None, 2.0 * math.sqrt(f))
        runs.append(traj)
    a, b = runs
    n = min(len(a), len(b))
    np.testing.assert_allclose(b.qpos[:n, 2:], a.qpos[:n, 2:], atol=1e-7)            # angles
    np.testing.assert_allclose(b.qpos[:n, :2], factor * a.qpos[:n, :2], atol=1e-7)   # positions
    np.testing.assert_allclose(b.kinetic_energy_j[:n], factor ** 4 * a.kinetic_energy_j[:n],
                               rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b.time_s[:n], math.sqrt(factor) * a.time_s[:n], rtol=1e-9)


@pytest.mark.parametrize("factor", [0.8, 1.22, 1.4])
def test_mid_level_crosses_a_scaled_row_with_its_default_parameters(factor):
    """The mid-level controller's defaults are not tuned to one body: a 3.1 kg (x0.8), a 10.9 kg
    (x1.22, about a siamang's mass) and a 16.5 kg (x1.4) primate cross a demo row scaled with
    them (6 holders, 0.9 m x factor)."""
    params = physics.PrimateParams().scaled(factor)
    traj, stats = run_traverse(params, row_of_holders(6, 0.9 * factor), start=None,
                               mid_params=MidLevelParams(), max_duration_s=90, sample_dt_s=0.02)
    grasps = traj.grasp_events()
    assert [e.holder for e in grasps] == [1, 2, 3, 4, 5]
    assert max(e.palm_speed_m_s for e in grasps) < 2.0
    print(f"\nx{factor}: {params.total_mass_kg:.1f} kg crosses 6 holders {0.9 * factor:.2f} m apart in "
          f"{grasps[-1].time_s:.1f} s; palm max {max(e.palm_speed_m_s for e in grasps):.2f} m/s, "
          f"KE lost max {max(e.kinetic_energy_lost_j for e in grasps):.2f} J")
