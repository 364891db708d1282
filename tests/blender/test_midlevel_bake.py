"""The mid-level bake (issue 4, Blender side): sparse editable torque keys, state markers and
outputs, the M-L combination (low-level re-simulation of the baked and edited curves), the
headless ``--controller mid`` / ``mid-low`` paths and unreachable holders.

Short rows keep these fast: three holders 0.9 m apart, the body already swinging (theta_h -50
deg, free arm raised 120 deg), so that the first grasp comes at about 0.73 s.
"""
import json
import math
import os
import pathlib
from dataclasses import fields

import bpy
import numpy as np
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
FPS = 24
START_THETA_H_DEG = -50.0
START_FREE_ARM_DEG = 120.0
ROW = [(0.0, 2.0), (0.9, 2.0), (1.8, 2.0)]


@pytest.fixture
def mid_scene(mods, empty_scene):
    """A 3-holder row and a rig set to the mid-level controller, frames 1..241 (10 s)."""
    scene = empty_scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, 1 + 10 * FPS
    for x, z in ROW:
        mods.holders.add_holder(scene, x, z, 0.02)
    rig = mods.rig.build_primate(scene, mods.physics.PrimateParams())
    st = rig.brachiation.start
    st.theta_h_deg = START_THETA_H_DEG
    st.shoulder_R_deg = START_FREE_ARM_DEG
    rig.brachiation.controller = 'mid'
    return scene, rig


def _palm_paths(scene, rig, frames):
    """Both palms (the arm bones' tails) in world X, Z at ``frames``, read from the baked rig
    through Blender's own animation evaluation."""
    out = []
    for f in frames:
        scene.frame_set(int(f))
        ev = rig.evaluated_get(bpy.context.evaluated_depsgraph_get())
        row = []
        for bone in ("arm.L", "arm.R"):
            p = ev.matrix_world @ ev.pose.bones[bone].tail
            row.append((p.x, p.z))
        out.append(row)
    return np.array(out)


def _first_swing_frames(result):
    """Frames from the start up to the mid-level run's first grasp (inclusive of its frame)."""
    g = next(e for e in result.trajectory.events if e.type == "grasp")
    last = int(result.problem.frame_start + math.floor(g.time_s * result.problem.fps))
    return np.arange(result.problem.frame_start, last + 1), g


def test_mid_bake_writes_sparse_torque_keys_states_and_markers(mods, mid_scene):
    scene, rig = mid_scene
    tol = rig.brachiation.mid.torque_tolerance_nm
    result = mods.bake.simulate_and_bake(scene, rig, "mid")
    s, mid = result.summary, result.mid
    # every holder of the short row grasped; the run stopped after the settle time
    assert s["holders_reached"] == [1, 2] and s["all_holders_reached"]
    assert s["stop_reason"] == mods.midlevel_bake.STOP_SETTLED
    assert s["frame_end"] < scene.frame_end and int(result.frames[-1]) == s["frame_end"]
    grasps = [e for e in result.trajectory.events if e.type == "grasp"]
    assert all(e.palm_speed_m_s < 2.0 and e.kinetic_energy_lost_j < 5.0 for e in grasps)
    frames = len(result.frames)
    steps = mid.step_times_s.size
    for hand in ("L", "R"):
        fc = mods.torque.torque_fcurve(rig, hand)
        n = len(fc.keyframe_points)
        # sparse: fewer keys than frames (measured 0.6-0.75 per frame at 0.5 N m: the PD torque
        # turns sharply at every state change) and 25-35x fewer than the physics steps
        assert n < 0.9 * frames and n < steps / 20, (hand, n, frames, steps)
        kp = fc.keyframe_points
        assert {k.handle_left_type for k in kp} == {'FREE'} == {k.handle_right_type for k in kp}
        assert {k.interpolation for k in kp} == {'BEZIER'}
        # Blender's evaluation of the written keys is within the tolerance at every step
        # (clipped to the torque limit, as the physics clips any curve; the key-synchronous bake's
        # keys are what it applied)
        lim = result.problem.params.torque_limit_nm
        ev = np.clip(mods.fcurve_io.sample_fcurve(fc, 1 + mid.step_times_s * FPS), -lim, lim)
        err = np.abs(ev - mid.step_torques_nm[:, "LR".index(hand)]).max()
        assert err <= tol + 2e-3, (hand, err)
        print(f"\n{hand}: {n} torque keys for {frames} frames ({steps} physics steps), "
              f"Blender evaluation within {err:.4f} N m (tolerance {tol} N m)")
    # state transitions and events as markers
    names = {m.name for m in scene.timeline_markers}
    assert {"SFU", "GRP", "SBD", "SBU"} <= names and names & {"SFD-U", "SFD-L"}
    assert {"grasp R->1", "grasp L->2"} <= names
    # the per-frame state, coded and by name
    fc = mods.compat.find_fcurve(rig, "brachiation.out.state_code", 0)
    assert fc is not None and fc.keyframe_points[0].interpolation == 'CONSTANT'
    codes = {c for c, _ in mods.channels.STATE_LEGEND}
    values = set(np.rint(mods.fcurve_io.read_keys(fc)[1]).astype(int))
    assert values <= codes and {4, 7} <= values  # SFU and GRP occur
    grp_frame = next(m.frame for m in scene.timeline_markers if m.name == "GRP")
    scene.frame_set(grp_frame + 1)
    assert rig.brachiation.out.state == "GRP"
    r = rig.brachiation.results
    assert r.torque_key_count == s["torque_keys"] and r.baked_frame_end == s["frame_end"]


