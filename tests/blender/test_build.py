"""Building the rig and holders (issue 3, item 2)."""
import math

import bpy
import numpy as np
import pytest


def test_rig_bones_meshes_and_settings(mods, empty_scene):
    params = mods.physics.PrimateParams(trunk_length_m=0.5, arm_length_m=0.7, arm_mass_kg=0.9)
    rig = mods.rig.build_primate(empty_scene, params, location_m=(1.0, 2.0))
    assert rig.type == 'ARMATURE' and rig.brachiation.is_rig
    assert {b.name for b in rig.data.bones} == {"trunk", "arm.L", "arm.R"}
    assert rig.data.bones["trunk"].length == pytest.approx(0.5, abs=1e-6)
    assert rig.data.bones["arm.L"].length == pytest.approx(0.7, abs=1e-6)
    assert rig.data.bones["arm.R"].length == pytest.approx(0.7, abs=1e-6)
    assert tuple(rig.location) == pytest.approx((1.0, 0.0, 2.0))
    parts = {o["brachiation_part"]: o for o in empty_scene.objects if "brachiation_part" in o}
    assert set(parts) == {"trunk", "arm.L", "arm.R"}
    for bone, part in parts.items():
        assert part.parent == rig and part.parent_type == 'BONE' and part.parent_bone == bone
        assert part.type == 'MESH' and len(part.data.vertices) > 0
    p = rig.brachiation.primate
    assert p.trunk_length_m == pytest.approx(0.5) and p.arm_length_m == pytest.approx(0.7)
    assert p.arm_mass_kg == pytest.approx(0.9)
    read = mods.problem.read_params(rig).as_dict()
    for name, value in params.as_dict().items():  # Blender stores 32-bit floats
        assert read[name] == (None if value is None else pytest.approx(value, rel=1e-6)), name


def test_meshes_follow_the_bones(mods, empty_scene):
    """A mesh's far end sits at its bone's tail, in the rest pose and when the arm is posed."""
    rig = mods.rig.build_primate(empty_scene, mods.physics.PrimateParams())
    arm = next(o for o in empty_scene.objects if o.get("brachiation_part") == "arm.R")
    k, sign = mods.rig.hinge_axis(rig, "arm.R")
    rig.pose.bones["arm.R"].rotation_euler[k] = -sign * math.radians(90.0)  # q_R = 90 deg: forward
    bpy.context.view_layer.update()
    tail = rig.matrix_world @ rig.pose.bones["arm.R"].tail
    assert (tail.x, tail.z) == pytest.approx((0.6, 0.0), abs=1e-5)
    far_end = max((arm.matrix_world @ v.co for v in arm.data.vertices), key=lambda v: v.x)
    assert far_end.x == pytest.approx(0.6, abs=1e-5)


def test_holder_row(mods, empty_scene):
    hs = mods.holders.add_holder_row(empty_scene, 4, 0.8, 1.5, height_variation_m=0.1, seed=3)
    assert len(hs) == 4
    coll = bpy.data.collections["Brachiation Holders"]
    assert all(h.name in coll.objects for h in hs)
    xs = [h.location.x for h in hs]
    assert xs == pytest.approx([0.0, 0.8, 1.6, 2.4])
    assert hs[0].location.z == pytest.approx(1.5)
    assert all(abs(h.location.z - 1.5) <= 0.1 + 1e-9 for h in hs)
    assert len({round(h.location.z, 6) for h in hs}) > 1
    again = mods.holders.add_holder_row(bpy.data.scenes.new("other"), 4, 0.8, 1.5, 0.1, seed=3)
    assert [h.location.z for h in again] == pytest.approx([h.location.z for h in hs])


