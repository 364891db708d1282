"""Simulator throughput against raw MuJoCo on the same model (issue 2, item 4).

Same model (physics.build_model of the default primate), integrator (RK4), timestep (2 ms),
start state and step count (10 s = 5000 steps) for every method; open-loop torques from one
array.  Figures, in simulated steps per second (best of several interleaved repeats):

* ``Simulator.run(array, sample_dt_s=1/24)``: the simulator's open-loop path (records 24 fps
  samples, tests for a grasp every step, checks for divergence);
* ``Simulator.run(callable)``: the closed-loop path, a Python torque function called every step;
* a bare Python loop of ``mj_step`` writing ``ctrl`` each step;
* ``mujoco.rollout`` with one thread (no Python per step at all).

The methods run interleaved, REPEATS times; each repeat gives paired ratios (method time over
the bare loop's time in that repeat) and the median ratio is printed, with its range.  Times are
process CPU times (``time.process_time``): the machine is shared (2 cores, often loaded), and
wall-clock ratios there swing by +-15 points between runs; wall-clock medians are printed too.
The target is that the open-loop simulator's overhead over the bare loop is at most 30 %.
The target holder is out of reach, so no grasp happens: the per-step grasp test still runs.

Run: ``make bench`` (all benches) or ``.venv/bin/python bench/bench_physics.py``.
"""
from __future__ import annotations

import math
import pathlib
import sys
import time

import numpy as np
import mujoco
from mujoco import rollout

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics  # noqa: E402

DURATION_S = 10.0
REPEATS = 9
OVERHEAD_TARGET = 0.30


def _setup():
    params = physics.PrimateParams()
    holders = physics.HolderLayout(positions_m=((0.0, 2.0), (5.0, 2.0)))
    start = physics.StartState(theta_h_deg=-30.0, shoulder_deg=(200.0, -20.0), theta_h_rate_deg_s=80.0,
                               shoulder_rate_deg_s=(40.0, 40.0))
    settings = physics.SimSettings()
    nsteps = int(round(DURATION_S / settings.timestep_s))
    t = np.arange(nsteps) * settings.timestep_s
    torque = np.stack([3.0 * np.sin(2 * math.pi * 0.7 * t), 1.0 + 2.0 * np.cos(2 * math.pi * 1.3 * t)], axis=1)
    return physics, params, holders, start, settings, nsteps, torque


def main() -> dict:
    physics, params, holders, start, settings, nsteps, torque = _setup()

    sim = physics.Simulator(params, holders, settings, start)
    model = sim.model
    spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
    data0 = mujoco.MjData(model)
    data0.qpos[:], data0.qvel[:] = sim.data.qpos, sim.data.qvel
    data0.eq_active[:] = sim.data.eq_active
    data0.mocap_pos[:] = sim.data.mocap_pos
    mujoco.mj_forward(model, data0)
    x0 = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data0, x0, spec)

    def clock():
        return np.array([time.process_time(), time.perf_counter()])

    def sim_open():
        s = physics.Simulator(params, holders, settings, start)
        t0 = clock()
        s.run(torque, DURATION_S, sample_dt_s=1 / 24)
        return clock() - t0

    def sim_closed():
        s = physics.Simulator(params, holders, settings, start)
        dt = settings.timestep_s

        def fn(t_s, _sim):
            return torque[min(int(round(t_s / dt)), nsteps - 1)]

        t0 = clock()
        s.run(fn, DURATION_S, sample_dt_s=1 / 24)
        return clock() - t0

    d = mujoco.MjData(model)

    def bare_loop():
        mujoco.mj_setState(model, d, x0, spec)
        d.eq_active[:] = data0.eq_active
        d.mocap_pos[:] = data0.mocap_pos
        ctrl, step = d.ctrl, mujoco.mj_step
        t0 = clock()
        for k in range(nsteps):
            ctrl[0] = torque[k, 0]
            ctrl[1] = torque[k, 1]
            step(model, d)
        return clock() - t0

    d_roll = mujoco.MjData(model)
    d_roll.eq_active[:] = data0.eq_active
    d_roll.mocap_pos[:] = data0.mocap_pos
    control = torque[None].copy()

    def native_rollout():
        t0 = clock()
        rollout.rollout(model, d_roll, x0[None], control, control_spec=int(mujoco.mjtState.mjSTATE_CTRL))
        return clock() - t0

    methods = {"simulator open-loop (array, 24 fps)": sim_open,
               "simulator closed-loop (callable)": sim_closed,
               "bare mj_step loop writing ctrl": bare_loop,
               "mujoco.rollout, 1 thread": native_rollout}
    bare = "bare mj_step loop writing ctrl"
    for fn in methods.values():  # warm up
        fn()
    times = {name: [] for name in methods}
    for _ in range(REPEATS):  # interleaved: a change in machine load hits every method alike
        for name, fn in methods.items():
            times[name].append(fn())
    times = {name: np.array(v) for name, v in times.items()}  # (REPEATS, 2): cpu, wall
    ratio = {name: times[name] / times[bare] for name in methods}  # paired, per repeat
    med = {name: np.median(ratio[name], axis=0) for name in methods}
    rate_cpu = {name: nsteps / np.median(times[name][:, 0]) for name in methods}
    print(f"   {nsteps} steps ({DURATION_S:g} s at {settings.timestep_s * 1e3:g} ms, {settings.integrator}), "
          f"{REPEATS} interleaved repeats; time relative to the bare mj_step loop (median, CPU time "
          f"[min..max]; wall-clock median):")
    for name in methods:
        lo, hi = ratio[name][:, 0].min(), ratio[name][:, 0].max()
        print(f"   {name:38s} {rate_cpu[name]:9,.0f} steps/s  time x{med[name][0]:.2f} "
              f"[{lo:.2f}..{hi:.2f}]  wall x{med[name][1]:.2f}")
    over_cpu = med["simulator open-loop (array, 24 fps)"][0] - 1.0
    over_wall = med["simulator open-loop (array, 24 fps)"][1] - 1.0
    over_closed = med["simulator closed-loop (callable)"][0] - 1.0
    verdict = "meets" if over_cpu <= OVERHEAD_TARGET else "MISSES"
    print(f"   open-loop simulator overhead over the bare loop: {100 * over_cpu:+.0f} % CPU "
          f"({100 * over_wall:+.0f} % wall) -- {verdict} the <= {100 * OVERHEAD_TARGET:.0f} % target; "
          f"closed-loop (callable): {100 * over_closed:+.0f} % CPU")
    return {"rates_steps_s": rate_cpu, "open_loop_overhead": over_cpu, "open_loop_overhead_wall": over_wall,
            "closed_loop_overhead": over_closed}


if __name__ == "__main__":
    main()