def test_mid_bake_keeps_the_animators_torque_keys_recoverable(mods, mid_scene):
    scene, rig = mid_scene
    mods.torque.add_default_torque_curve(rig, scene.frame_start, FPS)
    before = {h: mods.fcurve_io.keys_snapshot(fc).copy()
              for h, fc in mods.torque.torque_fcurves(rig).items()}
    result = mods.bake.simulate_and_bake(scene, rig, "mid")
    paths = [f'pose.bones["arm.{h}"].brachiation.torque_nm[0]' for h in "LR"]
    assert set(paths) <= set(result.overwritten)  # said so (the operator warns)
    # the animator's keys are in the pre-bake stash: Restore Pre-Bake Action brings them back
    mods.bake.restore_previous_bake(rig)
    for h, fc in mods.torque.torque_fcurves(rig).items():
        np.testing.assert_array_equal(mods.fcurve_io.keys_snapshot(fc), before[h])
    # re-baking over the mid level's own (unedited) keys is not reported as overwriting
    mods.bake.restore_previous_bake(rig)
    again = mods.bake.simulate_and_bake(scene, rig, "mid")
    assert not set(paths) & set(again.overwritten)
    # ... and however many bakes follow, the replaced keys stay in the torque backup
    mods.bake.simulate_and_bake(scene, rig, "mid")
    backup = rig.brachiation.torque_backup
    assert backup is not None and backup.use_fake_user
    mods.compat.assign_action(rig, None)
    mods.compat.assign_action(rig, backup)
    for h, fc in mods.torque.torque_fcurves(rig).items():
        np.testing.assert_array_equal(mods.fcurve_io.keys_snapshot(fc), before[h])


