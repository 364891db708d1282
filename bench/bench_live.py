"""Live mode figures (issue 10, item 6), through the bpy module with the extension enabled as
Blender enables it, for a 10 s clip at 24 fps (frames 1..241), low level:

The scene is the low-level demo (demo/low_spec.json: three holders, the right hand grasps
holder 1 at about 1 s) with the frame range stretched to 10 s and its torque keys (LINEAR, every
0.25 s) continued to the end of the clip with a small sway, so that there is a key to edit at
10 %, 50 % and 90 % of the clip.  With the whole clip cached, each edit moves the key nearest
that point (five edits per point, the current frame at the key) and measures:

1. **edit -> pose**: from the edit to the updated pose at the current frame, i.e. the handler a
   UI session runs after the edit (``live.on_depsgraph_update``: detect the edit, re-sample the
   changed torque window, re-simulate from the last checkpoint before the first changed step to
   the current frame, pose).  Median and 90th percentile over the 15 edits; target median
   <= 30 ms.  Also the headless path (``scene.frame_set`` of the current frame), same work.
2. **rest of the clip**: re-simulating from there to the clip's end (``LiveRun.ensure``); target
   <= 100 ms.
3. **playback**: the per-frame cost of Live's ``frame_change_post`` handler from a full cache
   (check for edits + pose), and of the whole ``scene.frame_set``; target <= 2 ms.

Wall time (``perf_counter``) and the calling thread's CPU time (``thread_time``: what the work
costs when it has a core; the machine is shared) are both printed.  For scale, the same run
times the bake's physics (``Simulator.run`` over the clip) and checks that the live cache
after all the edits equals a fresh bake's trajectory.

Mid level, on the demo row (demo/demo_spec.json with the pumping gait: six holders; the clip's
frames up to where the traverse stops, 472 of the spec's 529 in the 2026-12-17 run): filling
the whole cache frame by frame against the bake's traverse (``MidLevelRun.run_bake``: the same physics
plus the torque-key fit), the per-frame cost of filling, and an edit of a controller setting
(which starts the closed-loop run over) with the current frame at 10 / 50 / 90 % of the traverse.

Hand-back, on the demo row (the pumping gait) baked at Mid level with Sparse Keys (the
key-synchronous bake whose
edits hand back to the controller): with Live on (unedited: the bake's frames), a torque key of
the right shoulder is edited at 10 / 50 / 90 % of the traverse (the key nearest that time, the
current frame at that key; three edits per point, each from the bake's keys: the earlier points'
edits are undone first, so that each point's resume key is its own) and measured: **edit ->
pose** (``live.on_depsgraph_update``: read the edit, set up the hand-back from the bake's
snapshot at the key before, the open-loop preview of the animator's torques to the current
frame, pose), median and 90th percentile over the nine; then the debounce timer's work (the run,
the controller shadowing the stretch, to the current frame: the cache), with the check that the
frame it caches is the preview's to the bit and the pose unchanged; and the **rest of the clip**
after it (``LiveHandback.ensure`` to the end: the
animator's stretch, then the controller re-planning its keys to the end of the traverse).  The
last edit's cache is checked against *Re-simulate from First Edit*'s run
(``bake.simulate_run(..., "handback", resume_frame=first_edited_frame)``), qpos to the bit.

Run: ``make bench`` (all benches) or ``.venv/bin/python bench/bench_live.py`` (``handback`` as
the argument: the hand-back figures only; ``mid``: the mid level's only).
"""
from __future__ import annotations

import copy
import importlib
import json
import math
import pathlib
import statistics
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
REPO_ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from bench_bake import MODULE, _enable_extension  # noqa: E402

FRAMES = 241
EDITS_PER_POINT = 5
POINTS = (0.1, 0.5, 0.9)
TARGET_EDIT_MS, TARGET_REST_MS, TARGET_FRAME_MS = 30.0, 100.0, 2.0
TARGET_MID_REST_MS = 300.0


def _m(name):
    return importlib.import_module(f"{MODULE}.brachiation_addon.{name}")


def _scene(bpy):
    spec_mod = _m("spec")
    with open(REPO_ROOT / "demo" / "low_spec.json", encoding="utf-8") as handle:
        data = copy.deepcopy(json.load(handle))
    data["frame_start"], data["frame_end"], data["fps"] = 1, FRAMES, 24
    keys = data["controller"]["torque_keys"]
    for hand, sign in (("L", 1.0), ("R", -1.0)):
        t = 1.75
        while t <= (FRAMES - 1) / 24.0 + 1e-9:
            keys[hand].append([t, round(sign * 0.6 * math.sin(2.1 * t), 3)])
            t += 0.25
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    rig = spec_mod.build_scene(scene, spec_mod.parse_spec(data, "low"))
    return scene, rig


