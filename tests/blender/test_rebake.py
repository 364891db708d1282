"""A re-bake replaces only what the previous bake wrote; torque keys never change; a way back."""
import bpy
import pytest


def _snapshot_fcurves(mods, id_data):
    return {(fc.data_path, fc.array_index): mods.fcurve_io.keys_snapshot(fc).tobytes()
            for fc in mods.compat.fcurves_of(id_data)}


def test_rebake_changes_nothing_else(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    rig.brachiation.controller = 'low'
    torque_curves = mods.torque.add_default_torque_curve(rig, scene.frame_start, 24.0)
    # The animator's own work: a depth key and a scale key on the rig, keys on another object,
    # a marker of their own, one named like a bake marker but elsewhere, a holder moved by hand.
    rig.location.y = 0.3
    rig.keyframe_insert("location", index=1, frame=1)
    rig.location.y = -0.2
    rig.keyframe_insert("location", index=1, frame=30)
    rig.keyframe_insert("scale", index=0, frame=10)
    cam = bpy.data.objects.new("Watcher", None)
    scene.collection.objects.link(cam)
    cam.location = (1.0, -3.0, 0.5)
    cam.keyframe_insert("location", frame=1)
    cam.location.x = 2.0
    cam.keyframe_insert("location", frame=40)
    scene.timeline_markers.new("animator note", frame=7)
    scene.timeline_markers.new("grasp R->1", frame=44)
    torque_before = {fc.data_path: mods.fcurve_io.keys_snapshot(fc).tobytes() for fc in torque_curves}
    rig_before = _snapshot_fcurves(mods, rig)
    cam_before = _snapshot_fcurves(mods, cam)
    holders_before = [tuple(h.matrix_basis.col[3]) for h in hs]

    first = mods.bake.simulate_and_bake(scene, rig, controller="low")
    assert first.overwritten == []
    after_first = _snapshot_fcurves(mods, rig)
    markers_first = sorted((m.name, m.frame) for m in scene.timeline_markers)
    baked = set(mods.bake.baked_channels(rig))
    assert baked and not (baked & set(rig_before))  # the bake did not touch animator channels
    assert set(after_first) == set(rig_before) | baked

    # Change the start so that the second bake's values differ, then bake again.
    rig.brachiation.start.theta_h_deg = -35.0
    second = mods.bake.simulate_and_bake(scene, rig, controller="low")
    assert second.overwritten == []                         # its own keys, not the animator's
    after_second = _snapshot_fcurves(mods, rig)
    assert set(after_second) == set(after_first)           # same channels, none duplicated
    assert any(after_second[k] != after_first[k] for k in baked)  # ... with the new values
    loc_x = mods.compat.find_fcurve(rig, "location", 0)
    assert mods.fcurve_io.read_keys(loc_x)[1] == pytest.approx(second.trajectory.qpos[:, 0], abs=1e-5)

    for key, snap in rig_before.items():                   # animator + torque keys untouched
        assert after_second[key] == snap, key
    for fc in mods.torque.torque_fcurves(rig).values():
        assert mods.fcurve_io.keys_snapshot(fc).tobytes() == torque_before[fc.data_path]
    assert _snapshot_fcurves(mods, cam) == cam_before
    assert [tuple(h.matrix_basis.col[3]) for h in hs] == holders_before
    markers = sorted((m.name, m.frame) for m in scene.timeline_markers)
    assert ("animator note", 7) in markers and ("grasp R->1", 44) in markers
    expected = sorted([("animator note", 7), ("grasp R->1", 44)] + second.markers)
    assert markers == expected
    assert len(markers_first) == 2 + len(first.markers)

    # The way back: the action as it was before the second bake is stashed; restore swaps it in.
    stash = rig.brachiation.previous_action
    assert stash is not None and stash.use_fake_user and stash.name.endswith(".before_bake")
    assert [a.name for a in bpy.data.actions if "before_bake" in a.name] == [stash.name]
    current = rig.animation_data.action
    mods.bake.restore_previous_bake(rig)
    assert rig.animation_data.action == stash
    loc_x = mods.compat.find_fcurve(rig, "location", 0)
    assert mods.fcurve_io.read_keys(loc_x)[1] == pytest.approx(first.trajectory.qpos[:, 0], abs=1e-5)
    assert _snapshot_fcurves(mods, rig) == after_first
    assert rig.brachiation.previous_action == current      # and back again is possible
    assert len([a for a in bpy.data.actions if a.name.endswith(".before_bake")]) <= 2


def test_failed_bake_writes_nothing(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    before = _snapshot_fcurves(mods, rig)
    markers = sorted((m.name, m.frame) for m in scene.timeline_markers)
    rig.brachiation.primate.arm_length_m = 0.0
    with pytest.raises(mods.errors.BrachiationError, match="arm_length_m"):
        mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert _snapshot_fcurves(mods, rig) == before
    assert sorted((m.name, m.frame) for m in scene.timeline_markers) == markers


def test_baking_over_hand_keyed_motion_warns_and_stashes(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    rig.location.x = 0.7
    rig.keyframe_insert("location", index=0, frame=5)
    result = mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert result.overwritten == ["location[0]"]
    stash = rig.brachiation.previous_action
    old = [fc for fc in stash_fcurves(mods, rig, stash) if fc.data_path == "location"]
    assert len(old) == 1 and tuple(old[0].keyframe_points[0].co) == pytest.approx((5.0, 0.7))


def stash_fcurves(mods, rig, action):
    """F-curves of a stashed action (assign it to a scratch object to read it portably)."""
    scratch = bpy.data.objects.new("scratch", None)
    mods.compat.assign_action(scratch, action)
    return mods.compat.fcurves_of(scratch)


def test_bake_does_not_write_into_an_action_shared_with_another_rig(mods, grasp_scene):
    """A linked duplicate of the rig (or an NLA strip) shares its action: the bake writes into a
    copy for the baked rig and says so; the other user's keys stay as they were."""
    scene, rig, hs = grasp_scene
    mods.bake.simulate_and_bake(scene, rig, "free")
    shared = mods.compat.action_of(rig)
    twin = rig.copy()                      # Alt+D-like: the same action
    twin.name = "Twin"
    scene.collection.objects.link(twin)
    assert mods.compat.action_of(twin) == shared and shared.users >= 2
    before = {(fc.data_path, fc.array_index): mods.fcurve_io.keys_snapshot(fc).tobytes()
              for fc in mods.compat.fcurves_of(twin)}
    rig.brachiation.use_scene_range = False
    rig.brachiation.frame_start, rig.brachiation.frame_end = 1, 25
    result = mods.bake.simulate_and_bake(scene, rig, "free")
    own = mods.compat.action_of(rig)
    assert own != shared and own.name == f"{shared.name}.{rig.name}"
    assert result.notes and f"'{shared.name}' was shared" in result.notes[0]
    assert mods.compat.action_of(twin) == shared
    after = {(fc.data_path, fc.array_index): mods.fcurve_io.keys_snapshot(fc).tobytes()
             for fc in mods.compat.fcurves_of(twin)}
    assert after == before
    assert len(mods.compat.find_fcurve(rig, "location", 0).keyframe_points) == 25
    # the rig's own action now: the next bake writes into it, no note
    again = mods.bake.simulate_and_bake(scene, rig, "free")
    assert mods.compat.action_of(rig) == own and not again.notes