def test_ml_unedited_replay_matches_the_controller_and_an_edit_changes_it(mods, mid_scene):
    """M-L through Blender: bake mid, bake low from the baked curves, compare the palms of the
    two baked rigs frame by frame up to the first grasp; then edit one key and re-simulate."""
    scene, rig = mid_scene
    mid = mods.bake.simulate_and_bake(scene, rig, "mid")
    swing, grasp = _first_swing_frames(mid)
    mid_palms = _palm_paths(scene, rig, swing)
    # the rig's palms are the trajectory's palms (the comparison is meaningful)
    traj_palms = mid.trajectory.palm_pos_m[:len(swing)]
    assert np.abs(mid_palms - traj_palms).max() < 1e-4

    low = mods.bake.simulate_and_bake(scene, rig, "low", frame_end=mid.summary["frame_end"])
    low_palms = _palm_paths(scene, rig, swing)
    err = np.linalg.norm(low_palms - mid_palms, axis=2).max()
    dev = mods.midlevel_bake.replay_deviation(mid.trajectory, low.trajectory)
    print(f"\nM-L unedited replay: palms within {100 * err:.4f} cm over the first swing "
          f"(to the grasp at {grasp.time_s:.2f} s, {len(swing)} frames); within 1 cm until "
          f"{dev['within_limit_until_s']:.2f} s of {mid.trajectory.time_s[-1]:.2f} s")
    assert err < 0.01
    assert [e.holder for e in low.trajectory.events if e.type == "grasp"][:1] == [1]
    # and on through one whole swing on holder 1 (about 1.8 s there and back)
    on = np.arange(swing[-1], min(swing[-1] + int(1.8 * FPS), mid.summary["frame_end"]) + 1)
    scene.frame_set(1)
    err_on = np.linalg.norm(_palm_paths(scene, rig, on) - mid.trajectory.palm_pos_m[on - 1], axis=2).max()
    print(f"... and within {100 * err_on:.3f} cm over the next 1.8 s (one swing on holder 1)")
    assert err_on < 0.01

    # edit: the holding shoulder's key nearest 0.25 s up by 3 N m (handles move with it)
    fc = mods.torque.torque_fcurve(rig, "L")
    frames, values = mods.fcurve_io.read_keys(fc)
    k = int(np.abs(frames - (1 + 0.25 * FPS)).argmin())
    kp = fc.keyframe_points[k]
    kp.co[1] += 3.0
    kp.handle_left[1] += 3.0
    kp.handle_right[1] += 3.0
    fc.update()
    mods.bake.simulate_and_bake(scene, rig, "low", frame_end=mid.summary["frame_end"])
    edited = _palm_paths(scene, rig, swing)
    moved = np.linalg.norm(edited - low_palms, axis=2).max()
    print(f"edited key {k} (+3 N m at frame {frames[k]:.2f}): palms move by up to "
          f"{100 * moved:.1f} cm over the first swing")
    assert moved > 0.01


def test_operator_bakes_mid_level_and_cancels_on_an_unreachable_holder(mods, mid_scene):
    scene, rig = mid_scene
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    r = rig.brachiation.results
    assert r.controller == "mid" and r.holders_reached == 2 and r.torque_key_count > 0
    # move the last holder out of reach: the bake stops with the holder named, writes nothing
    before = mods.fcurve_io.keys_snapshot(mods.torque.torque_fcurve(rig, "L")).copy()
    markers = sorted((m.name, m.frame) for m in scene.timeline_markers)
    holders = mods.holders.find_holders(scene)
    holders[-1].location.x = 2.4
    with pytest.raises(RuntimeError, match="holder 2 is unreachable"):
        bpy.ops.brachiation.simulate_bake()
    np.testing.assert_array_equal(
        mods.fcurve_io.keys_snapshot(mods.torque.torque_fcurve(rig, "L")), before)
    assert sorted((m.name, m.frame) for m in scene.timeline_markers) == markers


def test_mid_level_settings_mirror_the_dataclass_and_draw(mods, mid_scene, draw_panel):
    scene, rig = mid_scene
    MidLevelParams = mods.physics.MidLevelParams
    m = rig.brachiation.mid
    props = m.bl_rna.properties
    for f in fields(MidLevelParams):
        assert f.name in props, f.name
        assert getattr(m, f.name) == pytest.approx(f.default)
    assert mods.controllers.mid.read_mid_params(m) == MidLevelParams()
    assert props["trunk_kp_1_s2"].name == "Trunk Kp (1/s^2)"
    assert props["grp_d_gt_m"].name == "GRP D_gt (m)"
    m.swing_budget = 5
    m.grp_d_gt_m = 0.2
    assert mods.controllers.mid.read_mid_params(m).grp_d_gt_m == pytest.approx(0.2)

    bpy.context.view_layer.objects.active = rig
    rig.brachiation.controller = 'mid'
    log = draw_panel("BRACHIATION_PT_controller")
    assert set(mods.controllers.mid.MID_FIELDS) | {"torque_tolerance_nm", "settle_s", "sparse_keys"} == set(log)
    # after a mid-level bake the Results panel shows where it stopped, the keys and the state
    mods.bake.simulate_and_bake(scene, rig, "mid")
    log = draw_panel("BRACHIATION_PT_results")
    assert "state" in log and any(str(t).startswith("Stopped at frame") for t in log)
    assert any(str(t).startswith("Torque keys:") for t in log)
    # ... and the pace: the mean catch-to-catch time of the bake's grasps, saved on the rig
    res = rig.brachiation.results
    catches = [e.time_s for e in res.events if e.kind == "grasp"]
    assert len(catches) >= 2
    assert res.seconds_per_holder == pytest.approx(float(np.mean(np.diff(catches))), abs=1e-5)
    assert res.forward_speed_m_s > 0.0
    assert any(str(t).startswith(f"Pace: {res.seconds_per_holder:.2f} s per holder") for t in log)