def test_holders_found_by_marker_not_name(mods, empty_scene):
    hs = mods.holders.add_holder_row(empty_scene, 3, 1.0, 0.0)
    hs[0].name = "Branch"                       # renamed: still a holder
    hs[2].location.x = -1.0                     # moved: the order follows +x
    impostor = bpy.data.objects.new("Holder.999", None)  # named like one: not a holder
    empty_scene.collection.objects.link(impostor)
    found = mods.holders.find_holders(empty_scene)
    assert found == [hs[2], hs[0], hs[1]]


def test_rig_gets_start_holder_and_is_found_by_marker(mods, empty_scene):
    hs = mods.holders.add_holder_row(empty_scene, 3, 1.0, 0.0)
    rig = mods.rig.build_primate(empty_scene, mods.physics.PrimateParams())
    assert rig.brachiation.start.holder == hs[0]
    rig.name = "Gibbon"
    assert mods.rig.find_rig(empty_scene) == rig


def test_add_operators(mods, empty_scene):
    assert bpy.ops.brachiation.add_holders(count=3, spacing_m=0.9) == {'FINISHED'}
    assert bpy.ops.brachiation.add_primate() == {'FINISHED'}
    rig = mods.rig.find_rig(empty_scene)
    assert len(mods.holders.find_holders(empty_scene)) == 3
    assert bpy.context.view_layer.objects.active == rig
    assert bpy.ops.brachiation.add_default_torque() == {'FINISHED'}
    for hand in "LR":
        fc = mods.torque.torque_fcurve(rig, hand)
        assert fc is not None and 2 <= len(fc.keyframe_points) <= 8
        assert all(kp.interpolation == 'BEZIER' for kp in fc.keyframe_points)


def test_default_scene_from_operators_grasps(mods, empty_scene):
    """Add Holders, Add Primate, Add Default Torque Curve, Simulate and Bake, all defaults."""
    empty_scene.frame_start, empty_scene.frame_end = 1, 49
    for op in (bpy.ops.brachiation.add_holders, bpy.ops.brachiation.add_primate,
               bpy.ops.brachiation.add_default_torque, bpy.ops.brachiation.simulate_bake):
        assert op() == {'FINISHED'}
    rig = mods.rig.find_rig(empty_scene)
    assert rig.brachiation.controller == 'low'
    r = rig.brachiation.results
    assert r.has_results and r.grasp_success and r.holders_reached >= 1, r.message
    assert any(m.name == "grasp R->1" for m in empty_scene.timeline_markers)


def test_turned_round_default_scene_from_operators_grasps_toward_minus_x(mods, empty_scene):
    """Add Primate, turn it round (180 deg about Z), Add Holders: the row runs along -X by
    default (the way the rig faces), the start holder is the one at the cursor, and the default
    scene grasps holder 1, as the +X one does."""
    empty_scene.frame_start, empty_scene.frame_end = 1, 49
    assert bpy.ops.brachiation.add_primate() == {'FINISHED'}
    rig = mods.rig.find_rig(empty_scene)
    rig.rotation_euler[2] = math.pi
    assert bpy.ops.brachiation.add_holders(count=3) == {'FINISHED'}
    hs = mods.holders.find_holders(empty_scene, -1.0)
    assert [round(h.location.x, 6) for h in hs] == [0.0, -0.9, -1.8]
    assert rig.brachiation.start.holder == hs[0]
    palm = rig.matrix_world @ rig.pose.bones["arm.L"].tail  # posed hanging from holder 0
    assert math.hypot(palm.x, palm.z) < 1e-4
    for op in (bpy.ops.brachiation.add_default_torque, bpy.ops.brachiation.simulate_bake):
        assert op() == {'FINISHED'}
    r = rig.brachiation.results
    assert r.grasp_success and r.holders_reached >= 1, r.message
    assert any(m.name == "grasp R->1" for m in empty_scene.timeline_markers)
    # asked for explicitly, the row runs along +X whatever the rig faces
    assert bpy.ops.brachiation.add_holders(count=2, direction='POS_X', spacing_m=0.5) == {'FINISHED'}
    assert sorted(round(h.location.x, 6) for h in mods.holders.find_holders(empty_scene)) == \
        [-1.8, -0.9, 0.0, 0.0, 0.5]