def _ms(values):
    return statistics.median(values) * 1e3


def _p90(values):
    v = sorted(values)
    return v[min(len(v) - 1, int(round(0.9 * (len(v) - 1))))] * 1e3


def _verdict(value, target):
    return "met" if value <= target else "NOT met"


def main() -> None:
    bpy = _enable_extension()
    live, torque, bake = _m("live"), _m("torque"), _m("bake")
    scene, rig = _scene(bpy)

    t0 = time.perf_counter()
    c0 = time.thread_time()
    traj = bake.simulate(scene, rig, "low")[0]
    bake_wall, bake_cpu = time.perf_counter() - t0, time.thread_time() - c0

    rig.brachiation.live = True
    t0, c0 = time.perf_counter(), time.thread_time()
    scene.frame_set(FRAMES)                      # jump to the end: fill the whole cache
    fill_wall, fill_cpu = time.perf_counter() - t0, time.thread_time() - c0
    st = live.state_of(rig)
    assert st.run.complete and st.run.error is None, live.status(rig)
    np.testing.assert_array_equal(st.run.qpos, traj.qpos)

    # 3. playback from the full cache
    handler_w, handler_c, frame_w = [], [], []
    for f in range(1, FRAMES + 1):
        t0 = time.perf_counter()
        scene.frame_set(f)
        frame_w.append(time.perf_counter() - t0)
        t0, c0 = time.perf_counter(), time.thread_time()
        live.on_frame_change(scene)
        handler_w.append(time.perf_counter() - t0)
        handler_c.append(time.thread_time() - c0)
    assert st.run.chunks_run == live.state_of(rig).run.chunks_run  # nothing recomputed

    # 1. and 2.: edits at 10 / 50 / 90 % of the clip
    fc = torque.torque_fcurve(rig, "R")
    edit_w, edit_c, rest_w, rest_c, headless_w = [], [], [], [], []
    for point in POINTS:
        target = 1 + point * (FRAMES - 1)
        k = min(range(len(fc.keyframe_points)), key=lambda i: abs(fc.keyframe_points[i].co[0] - target))
        frame = int(round(fc.keyframe_points[k].co[0]))
        scene.frame_set(frame)
        for r in range(EDITS_PER_POINT):
            live.state_of(rig).run.ensure(FRAMES)      # (a full cache before each edit)
            fc.keyframe_points[k].co[1] += 0.05 * (1 if r % 2 == 0 else -1) * (r + 1)
            fc.update()
            t0, c0 = time.perf_counter(), time.thread_time()
            live.on_depsgraph_update(scene)            # the UI path: detect, re-simulate, pose
            edit_w.append(time.perf_counter() - t0)
            edit_c.append(time.thread_time() - c0)
            run = live.state_of(rig).run
            t0, c0 = time.perf_counter(), time.thread_time()
            run.ensure(FRAMES)
            rest_w.append(time.perf_counter() - t0)
            rest_c.append(time.thread_time() - c0)
            # the headless path of the same edit size: frame_set after a fresh edit
            fc.keyframe_points[k].co[1] += 1e-3
            fc.update()
            t0 = time.perf_counter()
            scene.frame_set(frame)
            headless_w.append(time.perf_counter() - t0)
    run = live.state_of(rig).run
    run.ensure(FRAMES)
    fresh = bake.simulate(scene, rig, "low")[0]
    diff = float(np.abs(run.qpos - fresh.qpos).max())
    rig.brachiation.live = False

    n_edits = len(edit_w)
    print(f"   live, 10 s clip at 24 fps ({FRAMES} frames, low level, "
          f"{run.nsteps} steps of {run.dt * 1e3:g} ms), wall / thread CPU time:")
    print(f"   bake physics over the clip (Simulator.run): {bake_wall * 1e3:.0f} / {bake_cpu * 1e3:.0f} ms; "
          f"Live filling the whole cache by one jump: {fill_wall * 1e3:.0f} / {fill_cpu * 1e3:.0f} ms")
    print(f"   edit -> updated pose at the current frame ({n_edits} edits at 10/50/90 % of the clip): "
          f"median {_ms(edit_w):.1f} / {_ms(edit_c):.1f} ms, p90 {_p90(edit_w):.1f} / {_p90(edit_c):.1f} ms "
          f"(target median <= {TARGET_EDIT_MS:.0f} ms: wall {_verdict(_ms(edit_w), TARGET_EDIT_MS)}, "
          f"CPU {_verdict(_ms(edit_c), TARGET_EDIT_MS)}); headless frame_set path median "
          f"{_ms(headless_w):.1f} ms")
    for i, point in enumerate(POINTS):
        part = slice(i * EDITS_PER_POINT, (i + 1) * EDITS_PER_POINT)
        print(f"     at {point:.0%}: edit -> pose median {_ms(edit_w[part]):.1f} / {_ms(edit_c[part]):.1f} ms, "
              f"rest of the clip {_ms(rest_w[part]):.0f} / {_ms(rest_c[part]):.0f} ms")
    print(f"   re-simulating the rest of the clip after an edit: median {_ms(rest_w):.0f} / {_ms(rest_c):.0f} ms, "
          f"worst {max(rest_w) * 1e3:.0f} / {max(rest_c) * 1e3:.0f} ms (target <= {TARGET_REST_MS:.0f} ms: "
          f"wall {_verdict(_ms(rest_w), TARGET_REST_MS)}, CPU {_verdict(_ms(rest_c), TARGET_REST_MS)})")
    print(f"   playback from the cache: Live's frame handler median {_ms(handler_w):.2f} / {_ms(handler_c):.2f} ms "
          f"per frame, whole frame_set {_ms(frame_w):.2f} ms (target <= {TARGET_FRAME_MS:.0f} ms: "
          f"wall {_verdict(_ms(handler_w), TARGET_FRAME_MS)}, CPU {_verdict(_ms(handler_c), TARGET_FRAME_MS)})")
    print(f"   after the {n_edits} edits the live cache equals a fresh bake's trajectory: "
          f"largest |qpos| difference {diff:.1e}")
    bench_mid(bpy)
    bench_mid(bpy, None)