# -- headless ---------------------------------------------------------------------------------
def _spec(**controller):
    return {"description": "short mid-level row",
            "holders": [list(p) for p in ROW],
            "start": {"holding_hand": "L", "holding_arm_angle_deg": START_THETA_H_DEG,
                      "joint_angles_deg": [180.0, START_FREE_ARM_DEG]},
            "controller": {"type": "mid", **controller},
            "fps": FPS, "frame_start": 1, "frame_end": 1 + 10 * FPS}


def test_cli_mid_writes_a_valid_report(mods, tmp_path, write_json, run_cli):
    spec = write_json("spec.json", _spec(torque_tolerance_nm=0.5, grp_d_gt_m=0.25))
    out, report = tmp_path / "mid.blend", tmp_path / "mid.json"
    rc, stdout, err = run_cli("bake", "--spec", spec, "--controller", "mid",
                              "--out", out, "--report", report)
    assert rc == 0, err
    r = json.loads(report.read_text())
    assert r["controller"] == "mid" and r["summary"]["holders_reached"] == [1, 2]
    assert [e["holder"] for e in r["events"] if e["type"] == "grasp"] == [1, 2]
    m = r["midlevel"]
    assert m["all_holders_reached"] and m["stop_reason"].startswith("last holder")
    assert r["frame_end"] == m["frame_end"] == r["frames"]["frame"][-1]
    n = len(r["frames"]["frame"])
    assert all(len(v) == n for v in r["frames"].values())
    assert {"SFU", "GRP", "SBD"} <= set(r["frames"]["state"])
    assert set(r["frames"]["substate"]) & {"SFD-U", "SFD-L"}
    assert len(r["torque_keys"]["L"]) == m["torque_keys"]["L"] < 0.9 * n
    assert m["torque_fit_error_nm"] <= 0.5 + 1e-9
    # the pace: catch to catch, against the band the continuous gait was measured to do
    grasp_s = [e["time_s"] for e in r["events"] if e["type"] == "grasp"]
    pace = m["pace"]
    assert pace["seconds_per_holder"] == pytest.approx([grasp_s[1] - grasp_s[0]])
    assert pace["mean_seconds_per_holder"] == pytest.approx(grasp_s[1] - grasp_s[0])
    assert pace["forward_speed_m_s"] > 0.0 and pace["asked_seconds_per_holder"] is None
    assert pace["band_seconds_per_holder"] == [0.60, 0.87]
    assert "mid-level traverse" in stdout
    bpy.ops.wm.open_mainfile(filepath=str(out), load_ui=False)
    rig = bpy.data.objects["Brachiator"]
    assert rig.brachiation.controller == "mid"
    assert len(mods.torque.torque_fcurve(rig, "R").keyframe_points) == m["torque_keys"]["R"]
    assert "GRP" in {mk.name for mk in bpy.context.scene.timeline_markers}


