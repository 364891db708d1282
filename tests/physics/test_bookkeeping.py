"""Energy bookkeeping over a run with torques and several grip switches.

E(t) - E(0) = W_actuator(t) - L_impact(t) - L_damping(t), at every sample.  Switches are forced
from the controller (sim.grasp / sim.release at set times, grips anchored where the palm is), so
the test does not depend on a swing reaching holders; one phase is a free flight (nothing held).
The shoulders are kept off their limits (asserted): a limit constraint dissipates energy that
none of the three terms accounts for.  Each impact loss is recomputed here from the pre-impact
state with the analytic plastic impact (test_impact.analytic_impact), not taken from physics.
"""
import math

import numpy as np
import pytest

import physics
from test_impact import analytic_impact, first_principles

FAR = tuple((float(i), 50.0) for i in range(6))  # holder labels out of reach: no automatic grasp
HOLDERS = physics.HolderLayout(positions_m=((0.0, 2.0),) + FAR[1:])
START = physics.StartState(theta_h_deg=15.0, shoulder_deg=(170.0, 120.0), theta_h_rate_deg_s=-40.0,
                           shoulder_rate_deg_s=(30.0, -60.0))
# (time, action, hand, holder)
SCHEDULE = [(0.50, "grasp", "R", 1), (1.10, "grasp", "L", 2), (1.60, "release", "L", None),
            (1.70, "grasp", "R", 3), (2.30, "grasp", "L", 4)]


class SwitchingController:
    def __init__(self, params):
        self.params = params
        self.todo = list(SCHEDULE)
        self.expected_losses = []
        self.pre_impact_rates = []
        self.state = "swing"
        self.kp, self.kv = 40.0, 3.0

    def __call__(self, t, sim):
        while self.todo and t >= self.todo[0][0] - 1e-9:
            _, action, hand, holder = self.todo.pop(0)
            if action == "grasp":
                qpos, qvel = sim.data.qpos.copy(), sim.data.qvel.copy()
                ke_before, _ = first_principles(self.params, qpos, qvel, (0.0, 0.0))
                ke_after = analytic_impact(self.params, qpos, qvel, hand)[0]
                self.expected_losses.append(ke_before - ke_after)
                self.pre_impact_rates.append((t, qvel[3:5].copy()))
                sim.grasp(hand, holder, self)
                self.state = "hold-" + hand
            else:
                sim.release(hand, self)
                self.state = "flight"
        # a soft posture servo (holding arm near overhead, free arm waving about the horizontal)
        # plus sinusoids: enough to keep the shoulders off their limits through every switch
        hold = sim.holding_hand or "L"
        tau = []
        for i, hand in enumerate("LR"):
            ref = math.radians(175.0) if hand == hold else math.radians(90.0 + 40.0 * math.sin(3.0 * t))
            tau.append(self.kp * (ref - sim.data.qpos[3 + i]) - self.kv * sim.data.qvel[3 + i])
        return (tau[0] + 2.5 * math.sin(2 * math.pi * 0.9 * t), tau[1] - 2.0 + 1.5 * math.cos(2 * math.pi * 1.4 * t))


@pytest.mark.parametrize("damping", [0.0, 0.03])
def test_energy_bookkeeping_with_switches(damping):
    params = physics.PrimateParams(joint_damping_nms=damping)
    sim = physics.Simulator(params, HOLDERS, start=START)
    ctl = SwitchingController(params)
    traj = sim.run(ctl, 3.0)
    lo, hi = params.shoulder_range_rad
    q = traj.qpos[:, 3:5]
    assert lo + 0.1 < q.min() and q.max() < hi - 0.1, (np.degrees(q.min(0)), np.degrees(q.max(0)))
    grasps = traj.grasp_events()
    assert len(grasps) == 4 and "flight" in traj.state
    # the recorded impact losses are the analytic ones
    for ev, loss in zip(grasps, ctl.expected_losses):
        assert abs(ev.kinetic_energy_lost_j - loss) < 1e-6 * max(loss, 1e-3)
    impact = np.cumsum([0.0] + ctl.expected_losses)[
        np.searchsorted([ev.time_s for ev in grasps], traj.time_s, side="right")]
    # actuator work, recomputed: the torque is held over each step, so W = sum tau_k (q_k+1 - q_k)
    work = np.concatenate([[0.0], np.cumsum(np.sum(traj.torque_nm[:-1] * np.diff(q, axis=0), axis=1))])
    assert np.allclose(work, traj.actuator_work_j, atol=1e-9)
    # damping loss, recomputed: b * integral of the shoulder rates squared (trapezoid, every step;
    # a step that ends at an impact uses the pre-impact rates at its end)
    p = damping * np.sum(traj.qvel[:, 3:5] ** 2, axis=1)
    p_end = p[1:].copy()
    for t_imp, rates in ctl.pre_impact_rates:
        k = int(np.argmin(np.abs(traj.time_s - t_imp)))
        p_end[k - 1] = damping * float(rates @ rates)
    damp = np.concatenate([[0.0], np.cumsum(0.5 * (p_end + p[:-1]) * np.diff(traj.time_s))])
    delta_e = traj.total_energy_j - traj.total_energy_j[0]
    residual = delta_e - (work - impact - damp)
    scale = max(np.abs(work).max(), impact[-1])
    err = float(np.abs(residual).max() / scale)
    print(f"\nbookkeeping, damping {damping}: W = {work[-1]:+.3f} J, impacts -{impact[-1]:.3f} J, "
          f"damping -{damp[-1]:.4f} J, dE = {delta_e[-1]:+.3f} J; max |residual| {np.abs(residual).max():.2g} J "
          f"= {100 * err:.2g} % of {scale:.2f} J")
    assert err < 5e-3
    # the simulator's own terms tell the same story
    own = traj.actuator_work_j - traj.impact_loss_j + traj.damping_work_j
    assert np.abs(delta_e - own).max() < 5e-3 * scale


