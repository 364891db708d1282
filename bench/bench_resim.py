"""Issue 9: the time of one re-simulation (physics/handback.py ``resimulate``) on one bench row,
in one process: a key-synchronous bake of a row of bench/bench_refine.py, then edits of it
(+-0.5, +-1, +-3 N m single keys after the first grasp, x0.8 / x1.2 whole swings), each
re-simulated with the hand-back; printed per edit the wall and thread CPU time, then the medians.

Run: ``.venv/bin/python bench/bench_resim.py [spacing_m] [slope_deg] [repeats]``; with
``BENCH_RESIM_DUMP=file.npz`` the results (the bake's and each re-simulation's trajectory qpos,
qvel and times, per-step torques, curves' keys and handles, events) are saved, to compare two
versions bit for bit (``BENCH_RESIM_COMPARE=file.npz``, np.array_equal per array);
``BENCH_RESIM_PROFILE=file`` writes a cProfile of the re-simulations; ``BENCH_RESIM_JACOBIAN=fd``
shoots the re-simulations (not the bake) the first version's way.
"""
from __future__ import annotations

import cProfile
import os
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics  # noqa: E402
from bench.bench_refine import SIZES, _edit, _row  # noqa: E402
import physics.handback as handback  # noqa: E402
from physics.handback import resimulate, run_keyed  # noqa: E402


def _arrays(prefix, run):
    """The run's results as named arrays (trajectory, curves, events, per-step torques)."""
    tr = run.trajectory
    out = {f"{prefix}qpos": tr.qpos, f"{prefix}qvel": tr.qvel, f"{prefix}t": tr.time_s,
           f"{prefix}steps": run.step_torques_nm,
           f"{prefix}events": np.array([f"{e.time_s!r} {e.type} {e.hand} {e.holder} {e.palm_speed_m_s!r} "
                                        f"{e.kinetic_energy_lost_j!r}" for e in tr.events])}
    for j, c in enumerate(run.curves):
        out[f"{prefix}c{j}"] = np.concatenate([c.times_s[:, None], c.values[:, None],
                                               c.left_handles, c.right_handles], axis=1)
    return out


def _compare(got, path):
    ref = np.load(path)
    bad = [k for k in ref.files if k not in got or not np.array_equal(ref[k], got[k])]
    missing = [k for k in got if k not in ref.files]
    print(f"bit for bit against {path}: {len(ref.files) - len(bad)} of {len(ref.files)} arrays "
          f"equal{'; differ: ' + ', '.join(bad[:12]) if bad else ''}"
          f"{'; new: ' + ', '.join(missing[:5]) if missing else ''}")


def main(spacing=0.9, slope=0.0, repeats=1):
    params = physics.PrimateParams()
    holders = _row(spacing, slope)
    start = physics.StartState(theta_h_deg=-50.0, shoulder_deg=(180.0, 120.0))
    w0, c0 = time.perf_counter(), time.thread_time()
    bake = run_keyed(params, holders, start, max_duration_s=40.0, settle_s=0.5)
    # BENCH_RESIM_JACOBIAN: the re-simulations' shooting (the bake's stays the default)
    handback.SHOOT_JACOBIAN = os.environ.get("BENCH_RESIM_JACOBIAN", handback.SHOOT_JACOBIAN)
    tr = bake.trajectory
    print(f"{spacing:.1f} m {slope:+.0f} deg: bake of {tr.time_s[-1]:.1f} s in "
          f"{time.perf_counter() - w0:.2f} s wall, {time.thread_time() - c0:.2f} s CPU; "
          f"holders {[e.holder for e in tr.grasp_events()]}", flush=True)
    got = _arrays("bake_", bake)
    grasps = [e.time_s for e in tr.grasp_events()]
    rng = np.random.default_rng(1000)
    prof = cProfile.Profile() if os.environ.get("BENCH_RESIM_PROFILE") else None
    walls, cpus = [], []
    for size in SIZES:
        edited, what = _edit(bake.curves, size, rng, grasps[0], grasps)
        for rep in range(repeats):
            w0, c0 = time.perf_counter(), time.thread_time()
            if prof:
                prof.enable()
            hb = resimulate(bake, edited, params, holders, max_duration_s=tr.time_s[-1] + 20.0,
                            settle_s=0.5)
            if prof:
                prof.disable()
            walls.append(time.perf_counter() - w0)
            cpus.append(time.thread_time() - c0)
        got.update(_arrays(f"{size}_", hb))
        print(f"  {what:>22}: {walls[-1]:.2f} s wall, {cpus[-1]:.2f} s CPU, holders "
              f"{[e.holder for e in hb.trajectory.grasp_events()]}", flush=True)
    print(f"re-simulation median {np.median(walls):.2f} s wall, {np.median(cpus):.2f} s thread CPU "
          f"({len(walls)} runs; load {os.getloadavg()[0]:.2f})")
    if prof:
        prof.dump_stats(os.environ["BENCH_RESIM_PROFILE"])
    if os.environ.get("BENCH_RESIM_DUMP"):
        np.savez(os.environ["BENCH_RESIM_DUMP"], **got)
    if os.environ.get("BENCH_RESIM_COMPARE"):
        _compare(got, os.environ["BENCH_RESIM_COMPARE"])


if __name__ == "__main__":
    a = sys.argv[1:]
    main(float(a[0]) if a else 0.9, float(a[1]) if len(a) > 1 else 0.0, int(a[2]) if len(a) > 2 else 1)