def test_cli_mid_low_with_a_refinement_file(mods, tmp_path, write_json, run_cli, error_line):
    spec = write_json("spec.json", _spec())
    refine = write_json("refine.json", {"edits": [
            {"hand": "L", "key": 2, "add_nm": 3.0}, {"hand": "R", "key": 3, "set_nm": 0.0}]})
    out, report = tmp_path / "ml.blend", tmp_path / "ml.json"
    rc, stdout, err = run_cli("bake", "--spec", spec, "--controller", "mid-low",
                              "--refine", refine, "--out", out, "--report", report)
    assert rc == 0, err
    r = json.loads(report.read_text())
    assert r["controller"] == "mid-low"
    edits = r["refine"]["edits"]
    assert [(e["hand"], e["key"]) for e in edits] == [("L", 2), ("R", 3)]
    assert edits[0]["after_nm"] == pytest.approx(edits[0]["before_nm"] + 3.0, abs=1e-4)
    assert edits[1]["after_nm"] == pytest.approx(0.0, abs=1e-6)
    assert r["torque_keys"]["L"][2][1] == pytest.approx(edits[0]["after_nm"], abs=1e-4)
    assert r["midlevel"]["holders_reached"] == [1, 2]
    assert r["frame_end"] == r["midlevel"]["frame_end"]
    assert r["ml_replay"]["max_palm_error_first_swing_m"] > 0.0

    # without edits the low-level replay follows the controller over the first swing
    report0 = tmp_path / "ml0.json"
    rc, stdout, err = run_cli("bake", "--spec", spec, "--controller", "mid-low",
                              "--out", tmp_path / "ml0.blend", "--report", report0)
    assert rc == 0, err
    r0 = json.loads(report0.read_text())
    assert r0["ml_replay"]["max_palm_error_first_swing_m"] < 0.01
    assert r0["refine"]["edits"] == [] and 1 in r0["summary"]["holders_reached"]
    # a bad key in the refinement file: one line naming the edit, nothing written
    bad = write_json("refine_bad.json", {"edits": [{"hand": "R", "key": 100000, "add_nm": 1.0}]})
    rc, _, err = run_cli("bake", "--spec", spec, "--controller", "mid-low",
                         "--refine", bad, "--out", tmp_path / "bad.blend", "--report", tmp_path / "bad.json")
    assert rc == 2 and "refine.edits[0].key: no key 100000" in error_line(err)
    assert not (tmp_path / "bad.blend").exists() and not (tmp_path / "bad.json").exists()
    bad = write_json("refine_bad2.json", {"edits": [{"hand": "L", "time_s": 0.3001, "add_nm": 1.0,
                                                        "set_nm": 2.0}]})
    rc, _, err = run_cli("bake", "--spec", spec, "--controller", "mid-low",
                         "--refine", bad, "--out", tmp_path / "bad.blend", "--report", tmp_path / "bad.json")
    assert rc == 2 and "exactly one of set_nm or add_nm" in error_line(err)
    rc, _, err = run_cli("bake", "--spec", spec, "--controller", "mid",
                         "--refine", refine, "--out", tmp_path / "bad.blend", "--report", tmp_path / "bad.json")
    assert rc == 2 and "only with --controller mid-low" in error_line(err)


@pytest.mark.parametrize("field, value, message", [
    ("trunk_kp_1_s2", -1.0, "spec.controller.trunk_kp_1_s2: trunk_kp_1_s2 must not be negative"),
    ("swing_budget", 2.5, "spec.controller.swing_budget: expected an integer"),
    ("hang_brake", 1, "spec.controller.hang_brake: expected true or false"),
    ("torque_tolerance_nm", 0.0, "spec.controller.torque_tolerance_nm: expected a positive number"),
    ("warp", 1.0, "spec.controller.warp: unknown field"),
    ("max_joint_speed_rad_s", 99.0, "exceeds the model's joint-speed limit"),
])
def test_spec_mid_fields_are_validated_by_name(mods, field, value, message):
    with pytest.raises(mods.spec.SpecError) as err:
        mods.spec.parse_spec(_spec(**{field: value}), None, mods.cli.controller_names())
    assert message in str(err.value)


def test_unreachable_holder_fails_cleanly(mods, tmp_path, write_json, run_cli, error_line):
    # in a spec: named by the spec check
    spec = _spec()
    spec["holders"] = [[0.0, 2.0], [0.9, 2.0], [2.4, 2.0]]
    rc, _, err = run_cli("bake", "--spec", write_json("far.json", spec),
                         "--out", tmp_path / "far.blend", "--report", tmp_path / "far_report.json")
    assert rc == 2 and "spec.holders[2]" in error_line(err) and "reach" in err
    # in a .blend (no spec check): the mid-level traverse reports it after grasping holder 1
    scene = bpy.context.scene
    scene.render.fps, scene.frame_start, scene.frame_end = FPS, 1, 1 + 10 * FPS
    for x, z in spec["holders"]:
        mods.holders.add_holder(scene, x, z, 0.02)
    rig = mods.rig.build_primate(scene, mods.physics.PrimateParams())
    rig.brachiation.start.theta_h_deg = START_THETA_H_DEG
    rig.brachiation.start.shoulder_R_deg = START_FREE_ARM_DEG
    rig.brachiation.controller = 'mid'
    blend = str(tmp_path / "far_scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    rc, _, err = run_cli("bake", blend, "--controller", "mid",
                         "--out", tmp_path / "out.blend", "--report", tmp_path / "out.json")
    line = error_line(err)
    assert rc == 2 and "holder 2 is unreachable" in line and "nothing was baked" in line
    assert not (tmp_path / "out.blend").exists() and not (tmp_path / "out.json").exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".out")]


