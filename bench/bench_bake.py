"""Blender-side figures (issue 3, item 10), through the bpy module with the extension enabled as
Blender enables it (``bl_ext.dev.brachiation``):

1. Bulk keyframe writing (``keyframe_points.add`` + ``foreach_set``, brachiation_addon/fcurve_io)
   against per-key ``keyframe_insert`` for the same keys: 9 channels (location, rotation,
   scale) x 241 frames (a 10 s clip at 24 fps) on one object.  Both end with the same keys (the
   bench checks it).  The ratio is per-key time over bulk time; target at least 20x.  Medians of
   interleaved repeats, CPU time of the calling thread (``time.thread_time``): robust to a shared
   machine, and it leaves out Blender's own worker threads, which are still busy right after
   ``read_homefile`` (process CPU time charged them to whichever side ran first).
2. The total headless bake of a 10 s clip at 24 fps (frames 1..241): the demo spec
   (demo/low_spec.json, the low-level demo) with a longer frame range, run through the command handler
   (``brachiation bake``, no preview render), split into building the scene, physics, Blender
   writing (keys, output channels, markers) and saving the .blend.
3. The mid-level headless bake of a 20-holder row (issue 11: "a 20-holder row bakes with the
   mid level in at most 5 s"): demo/gait_spec.json's body and start (the continuous gait,
   shoulder to 270 deg) across 20 holders 0.9 m apart, no character, no render, through the
   command handler; the same split (physics = the traverse and the torque-key fit).

Run: ``make bench`` (all benches) or ``.venv/bin/python bench/bench_bake.py``.
"""
from __future__ import annotations

import copy
import importlib
import json
import os
import pathlib
import statistics
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
REPO_ROOT = HERE.parent
FRAMES = 241  # a 10 s clip at 24 fps, frames 1..241
CHANNELS = [(path, i) for path in ("location", "rotation_euler", "scale") for i in range(3)]
REPEATS = 5
RATIO_TARGET = 20.0
MODULE = "bl_ext.dev.brachiation"


def _enable_extension():
    """Enable the source tree as ``bl_ext.dev.brachiation`` (as __main__.py does)."""
    if "bpy" not in sys.modules:
        os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="brachiation_user_"))
    import bpy
    import addon_utils  # lazy: importable only after bpy, which waits for BLENDER_USER_RESOURCES above
    if MODULE not in sys.modules:
        parent = tempfile.mkdtemp(prefix="brachiation_repo_")
        os.symlink(REPO_ROOT, os.path.join(parent, "brachiation"), target_is_directory=True)
        bpy.context.preferences.extensions.repos.new(
            name="dev", module="dev", custom_directory=parent, source='USER')
        if addon_utils.enable(MODULE, default_set=True, handle_error=None) is None:
            raise RuntimeError(f"could not enable {MODULE}")
    return bpy


def _values(n: int):
    t = np.arange(n) / 24.0
    return {(p, i): np.sin(t * (1.0 + 0.3 * k) + i) for k, (p, i) in enumerate(CHANNELS)}


def _bulk(bpy, compat, fcurve_io, values):
    obj = bpy.data.objects.new("bulk", None)
    bpy.context.scene.collection.objects.link(obj)
    frames = list(range(1, FRAMES + 1))
    t0 = time.thread_time()
    for (path, index), v in values.items():
        fc = compat.ensure_fcurve(obj, path, index, "Bench")
        fcurve_io.write_keys(fc, frames, v, interpolation='LINEAR')
    return time.thread_time() - t0, obj


def _per_key(bpy, values):
    obj = bpy.data.objects.new("per_key", None)
    bpy.context.scene.collection.objects.link(obj)
    t0 = time.thread_time()
    for (path, index), v in values.items():
        prop = getattr(obj, path)
        for k in range(FRAMES):
            prop[index] = float(v[k])
            obj.keyframe_insert(path, index=index, frame=k + 1, group="Bench")
    for fc in _fcurves(obj):
        for kp in fc.keyframe_points:
            kp.interpolation = 'LINEAR'
    return time.thread_time() - t0, obj


def _fcurves(obj):
    compat = importlib.import_module(f"{MODULE}.brachiation_addon.compat")
    return compat.fcurves_of(obj)


def _same_keys(a, b) -> bool:
    fa = {(f.data_path, f.array_index): f for f in _fcurves(a)}
    fb = {(f.data_path, f.array_index): f for f in _fcurves(b)}
    if set(fa) != set(fb) or len(fa) != len(CHANNELS):
        return False
    for key in fa:
        ca = np.empty(2 * FRAMES, dtype=np.float32)
        cb = np.empty(2 * FRAMES, dtype=np.float32)
        if len(fa[key].keyframe_points) != FRAMES or len(fb[key].keyframe_points) != FRAMES:
            return False
        fa[key].keyframe_points.foreach_get("co", ca)
        fb[key].keyframe_points.foreach_get("co", cb)
        if not np.allclose(ca, cb, atol=1e-6):
            return False
    return True


