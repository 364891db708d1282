"""Issue 9 through bpy: a mid-level bake writes sparse keys that are the motion; an edit is
re-simulated with the controller's hand-back (the animator's curves through the edited stretch,
then the controller); undo (the pre-bake stash) and re-simulate again; an edit no hand-back can
save is reported and leaves the earlier bake recoverable."""
import json

import bpy
import numpy as np
import pytest

FPS = 24
ROW = [(0.0, 2.0), (0.9, 2.0), (1.8, 2.0)]


@pytest.fixture
def baked(mods, empty_scene):
    scene = empty_scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, 1 + 10 * FPS
    for x, z in ROW:
        mods.holders.add_holder(scene, x, z, 0.02)
    rig = mods.rig.build_primate(scene, mods.physics.PrimateParams())
    rig.brachiation.start.theta_h_deg = -50.0
    rig.brachiation.start.shoulder_R_deg = 120.0
    rig.brachiation.controller = 'mid'
    rig.brachiation.mid.settle_s = 0.3
    rig.brachiation.mid.sparse_keys = True  # the key-synchronous bake the hand-back needs
    # the paper's gait: with the default (continuous) gait this row's sparse bake pumps for
    # holder 2 too (3 forward swings), and the +1 N m edit below then takes 6 swings, past this
    # 10 s clip (measured 2026-12-17); bench/bench_refine.py measures the default gait's edits
    rig.brachiation.mid.gait = 'pumping'
    result = mods.bake.simulate_and_bake(scene, rig, "mid")
    assert result.summary["holders_reached"] == [1, 2]
    return scene, rig, result


def _keys(mods, rig, hand):
    return mods.fcurve_io.read_bezier_keys(mods.torque.torque_fcurve(rig, hand))


def _motion(mods, rig):
    out = {}
    for path, index in mods.bake.baked_channels(rig):
        fc = mods.compat.find_fcurve(rig, path, index)
        if fc is not None and not path.startswith("brachiation.out.state"):
            out[(path, index)] = mods.fcurve_io.read_keys(fc)
    return out


def test_sparse_keys_are_the_motion(mods, baked):
    scene, rig, result = baked
    dur = result.trajectory.time_s[-1] - result.trajectory.time_s[0]
    for hand in ("L", "R"):
        n = len(mods.torque.torque_fcurve(rig, hand).keyframe_points)
        assert n / dur <= 4.0, (hand, n, dur)
    # the Graph Editor does not lie: the output torque channel (the torque applied at the
    # physics step of each frame's sample) is the torque curve's value at that step's time,
    # clipped to the torque limit as the low level clips any curve
    frames = result.frames
    for hand in ("L", "R"):
        fc = mods.torque.torque_fcurve(rig, hand)
        out = mods.compat.find_fcurve(rig, f"brachiation.out.torque_{hand}_nm", 0)
        lim = result.problem.params.torque_limit_nm
        ev = np.clip(mods.fcurve_io.sample_fcurve(fc, 1 + result.trajectory.time_s * FPS), -lim, lim)
        applied = mods.fcurve_io.sample_fcurve(out, frames)
        assert np.abs(ev - applied).max() < 1e-3
    # the unedited keys, replayed by the low level through Blender's own F-curve evaluation,
    # grasp every holder again
    low = mods.bake.simulate_and_bake(scene, rig, "low", frame_end=int(result.summary["frame_end"]))
    assert low.summary["holders_reached"] == [1, 2]