@pytest.mark.parametrize("seat_s", [0.0, 0.15], ids=["grip-as-closed", "grip-seating"])
@pytest.mark.parametrize("release_on_grasp", [True, False], ids=["release-at-grasp", "both-hands-hold"])
def test_energy_bookkeeping_open_loop_natural_grasp(release_on_grasp, seat_s):
    """The open-loop (rollout) path, a grasp found by the simulator itself (target placed on the
    palm's path under the same torques), with the old grip released at the grasp or kept (then
    the body hangs from both hands: a closed chain, whose constraint forces must do no work).
    With grip seating the new grip's anchor moves onto the holder's centre after the catch and
    its work (``grip_work_j``) joins the ledger; the holder is placed 2 cm off the palm's path
    then (beside it, so that the palm closes short of the holder and the seating has work to do)."""
    params = physics.PrimateParams()
    start = physics.StartState(theta_h_deg=-30.0, shoulder_deg=(200.0, -20.0), theta_h_rate_deg_s=80.0,
                               shoulder_rate_deg_s=(40.0, 40.0))
    t = np.linspace(0.0, 4.0, 81)
    torque = physics.SampledTorque(t, np.stack([2.0 * np.sin(2.0 * t), 1.5 * np.cos(3.0 * t)], axis=1))
    bar = (0.0, 2.0)
    probe = physics.Simulator(params, physics.HolderLayout(positions_m=(bar, (9.0, 9.0))), start=start).run(torque, 1.0)
    speed = np.linalg.norm(probe.palm_vel_m_s[:, 1], axis=1)
    k = np.flatnonzero((probe.time_s > 0.3) & (speed > 0.5) & (speed < 1.5))[0]
    target = probe.palm_pos_m[k, 1] + (np.array([0.0, 0.02]) if seat_s else 0.0)
    holders = physics.HolderLayout(positions_m=(bar, tuple(target)))
    settings = physics.SimSettings(release_on_grasp=release_on_grasp, grip_seat_s=seat_s)
    traj = physics.Simulator(params, holders, settings, start=start).run(torque, 0.75)
    lo, hi = params.shoulder_range_rad
    assert lo + 0.1 < traj.qpos[:, 3:5].min() and traj.qpos[:, 3:5].max() < hi - 0.1
    grasps = traj.grasp_events()
    assert len(grasps) == 1 and grasps[0].kinetic_energy_lost_j > 0.1
    after = traj.time_s > grasps[0].time_s
    if not release_on_grasp:
        assert set(traj.holding_hand[i] for i in np.flatnonzero(after)) == {"R"}  # the last to grasp
        pinned = traj.palm_pos_m[after] if not seat_s else traj.palm_pos_m[after][:, :1]  # (R seats)
        assert np.ptp(pinned, axis=0).max() < 1e-5  # both palms pinned
    if seat_s:
        assert abs(traj.grip_work_j[-1]) > 0.05  # the seating did work
        assert np.linalg.norm(traj.palm_pos_m[-1, 1] - target) < 1e-4  # and seated the palm
    else:
        assert not traj.grip_work_j.any()
    delta_e = traj.total_energy_j - traj.total_energy_j[0]
    residual = delta_e - (traj.actuator_work_j - traj.impact_loss_j + traj.grip_work_j)
    scale = max(np.abs(traj.actuator_work_j).max(), traj.impact_loss_j[-1])
    err = float(np.abs(residual).max() / scale)
    print(f"\nbookkeeping, open loop, natural grasp ({'release' if release_on_grasp else 'both hold'}, "
          f"seat {seat_s} s): W = {traj.actuator_work_j[-1]:+.3f} J, impact -{traj.impact_loss_j[-1]:.3f} J, "
          f"grip {traj.grip_work_j[-1]:+.3f} J, "
          f"max |residual| {np.abs(residual).max():.2g} J = {100 * err:.2g} % of {scale:.2f} J")
    assert err < 5e-3


def test_summary_names_the_energy_a_shoulder_stop_took():
    """``energy_unaccounted_j`` (summary): about zero while the shoulders stay off their stops;
    a free arm driven into its -60 deg stop loses energy there, which no bookkeeping term counts
    (the joint limit is a soft, dissipative constraint): the summary says how much."""
    params = physics.PrimateParams()
    holders = physics.HolderLayout(((0.0, 0.0), (5.0, 0.0)))
    free = physics.Simulator(params, holders, start=physics.StartState(theta_h_deg=-30.0)).run(None, 3.0)
    s = free.summary()
    assert np.degrees(free.qpos[:, 4]).min() > params.shoulder_min_deg + 20
    assert abs(s["energy_unaccounted_j"]) < 1e-4 and s["damping_loss_j"] == 0.0
    slam = physics.StartState(theta_h_deg=-10.0, shoulder_deg=(180.0, -50.0), shoulder_rate_deg_s=(0.0, -400.0))
    hit = physics.Simulator(params, holders, start=slam).run(None, 3.0)
    assert np.degrees(hit.qpos[:, 4]).min() < params.shoulder_min_deg  # into the stop
    lost = -hit.summary()["energy_unaccounted_j"]
    print(f"\nshoulder stop: {lost:.3f} J unaccounted (free swing off the stops: "
          f"{s['energy_unaccounted_j']:.1e} J)")
    assert 0.1 < lost < hit.kinetic_energy_j[0]