def test_demo_spec_is_the_mid_level_traverse_of_six_holders(mods):
    with open(REPO_ROOT / "demo" / "demo_spec.json", encoding="utf-8") as handle:
        data = json.load(handle)
    spec = mods.spec.parse_spec(data, None, mods.cli.controller_names())
    assert spec.controller == "mid" and spec.holders.count == 6
    assert spec.start.theta_h_deg != 0.0  # starts swinging


def test_ml_resume_from_a_frame_keeps_the_start_and_follows_the_controller_on(mods, mid_scene):
    """Re-simulating from a frame (M-L on a whole row): bake mid, then bake low from a frame
    late in the swing on holder 1 (2 s before the controller grasps holder 2).  The keys and
    markers before that frame stay as the mid bake wrote them; from it on the open-loop replay
    follows the controller within 1 cm and grasps holder 2 when the controller did.  (From the
    start, the replay stays within 1 cm for about 4 s only: the second grasp is 4.4 s later.)"""
    scene, rig = mid_scene
    mid = mods.bake.simulate_and_bake(scene, rig, "mid")
    fs, fps = mid.problem.frame_start, mid.problem.fps
    grasps = [e for e in mid.trajectory.events if e.type == "grasp"]
    assert [e.holder for e in grasps][:2] == [1, 2]
    resume = int(fs + math.ceil((grasps[1].time_s - 2.0) * fps))
    assert resume > fs + grasps[0].time_s * fps  # on holder 1
    motion = [(fc.data_path, fc.array_index) for fc in mods.compat.fcurves_of(rig)
              if mods.bake.is_baked_channel(rig, fc.data_path, fc.array_index)]
    before = {}
    for path, index in motion:
        f, v = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, path, index))
        before[(path, index)] = (f[f < resume], v[f < resume])
    markers_before = sorted((m.name, m.frame) for m in scene.timeline_markers if m.frame < resume)
    ev = lambda: [(e.frame, e.kind, e.hand, e.holder) for e in rig.brachiation.results.events]
    events_before = [e for e in ev() if e[0] < resume]
    end = int(mid.summary["frame_end"])

    low = mods.bake.simulate_and_bake(scene, rig, "low", frame_end=end, resume_frame=resume)
    assert low.summary["resumed_from_frame"] == resume and low.frames[0] == resume
    for key, (f_old, v_old) in before.items():
        f, v = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, *key))
        np.testing.assert_array_equal(f[f < resume], f_old)
        np.testing.assert_array_equal(v[f < resume], v_old)
        if not key[0].startswith(("brachiation.out.d_gt", "brachiation.out.alpha")):
            assert f[-1] == end, key  # keyed on to the end (no D_gt, alpha at the last holder)
    assert sorted((m.name, m.frame) for m in scene.timeline_markers if m.frame < resume) == markers_before
    # the Results list keeps the events before the frame and adds the re-simulated ones
    assert [e for e in ev() if e[0] < resume] == events_before and len(ev()) > len(events_before)
    # the COM path covers the whole bake: the kept frames and the re-simulated ones
    path = rig.brachiation.com_path
    assert len(path.data.splines[0].points) == end - fs + 1
    # from the resume frame on: within 1 cm of the controller's palms for a whole swing
    g2 = next(e for e in low.trajectory.events if e.type == "grasp")
    assert g2.holder == 2 and abs(g2.time_s - grasps[1].time_s) < 0.1
    on = np.arange(resume, int(fs + math.floor(grasps[1].time_s * fps)) + 1)
    err = np.linalg.norm(_palm_paths(scene, rig, on) - mid.trajectory.palm_pos_m[on - fs], axis=2).max()
    print(f"\nresumed at frame {resume}: palms within {100 * err:.3f} cm of the mid-level run up to "
          f"its grasp of holder 2 at {grasps[1].time_s:.2f} s (resumed run: {g2.time_s:.2f} s)")
    assert err < 0.01
    # bad resumes name the problem
    with pytest.raises(mods.errors.BrachiationError, match="with the free and low (and handback )?controllers"):
        mods.bake.simulate_and_bake(scene, rig, "mid", resume_frame=resume)
    with pytest.raises(mods.errors.BrachiationError, match="must lie inside the frame range"):
        mods.bake.simulate_and_bake(scene, rig, "low", resume_frame=10 ** 6)


