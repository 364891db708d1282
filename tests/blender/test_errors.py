"""Clear errors for bad input: no rig, a deleted holder, a NaN torque key, bad sizes."""
import bpy
import pytest


def test_no_rig(mods, empty_scene):
    mods.holders.add_holder_row(empty_scene, 3, 0.9, 0.0)
    with pytest.raises(mods.errors.BrachiationError, match="no brachiation rig"):
        mods.rig.find_rig(empty_scene)
    with pytest.raises(mods.errors.BrachiationError, match="no brachiation rig"):
        mods.problem.read_problem(empty_scene, None)
    assert not bpy.ops.brachiation.simulate_bake.poll()
    assert not bpy.ops.brachiation.add_default_torque.poll()


def test_deleted_start_holder(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    bpy.data.objects.remove(hs[0])
    with pytest.raises(mods.errors.BrachiationError, match="no start holder.*deleted"):
        mods.bake.simulate_and_bake(scene, rig, "free")


def test_unlinked_start_holder(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    for coll in hs[0].users_collection:
        coll.objects.unlink(hs[0])
    with pytest.raises(mods.errors.BrachiationError, match=f"start holder '{hs[0].name}'.*not a holder"):
        mods.bake.simulate_and_bake(scene, rig, "free")


def test_deleted_target_leaves_one_holder(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    bpy.data.objects.remove(hs[2])
    bpy.data.objects.remove(hs[1])
    with pytest.raises(mods.errors.BrachiationError, match="1 holder.*at least two"):
        mods.bake.simulate_and_bake(scene, rig, "free")


def test_nan_torque_key_names_channel_and_frame(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    rig.brachiation.controller = 'low'
    fc = mods.torque.write_torque_keys(rig, "R", [1, 13, 25], [0.0, 5.0, 0.0])
    fc.keyframe_points[1].co = (13.0, float("nan"))
    with pytest.raises(mods.errors.BrachiationError,
                       match=r'pose\.bones\["arm\.R"\]\.brachiation\.torque_nm.*frame 13'):
        mods.bake.simulate_and_bake(scene, rig, "low")
    assert not mods.bake.baked_channels(rig)
    assert not rig.brachiation.results.has_results
    # The operator reports the same reason and cancels.
    bpy.context.view_layer.objects.active = rig
    with pytest.raises(RuntimeError, match="torque_nm.*frame 13"):
        bpy.ops.brachiation.simulate_bake()
    # The free swing ignores torque curves, so it still bakes.
    assert mods.bake.simulate_and_bake(scene, rig, "free").summary is not None


def test_bad_sizes_and_ranges(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    err = mods.errors.BrachiationError
    s = rig.brachiation
    s.primate.trunk_mass_kg = 0.0
    with pytest.raises(err, match="trunk_mass_kg"):
        mods.problem.read_problem(scene, rig)
    s.primate.trunk_mass_kg = 4.4
    hs[1].brachiation_holder.radius_m = 0.0
    with pytest.raises(err, match=f"holder '{hs[1].name}' has radius"):
        mods.problem.read_problem(scene, rig)
    hs[1].brachiation_holder.radius_m = 0.02
    scene.frame_end = scene.frame_start
    with pytest.raises(err, match="frame range"):
        mods.problem.read_problem(scene, rig)
    scene.frame_end = 49
    s.sim.timestep_s = 0.0
    with pytest.raises(err, match="timestep_s"):
        mods.problem.read_problem(scene, rig)
    s.sim.timestep_s = 0.002
    scene.render.fps = 1000
    with pytest.raises(err, match="longer than one frame"):
        mods.problem.read_problem(scene, rig)
    scene.render.fps = 24
    with pytest.raises(err, match="unknown controller 'warp'"):
        mods.bake.simulate_and_bake(scene, rig, "warp")
    with pytest.raises(err, match="spacing_m"):
        mods.holders.add_holder_row(scene, 3, 0.0, 0.0)
    assert mods.problem.read_problem(scene, rig).frame_end == 49


def test_start_holder_deleted_with_the_delete_operator(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    with bpy.context.temp_override(selected_objects=[hs[0]], active_object=hs[0], object=hs[0]):
        assert bpy.ops.object.delete() == {'FINISHED'}
    with pytest.raises(mods.errors.BrachiationError, match="start holder"):
        mods.bake.simulate_and_bake(scene, rig, "free")


def test_other_holders_may_be_deleted(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    bpy.data.objects.remove(hs[2])
    result = mods.bake.simulate_and_bake(scene, rig, "free")
    assert result.problem.holders.count == 2


def test_two_rigs_need_a_choice(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    other = mods.rig.build_primate(scene, mods.physics.PrimateParams(), name="Second")
    with pytest.raises(mods.errors.BrachiationError, match="2 brachiation rigs.*Brachiator.*Second"):
        mods.rig.find_rig(scene)
    assert mods.rig.find_rig(scene, prefer=other) == other
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.brachiation.simulate_bake.poll()


def test_renamed_bone_is_named(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    rig.data.bones["arm.R"].name = "hand.R"
    with pytest.raises(mods.errors.BrachiationError, match="missing bone.*arm.R"):
        mods.bake.simulate_and_bake(scene, rig, "free")


def test_rig_transform_outside_the_physics_is_named(mods, grasp_scene):
    """The bake keys the rig's world X/Z location and Y rotation: a scaled, parented or tilted
    rig would not show the simulated motion, so the bake refuses it by name and writes nothing;
    a Y rotation (the swing) and a Y offset (depth) are fine."""
    scene, rig, hs = grasp_scene
    err = mods.errors.BrachiationError
    rig.scale = (2.0, 2.0, 2.0)
    with pytest.raises(err, match=r"rig 'Brachiator' is scaled \(2, 2, 2\).*lengths under"):
        mods.bake.simulate_and_bake(scene, rig, "free")
    rig.scale = (1.0, 1.0, 1.0)
    rig.rotation_euler = (0.0, 0.0, 1.5707963)
    with pytest.raises(err, match="rotated out of the swing plane"):
        mods.bake.simulate_and_bake(scene, rig, "free")
    rig.rotation_mode = 'QUATERNION'
    rig.rotation_quaternion = (0.92388, 0.38268, 0.0, 0.0)  # 45 deg about X
    with pytest.raises(err, match="rotated out of the swing plane"):
        mods.bake.simulate_and_bake(scene, rig, "free")
    rig.rotation_mode = 'XYZ'
    rig.rotation_euler = (0.0, 0.0, 0.0)
    holder_empty = bpy.data.objects.new("Mount", None)
    scene.collection.objects.link(holder_empty)
    rig.parent = holder_empty
    with pytest.raises(err, match="parented to 'Mount'.*clear the parent"):
        mods.bake.simulate_and_bake(scene, rig, "free")
    assert not mods.bake.baked_channels(rig) and not rig.brachiation.results.has_results
    rig.parent = None
    rig.location.y = 0.4
    rig.rotation_euler = (0.0, 0.3, 0.0)
    result = mods.bake.simulate_and_bake(scene, rig, "free")
    assert result.summary["holders_reached"] == [1]
