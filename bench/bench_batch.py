"""Batch baking on Dask (issue 15): 8 mid-level jobs on a local cluster against the same 8 bakes
run one after another, in one run.

The batch runs in this process, which loads no bpy, as ``python -m brachiation batch`` does: its
local workers are forked (batch.local_start_method).

Each job is the demo's mid-level traverse (demo/demo_spec.json, the pumping gait) cut to 10 s (frames 1..241), with
a different start angle, no preview.  Sequential: eight ``python -m brachiation bake`` processes
one after another, four before the batch and four after it (the machine's speed drifts within
minutes: a drift then weighs on both sides).  Batch: ``brachiation_addon.batch.run_batch`` with a local cluster of
:data:`WORKERS` worker processes (the time includes starting and closing the cluster).

Printed: both wall times, the ratio (target at least 1.7x on 2 cores), the cluster's start time,
and the scheduling overhead per job: the worker time per job not spent inside a bake process
(``(WORKERS x (batch wall - cluster start) - sum of the bakes' wall times) / jobs``: submitting,
the worker starting the process, moving the outputs, idle workers at the tail).  The machine's
load average and the CPU cores each side obtained are printed too: other jobs on the machine
lower the ratio.

Run: ``make bench`` or ``.venv/bin/python bench/run.py batch``.
"""
from __future__ import annotations

import copy
import io
import json
import resource
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
REPO_ROOT = HERE.parent
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from brachiation_addon import batch  # noqa: E402

JOBS = 8
WORKERS = 2
FRAME_END = 241
RATIO_TARGET = 1.7


def _specs(folder: pathlib.Path):
    demo = json.loads((REPO_ROOT / "demo" / "demo_spec.json").read_text())
    paths = []
    for i in range(JOBS):
        spec = copy.deepcopy(demo)
        spec["frame_end"] = FRAME_END
        spec["controller"]["gait"] = "pumping"  # (10 s of motion: the default gait ends at about 6.8 s)
        spec["start"]["holding_arm_angle_deg"] = -50.0 + i
        path = folder / f"job{i}.json"
        path.write_text(json.dumps(spec))
        paths.append(path)
    return paths


def _children_cpu() -> float:
    """CPU seconds (user + system) of this process's finished descendants."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _bake_env():
    env = dict(os.environ)
    env.pop("BLENDER_USER_RESOURCES", None)  # each bake isolates itself (as the batch does)
    return env


def main() -> None:
    folder = pathlib.Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        specs = _specs(folder)
        # sequential: the same bakes one after another, half of them before the batch and half
        # after it, so that a drift of the machine's speed during the run (measured: a bare
        # mj_step of the model 29-97 us within minutes on the idle machine) weighs on both sides
        half = len(specs) // 2
        seq_reports = [None] * len(specs)
        seq_time = [0.0, 0.0]
        seq_cpu = [0.0, 0.0]

        def sequential(part, indices):
            cpu0 = _children_cpu()
            t0 = time.perf_counter()
            for i in indices:
                out = folder / "seq"
                proc = subprocess.run([sys.executable, "-m", "brachiation", "bake", "--spec", str(specs[i]),
                                       "--controller", "mid", "--out", str(out / f"job{i}.blend"),
                                       "--report", str(out / f"job{i}_REPORT.json")],
                                      capture_output=True, text=True, env=_bake_env(),
                                      stdin=subprocess.DEVNULL)
                if proc.returncode != 0:
                    raise RuntimeError(f"sequential bake {i} failed: {proc.stderr.strip()}")
                seq_reports[i] = json.loads((out / f"job{i}_REPORT.json").read_text())
            seq_time[part] = time.perf_counter() - t0
            seq_cpu[part] = _children_cpu() - cpu0

        sequential(0, range(half))

        # batch on a local Dask cluster
        jobs = {"jobs": [{"name": f"job{i}", "spec": str(p), "controller": "mid"}
                         for i, p in enumerate(specs)]}
        (folder / "jobs.json").write_text(json.dumps(jobs))
        rows = batch.load_jobs(str(folder / "jobs.json"))
        cpu0 = _children_cpu()
        t0 = time.perf_counter()
        res = batch.run_batch(rows, str(folder / "batch"), workers=WORKERS,
                              log=lambda *a, **k: None, stream=io.StringIO())
        t_batch = time.perf_counter() - t0
        cores_batch = (_children_cpu() - cpu0) / t_batch  # workers reaped at close: bakes included
        sequential(1, range(half, len(specs)))
        t_seq = sum(seq_time)
        cores_seq = sum(seq_cpu) / t_seq
        failed = [r for r in res["jobs"] if r["status"] != "ok"]
        if failed:
            raise RuntimeError(f"batch job failed: {failed[0]}")
        for i, rep in enumerate(seq_reports):  # the same bakes, the same motion
            got = json.loads((folder / "batch" / f"job{i}_REPORT.json").read_text())
            if got["summary"] != rep["summary"]:
                raise RuntimeError(f"job{i}: the batch's report differs from the sequential one")
        start = res["meta"]["cluster_start_s"]
        bake_sum = sum(r["wall_time_s"] for r in res["jobs"])
        overhead = (WORKERS * (t_batch - start) - bake_sum) / JOBS
        ratio = t_seq / t_batch
        load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
        print(f"   {JOBS} mid-level jobs, frames 1..{FRAME_END}, {os.cpu_count()} cores, load "
              f"average {load[0]:.2f} (1 min)")
        print(f"   sequential (one bake process after another; {half} before the batch, "
              f"{len(specs) - half} after it): {t_seq:.1f} s ({seq_time[0]:.1f} + {seq_time[1]:.1f} s, "
              f"{t_seq / JOBS:.2f} s per job)")
        print(f"   batch, local Dask cluster of {WORKERS} workers: {t_batch:.1f} s (cluster start "
              f"{start:.2f} s, dask's import included, workers started by "
              f"{res['meta'].get('start_method')}; bakes inside the workers {bake_sum:.1f} s of worker time, "
              f"{bake_sum / JOBS:.2f} s per job)")
        print(f"   speed-up sequential / batch: {ratio:.2f}x (target >= {RATIO_TARGET}x on "
              f"{WORKERS} cores) {'OK' if ratio >= RATIO_TARGET else 'BELOW TARGET'}")
        print(f"   CPU cores obtained (the bakes' CPU time over the wall time): sequential "
              f"{cores_seq:.2f}, batch {cores_batch:.2f} (a shared machine gives less than "
              f"{WORKERS}: the ratio follows)")
        print(f"   scheduling overhead per job: {overhead:.2f} s of worker time (submit, start, "
              f"move outputs, tail idle)")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
