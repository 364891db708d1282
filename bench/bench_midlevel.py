"""The mid-level bake's two costs in one run: the closed-loop traverse per physics step against
the bare ``mj_step`` loop (issue 10: the mid-level controller at most 2x the bare loop), and the
torque-key fit (``physics.curve_fit.fit_torques``), with a 20-holder row (issue 11: a 20-holder
row baked in at most 5 s).  No Blender: this is the physics side of the bake.

* **demo row** (demo/demo_spec.json: six holders 0.9 m apart, swinging start, the pumping gait):
  ``physics.traverse.run_traverse(..., sample_dt_s=1/24, record_torques=True)``, the bake's
  traverse, about 9,800 steps of 2 ms; per step against a **bare loop** of the same number of
  ``mj_step`` calls writing the traverse's own recorded torques into ``ctrl`` (open loop, the
  same model, integrator and start), and against ``Simulator.run`` of a callable that returns
  those recorded torques (the simulator's per-step path without the controller).  Interleaved
  REPEATS times; per repeat the ratio of the two times; the median ratio and its range.  Times
  are the calling thread's CPU times (the machine is shared; numpy's BLAS threads spinning are not the
  bake's work); wall-clock medians are printed too.
* **fit**: ``fit_torques(step_times, step_torques, 0.5)`` (the demo's torque tolerance), the
  ~250 keys per shoulder a bake writes, median of REPEATS.
* **default row**: the demo row with its default continuous gait (about 6.8 s, 3,400 steps),
  traverse and fit, against issue 10's 0.5 s for the mid-level bake in all.
* **20 holders**: the continuous gait (demo/gait_spec.json's body, shoulder to 270 deg) across a
  row of 20 holders 0.9 m apart from a hang at rest, traverse + fit, against the 5 s target.

Run: ``make bench`` (all benches), ``.venv/bin/python bench/run.py midlevel`` or
``.venv/bin/python bench/bench_midlevel.py``.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import statistics
import sys
import time

import mujoco
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

from physics.curve_fit import fit_torques  # noqa: E402
from physics.midlevel import MidLevelParams  # noqa: E402
from physics.params import HolderLayout, PrimateParams, SimSettings, StartState  # noqa: E402
from physics.simulator import Simulator  # noqa: E402
from physics.traverse import row_of_holders, run_traverse  # noqa: E402

REPEATS = 3
RATIO_TARGET = 2.0
ROW_TARGET_S = 5.0


def _spec(name):
    with open(HERE.parent / "demo" / name, encoding="utf-8") as handle:
        data = json.load(handle)
    params = PrimateParams(**data["primate"])
    holders = HolderLayout(tuple(tuple(p) for p in data["holders"]), radius_m=data["holder_radius_m"],
                           start_hand=data["start"]["holding_hand"])
    st = data["start"]
    start = StartState(theta_h_deg=st["holding_arm_angle_deg"], shoulder_deg=tuple(st["joint_angles_deg"]),
                       theta_h_rate_deg_s=st["holding_arm_rate_deg_s"],
                       shoulder_rate_deg_s=tuple(st["joint_velocities_deg_s"]))
    sim = data["sim"]
    settings = SimSettings(timestep_s=sim["timestep_s"], integrator=sim["integrator"],
                           grasp_tolerance_m=sim["grasp_tolerance_m"])
    c = data["controller"]
    mid = MidLevelParams(gait=c["gait"]) if "gait" in c else MidLevelParams()
    duration = (data["frame_end"] - data["frame_start"]) / data["fps"]
    return params, holders, start, settings, mid, duration, 1.0 / data["fps"], c["torque_tolerance_nm"], c["settle_s"]


def _timed(fn):
    # the calling thread's CPU time: numpy's OpenBLAS worker threads spin after a call and would
    # add their idle spinning to a process CPU time (measured: the bare loop 42 us per step by
    # process time, 31 us with OPENBLAS_NUM_THREADS=1)
    w0, c0 = time.perf_counter(), time.thread_time()
    out = fn()
    return time.thread_time() - c0, time.perf_counter() - w0, out


def _bare(params, holders, start, settings, u):
    sim = Simulator(params, holders, settings, start)
    m, d = sim.model, sim.data
    ctrl = d.ctrl
    step = mujoco.mj_step
    for k in range(len(u) - 1):
        ctrl[0] = u[k, 0]
        ctrl[1] = u[k, 1]
        step(m, d)


def _replay(params, holders, start, settings, t, u, sample_dt):
    """The simulator's per-step path with a torque source that only looks its value up."""
    sim = Simulator(params, holders, settings, start)
    dt = settings.timestep_s
    rows = u.tolist()
    n = len(rows)

    def source(t_s, _sim):
        return rows[min(int(round(t_s / dt)), n - 1)]
    sim.run(source, (n - 1) * dt, sample_dt_s=sample_dt)