def test_resimulate_from_here_operator(mods, mid_scene):
    """The sidebar's *Re-simulate Curves from Here*: refused before a bake; after one, the low
    level from the current frame, one undo step, keys before the frame kept."""
    scene, rig = mid_scene
    bpy.context.view_layer.objects.active = rig
    op = bpy.ops.brachiation.resimulate_from_frame
    assert not op.poll()
    mid = mods.bake.simulate_and_bake(scene, rig, "mid")
    fc = mods.compat.find_fcurve(rig, "location", 0)
    f0, v0 = mods.fcurve_io.read_keys(fc)
    scene.frame_set(40)
    assert op() == {'FINISHED'}
    s = rig.brachiation.results
    assert s.has_results and s.controller == "low"
    f1, v1 = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    np.testing.assert_array_equal(v1[f1 < 40], v0[f0 < 40])
    assert f1[-1] == mods.problem.frame_range(scene, rig)[1]  # on to the end of the range
    assert f1[f1 >= 40].size and not np.array_equal(v1[f1 >= 40][-5:], v0[-5:])
    assert 'UNDO' in bpy.types.BRACHIATION_OT_resimulate_from_frame.bl_options
    assert mid.summary["frame_end"] < f1[-1]  # (mid stopped early: settle time at the last holder)
    # at the first frame it is a plain low-level bake from the start state
    scene.frame_set(scene.frame_start)
    assert op() == {'FINISHED'}
    plain = mods.bake.simulate(scene, rig, "low")[0]
    f2, v2 = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    np.testing.assert_allclose(v2, plain.qpos[:, 0], atol=1e-6)
    # what cannot be resumed is refused by name, and nothing is written
    g = next(e for e in plain.events if e.type == "grasp")
    frame = int(scene.frame_start + math.ceil(g.time_s * FPS)) + 5  # hanging from holder 1
    holder1 = mods.holders.find_holders(scene)[1]
    holder1.location.x += 0.2
    keys = mods.fcurve_io.keys_snapshot(mods.compat.find_fcurve(rig, "location", 0)).tobytes()
    with pytest.raises(mods.errors.BrachiationError, match=r"cannot resume from frame .* from holder 1.*"
                       r"were holders moved since the bake"):
        mods.bake.simulate_and_bake(scene, rig, "low", resume_frame=frame)
    assert mods.fcurve_io.keys_snapshot(mods.compat.find_fcurve(rig, "location", 0)).tobytes() == keys
    holder1.location.x -= 0.2
    mods.compat.assign_action(rig, None)  # no action: nothing baked to resume from
    with pytest.raises(mods.errors.BrachiationError, match="has no baked location"):
        mods.bake.simulate_and_bake(scene, rig, "low", resume_frame=frame)


def test_cli_mid_low_from_a_frame_reaches_the_second_holder(mods, tmp_path, write_json, run_cli):
    """``--controller mid-low --from-frame N``: the low-level re-simulation starts at frame N
    from the mid-level bake's state; REPORT.json's ml_replay compares from there."""
    spec = write_json("spec.json", _spec())
    rc, _, err = run_cli("bake", "--spec", spec, "--controller", "mid", "--out", tmp_path / "m.blend",
                         "--report", tmp_path / "m.json")
    assert rc == 0, err
    m = json.loads((tmp_path / "m.json").read_text())
    g = [e for e in m["events"] if e["type"] == "grasp"]
    assert [e["holder"] for e in g] == [1, 2]
    frame = int(math.ceil(g[1]["frame"] - 2.0 * m["fps"]))  # 2 s before the grasp of holder 2
    rc, _, err = run_cli("bake", "--spec", spec, "--controller", "mid-low", "--from-frame", frame,
                         "--out", tmp_path / "ml.blend", "--report", tmp_path / "ml.json")
    assert rc == 0, err
    r = json.loads((tmp_path / "ml.json").read_text())
    assert r["summary"]["resumed_from_frame"] == frame and r["frames"]["frame"][0] == frame
    rep = r["ml_replay"]
    assert rep["from_s"] == pytest.approx((frame - m["frame_start"]) / m["fps"], abs=0.002)
    assert rep["replay_grasps"] == [2] and rep["max_palm_error_first_swing_m"] < 0.01