def bench_keyframes(bpy) -> float:
    compat = importlib.import_module(f"{MODULE}.brachiation_addon.compat")
    fcurve_io = importlib.import_module(f"{MODULE}.brachiation_addon.fcurve_io")
    values = _values(FRAMES)
    bulk_s, per_key_s, ratios = [], [], []
    for _ in range(REPEATS):
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        tb, a = _bulk(bpy, compat, fcurve_io, values)
        tp, b = _per_key(bpy, values)
        if not _same_keys(a, b):
            raise AssertionError("bulk and per-key writing produced different keys")
        bulk_s.append(tb)
        per_key_s.append(tp)
        ratios.append(tp / tb)
    n = len(CHANNELS) * FRAMES
    ratio = statistics.median(ratios)
    print(f"   keyframes: {n} keys ({len(CHANNELS)} channels x {FRAMES} frames), "
          f"median of {REPEATS}: bulk foreach_set {statistics.median(bulk_s) * 1e3:.2f} ms, "
          f"per-key keyframe_insert {statistics.median(per_key_s) * 1e3:.1f} ms")
    print(f"   keyframes: per-key / bulk = {ratio:.0f}x (range {min(ratios):.0f}-{max(ratios):.0f}x; "
          f"target >= {RATIO_TARGET:.0f}x: {'met' if ratio >= RATIO_TARGET else 'NOT met'})")
    return ratio


def _timed_bakes(spec, controller: str, what: str, runs: int = 3):
    """``runs`` headless bakes of ``spec`` (a SPEC.json dict) with ``controller`` through the
    command handler: (the medians of the reports' ``timings_s`` and of the wall time, the last
    report)."""
    cli = importlib.import_module(f"{MODULE}.brachiation_addon.cli")
    with tempfile.TemporaryDirectory(prefix="brachiation_bench_") as tmp:
        spec_path = os.path.join(tmp, "spec.json")
        with open(spec_path, "w", encoding="utf-8") as handle:
            json.dump(spec, handle)
        timings = []
        for i in range(runs):
            report_path = os.path.join(tmp, f"r{i}.json")
            wall0 = time.perf_counter()
            rc = cli.handle(["bake", "--spec", spec_path, "--controller", controller,
                             "--out", os.path.join(tmp, f"o{i}.blend"), "--report", report_path],
                            log=lambda *_: None)
            wall = time.perf_counter() - wall0
            if rc != 0:
                raise RuntimeError(f"{what} failed with status {rc}")
            with open(report_path, encoding="utf-8") as handle:
                report = json.load(handle)
            timings.append(dict(report["timings_s"], wall=wall))
    return {k: statistics.median(r[k] for r in timings) for k in timings[0]}, report


def bench_headless_bake(bpy) -> dict:
    with open(REPO_ROOT / "demo" / "low_spec.json", encoding="utf-8") as handle:
        spec = copy.deepcopy(json.load(handle))
    spec["frame_start"], spec["frame_end"], spec["fps"] = 1, FRAMES, 24
    med, _ = _timed_bakes(spec, "low", "headless bake")
    print(f"   headless bake, 10 s clip at 24 fps ({FRAMES} frames, low controller, no render), "
          f"median of 3: total {med['total']:.2f} s = scene {med['setup']:.3f} s + "
          f"physics {med['physics']:.3f} s + Blender writing {med['bake']:.3f} s + "
          f"save {med['save']:.3f} s (+ report)")
    return med


ROW_HOLDERS = 20
ROW_TARGET_S = 5.0


def bench_row_bake(bpy) -> dict:
    with open(REPO_ROOT / "demo" / "gait_spec.json", encoding="utf-8") as handle:
        spec = copy.deepcopy(json.load(handle))
    spec.pop("character", None)
    x0, z0 = spec["holders"][0]
    spec["holders"] = [[x0 + 0.9 * i, z0] for i in range(ROW_HOLDERS)]
    spec["frame_end"] = spec["frame_start"] + int(60 * spec["fps"])  # the bake stops when settled
    med, report = _timed_bakes(spec, "mid", "20-holder bake")
    grasps = report["summary"]["grasps"]
    print(f"   mid-level headless bake, {ROW_HOLDERS} holders 0.9 m apart (continuous gait, "
          f"{grasps} grasps, {report['midlevel']['frames']} frames), median of 3: total "
          f"{med['total']:.2f} s = scene {med['setup']:.3f} s + physics {med['physics']:.2f} s + "
          f"Blender writing {med['bake']:.3f} s + save {med['save']:.3f} s (target <= "
          f"{ROW_TARGET_S:g} s: {'met' if med['total'] <= ROW_TARGET_S else 'NOT met'}; the "
          f"process's start, bpy and the extension, not included)")
    return med


def main() -> None:
    bpy = _enable_extension()
    bench_keyframes(bpy)
    bench_headless_bake(bpy)
    bench_row_bake(bpy)


if __name__ == "__main__":
    main()