def main() -> None:
    params, holders, start, settings, mid, duration, sample_dt, tol, settle = _spec("demo_spec.json")
    # the reference row (19.6 s, about 9,800 steps): the paper's pumping gait, pinned since
    # the continuous gait became the default (2026-12-17; the demo row then takes about 6.8 s)
    mid = dataclasses.replace(mid, gait="pumping")

    def traverse():
        return run_traverse(params, holders, start, mid, settings, max_duration_s=duration,
                            sample_dt_s=sample_dt, settle_s=settle, record_torques=True)
    traj0, stats0 = traverse()
    t, u = stats0["step_times_s"], stats0["step_torques_nm"]
    n = len(t)
    ratios, ratios_sim, rows = [], [], []
    for _ in range(REPEATS):
        c_b, w_b, _ = _timed(lambda: _bare(params, holders, start, settings, u))
        c_s, w_s, _ = _timed(lambda: _replay(params, holders, start, settings, t, u, sample_dt))
        c_t, w_t, (traj, stats) = _timed(traverse)
        assert np.array_equal(traj.qpos, traj0.qpos), "the traverse is not deterministic"
        ratios.append(c_t / c_b)
        ratios_sim.append(c_s / c_b)
        rows.append((c_b, c_t, c_s, w_b, w_t))
    med = lambda i: statistics.median(r[i] for r in rows)  # noqa: E731
    r_med = statistics.median(ratios)
    print(f"   mid-level traverse, demo row ({n} steps of {settings.timestep_s * 1e3:g} ms, "
          f"{traj0.time_s[-1]:.1f} s, holders {stats0['holders_reached']}), thread CPU time per step, "
          f"median of {REPEATS} interleaved repeats:")
    print(f"   bare mj_step loop {med(0) / (n - 1) * 1e6:.0f} us; Simulator.run(callable) replaying the "
          f"recorded torques {med(2) / n * 1e6:.0f} us ({statistics.median(ratios_sim):.2f}x); "
          f"closed-loop traverse {med(1) / n * 1e6:.0f} us")
    print(f"   mid-level per-step cost / bare loop: {r_med:.2f}x (range {min(ratios):.2f}-{max(ratios):.2f}; "
          f"target <= {RATIO_TARGET:g}x: {'met' if r_med <= RATIO_TARGET else 'NOT met'}); wall-clock "
          f"{med(4) / max(med(3), 1e-9):.2f}x")

    fits = []
    for _ in range(REPEATS):
        c_f, w_f, keys = _timed(lambda: fit_torques(t, u, tol))
        fits.append((c_f, w_f))
    print(f"   fit_torques on those {n} steps (tolerance {tol:g} N m): {len(keys[0])} + {len(keys[1])} keys, "
          f"median {statistics.median(f[0] for f in fits):.2f} s CPU, {statistics.median(f[1] for f in fits):.2f} s "
          f"wall; that is {statistics.median(f[0] for f in fits) / med(1):.2f}x the traverse's CPU time")

    _default_row()

    g_params, _h, g_start, g_settings, g_mid, _d, g_dt, g_tol, g_settle = _spec("gait_spec.json")
    row = row_of_holders(20, 0.9, start_xz=_h.positions_m[0])
    c_r, w_r, (traj_r, stats_r) = _timed(lambda: run_traverse(
        g_params, row, g_start, g_mid, g_settings, max_duration_s=120.0, sample_dt_s=g_dt, settle_s=g_settle,
        record_torques=True, raise_on_unreachable=False))
    c_k, w_k, keys_r = _timed(lambda: fit_torques(stats_r["step_times_s"], stats_r["step_torques_nm"], g_tol))
    total = w_r + w_k
    print(f"   20 holders 0.9 m apart, continuous gait: {len(stats_r['holders_reached'])} of 19 holders grasped, "
          f"{traj_r.time_s[-1]:.1f} s simulated ({len(stats_r['step_times_s'])} steps); traverse "
          f"{w_r:.2f} s wall ({c_r:.2f} s CPU) + fit {w_k:.2f} s wall ({c_k:.2f} s CPU, {len(keys_r[0])} + "
          f"{len(keys_r[1])} keys) = {total:.2f} s (target <= {ROW_TARGET_S:g} s: "
          f"{'met' if total <= ROW_TARGET_S else 'NOT met'}; physics only, no Blender)")


BAKE_TARGET_S = 0.5


def _default_row() -> None:
    """The demo row as the default scene bakes it (the continuous gait): the traverse and the
    torque-key fit, median CPU of REPEATS each, against issue 10's 0.5 s for the whole bake."""
    params, holders, start, settings, mid, duration, sample_dt, tol, settle = _spec("demo_spec.json")
    runs, fits = [], []
    for _ in range(REPEATS):
        c_t, _w, (traj, stats) = _timed(lambda: run_traverse(
            params, holders, start, mid, settings, max_duration_s=duration, sample_dt_s=sample_dt,
            settle_s=settle, record_torques=True))
        c_f, _w, keys = _timed(lambda: fit_torques(stats["step_times_s"], stats["step_torques_nm"], tol))
        runs.append(c_t)
        fits.append(c_f)
    c_t, c_f = statistics.median(runs), statistics.median(fits)
    print(f"   demo row, default (continuous) gait: {len(stats['step_times_s'])} steps, {traj.time_s[-1]:.2f} s; "
          f"traverse {c_t:.2f} s CPU + fit {c_f:.2f} s CPU ({len(keys[0])} + {len(keys[1])} keys; range "
          f"{min(fits):.2f}-{max(fits):.2f}) = {c_t + c_f:.2f} s (issue 10: the bake in <= {BAKE_TARGET_S:g} s: "
          f"{'met' if c_t + c_f <= BAKE_TARGET_S else 'NOT met'})")


if __name__ == "__main__":
    main()