def test_edit_resimulate_undo_resimulate(mods, baked):
    scene, rig, result = baked
    g1 = next(e.time_s for e in result.trajectory.events if e.type == "grasp")
    frames, values, _, _ = _keys(mods, rig, "R")
    k = int(np.flatnonzero((frames - 1) / FPS > g1 + 0.3)[0])
    before_motion = _motion(mods, rig)
    applied = mods.refine.apply_refine(rig, [{"hand": "R", "key": k, "add_nm": 1.0}], 1, FPS)
    edited = _keys(mods, rig, "R")
    frame = mods.bake.first_edited_frame(scene, rig)
    assert frame == int(np.floor(frames[k - 1]))
    bpy.ops.brachiation.resimulate_from_edit()
    r = rig.brachiation.results
    assert r.controller == "handback"
    rep = json.loads(rig["brachiation_refine"])
    assert rep["edited"] and rep["handback"] and rep["all_holders_grasped"], rep
    after = _keys(mods, rig, "R")
    h = rep["handback_key"]
    # the animator's keys up to the hand-back hold exactly; the keys before: the bake's
    for a, b in zip(edited, after):
        assert np.array_equal(np.asarray(a)[:h + 1 if np.ndim(a) == 1 else h],
                              np.asarray(b)[:h + 1 if np.ndim(a) == 1 else h])
    assert after[1][k] == pytest.approx(applied[0]["after_nm"], abs=0)
    # the motion before the resume frame is the bake's, bit for bit
    now = _motion(mods, rig)
    for key, (f, v) in before_motion.items():
        keep = f < frame - 0.5
        f2, v2 = now[key]
        assert np.array_equal(f2[:keep.sum()], f[keep]) and np.array_equal(v2[:keep.sum()], v[keep]), key
    assert any(m.name == "hand-back" for m in scene.timeline_markers)
    lines = mods.controllers.get("handback").results_lines(r)
    assert any("Controller from frame" in line for line in lines), lines
    first_keys = _keys(mods, rig, "R")
    first_motion = _motion(mods, rig)
    # undo (the pre-bake stash holds the edited keys over the mid bake's motion), again
    mods.bake.restore_previous_bake(rig)
    assert np.array_equal(_keys(mods, rig, "R")[1], edited[1])
    assert mods.bake.first_edited_frame(scene, rig) == frame
    bpy.ops.brachiation.resimulate_from_edit()
    again = _keys(mods, rig, "R")
    for a, b in zip(first_keys, again):
        assert np.array_equal(a, b)
    m2 = _motion(mods, rig)
    for key, (f, v) in first_motion.items():
        assert np.array_equal(m2[key][1], v), key
    # a second edit, after the first re-simulation (of a re-baked key)
    fr = _keys(mods, rig, "L")[0]
    k2 = min(h + 2, len(fr) - 2)
    mods.refine.apply_refine(rig, [{"hand": "L", "key": k2, "add_nm": -0.5}], 1, FPS)
    bpy.ops.brachiation.resimulate_from_edit()
    rep2 = json.loads(rig["brachiation_refine"])
    assert rep2["edited"] and rep2["first_edited_key"] == k2


def test_an_edit_no_handback_can_save_is_reported_and_the_bake_recoverable(mods, baked):
    scene, rig, result = baked
    bake_motion = _motion(mods, rig)
    g = [e.time_s for e in result.trajectory.events if e.type == "grasp"]
    frames = _keys(mods, rig, "L")[0]
    t = (frames - 1) / FPS
    sel = np.flatnonzero((t > g[0]) & (t < g[1]))
    edits = [{"hand": hand, "key": int(k), "add_nm": 40.0} for k in sel for hand in ("L", "R")]
    mods.refine.apply_refine(rig, edits, 1, FPS)
    try:
        res = mods.bake.simulate_and_bake(scene, rig, "handback",
                                          resume_frame=mods.bake.first_edited_frame(scene, rig))
        rep = res.summary["refine"]
        assert rep["edited"]
        if not rep["all_holders_grasped"]:
            lines = mods.controllers.get("handback").results_lines(rig.brachiation.results)
            assert any("NOT grasped" in line for line in lines), lines
    except mods.errors.BrachiationError as err:  # (e.g. the simulation diverged: said so)
        assert str(err)
    else:
        mods.bake.restore_previous_bake(rig)
    # the earlier bake's motion is back (the edited keys with it, to undo them by hand)
    now = _motion(mods, rig)
    for key, (f, v) in bake_motion.items():
        assert np.array_equal(now[key][1], v), key


def test_cli_mid_handback_refine_from_the_first_edit(mods, tmp_path, write_json, run_cli):
    """``--controller mid-handback --refine R --from-frame auto``: the report says what the edit
    did and where the controller took over."""
    spec = write_json("spec.json", {
        "primate": {"trunk_mass_kg": 4.4, "arm_mass_kg": 0.8, "trunk_length_m": 0.45,
                    "arm_length_m": 0.6},
        "holders": [list(p) for p in ROW], "holder_radius_m": 0.02,
        "start": {"holding_hand": "L", "holding_arm_angle_deg": -50.0,
                  "joint_angles_deg": [180.0, 120.0]},
        "controller": {"type": "mid", "settle_s": 0.3, "sparse_keys": True}, "fps": FPS, "frame_start": 1,
        "frame_end": 1 + 10 * FPS})
    refine = write_json("refine.json", {"edits": [{"hand": "R", "key": 5, "add_nm": 1.0}]})
    report = tmp_path / "hb.json"
    rc, stdout, err = run_cli("bake", "--spec", spec, "--controller", "mid-handback", "--refine",
                              refine, "--from-frame", "auto", "--out", tmp_path / "hb.blend",
                              "--report", report)
    assert rc == 0, err
    r = json.loads(report.read_text())
    hb = r["refine"]["handback"]
    assert hb["edited"] and hb["first_edited_key"] == 5 and hb["handback_key"] == 6
    assert hb["all_holders_grasped"] and "hand-back:" in err + stdout
    keys = r["torque_keys"]["R"]
    assert keys[5][1] == pytest.approx(r["refine"]["edits"][0]["after_nm"], abs=1e-5)
    assert r["summary"]["resumed_from_frame"] == int(np.floor(1 + keys[4][0] * FPS))
