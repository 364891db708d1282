"""M-L combination: replay the mid-level controller's torques, fitted as sparse Bezier keys, as
open-loop torque, and measure how far the hand paths drift from the controller's.

The controller (the paper's pumping gait, as measured before the default became the continuous
gait) runs the demo row (6 holders, 0.9 m) from a swinging start; its per-step torques
are fitted (physics.curve_fit) at several tolerances and replayed by the Simulator as a
SampledTorque on the physics step grid.  Printed: keys per shoulder and per second, the largest
palm-path error over the first swing (to the first grasp plus 0.3 s) and the time up to which the
error stays under 1 cm.

Run: ``.venv/bin/python bench/bench_ml_replay.py``.
"""
from __future__ import annotations

import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics  # noqa: E402
from physics.curve_fit import fit_torques, keys_to_sampled_torque  # noqa: E402
from physics.midlevel import MidLevelController, MidLevelParams  # noqa: E402
from physics.traverse import row_of_holders  # noqa: E402

TOLERANCES_NM = (0.2, 0.05, 0.02, 0.01, 0.005)


def main():
    params = physics.PrimateParams()
    holders = row_of_holders(6, 0.9)
    start = physics.StartState(theta_h_deg=-40.0, shoulder_deg=(180.0, 120.0))
    sim = physics.Simulator(params, holders, start=start)
    duration = 12.0
    traj = sim.run(MidLevelController(params, holders, MidLevelParams(gait="pumping")), duration)
    grasps = [e.time_s for e in traj.grasp_events()]
    swing_end = grasps[0] + 0.3
    print(f"controller: {duration:.0f} s from theta_h -40 deg, grasps at "
          + ", ".join(f"{t:.2f}" for t in grasps) + " s")
    print(f"{'tol N m':>8} {'keys L+R':>9} {'keys/s':>7} {'fit s':>6} {'err swing cm':>12} "
          f"{'1 cm until s':>12} {'grasps replayed':>16}")
    for tol in TOLERANCES_NM:
        t0 = time.perf_counter()
        curves = fit_torques(traj.time_s, traj.torque_nm, tol)
        fit_s = time.perf_counter() - t0
        src = keys_to_sampled_torque(curves, traj.time_s)
        replay = physics.Simulator(params, holders, start=start).run(src, duration)
        n = min(len(traj), len(replay))
        err = np.linalg.norm(traj.palm_pos_m[:n] - replay.palm_pos_m[:n], axis=2).max(axis=1)
        over = np.flatnonzero(err > 0.01)
        horizon = traj.time_s[over[0]] if over.size else traj.time_s[n - 1]
        in_swing = traj.time_s[:n] <= swing_end
        keys = len(curves[0]) + len(curves[1])
        print(f"{tol:8.3f} {keys:9d} {keys / 2 / duration:7.1f} {fit_s:6.2f} "
              f"{100 * err[in_swing].max():12.3f} {horizon:12.2f} "
              f"{len(replay.grasp_events()):>7d} of {len(grasps)}")


if __name__ == "__main__":
    main()