def test_switching_holding_hand_mirrors_start_pose(mods, empty_scene):
    rig = mods.rig.build_primate(empty_scene, mods.physics.PrimateParams())
    st = rig.brachiation.start
    assert (st.shoulder_L_deg, st.shoulder_R_deg) == (180.0, 0.0)
    st.holding_hand = 'L'                                        # the same hand: no change
    assert (st.shoulder_L_deg, st.shoulder_R_deg) == (180.0, 0.0)
    st.holding_hand = 'R'
    assert (st.shoulder_L_deg, st.shoulder_R_deg) == (0.0, 180.0)
    st.holding_hand = 'R'
    assert (st.shoulder_L_deg, st.shoulder_R_deg) == (0.0, 180.0)
    st.holding_hand = 'L'
    assert (st.shoulder_L_deg, st.shoulder_R_deg) == (180.0, 0.0)


def test_new_rig_hangs_from_its_start_holder(mods, empty_scene):
    bpy.ops.brachiation.add_holders(count=3, spacing_m=0.9, height_m=2.0)
    bpy.ops.brachiation.add_primate()
    rig = mods.rig.find_rig(empty_scene)
    bpy.context.view_layer.update()
    palm = rig.matrix_world @ rig.pose.bones["arm.L"].tail
    assert (palm.x, palm.z) == pytest.approx((0.0, 2.0), abs=1e-5)
    shoulder = rig.matrix_world.translation
    theta = math.degrees(math.atan2(shoulder.x - palm.x, palm.z - shoulder.z))
    assert theta == pytest.approx(rig.brachiation.start.theta_h_deg, abs=1e-3)


def test_custom_centre_of_mass_and_inertia(mods, empty_scene):
    rig = mods.rig.build_primate(empty_scene, mods.physics.PrimateParams())
    p = rig.brachiation.primate
    p.derive_com_inertia = False
    p.arm_com_m, p.arm_inertia_kgm2 = 0.25, 0.03
    params = mods.problem.read_params(rig)
    assert params.arm.com_m == pytest.approx(0.25) and params.arm.inertia_kgm2 == pytest.approx(0.03)
    assert params.trunk.com_m == pytest.approx(0.225)


def test_editing_the_start_reposes_an_unbaked_rig(mods, empty_scene):
    mods.holders.add_holder_row(empty_scene, 3, 0.9, 1.0)
    rig = mods.rig.build_primate(empty_scene, mods.physics.PrimateParams())
    rig.brachiation.start.theta_h_deg = 25.0
    bpy.context.view_layer.update()
    palm = rig.matrix_world @ rig.pose.bones["arm.L"].tail
    shoulder = rig.matrix_world.translation
    assert (palm.x, palm.z) == pytest.approx((0.0, 1.0), abs=1e-5)
    assert math.degrees(math.atan2(shoulder.x - palm.x, palm.z - shoulder.z)) == pytest.approx(25.0, abs=1e-3)


def test_build_and_bake_in_a_scene_that_is_not_the_context_scene(mods, empty_scene):
    other = bpy.data.scenes.new("Elsewhere")
    other.frame_start, other.frame_end = 1, 25
    mods.holders.add_holder_row(other, 3, 0.9, 0.0)
    rig = mods.rig.build_primate(other, mods.physics.PrimateParams())
    assert {b.name for b in rig.data.bones} == {"trunk", "arm.L", "arm.R"}
    assert bpy.context.scene == empty_scene and not empty_scene.objects
    mods.torque.add_default_torque_curve(rig, 1, 24.0)
    result = mods.bake.simulate_and_bake(other, rig, "low")
    assert len(result.frames) == 25 and not empty_scene.timeline_markers