def _demo_rig(bpy, spec_mod, gait="pumping"):
    """(scene, rig): demo/demo_spec.json's row, Mid level with ``gait`` (default the pumping gait,
    the long row the figures were first measured on; None: the spec's own, i.e. the mid level's
    default continuous gait), in an empty file."""
    with open(REPO_ROOT / "demo" / "demo_spec.json", encoding="utf-8") as handle:
        data = json.load(handle)
    if gait is not None:
        data["controller"]["gait"] = gait
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    return scene, spec_mod.build_scene(scene, spec_mod.parse_spec(data, "mid"))


def bench_mid(bpy, gait="pumping") -> None:
    live, bake, spec_mod = _m("live"), _m("bake"), _m("spec")
    scene, rig = _demo_rig(bpy, spec_mod, gait)
    t0, c0 = time.perf_counter(), time.thread_time()
    traj, problem, frames, _src = bake.simulate_run(scene, rig, "mid")
    bake_w, bake_c = time.perf_counter() - t0, time.thread_time() - c0
    last = int(frames[-1])
    rig.brachiation.live = True
    t0, c0 = time.perf_counter(), time.thread_time()
    for f in range(problem.frame_start, last + 1):
        scene.frame_set(f)
    fill_w, fill_c = time.perf_counter() - t0, time.thread_time() - c0
    run = live.state_of(rig).run
    n = min(run.valid, len(traj.qpos))
    diff = float(np.abs(run.qpos[:n] - traj.qpos[:n]).max())
    nframes = last - problem.frame_start + 1
    edit_w, edit_c, rest_w, rest_c = [], [], [], []
    for point in POINTS:
        frame = int(round(problem.frame_start + point * (last - problem.frame_start)))
        scene.frame_set(frame)
        rig.brachiation.mid.energy_margin_j += 1e-3
        t0, c0 = time.perf_counter(), time.thread_time()
        live.on_depsgraph_update(scene)
        live._debounced_pose()                 # (the debounce timer: the bpy module runs none)
        edit_w.append(time.perf_counter() - t0)
        edit_c.append(time.thread_time() - c0)
        # then the rest of the traverse after the current frame (the run goes on from there)
        run = live.state_of(rig).run
        t0, c0 = time.perf_counter(), time.thread_time()
        run.ensure(last - problem.frame_start)
        rest_w.append(time.perf_counter() - t0)
        rest_c.append(time.thread_time() - c0)
    if bpy.app.timers.is_registered(live._debounced_pose):
        bpy.app.timers.unregister(live._debounced_pose)
    rig.brachiation.live = False
    name = "the pumping gait" if gait == "pumping" else "the spec's own gait, the default continuous"
    print(f"   live mid level, demo row with {name} ({nframes} frames, {traj.time_s[-1]:.1f} s simulated), "
          f"wall / CPU:")
    print(f"   the bake's traverse (physics + key fit): {bake_w * 1e3:.0f} / {bake_c * 1e3:.0f} ms; Live "
          f"filling it frame by frame: {fill_w * 1e3:.0f} / {fill_c * 1e3:.0f} ms "
          f"({fill_w / nframes * 1e3:.2f} / {fill_c / nframes * 1e3:.2f} ms per frame); "
          f"largest |qpos| difference from the bake {diff:.1e}")
    print("   a controller-setting edit restarts the run: pose at 10/50/90 % of the traverse "
          + ", ".join(f"{w * 1e3:.0f} / {c * 1e3:.0f} ms" for w, c in zip(edit_w, edit_c))
          + f" (target <= {TARGET_EDIT_MS:.0f} ms: NOT met: a closed-loop run has no earlier "
          "state that an edit of the controller leaves valid)")
    print("   then the rest of the traverse from there: "
          + ", ".join(f"{w * 1e3:.0f} / {c * 1e3:.0f} ms" for w, c in zip(rest_w, rest_c))
          + f"; whole re-simulation (to the frame, then to the end) median "
          f"{_ms([a + b for a, b in zip(edit_w, rest_w)]):.0f} / {_ms([a + b for a, b in zip(edit_c, rest_c)]):.0f} ms "
          f"(target <= {TARGET_MID_REST_MS:.0f} ms: wall "
          f"{_verdict(_ms([a + b for a, b in zip(edit_w, rest_w)]), TARGET_MID_REST_MS)})")