def test_resimulate_from_the_first_edit(mods, mid_scene):
    """Edit a torque key in the second swing of a mid-level bake; Re-simulate from First Edit
    starts at the key before it: the motion up to there stays the controller's, key for key,
    the edit changes what follows.  As baked (or edited back): nothing to re-simulate."""
    scene, rig = mid_scene
    mid = mods.bake.simulate_and_bake(scene, rig, "mid")
    fs, fps = mid.problem.frame_start, mid.problem.fps
    assert mods.bake.first_edited_frame(scene, rig) is None
    grasps = [e.time_s for e in mid.trajectory.events if e.type == "grasp"]
    fc = mods.torque.torque_fcurve(rig, "L")
    frames, _ = mods.fcurve_io.read_keys(fc)
    k = int(np.searchsorted(frames, fs + (grasps[1] - 1.5) * fps))
    kp = fc.keyframe_points[k]
    for attr in ("co", "handle_left", "handle_right"):
        getattr(kp, attr)[1] += 2.0
    expect = int(math.floor(frames[k - 1]))
    assert mods.bake.first_edited_frame(scene, rig) == expect
    loc_before = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    bpy.context.view_layer.objects.active = rig
    # (the low level's re-simulation; the hand-back has tests of its own, test_refine_handback)
    assert bpy.ops.brachiation.resimulate_from_edit(hand_back=False) == {'FINISHED'}
    assert scene.frame_current == expect
    f, v = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    keep = loc_before[0] < expect
    np.testing.assert_array_equal(f[f < expect], loc_before[0][keep])
    np.testing.assert_array_equal(v[f < expect], loc_before[1][keep])
    after = (f > frames[k] + 12) & (f <= f[-1])
    n = min(after.sum(), (loc_before[0] > frames[k] + 12).sum())
    assert np.abs(v[after][:n] - loc_before[1][loc_before[0] > frames[k] + 12][:n]).max() > 1e-3
    # the edit is still there (against the controller's keys): the same frame again
    assert mods.bake.first_edited_frame(scene, rig) == expect
    for attr in ("co", "handle_left", "handle_right"):
        getattr(kp, attr)[1] -= 2.0
    assert mods.bake.first_edited_frame(scene, rig) is None
    assert bpy.ops.brachiation.resimulate_from_edit(hand_back=False) == {'CANCELLED'}
    # a key added before the first one counts from the clip's start; without a mid bake: an error
    fc.keyframe_points.insert(float(fs), 0.0)
    assert mods.bake.first_edited_frame(scene, rig) == fs
    mods.compat.action_of(rig).pop(mods.bake.MID_TORQUE_KEYS)
    with pytest.raises(mods.errors.BrachiationError, match="no mid- or high-level bake wrote"):
        mods.bake.first_edited_frame(scene, rig)
    assert not bpy.ops.brachiation.resimulate_from_edit.poll()  # (the button is greyed out)


def test_cli_mid_low_from_the_first_edit(mods, tmp_path, write_json, run_cli):
    """``--controller mid-low --refine R --from-frame auto`` re-simulates from the key before the
    first edit; the report says where."""
    spec = write_json("spec.json", _spec())
    refine = write_json("refine.json", {"edits": [{"hand": "R", "key": 9, "add_nm": 1.0},
                                                  {"hand": "L", "key": 7, "add_nm": -1.0}]})
    report = tmp_path / "ml.json"
    rc, stdout, err = run_cli("bake", "--spec", spec, "--controller", "mid-low", "--refine", refine,
                              "--from-frame", "auto", "--out", tmp_path / "ml.blend", "--report", report)
    assert rc == 0, err
    r = json.loads(report.read_text())
    keys = r["torque_keys"]
    fs = r["frame_start"]
    expect = math.floor(min(fs + keys["R"][8][0] * r["fps"], fs + keys["L"][6][0] * r["fps"]) + 1e-6)
    assert r["summary"]["resumed_from_frame"] == expect > fs
    assert r["frames"]["frame"][0] == expect
