"""Simulate and Bake: keyed values against the Trajectory, grip transfer, outputs, markers."""
import math

import bpy
import numpy as np
import pytest


def _eval(rig, mods, path, index, frames):
    fc = mods.compat.find_fcurve(rig, path, index)
    assert fc is not None, f"{path}[{index}] not keyed"
    return mods.fcurve_io.sample_fcurve(fc, frames)


def test_bake_keys_match_trajectory_through_a_grasp(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    result = mods.bake.simulate_and_bake(scene, rig, controller="free")
    traj = result.trajectory
    frames = result.frames
    assert len(frames) == 49 and frames[0] == 1 and frames[-1] == 49

    # The right hand grasped holder 1, the left released holder 0 (grip passes holder to holder).
    grasps = [e for e in traj.events if e.type == "grasp"]
    assert grasps and grasps[0].hand == "R" and grasps[0].holder == 1
    assert result.summary["grasp_success"] is True and result.summary["holders_reached"][0] == 1
    assert result.problem.holders.target_holder == 1
    assert "R" in traj.holding_hand and "L" in traj.holding_hand

    # Keys: one per frame, exactly the trajectory's values.
    q = traj.qpos
    assert _eval(rig, mods, "location", 0, frames) == pytest.approx(q[:, 0], abs=1e-5)
    assert _eval(rig, mods, "location", 2, frames) == pytest.approx(q[:, 1], abs=1e-5)
    assert _eval(rig, mods, "rotation_euler", 1, frames) == pytest.approx(-q[:, 2], abs=1e-5)
    fc = mods.compat.find_fcurve(rig, "location", 0)
    assert len(fc.keyframe_points) == len(frames)

    # The evaluated pose puts both palms where the physics had them, before and after the grasp,
    # and the holding palm stays on its holder.
    palms = traj.palm_pos_m
    for i in range(0, len(frames), 4):
        scene.frame_set(int(frames[i]))
        for h, bone in enumerate(("arm.L", "arm.R")):
            tail = rig.matrix_world @ rig.pose.bones[bone].tail
            assert (tail.x, tail.z) == pytest.approx(tuple(palms[i, h]), abs=2e-4), (frames[i], bone)
        holder = traj.holding_holder[i]
        if holder >= 0:
            hand = traj.holding_hand[i]
            tail = rig.matrix_world @ rig.pose.bones[f"arm.{hand}"].tail
            hx, hz = hs[holder].location.x, hs[holder].location.z
            assert math.hypot(tail.x - hx, tail.z - hz) < 0.031, (frames[i], hand, holder)


def test_bake_outputs_and_markers(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    result = mods.bake.simulate_and_bake(scene, rig, controller="free")
    traj, frames = result.trajectory, result.frames
    out = "brachiation.out."
    expect = {
        "kinetic_energy_j": traj.kinetic_energy_j,
        "potential_energy_j": traj.potential_energy_j,
        "theta_h_deg": np.degrees(traj.theta_h_rad),
        "gamma_deg": np.degrees(traj.gamma_rad),
        "shoulder_R_deg": np.degrees(traj.qpos[:, 4]),
        "shoulder_L_rate_deg_s": np.degrees(traj.qvel[:, 3]),
        "shoulder_R_acc_deg_s2": np.degrees(traj.qacc[:, 4]),
    }
    for name, values in expect.items():
        got = _eval(rig, mods, out + name, 0, frames)
        assert got == pytest.approx(values, rel=1e-5, abs=1e-3), name
    d_gt = traj.d_gt_m
    ok = np.isfinite(d_gt)
    assert _eval(rig, mods, out + "d_gt_m", 0, frames[ok]) == pytest.approx(d_gt[ok], abs=1e-5)
    alpha = np.degrees(traj.alpha_rad)
    ok = np.isfinite(alpha)
    assert _eval(rig, mods, out + "alpha_deg", 0, frames[ok]) == pytest.approx(alpha[ok], abs=1e-3)
    # The Graph Editor shows them as F-curves in one group on the rig.
    fc = mods.compat.find_fcurve(rig, out + "kinetic_energy_j", 0)
    assert fc.group is not None and fc.group.name == "Brachiation Outputs"
    # Evaluating a frame drives the output properties (panel "at the current frame").
    scene.frame_set(int(frames[10]))
    assert rig.brachiation.out.kinetic_energy_j == pytest.approx(traj.kinetic_energy_j[10], rel=1e-5)

    names = {(m.name, m.frame) for m in scene.timeline_markers}
    for e in traj.events:
        assert (f"{e.type} {e.hand}->{e.holder}", 1 + round(e.time_s * 24)) in names
    assert any(n.startswith("grasp R->1") for n, _ in names)
    assert any(n.startswith("release L->0") for n, _ in names)

    r = rig.brachiation.results
    assert r.has_results and r.grasp_success == result.summary["grasp_success"]
    assert r.max_kinetic_energy_j == pytest.approx(traj.kinetic_energy_j.max(), rel=1e-5)
    assert r.min_d_gt_m == pytest.approx(result.summary["min_d_gt_m"], rel=1e-5)
    for key in ("grasp_success", "holders_reached", "min_d_gt_m", "max_kinetic_energy_j",
                "max_potential_energy_j"):
        assert key in result.summary


def test_low_level_bake_evaluates_torque_curves_at_substeps(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    rig.brachiation.controller = 'low'
    mods.torque.write_torque_keys(rig, "R", [1, 13, 25], [0.0, 8.0, 0.0], 'BEZIER')
    mods.torque.write_torque_keys(rig, "L", [1, 25], [-2.0, 3.0], 'LINEAR')
    result = mods.bake.simulate_and_bake(scene, rig, controller="low")
    traj = result.trajectory
    # Applied torque at each sample equals the F-curve at that (sub-)frame time.
    fc_r = mods.torque.torque_fcurve(rig, "R")
    fc_l = mods.torque.torque_fcurve(rig, "L")
    sub = 1 + traj.time_s * 24.0
    assert traj.torque_nm[:, 1] == pytest.approx([fc_r.evaluate(f) for f in sub], abs=1e-4)
    assert traj.torque_nm[:, 0] == pytest.approx([fc_l.evaluate(f) for f in sub], abs=1e-4)
    # A non-integer-frame physics step sees the Bezier in between keys, not a per-frame hold.
    src = mods.torque.sample_torque(rig, np.array([0.1234]), 1, 24.0)
    assert src.torques_nm[0, 1] == pytest.approx(fc_r.evaluate(1 + 0.1234 * 24), abs=1e-6)
    free = mods.bake.simulate(scene, rig, "free")[0]
    assert not np.allclose(free.qpos, traj.qpos)


def test_operator_bakes_and_reports(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    assert rig.brachiation.results.has_results
    assert rig.brachiation.results.controller == "free"
    assert 'UNDO' in bpy.types.BRACHIATION_OT_simulate_bake.bl_options


def test_bake_follows_edited_proportions_and_own_frame_range(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    s = rig.brachiation
    s.primate.arm_length_m = 0.55
    s.use_scene_range = False
    s.frame_start, s.frame_end = 11, 30
    result = mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert result.frames[0] == 11 and result.frames[-1] == 30 and len(result.frames) == 20
    assert rig.data.bones["arm.L"].length == pytest.approx(0.55, abs=1e-6)
    arm = next(o for o in scene.objects if o.get("brachiation_part") == "arm.L")
    ys = [v.co.y for v in arm.data.vertices]
    assert max(ys) - min(ys) == pytest.approx(0.55, abs=1e-6)
    scene.frame_set(20)
    tail = rig.matrix_world @ rig.pose.bones["arm.R"].tail
    i = 20 - 11
    assert (tail.x, tail.z) == pytest.approx(tuple(result.trajectory.palm_pos_m[i, 1]), abs=2e-4)


def test_low_without_curves_uses_the_torque_property(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    free = mods.bake.simulate(scene, rig, "free")[0]
    low = mods.bake.simulate(scene, rig, "low")[0]               # no curves, torque_nm = 0
    assert np.allclose(free.qpos, low.qpos)
    rig.pose.bones["arm.R"].brachiation.torque_nm = 2.5
    low = mods.bake.simulate(scene, rig, "low")[0]
    assert np.allclose(low.torque_nm[:, 1], 2.5) and np.allclose(low.torque_nm[:, 0], 0.0)


def test_bake_from_pose_mode_with_edited_lengths(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    bpy.context.view_layer.objects.active = rig
    with bpy.context.temp_override(active_object=rig, object=rig, selected_objects=[rig]):
        bpy.ops.object.mode_set(mode='POSE')
    assert bpy.context.mode == 'POSE'
    rig.brachiation.primate.trunk_length_m = 0.5
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    assert rig.mode == 'POSE' and rig.data.bones["trunk"].length == pytest.approx(0.5, abs=1e-6)


def test_turned_round_rig_swings_toward_minus_x(mods, grasp_scene, tmp_path):
    """Turned round (180 deg about Z) the rig swings toward -X: the same physics in the rig's own
    frame (mirrored holders give the identical trajectory), keyed and drawn mirrored in the
    scene (world x = -physics x), the holders taken in the order the rig faces."""
    scene, rig, hs = grasp_scene
    ref = mods.bake.simulate_and_bake(scene, rig, "free")
    q_ref = ref.trajectory.qpos.copy()
    for h in hs:
        h.location.x = -h.location.x
    rig.rotation_euler[2] = math.pi
    assert mods.rig.facing(rig) == -1.0
    result = mods.bake.simulate_and_bake(scene, rig, "free")
    traj, frames = result.trajectory, result.frames
    np.testing.assert_allclose(traj.qpos, q_ref, atol=1e-9)
    assert [(e.type, e.hand, e.holder) for e in traj.events] == \
        [(e.type, e.hand, e.holder) for e in ref.trajectory.events]
    assert result.summary["holders_reached"] == [1]
    assert _eval(rig, mods, "location", 0, frames) == pytest.approx(-traj.qpos[:, 0], abs=1e-5)
    assert rig.rotation_euler[2] == pytest.approx(math.pi) and rig.rotation_euler[0] == 0.0
    palms = traj.palm_pos_m
    for i in range(0, len(frames), 4):
        scene.frame_set(int(frames[i]))
        for h, bone in enumerate(("arm.L", "arm.R")):
            tail = rig.matrix_world @ rig.pose.bones[bone].tail
            assert (tail.x, tail.z) == pytest.approx((-palms[i, h, 0], palms[i, h, 1]), abs=2e-4), (frames[i], bone)
        holder = traj.holding_holder[i]
        if holder >= 0:
            tail = rig.matrix_world @ rig.pose.bones[f"arm.{traj.holding_hand[i]}"].tail
            assert math.hypot(tail.x - hs[holder].location.x, tail.z - hs[holder].location.z) < 0.031
    # the COM path is mirrored too; the preview renders
    co = np.empty(4 * len(frames), dtype=np.float32)
    rig.brachiation.com_path.data.splines[0].points.foreach_get("co", co)
    com = mods.physics.kinematics.com_pos(traj.qpos, traj.params)
    assert co[0::4] == pytest.approx(-com[:, 0], abs=2e-5)
    png = tmp_path / "turned.png"  # (looked at by hand: the swing toward -X, holders 0..2 right to left)
    mods.preview.render_preview(scene, rig, traj, str(png), frame_start=1, fps=24.0)
    assert png.stat().st_size > 10_000
    # a turned-round rig whose start holder is the last one along -x has nothing to grasp
    rig.brachiation.start.holder = hs[2]
    with pytest.raises(mods.errors.BrachiationError, match="last one along -x.*turn the rig round"):
        mods.problem.read_problem(scene, rig)


def test_bake_warns_when_a_shoulder_stop_takes_energy(mods, grasp_scene, capfd, draw_panel):
    """A free arm driven into the end of its range loses energy in the soft joint limit; the
    bake says how much (summary energy_unaccounted_j, and a warning from the operator)."""
    scene, rig, hs = grasp_scene
    st = rig.brachiation.start
    st.theta_h_deg, st.shoulder_R_deg, st.shoulder_R_rate_deg_s = -10.0, -50.0, -400.0
    bpy.context.view_layer.objects.active = rig
    capfd.readouterr()
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    out = capfd.readouterr()
    text = out.out + out.err
    assert "The shoulder stops took" in text and "ease its torque there" in text, text
    s = mods.bake.simulate_and_bake(scene, rig, "free").summary
    assert s["energy_unaccounted_j"] < -0.1
    assert rig.brachiation.results.stop_loss_j == pytest.approx(-s["energy_unaccounted_j"])
    assert any(str(t).startswith("Lost at shoulder stops:") for t in draw_panel("BRACHIATION_PT_results"))
    # the default start's swing up to the grasp stays off the stops: no warning (after the
    # grasp, with zero torque, the released arm flails into both stops: 35 J, warned)
    st.theta_h_deg, st.shoulder_R_deg, st.shoulder_R_rate_deg_s = -40.0, 0.0, 0.0
    rig.brachiation.use_scene_range = False
    rig.brachiation.frame_start, rig.brachiation.frame_end = 1, 20
    capfd.readouterr()
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    assert "shoulder stops" not in "".join(capfd.readouterr())
    assert not any(str(t).startswith("Lost at") for t in draw_panel("BRACHIATION_PT_results"))