HANDBACK_EDITS_PER_POINT = 3


def bench_handback(bpy) -> None:
    live, bake, spec_mod, refine, torque = _m("live"), _m("bake"), _m("spec"), _m("refine"), _m("torque")
    rig_mod = _m("rig")
    scene, rig = _demo_rig(bpy, spec_mod)
    rig.brachiation.mid.sparse_keys = True
    t0, c0 = time.perf_counter(), time.thread_time()
    result = bake.simulate_and_bake(scene, rig, "mid")
    bake_w, bake_c = time.perf_counter() - t0, time.thread_time() - c0
    fs, fps = result.problem.frame_start, result.problem.fps
    grasps = [e.time_s for e in result.trajectory.grasp_events()]
    t_end = float(result.trajectory.time_s[-1])
    rig.brachiation.live = True
    t0 = time.perf_counter()
    scene.frame_set(scene.frame_end)
    fill_w = time.perf_counter() - t0
    st = live.state_of(rig)
    assert st.run.setup is None and st.run.chunks_run == 0, live.driven_by(rig)
    fcs = {h: torque.torque_fcurve(rig, h) for h in "LR"}
    snap = {h: [(tuple(k.co), tuple(k.handle_left), tuple(k.handle_right)) for k in fc.keyframe_points]
            for h, fc in fcs.items()}

    def restore():
        for h, fc in fcs.items():
            for k, (co, hl, hr) in zip(fc.keyframe_points, snap[h]):
                k.co, k.handle_left, k.handle_right = co, hl, hr
            fc.update()
    frames = np.array([k.co[0] for k in fcs["R"].keyframe_points])
    edit_w, edit_c, rest_w, rest_c, where = [], [], [], [], []
    cache_w, cache_c, same = [], [], []
    for point in POINTS:
        restore()
        live.on_depsgraph_update(scene)            # (back to the bake: nothing to simulate)
        target = fs + point * t_end * fps
        k = int(np.argmin(np.abs(frames - target)))
        frame = int(round(frames[k]))
        scene.frame_set(frame)
        for r in range(HANDBACK_EDITS_PER_POINT):
            restore()
            refine.apply_refine(rig, [{"hand": "R", "key": k, "add_nm": 0.3 * (r + 1) * (1 if r % 2 == 0 else -1)}],
                                fs, fps)
            t0, c0 = time.perf_counter(), time.thread_time()
            live.on_depsgraph_update(scene)        # the UI path: detect, set up, preview, pose
            edit_w.append(time.perf_counter() - t0)
            edit_c.append(time.thread_time() - c0)
            run = live.state_of(rig).run
            shown = rig_mod.pose_qpos(rig)
            preview = run.preview_qpos(frame - fs)
            t0, c0 = time.perf_counter(), time.thread_time()
            if bpy.app.timers.is_registered(live._debounced_pose):
                live._debounced_pose()             # the timer: the run fills the cache, re-pose
                bpy.app.timers.unregister(live._debounced_pose)
            cache_w.append(time.perf_counter() - t0)
            cache_c.append(time.thread_time() - c0)
            assert run.valid > frame - fs, (run.valid, frame)
            same.append(preview is not None and np.array_equal(preview, run.qpos[frame - fs])
                        and np.array_equal(shown, rig_mod.pose_qpos(rig)))
            t0, c0 = time.perf_counter(), time.thread_time()
            run.ensure(run.steps.size - 1)
            live._close_evaluator(live.state_of(rig))
            rest_w.append(time.perf_counter() - t0)
            rest_c.append(time.thread_time() - c0)
        where.append((point, k, frame, run.resume_time_s, run.handback_time_s))
    run = live.state_of(rig).run
    traj, problem, ref_frames, _src = bake.simulate_run(scene, rig, "handback",
                                                       resume_frame=bake.first_edited_frame(scene, rig))
    j = (ref_frames - fs).astype(int)
    ok = j < run.valid
    diff = float(np.abs(run.qpos[j[ok]] - traj.qpos[ok]).max())
    bit = bool(np.array_equal(run.qpos[j[ok]], traj.qpos[ok]))
    rig.brachiation.live = False
    n = len(edit_w)
    print(f"   live hand-back, demo row baked Mid level with Sparse Keys ({len(grasps)} grasps, "
          f"{t_end:.1f} s, {len(frames)} keys per shoulder), wall / thread CPU time:")
    print(f"   the Sparse Keys bake: {bake_w:.2f} / {bake_c:.2f} s; Live on it, unedited (the bake's "
          f"frames, no physics): whole clip {fill_w * 1e3:.0f} ms")
    print(f"   edit -> updated pose at the current frame ({n} edits at 10/50/90 % of the traverse): "
          f"median {_ms(edit_w):.1f} / {_ms(edit_c):.1f} ms, p90 {_p90(edit_w):.1f} / {_p90(edit_c):.1f} ms "
          f"(target median <= {TARGET_EDIT_MS:.0f} ms: wall {_verdict(_ms(edit_w), TARGET_EDIT_MS)}, "
          f"CPU {_verdict(_ms(edit_c), TARGET_EDIT_MS)}); the pose from the open-loop preview, the "
          f"run's frame bit for bit in {sum(same)} of {n}")
    print(f"   then the run to the current frame in the cache (the debounce timer's re-pose): median "
          f"{_ms(cache_w):.0f} / {_ms(cache_c):.0f} ms, p90 {_p90(cache_w):.0f} / {_p90(cache_c):.0f} ms")
    for i, (point, k, frame, t_r, t_h) in enumerate(where):
        part = slice(i * HANDBACK_EDITS_PER_POINT, (i + 1) * HANDBACK_EDITS_PER_POINT)
        hb = "none" if t_h is None else f"frame {fs + t_h * fps:.0f}"
        print(f"     at {point:.0%} (key {k}, frame {frame}; resume frame {fs + t_r * fps:.0f}, hand-back "
              f"{hb}): edit -> pose median {_ms(edit_w[part]):.0f} / {_ms(edit_c[part]):.0f} ms, "
              f"rest of the clip {_ms(rest_w[part]) / 1e3:.2f} / {_ms(rest_c[part]) / 1e3:.2f} s")
    print(f"   rest of the clip after an edit: median {_ms(rest_w) / 1e3:.2f} / {_ms(rest_c) / 1e3:.2f} s, "
          f"p90 {_p90(rest_w) / 1e3:.2f} / {_p90(rest_c) / 1e3:.2f} s")
    print(f"   the last edit's cache against Re-simulate from First Edit's run: largest |qpos| "
          f"difference {diff:.1e} ({'bit for bit' if bit else 'NOT bit for bit'}, {int(ok.sum())} frames)")


if __name__ == "__main__":
    if sys.argv[1:] == ["handback"]:
        bench_handback(_enable_extension())
    elif sys.argv[1:] == ["mid"]:
        _bpy = _enable_extension()
        bench_mid(_bpy)
        bench_mid(_bpy, None)
    else:
        main()
        bench_handback(_enable_extension())