def test_add_default_torque_keeps_or_replaces(mods, empty_scene):
    rig = mods.rig.build_primate(empty_scene, mods.physics.PrimateParams())
    bpy.context.view_layer.objects.active = rig
    fc = mods.torque.write_torque_keys(rig, "L", [1, 10], [3.0, 4.0])
    assert bpy.ops.brachiation.add_default_torque() == {'FINISHED'}
    assert len(fc.keyframe_points) == 2                          # the animator's curve is kept
    assert len(mods.torque.torque_fcurve(rig, "R").keyframe_points) == 5
    assert bpy.ops.brachiation.add_default_torque(replace=True) == {'FINISHED'}
    assert len(mods.torque.torque_fcurve(rig, "L").keyframe_points) == 5


def test_scale_primate_scales_body_and_course_and_the_bigger_body_crosses(mods, empty_scene):
    """Scale Primate x1.4: a 16.5 kg body with 0.84 m arms (bones and meshes follow), the holders
    spaced x1.4 about the start holder; the mid-level bake crosses the scaled row."""
    empty_scene.render.fps = 24
    empty_scene.frame_start, empty_scene.frame_end = 1, 24 * 40
    assert bpy.ops.brachiation.add_holders(count=4) == {'FINISHED'}
    assert bpy.ops.brachiation.add_primate() == {'FINISHED'}
    rig = mods.rig.find_rig(empty_scene)
    assert bpy.ops.brachiation.scale_primate(factor=1.4) == {'FINISHED'}
    params = mods.problem.read_params(rig)
    assert params.total_mass_kg == pytest.approx(6.0 * 1.4 ** 3)
    assert params.arm_length_m == pytest.approx(0.84) and params.torque_limit_nm == pytest.approx(40 * 1.4 ** 3)
    assert rig.data.bones["arm.L"].length == pytest.approx(0.84, abs=1e-5)
    xs = [h.location.x for h in mods.holders.find_holders(empty_scene)]
    assert xs == pytest.approx([0.0, 1.26, 2.52, 3.78], abs=1e-6)
    rig.brachiation.controller = 'mid'
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    r = rig.brachiation.results
    assert r.holders_reached == 3 and r.grasp_success, r.message
    with pytest.raises(mods.errors.BrachiationError, match="scale: factor must be a positive"):
        mods.rig.scale_primate(empty_scene, rig, 0.0)


def test_canopy_preset_adds_seeded_random_gaps_and_steps(mods, empty_scene):
    """*Add Holders* > Canopy: gaps uniform in Spacing..Spacing Max, steps within +-Max Step
    Angle, the same row for the same seed (physics/canopy.py's), a bad range refused by name."""
    kw = dict(preset='CANOPY', count=12, spacing_m=1.2, spacing_max_m=2.0, max_step_deg=15.0,
              height_m=2.0, seed=3)
    assert bpy.ops.brachiation.add_holders(**kw) == {'FINISHED'}
    hs = mods.holders.find_holders(empty_scene)
    pts = [mods.holders.holder_position_m(h) for h in hs]
    assert len(pts) == 12 and pts[0] == pytest.approx((0.0, 2.0))
    gaps = [math.dist(a, b) for a, b in zip(pts, pts[1:])]
    steps = [math.degrees(math.atan2(b[1] - a[1], b[0] - a[0])) for a, b in zip(pts, pts[1:])]
    assert all(1.2 - 1e-6 <= g <= 2.0 + 1e-6 for g in gaps) and max(gaps) - min(gaps) > 0.2
    assert all(abs(s) <= 15.0 + 1e-4 for s in steps) and max(map(abs, steps)) > 3.0
    want, _, _ = mods.physics.canopy.canopy_points(np.random.default_rng(3), 12, (1.2, 2.0), 15.0)
    assert np.allclose(pts, [(x, 2.0 + z) for x, z in want], atol=1e-6)
    with pytest.raises(RuntimeError, match="spacing min <= max"):
        bpy.ops.brachiation.add_holders(**dict(kw, spacing_m=2.5))
