"""Free-swing energy conservation and the locked-shoulder compound-pendulum period."""
import math

import numpy as np
import pytest

import physics
from oracle import HangingTree, rest_energy

BAR = (0.0, 2.0)
HOLDERS = physics.HolderLayout(positions_m=(BAR, (5.0, 2.0)))


def test_free_swing_conserves_energy_over_10_s():
    """Zero torque, zero damping, 10 s.  The reference for the percentage is the swing's energy
    above the hanging rest (E(0) - E_rest, about 12 J here), not the world energy (about 85 J,
    which would flatter the figure 7x).  The swing stays 20+ deg off the shoulder limits (a
    limit constraint is dissipative)."""
    params = physics.PrimateParams()
    start = physics.StartState(theta_h_deg=-30.0, shoulder_deg=(200.0, -20.0), theta_h_rate_deg_s=80.0,
                               shoulder_rate_deg_s=(40.0, 40.0))
    traj = physics.Simulator(params, HOLDERS, start=start).run(None, 10.0)
    lo, hi = params.shoulder_range_rad
    assert lo + 0.3 < traj.qpos[:, 3:5].min() and traj.qpos[:, 3:5].max() < hi - 0.3
    assert np.abs(traj.qvel[:, 3:5]).max() > 3.0  # a lively swing, not a near-rest one
    energy = traj.total_energy_j
    swing = energy[0] - rest_energy(HangingTree.from_params(params, BAR))
    assert swing > 10.0
    drift = float(np.abs(energy - energy[0]).max())
    print(f"\nenergy drift over 10 s: max |E(t)-E(0)| = {drift:.3g} J = {100 * drift / swing:.2g} % of the "
          f"swing energy {swing:.2f} J ({100 * drift / energy[0]:.2g} % of the world energy)")
    assert drift < 1e-3 * swing
    # the reported kinetic + potential split is consistent with the world total
    assert np.allclose(traj.kinetic_energy_j + traj.potential_energy_j
                       + params.total_mass_kg * physics.GRAVITY_M_S2 * BAR[1], energy, atol=1e-9)


def _rigid_body(params, q_hold, q_free, theta_h):
    """Mass, inertia about the bar and centre of mass of the body with the shoulders frozen at
    (q_hold, q_free) and the holding arm at theta_h, from the link data (first principles)."""
    P = np.array(BAR)
    u = lambda a: np.array([math.sin(a), -math.cos(a)])
    a_h = theta_h + math.pi  # shoulder -> palm
    phi = a_h - q_hold
    shoulder = P - params.arm_length_m * u(a_h)
    arm, trunk = params.arm, params.trunk
    bodies = [(arm.mass_kg, arm.inertia_kgm2, shoulder + arm.com_m * u(a_h)),
              (trunk.mass_kg, trunk.inertia_kgm2, shoulder + trunk.com_m * u(phi)),
              (arm.mass_kg, arm.inertia_kgm2, shoulder + arm.com_m * u(phi + q_free))]
    m = sum(b[0] for b in bodies)
    com = sum(b[0] * b[2] for b in bodies) / m
    inertia = sum(b[1] + b[0] * float(np.sum((b[2] - P) ** 2)) for b in bodies)
    return m, inertia, com


@pytest.mark.parametrize("q_hold_deg,q_free_deg", [(180.0, 0.0), (165.0, 30.0)],
                         ids=["trunk-parallel-to-holding-arm", "bent"])
def test_locked_shoulders_small_angle_period(q_hold_deg, q_free_deg):
    """Shoulders locked by a stiff PD controller (kp 3000 N m/rad, kv 20 N m s/rad: stable with
    the torque held over a 2 ms RK4 step; the shoulders stay within ~1 mrad of the set point,
    asserted).  2 deg amplitude; the period is timed from the trunk rate's zero crossings
    (linear interpolation) over the last full periods of 6.5 s and compared with
    2 pi sqrt(I / (m g d)), I about the bar, d bar-to-COM, from the link data."""
    params = physics.PrimateParams()
    qh, qf = math.radians(q_hold_deg), math.radians(q_free_deg)
    m, inertia, com = _rigid_body(params, qh, qf, 0.0)
    v = com - np.array(BAR)
    d = float(np.linalg.norm(v))
    theta_eq = -math.atan2(v[0], -v[1])  # theta_h that puts the COM under the bar
    period_formula = 2 * math.pi * math.sqrt(inertia / (m * physics.GRAVITY_M_S2 * d))
    amp = math.radians(2.0)
    start = physics.StartState(theta_h_deg=math.degrees(theta_eq + amp), shoulder_deg=(q_hold_deg, q_free_deg))
    sim = physics.Simulator(params, HOLDERS, start=start)
    kp, kv = 3000.0, 20.0
    setpoint = np.array([qh, qf])

    def lock(_t, s):
        return kp * (setpoint - s.data.qpos[3:5]) - kv * s.data.qvel[3:5]

    traj = sim.run(lock, 6.5)
    dev = float(np.abs(traj.qpos[:, 3:5] - setpoint).max())
    assert dev < 2e-3
    w, t = traj.qvel[:, 2], traj.time_s
    i = np.nonzero((w[:-1] > 0) & (w[1:] <= 0) & (t[:-1] > 0.5))[0]
    crossings = t[i] + w[i] / (w[i] - w[i + 1]) * (t[i + 1] - t[i])
    assert crossings.size >= 3
    period = float((crossings[-1] - crossings[0]) / (crossings.size - 1))
    err = (period - period_formula) / period_formula
    err_amp = (period - period_formula * (1 + amp ** 2 / 16)) / period_formula
    print(f"\nlocked {q_hold_deg:.0f}/{q_free_deg:.0f} deg: period {period:.5f} s vs formula "
          f"{period_formula:.5f} s: {100 * err:+.4f} % ({100 * err_amp:+.4f} % after the 2-deg amplitude "
          f"correction theta0^2/16); shoulder deviation {dev * 1e3:.3f} mrad")
    assert abs(err) < 5e-3
