"""Bind Character / Bake to Character on Blender's human meta-rig (the Rigify add-on's, generated
in the test), export through glTF and FBX, and the errors that name the problem."""
import importlib
import json
import os
import math
import pathlib

import addon_utils
import bpy
import numpy as np
import pytest

#: Measured through Blender's evaluation of the baked keys on bpy 5.0.1: the palm within
#: 3.3e-7 m of the holder's axis at every held frame (the sim rig's palm was up to 2.9 cm off:
#: the grip anchors where the palm was at the grasp), within 5.9e-7 m of the sim palm elsewhere
#: (float32 keys).  The tolerances leave room for that rounding; issue 13 asks 1 cm.
PALM_HOLDER_TOL_M = 1e-5
PALM_SIM_TOL_M = 1e-5


#: bpy 4.2.23 crashes at interpreter exit (SIGSEGV) once the Rigify add-on was imported, even
#: disabled again, which fails the whole run; there the tests build these bones of Rigify's human
#: meta-rig themselves (head, tail, roll, parent, connected: recorded from
#: ``armature_human_metarig_add`` on bpy 5.0.1; the fingers hang from the hand, not the palm bones).
METARIG_BONES = [
    ('spine', (0.0, 0.0552, 1.0099), (0.0, 0.0172, 1.1573), 0.0, '', False),
    ('spine.001', (0.0, 0.0172, 1.1573), (0.0, 0.0004, 1.2929), 0.0, 'spine', True),
    ('spine.002', (0.0, 0.0004, 1.2929), (0.0, 0.0059, 1.4657), 0.0, 'spine.001', True),
    ('spine.003', (0.0, 0.0059, 1.4657), (0.0, 0.0114, 1.6582), 0.0, 'spine.002', True),
    ('spine.004', (0.0, 0.0114, 1.6582), (0.0, -0.013, 1.7197), 0.0, 'spine.003', False),
    ('spine.005', (0.0, -0.013, 1.7197), (0.0, -0.0247, 1.7813), 0.0, 'spine.004', True),
    ('spine.006', (0.0, -0.0247, 1.7813), (0.0, -0.0247, 1.9796), 0.0, 'spine.005', True),
    ('shoulder.L', (0.0183, -0.0684, 1.6051), (0.1694, 0.0205, 1.605), 0.0004, 'spine.003', False),
    ('upper_arm.L', (0.1953, 0.0267, 1.5846), (0.4424, 0.0885, 1.4491), 2.0724, 'shoulder.L', False),
    ('forearm.L', (0.4424, 0.0885, 1.4491), (0.6594, 0.0492, 1.3061), 2.1535, 'upper_arm.L', True),
    ('hand.L', (0.6594, 0.0492, 1.3061), (0.7234, 0.0412, 1.2585), 2.2103, 'forearm.L', True),
    ('f_index.01.L', (0.7464, 0.0051, 1.2482), (0.7718, 0.0013, 1.2112), -2.0315, 'hand.L', False),
    ('thumb.01.L', (0.6705, 0.0214, 1.2738), (0.6857, 0.0015, 1.2404), -0.1587, 'hand.L', False),
    ('thigh.L', (0.098, 0.0124, 1.072), (0.098, -0.0286, 0.5372), 0.0, 'spine', False),
    ('shin.L', (0.098, -0.0286, 0.5372), (0.098, 0.0162, 0.0852), 0.0, 'thigh.L', True),
    ('shoulder.R', (-0.0183, -0.0684, 1.6051), (-0.1694, 0.0205, 1.605), -0.0004, 'spine.003', False),
    ('upper_arm.R', (-0.1953, 0.0267, 1.5846), (-0.4424, 0.0885, 1.4491), -2.0724, 'shoulder.R', False),
    ('forearm.R', (-0.4424, 0.0885, 1.4491), (-0.6594, 0.0492, 1.3061), -2.1535, 'upper_arm.R', True),
    ('hand.R', (-0.6594, 0.0492, 1.3061), (-0.7234, 0.0412, 1.2585), -2.2103, 'forearm.R', True),
    ('f_index.01.R', (-0.7464, 0.0051, 1.2482), (-0.7718, 0.0012, 1.2112), 2.0315, 'hand.R', False),
    ('thumb.01.R', (-0.6705, 0.0214, 1.2738), (-0.6857, 0.0015, 1.2404), 0.1587, 'hand.R', False),
    ('thigh.R', (-0.098, 0.0124, 1.072), (-0.098, -0.0286, 0.5372), 0.0, 'spine', False),
    ('shin.R', (-0.098, -0.0286, 0.5372), (-0.098, 0.0162, 0.0852), 0.0, 'thigh.R', True),
]

def _metarig(scene):
    if not addon_utils.check("rigify")[1]:
        addon_utils.enable("rigify", default_set=True, handle_error=None)
    vl = bpy.context.view_layer
    with bpy.context.temp_override(scene=scene, view_layer=vl):
        assert bpy.ops.object.armature_human_metarig_add() == {'FINISHED'}
    obj = vl.objects.active
    assert obj.type == 'ARMATURE' and obj.data.bones.get("upper_arm.L") is not None
    return obj


def _metarig_from_table(scene):
    """The bones of Rigify's human meta-rig listed in METARIG_BONES (without Rigify)."""
    arm = bpy.data.armatures.new("metarig")
    obj = bpy.data.objects.new("metarig", arm)
    scene.collection.objects.link(obj)
    rig_mod = importlib.import_module("bl_ext.dev.brachiation.brachiation_addon.rig")
    with rig_mod._edit_mode(scene, obj) as ebones:
        for name, head, tail, roll, parent, connect in METARIG_BONES:
            eb = ebones.new(name)
            eb.head, eb.tail, eb.roll = head, tail, roll
        for name, head, tail, roll, parent, connect in METARIG_BONES:
            if parent:
                ebones[name].parent = ebones[parent]
                ebones[name].use_connect = connect
    bpy.context.view_layer.objects.active = obj
    return obj


def _body_mesh(scene, character, size=(0.3, 0.2, 0.5), at=(0.0, 0.0, 1.3)):
    """A closed box (volume = size product) skinned to the character's spine."""
    sx, sy, sz = (v / 2 for v in size)
    verts = [(x * sx, y * sy, z * sz) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    mesh = bpy.data.meshes.new("Body")
    mesh.from_pydata(verts, [], faces)
    obj = bpy.data.objects.new("Body", mesh)
    obj.location = at
    scene.collection.objects.link(obj)
    vg = obj.vertex_groups.new(name="spine.002")
    vg.add(list(range(8)), 1.0, 'REPLACE')
    obj.modifiers.new("Armature", 'ARMATURE').object = character
    return obj


def _evaluated(scene, obj, frame):
    scene.frame_set(int(frame))
    return {pb.name: np.array(obj.matrix_world @ pb.matrix) for pb in obj.pose.bones}


def _palm(mods, character, mats, side):
    s = character.brachiation_character
    bmap = mods.character.bone_map(character)
    hand = bmap.arms[side][2]
    length = character.data.bones[hand].length
    m = mats[hand]
    return m[:3, :3] @ np.array([0.0, s.palm_fraction * length, 0.0]) + m[:3, 3]


@pytest.fixture
def bound(mods, empty_scene):
    """A meta-rig with a body mesh, bound to a rig hanging from holder 0; holder 1 where the
    bound primate's free swing brings the right palm almost to rest (as conftest.grasp_scene)."""
    scene = empty_scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_start, scene.frame_end = 1, 49
    character = _metarig(scene)
    body = _body_mesh(scene, character)
    h0 = mods.holders.add_holder(scene, 0.0, 0.0, 0.02)
    rig = mods.rig.build_primate(scene, mods.physics.PrimateParams())
    rig.brachiation.start.theta_h_deg = -40.0
    rig.brachiation.controller = 'free'
    mods.character.apply_preset(character, 'METARIG')
    result = mods.character.bind_character(scene, character, rig)
    hs = _holders_for_free_swing(mods, scene, rig, h0)
    return scene, character, rig, hs, body, result


def _holders_for_free_swing(mods, scene, rig, h0):
    ph = mods.physics
    params = mods.problem.read_params(rig)
    start = ph.StartState(theta_h_deg=-40.0)
    probe = ph.Simulator(params, ph.HolderLayout(((0.0, 0.0), (5.0, 0.0))), ph.SimSettings(),
                         start).run(None, 2.0, sample_dt_s=1 / 24)
    speed = np.linalg.norm(probe.palm_vel_m_s[:, 1], axis=1)
    i = int(np.argmin(np.where((probe.time_s > 0.5) & (probe.time_s < 1.5), speed, np.inf)))
    x1, z1 = probe.palm_pos_m[i, 1]
    return [h0, mods.holders.add_holder(scene, float(x1), float(z1), 0.02),
            mods.holders.add_holder(scene, float(x1) + 0.9, float(z1), 0.02)]


def test_bind_reads_proportions_and_mass(mods, bound):
    scene, character, rig, hs, body, result = bound
    bones = character.data.bones
    shoulder = (np.array(bones["upper_arm.L"].head_local) + np.array(bones["upper_arm.R"].head_local)) / 2
    hip = np.array(bones["spine"].head_local)
    p = rig.brachiation.primate
    assert abs(p.trunk_length_m - np.linalg.norm(shoulder - hip)) < 1e-6
    print("trunk", p.trunk_length_m, "arm", p.arm_length_m)
    assert abs(character.brachiation_character.volume_m3 - 0.3 * 0.2 * 0.5) < 1e-6
    assert abs(character.brachiation_character.mass_kg - 30.0) < 1e-3
    total = p.trunk_mass_kg + 2 * p.arm_mass_kg
    assert abs(total - 30.0) < 1e-3


def _snapshots(mods, obj):
    return {(fc.data_path, fc.array_index): mods.fcurve_io.keys_snapshot(fc).tobytes()
            for fc in mods.compat.fcurves_of(obj)}


def test_bake_to_character_pins_palms_and_keeps_other_keys(mods, bound):
    scene, character, rig, hs, body, result = bound
    # the animator's own keys (a head nod, a leg, a custom property) and an NLA strip
    other = bpy.data.actions.new("Wave")
    fc_io, compat = mods.fcurve_io, mods.compat
    for path, index, vals in (('pose.bones["spine.006"].rotation_quaternion', 1, (0.0, 0.2, 0.0)),
                              ('pose.bones["thigh.L"].location', 2, (0.0, 0.05, 0.1)),
                              ('pose.bones["spine"].location', 1, (0.0, 0.0, 0.0))):
        fc = compat.ensure_fcurve(character, path, index, group="mine")
        fc_io.write_keys(fc, (1.0, 12.0, 30.0), vals, interpolation='BEZIER')
    character.animation_data.action["note"] = "mine"
    track = character.animation_data.nla_tracks.new()
    strip = track.strips.new("Wave", 60, other)
    before = _snapshots(mods, character)
    action = compat.action_of(character)

    bake = mods.bake.simulate_and_bake(scene, rig, "free")
    events = [(e.type, e.hand, e.holder) for e in bake.trajectory.events]
    assert ("grasp", "R", 1) in events
    info = mods.character.bake_to_character(scene, character)
    assert compat.action_of(character) == action and action["note"] == "mine"
    assert len(character.animation_data.nla_tracks) == 1 and track.strips[0] == strip
    assert (strip.frame_start, strip.action) == (60.0, other)
    after = _snapshots(mods, character)
    mapped = set(mods.character.bone_map(character).bones())
    for key, snap in before.items():
        bone = key[0].split('"')[1]
        if bone not in mapped:
            assert after[key] == snap, key  # the animator's other keys, unchanged
    new = {k for k in after if k not in before or k[0].startswith('pose.bones["spine"].location')}
    frames = info.frames
    assert frames[0] == 1 and frames[-1] == 49
    for path, index in info.channels:
        bone = path.split('"')[1]
        assert bone in mapped
        fc = compat.find_fcurve(character, path, index)
        f, _v = fc_io.read_keys(fc)
        assert np.array_equal(f, frames.astype(float)), (path, index)
    assert {p.split('"')[1] for p, _i in info.channels} == mapped
    assert new <= set(info.channels)
    # the constraints are muted so that the baked action plays
    assert not character.brachiation_character.live
    assert all(c.mute for pb in character.pose.bones for c in pb.constraints
               if c.name.startswith(mods.character.CONSTRAINT_NAME))

    # measured through Blender's own evaluation of the keys
    holds = mods.character.hold_weights(scene, rig, frames)
    worst_hold, worst_free, sim_off = 0.0, 0.0, 0.0
    bones = character.data.bones
    bend_local, bend = {}, {"L": [], "R": []}
    for side in "LR":  # the rest elbow bend's normal, in the upper arm's own axes
        J, E = np.array(bones[f"upper_arm.{side}"].head_local), np.array(bones[f"forearm.{side}"].head_local)
        P = _palm(mods, character, {f"hand.{side}": np.array(bones[f"hand.{side}"].matrix_local)}, side)
        rot = np.array(bones[f"upper_arm.{side}"].matrix_local)[:3, :3]
        bend_local[side] = rot.T @ np.cross(E - J, P - E)
    for i, frame in enumerate(frames):
        mats = _evaluated(scene, character, frame)
        for side in "LR":
            J, E = mats[f"upper_arm.{side}"][:3, 3], mats[f"forearm.{side}"][:3, 3]
            P = _palm(mods, character, mats, side)
            n = mats[f"upper_arm.{side}"][:3, :3] @ bend_local[side]
            # signed bend (the sine of the elbow's exterior angle, + = flexed the rig's way)
            bend[side].append(np.dot(np.cross(E - J, P - E), n / np.linalg.norm(n))
                              / (np.linalg.norm(E - J) * np.linalg.norm(P - E)))
            w, xz = holds[side]
            palm = _palm(mods, character, mats, side)
            if w[i] >= 1.0:
                worst_hold = max(worst_hold, math.hypot(palm[0] - xz[i, 0], palm[2] - xz[i, 1]))
                sp = info.sim_palm_world[side][i]
                sim_off = max(sim_off, math.hypot(sp[0] - xz[i, 0], sp[2] - xz[i, 1]))
            elif w[i] == 0.0:
                sp = info.sim_palm_world[side][i]
                worst_free = max(worst_free, math.hypot(palm[0] - sp[0], palm[2] - sp[2]))
    print(f"palm-holder {worst_hold:.2e} m (sim palm {sim_off:.4f} m), palm-sim {worst_free:.2e} m")
    lo = {side: min(v) for side, v in bend.items()}
    hi = {side: max(v) for side, v in bend.items()}
    print("elbow bend sine", lo, hi)
    assert min(lo.values()) > 0.0  # never bent backwards (nor quite straight)
    assert max(hi.values()) < 1.0
    assert worst_hold < PALM_HOLDER_TOL_M
    assert worst_free < PALM_SIM_TOL_M
    assert sim_off > 5 * PALM_HOLDER_TOL_M  # the IK did the pinning, not the simulation alone
    assert info.held_frames["L"].size >= 5 and info.held_frames["R"].size >= 5
    assert abs(character.brachiation_character.palm_holder_error_m - info.palm_holder_error_m) < 1e-9


def test_constraints_drive_the_character_live(mods, bound):
    """While bound (before a bake), the character's bones follow the sim rig: the hips on the
    sim trunk's end, the shoulders' middle on the rig's origin, each palm on the sim palm."""
    scene, character, rig, hs, body, result = bound
    mods.bake.simulate_and_bake(scene, rig, "free")
    assert character.brachiation_character.live
    params = mods.problem.read_params(rig)
    worst = {"hip": 0.0, "shoulder": 0.0, "palm": 0.0}
    for frame in (1, 10, 20, 33, 49):
        mats = _evaluated(scene, character, frame)
        W = np.array(rig.matrix_world)
        sim = {pb.name: W @ np.array(pb.matrix) for pb in rig.pose.bones}
        hip = mats["spine"][:3, 3]
        sim_hip = sim["trunk"][:3, :3] @ np.array([0.0, params.trunk_length_m, 0.0]) + sim["trunk"][:3, 3]
        worst["hip"] = max(worst["hip"], np.linalg.norm(hip - sim_hip))
        mid = (mats["upper_arm.L"][:3, 3] + mats["upper_arm.R"][:3, 3]) / 2
        worst["shoulder"] = max(worst["shoulder"], np.linalg.norm(mid - W[:3, 3]))
        for side, bone in (("L", "arm.L"), ("R", "arm.R")):
            palm = _palm(mods, character, mats, side)
            tail = sim[bone][:3, :3] @ np.array([0.0, params.arm_length_m, 0.0]) + sim[bone][:3, 3]
            # the rigid (rest-shaped) arm reaches the rest distance along the sim arm's line
            direction = (tail - W[:3, 3])[[0, 2]] / params.arm_length_m
            rel = (palm - mats[f"upper_arm.{side}"][:3, 3])[[0, 2]]
            worst["palm"] = max(worst["palm"], abs(direction[0] * rel[1] - direction[1] * rel[0]))
    print("live", worst)
    assert worst["hip"] < 1e-5 and worst["shoulder"] < 1e-5 and worst["palm"] < 1e-5


def _state(character):
    return {
        "pose": {pb.name: np.array(pb.matrix_basis).round(9).tobytes() for pb in character.pose.bones},
        "constraints": {pb.name: [(c.name, c.type) for c in pb.constraints]
                        for pb in character.pose.bones},
        "objects": sorted(o.name for o in bpy.data.objects),
        "collections": sorted(c.name for c in bpy.data.collections),
        "matrix": np.array(character.matrix_world).tobytes(),
        "action": character.animation_data.action if character.animation_data else None,
    }


def test_unbind_leaves_the_character_as_it_was(mods, empty_scene):
    scene = empty_scene
    character = _metarig(scene)
    character.pose.bones["spine.004"].rotation_quaternion = (0.9, 0.1, 0.0, 0.0)
    mods.holders.add_holder(scene, 0.0, 0.0, 0.02)
    mods.holders.add_holder(scene, 0.9, 0.0, 0.02)
    before = _state(character)
    result = mods.character.bind_character(scene, character)  # no rig in the scene: builds one
    assert result.built_rig and mods.rig.is_rig(result.rig)
    assert result.mass_kg == 0.0  # no mesh: the masses stay the default primate's
    assert abs(mods.problem.read_params(result.rig).arm_mass_kg - 0.8) < 1e-6
    assert character.brachiation_character.preset == 'METARIG'  # detected
    assert _state(character) != before
    n = sum(1 for pb in character.pose.bones for c in pb.constraints)
    assert n == len(mods.character.bone_map(character).bones())
    mods.character.unbind_character(character)
    after = _state(character)
    after["objects"].remove(result.rig.name)
    for part in [o.name for o in bpy.data.objects if o.parent == result.rig]:
        after["objects"].remove(part)
    after["collections"] = [c for c in after["collections"]
                            if c not in ("Brachiation Primate",)]
    assert after == before
    assert not character.brachiation_character.is_bound


def test_custom_bone_map_is_saved_with_the_file(mods, empty_scene, tmp_blend):
    scene = empty_scene
    character = _metarig(scene)
    renames = {"spine": "Hips", "upper_arm.L": "ArmUp_L", "forearm.R": "ArmLow_R"}
    for old, new in renames.items():
        character.data.bones[old].name = new
    assert mods.character.detect_preset(character) == 'CUSTOM'
    s = character.brachiation_character
    mods.character.apply_preset(character, 'METARIG')
    s.preset = 'CUSTOM'
    s.trunk_bones = "Hips, spine.001, spine.002, spine.003"
    s.upper_arm_L, s.forearm_R = "ArmUp_L", "ArmLow_R"
    name = character.name
    bpy.ops.wm.save_as_mainfile(filepath=tmp_blend)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=tmp_blend)
    character = bpy.data.objects[name]
    bmap = mods.character.bone_map(character)
    assert bmap.trunk == ("Hips", "spine.001", "spine.002", "spine.003")
    assert bmap.arms["L"] == ("ArmUp_L", "forearm.L", "hand.L")
    assert bmap.arms["R"] == ("upper_arm.R", "ArmLow_R", "hand.R")


def test_bone_map_errors_name_the_bone(mods, empty_scene):
    scene = empty_scene
    character = _metarig(scene)
    s = character.brachiation_character
    mods.character.apply_preset(character, 'METARIG')
    s.hand_R = "paw.R"
    with pytest.raises(mods.errors.BrachiationError, match="no bone 'paw.R'"):
        mods.character.bind_character(scene, character)
    s.hand_R = "hand.L"
    with pytest.raises(mods.errors.BrachiationError, match="hand.L mapped twice"):
        mods.character.bind_character(scene, character)
    s.hand_R = "spine.006"
    with pytest.raises(mods.errors.BrachiationError, match="must be a chain"):
        mods.character.bind_character(scene, character)
    assert not s.is_bound and not any(c for pb in character.pose.bones for c in pb.constraints)
    s.hand_R = "hand.R"
    with pytest.raises(mods.errors.BrachiationError, match="not bound"):
        mods.character.bake_to_character(scene, character)


def test_operators_bind_bake_export_unbind(mods, bound, draw_panel, tmp_path):
    scene, character, rig, hs, body, result = bound
    vl = bpy.context.view_layer
    mods.character.unbind_character(character)
    vl.objects.active = character
    assert draw_panel("BRACHIATION_PT_character") is not None
    assert "brachiation.bind_character" in draw_panel("BRACHIATION_PT_character")
    assert bpy.ops.brachiation.bind_character(density_kg_m3=1050.0) == {'FINISHED'}
    assert abs(character.brachiation_character.mass_kg - 0.03 * 1050.0) < 1e-3
    vl.objects.active = rig
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    assert not bpy.ops.brachiation.bake_to_character.poll()  # the rig is active, not the character
    vl.objects.active = character
    log = draw_panel("BRACHIATION_PT_character")
    assert "brachiation.bake_to_character" in log and "live" in log
    assert bpy.ops.brachiation.bake_to_character() == {'FINISHED'}
    assert 0.0 <= character.brachiation_character.palm_holder_error_m < PALM_HOLDER_TOL_M
    log = draw_panel("BRACHIATION_PT_character")
    assert any(t.startswith("Palm on holder within") for t in log)
    assert "brachiation.export_character" in log
    path = str(tmp_path / "hero.fbx")
    assert bpy.ops.brachiation.export_character(filepath=path, file_format='FBX') == {'FINISHED'}
    assert (tmp_path / "hero.fbx").stat().st_size > 10000
    assert bpy.ops.brachiation.unbind_character() == {'FINISHED'}
    assert not any(c for pb in character.pose.bones for c in pb.constraints)
    assert mods.compat.find_fcurve(character, 'pose.bones["spine"].location', 0) is not None


def _world_bones(obj, scene, frames, names):
    """World head positions (frames, bones, 3) and rotations (frames, bones, 3, 3) of ``names``."""
    heads = np.empty((len(frames), len(names), 3))
    rots = np.empty((len(frames), len(names), 3, 3))
    for i, f in enumerate(frames):
        scene.frame_set(int(f))
        W = np.array(obj.matrix_world)
        for j, n in enumerate(names):
            m = W @ np.array(obj.pose.bones[n].matrix)
            heads[i, j] = m[:3, 3]
            u, _s, vt = np.linalg.svd(m[:3, :3])
            rots[i, j] = u @ vt  # the rotation part
    return heads, rots


@pytest.mark.parametrize("fmt", ["GLB", "FBX"])
def test_export_and_reimport_gives_the_same_motion(mods, bound, tmp_path, fmt):
    scene, character, rig, hs, body, result = bound
    mods.bake.simulate_and_bake(scene, rig, "free")
    mods.character.bake_to_character(scene, character)
    names = sorted(b.name for b in character.data.bones if b.use_deform)
    frames = (1, 9, 17, 25, 33, 41, 49)
    heads, rots = _world_bones(character, scene, frames, names)
    path = mods.character_export.export_character(scene, character, str(tmp_path / "char"), fmt)
    assert path.endswith(".glb" if fmt == "GLB" else ".fbx")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    if fmt == "GLB":
        assert bpy.ops.import_scene.gltf(filepath=path) == {'FINISHED'}
    else:
        # time = frame / fps in the file; Blender's importer adds one frame unless told not to
        assert bpy.ops.import_scene.fbx(filepath=path, anim_offset=0.0) == {'FINISHED'}
    arms = [o for o in scene.objects if o.type == 'ARMATURE']
    assert len(arms) == 1
    got_heads, got_rots = _world_bones(arms[0], scene, frames, names)
    dpos = float(np.max(np.linalg.norm(got_heads - heads, axis=2)))
    # rotations: the importer may re-orient the bones' rest axes, a constant per bone; compare the
    # motion, each frame's rotation relative to the first frame's
    rel = np.einsum("fbij,bkj->fbik", rots, rots[0])
    got_rel = np.einsum("fbij,bkj->fbik", got_rots, got_rots[0])
    diff = np.einsum("fbij,fbkj->fbik", got_rel, rel)
    # |R - I|_F = 2 sqrt(2) sin(angle / 2): well conditioned near 0 (arccos of the trace is not)
    angle = 2 * np.arcsin(np.clip(np.linalg.norm(diff - np.eye(3), axis=(2, 3)) / (2 * math.sqrt(2)), 0, 1))
    moved = float(np.max(np.linalg.norm(heads - heads[0], axis=2)))
    print(f"{fmt}: heads within {dpos:.2e} m, rotations within {float(angle.max()):.2e} rad "
          f"({len(names)} bones; they moved up to {moved:.2f} m)")
    assert moved > 0.3
    # measured on bpy 5.0.1: 1.4e-6 m / 1.1e-6 rad (glTF), 1.5e-6 m / 1.4e-6 rad (FBX), float32
    # in the files; issue 13 asks 1e-4 m / 1e-3 rad
    assert dpos < 1e-5 and float(angle.max()) < 1e-5


def test_rigify_generated_rig_bound_and_baked(mods, empty_scene):
    """A rig Rigify generates from the human meta-rig: the torso and FK arm controls are keyed
    (solved through Blender's evaluation: the FK arms hang from constrained MCH bones), the deform
    hand follows (the arms are switched to FK while bound), the animator's other keys stay."""
    scene = empty_scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_start, scene.frame_end = 1, 49
    vl = bpy.context.view_layer
    metarig = _metarig(scene)
    metarig.select_set(True)
    vl.objects.active = metarig
    assert bpy.ops.pose.rigify_generate() == {'FINISHED'}
    character = next(o for o in scene.objects if o.type == 'ARMATURE' and o is not metarig
                     and o.data.bones.get("torso") is not None)
    metarig.hide_viewport = True
    compat, fc_io = mods.compat, mods.fcurve_io
    fc = compat.ensure_fcurve(character, 'pose.bones["head"].rotation_quaternion', 2, group="mine")
    fc_io.write_keys(fc, (1.0, 20.0, 40.0), (0.0, 0.15, -0.1), interpolation='BEZIER')
    before = _snapshots(mods, character)
    h0 = mods.holders.add_holder(scene, 0.0, 0.0, 0.02)
    rig = mods.rig.build_primate(scene, mods.physics.PrimateParams())
    rig.brachiation.start.theta_h_deg = -40.0
    rig.brachiation.controller = 'free'
    mods.character.bind_character(scene, character, rig)
    assert character.brachiation_character.preset == 'RIGIFY'
    assert character.pose.bones["upper_arm_parent.L"]["IK_FK"] == 1.0
    _holders_for_free_swing(mods, scene, rig, h0)
    bmap = mods.character.bone_map(character)
    order = [b.name for b in character.data.bones]
    assert mods.character.needs_evaluation(character, order, set(bmap.bones()))
    mods.bake.simulate_and_bake(scene, rig, "free")
    info = mods.character.bake_to_character(scene, character)
    after = _snapshots(mods, character)
    assert after[('pose.bones["head"].rotation_quaternion', 2)] == before[('pose.bones["head"].rotation_quaternion', 2)]
    assert {p.split('"')[1] for p, _i in info.channels} == set(bmap.bones())
    holds = mods.character.hold_weights(scene, rig, info.frames)
    worst, deform = 0.0, 0.0
    for i, frame in enumerate(info.frames):
        mats = _evaluated(scene, character, frame)
        for side in "LR":
            w, xz = holds[side]
            palm = _palm(mods, character, mats, side)
            deform = max(deform, np.linalg.norm(mats[f"DEF-hand.{side}"][:3, 3] - mats[f"hand_fk.{side}"][:3, 3]))
            if w[i] >= 1.0:
                worst = max(worst, math.hypot(palm[0] - xz[i, 0], palm[2] - xz[i, 1]))
    print(f"rigify: palm-holder {worst:.2e} m, deform hand on the FK hand within {deform:.2e} m, "
          f"{info.held_frames['L'].size + info.held_frames['R'].size} held frames")
    assert worst < PALM_HOLDER_TOL_M and deform < 1e-5
    mods.character.unbind_character(character)
    assert character.pose.bones["upper_arm_parent.L"]["IK_FK"] == 0.0


def test_gibbon_built_driven_and_baked(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    gib = mods.gibbon
    gibbon = gib.build_gibbon(scene, rig)
    bones = gibbon.data.bones
    for name in ("hips", "spine", "chest", "neck", "head", "upper_arm.L", "forearm.L", "hand.L",
                 "fingers.L", "thigh.L", "shin.L", "upper_arm.R", "forearm.R", "hand.R",
                 "fingers.R", "thigh.R", "shin.R"):
        assert bones[name].use_deform, name
    params = mods.problem.read_params(rig)
    s = gibbon.brachiation_character
    assert s.is_bound and s.sim_rig == rig and s.preset == 'GIBBON'
    geo = mods.character.read_geometry(gibbon, mods.character.bone_map(gibbon))
    assert abs(geo.trunk_length_m - params.trunk_length_m) < 1e-6
    assert abs(geo.arm_rest_m - params.arm_length_m) < 1e-6
    assert abs(geo.arm_reach_m - params.arm_length_m - gib.REACH_SLACK_M) < 1e-6
    assert abs(params.arm_length_m - 0.6) < 1e-6  # (float32 property) the rig's parameters are left as they were
    body = next(o for o in scene.objects if o.parent == gibbon and o.type == 'MESH')
    weights = np.zeros(len(body.data.vertices))
    for v in body.data.vertices:
        assert len(v.groups) == 1
        weights[v.index] = v.groups[0].weight
        assert body.vertex_groups[v.groups[0].group].name in bones
    assert np.all(weights == 1.0)
    assert mods.character.mesh_volume_m3(gibbon) > 0.005  # closed shells
    parts = [o for o in scene.objects if o.parent == rig and o.get("brachiation_part")]
    assert len(parts) == 3 and all(o.hide_viewport and o.hide_render for o in parts)
    s.show_proxy = True
    assert not any(o.hide_viewport for o in parts)

    mods.bake.simulate_and_bake(scene, rig, "free")
    info = mods.character.bake_to_character(scene, gibbon)
    holds = mods.character.hold_weights(scene, rig, info.frames)
    worst, curl_err, head_a, trunk_a = 0.0, 0.0, [], []
    rest_f = {side: np.array(bones[f"fingers.{side}"].matrix_local)[:3, :3] for side in "LR"}
    rest_h = {side: np.array(bones[f"hand.{side}"].matrix_local)[:3, :3] for side in "LR"}
    for i, frame in enumerate(info.frames):
        mats = _evaluated(scene, gibbon, frame)
        head_a.append(math.atan2(mats["head"][0, 1], mats["head"][2, 1]))
        trunk_a.append(math.atan2(mats["spine"][0, 1], mats["spine"][2, 1]))
        for side in "LR":
            w, xz = holds[side]
            # the fingers' curl relative to the hand, measured from the evaluated pose
            rel = (mats[f"hand.{side}"][:3, :3] @ rest_h[side].T).T @ (mats[f"fingers.{side}"][:3, :3] @ rest_f[side].T)
            angle = math.degrees(2 * math.asin(min(1.0, np.linalg.norm(rel - np.eye(3)) / (2 * math.sqrt(2)))))
            curl_err = max(curl_err, abs(angle - w[i] * mods.character.GRIP_CURL_DEG))
            if w[i] >= 1.0:
                palm = _palm(mods, gibbon, mats, side)
                worst = max(worst, math.hypot(palm[0] - xz[i, 0], palm[2] - xz[i, 1]))
    print(f"gibbon: palm-holder {worst:.2e} m, finger curl within {curl_err:.2e} deg, "
          f"flexion {[round(float(v.min()), 3) for v in info.elbow_flexion_rad.values()]} rad")
    head_range, trunk_range = np.ptp(head_a), np.ptp(trunk_a)
    print(f"gibbon: head direction within {head_range:.2e} rad while the trunk swung {trunk_range:.2f} rad")
    assert worst < PALM_HOLDER_TOL_M and curl_err < 1e-3
    assert info.held_frames["R"].size >= 5
    assert trunk_range > 0.3 and head_range < 1e-5

    # Scale Primate, then building again replaces the gibbon with the new proportions
    mods.rig.scale_primate(scene, rig, 1.3)
    again = gib.build_gibbon(scene, rig)
    assert gib.gibbons_of(rig) == [again]
    geo = mods.character.read_geometry(again, mods.character.bone_map(again))
    assert abs(geo.arm_rest_m - 0.6 * 1.3) < 1e-6 and abs(geo.trunk_length_m - 0.45 * 1.3) < 1e-6
    gib.remove_gibbon(again)
    assert not any(o.hide_viewport for o in parts)


def test_add_primate_with_gibbon_operator(mods, empty_scene, draw_panel):
    assert bpy.ops.brachiation.add_holders(count=3, spacing_m=0.9) == {'FINISHED'}
    assert bpy.ops.brachiation.add_primate(gibbon=True) == {'FINISHED'}
    rig = bpy.context.view_layer.objects.active
    assert mods.rig.is_rig(rig) and len(mods.gibbon.gibbons_of(rig)) == 1
    assert "brachiation.add_gibbon" in draw_panel("BRACHIATION_PT_character")
    assert bpy.ops.brachiation.add_gibbon() == {'FINISHED'}
    assert len(mods.gibbon.gibbons_of(rig)) == 1


def test_character_follows_a_rig_turned_round(mods, grasp_scene):
    """The rig turned round (180 deg about Z) swings toward -X; the character turns with it and
    its palms still land on the (mirrored) holders."""
    scene, rig, hs = grasp_scene
    for h in hs:
        h.location.x = -h.location.x
    mods.rig.face(rig, -1.0)
    gibbon = mods.gibbon.build_gibbon(scene, rig)
    bake = mods.bake.simulate_and_bake(scene, rig, "free")
    assert ("grasp", "R", 1) in [(e.type, e.hand, e.holder) for e in bake.trajectory.events]
    info = mods.character.bake_to_character(scene, gibbon)
    holds = mods.character.hold_weights(scene, rig, info.frames)
    worst, xs = 0.0, []
    for i, frame in enumerate(info.frames):
        mats = _evaluated(scene, gibbon, frame)
        xs.append(mats["hips"][0, 3])
        for side in "LR":
            w, xz = holds[side]
            if w[i] >= 1.0:
                palm = _palm(mods, gibbon, mats, side)
                worst = max(worst, math.hypot(palm[0] - xz[i, 0], palm[2] - xz[i, 1]))
    print(f"turned round: palm-holder {worst:.2e} m, hips x {xs[0]:.2f} -> {xs[-1]:.2f}")
    assert worst < PALM_HOLDER_TOL_M and info.held_frames["R"].size >= 5
    assert xs[-1] < xs[0] - 0.3  # it travelled toward -X


def test_gibbon_on_the_demo_row(mods, empty_scene):
    """The demo's mid-level traverse: the palms close on the bars while still
    moving, so the event's nearest frame can come before the grip closes; the pin holds from the
    first frame the grip is closed (measured: within 9.6e-7 m; pinning from the nearest frame
    left up to 9.9e-3 m on the whole demo, the arm too short to reach)."""
    scene = empty_scene
    spec_path = pathlib.Path(mods.spec.__file__).resolve().parents[1] / "demo" / "demo_spec.json"
    rig = mods.spec.build_scene(scene, mods.spec.load_spec(str(spec_path), "mid"))
    result = mods.bake.simulate_and_bake(scene, rig, "mid")
    grasps = [e for e in result.trajectory.events if e.type == "grasp"]
    assert len(grasps) >= 2
    gibbon = mods.gibbon.build_gibbon(scene, rig)
    info = mods.character.bake_to_character(scene, gibbon)
    holds = mods.character.hold_weights(scene, rig, info.frames)
    worst = 0.0
    for i, frame in enumerate(info.frames):
        if not any(holds[side][0][i] >= 1.0 for side in "LR"):
            continue
        mats = _evaluated(scene, gibbon, frame)
        for side in "LR":
            w, xz = holds[side]
            if w[i] >= 1.0:
                palm = _palm(mods, gibbon, mats, side)
                worst = max(worst, math.hypot(palm[0] - xz[i, 0], palm[2] - xz[i, 1]))
    print(f"demo row: {len(grasps)} grasps, palm-holder {worst:.2e} m")
    assert worst < PALM_HOLDER_TOL_M
    assert abs(info.palm_holder_error_m - worst) < 1e-5


# -- SPEC.json's character, the preview and REPORT.json's character section (headless) ---------
LOW_SPEC = pathlib.Path(__file__).resolve().parents[2] / "demo" / "low_spec.json"
SPEC_FRAME_END = 41  # 1.67 s at 24 fps: past the low demo's grasp of holder 1 (about 1.01 s)


def _short_spec(**extra):
    import json
    spec = json.loads(LOW_SPEC.read_text())
    spec["frame_end"] = SPEC_FRAME_END
    spec.update(extra)
    return spec


def _png(path):
    img = bpy.data.images.load(str(path))
    try:
        px = np.empty(len(img.pixels), dtype=np.float32)
        img.pixels.foreach_get(px)
        return px.reshape(img.size[1], img.size[0], 4)[:, :, :3]
    finally:
        bpy.data.images.remove(img)


def _pixel_counts(px):
    """(pixels of the rig's arm hues: orange r > g > b or blue b > g > r, at least 0.25 apart;
    dark pixels, every channel under 0.5: outlines, the trunk, the gibbon's fur)."""
    r, g, b = px[:, :, 0], px[:, :, 1], px[:, :, 2]
    arms = ((r - b > 0.25) & (r >= g) & (g >= b)) | ((b - r > 0.25) & (b >= g) & (g >= r))
    return int(arms.sum()), int((px.max(axis=2) < 0.5).sum())


def _curve_keys(obj, bone):
    return {fc.data_path.rsplit(".", 1)[1]: len(fc.keyframe_points)
            for fc in _fcurves(obj) if fc.data_path.startswith(f'pose.bones["{bone}"]')}


def _fcurves(obj):
    mods = importlib.import_module("bl_ext.dev.brachiation.brachiation_addon.compat")
    return list(mods.fcurves_of(obj))


def test_spec_gibbon_baked_rendered_and_reported(mods, tmp_path, write_json, run_cli, monkeypatch):
    """``"character": "gibbon"``: the headless bake builds the gibbon, keys its bones, draws it in
    the preview instead of the capsules and reports it; a .blend with a bound character
    (the OUT.blend) bakes it again without a spec."""
    out = tmp_path / "out"
    rc, stdout, err = run_cli("bake", "--spec", write_json("plain.json", _short_spec()),
                              "--out", out / "plain.blend", "--report", out / "plain.json",
                              "--render", out / "plain.png")
    assert rc == 0, err
    plain = json.loads((out / "plain.json").read_text())
    assert "character" not in plain
    seen = []  # at the preview's render: the meshes that render
    render_still = mods.preview._render_still

    def recording(scene, filepath, aspect):
        seen.extend(o.name for o in scene.objects if o.type == 'MESH' and not o.hide_render)
        render_still(scene, filepath, aspect)
    monkeypatch.setattr(mods.preview, "_render_still", recording)
    rc, stdout, err = run_cli("bake", "--spec", write_json("gibbon.json", _short_spec(character="gibbon")),
                              "--out", out / "gibbon.blend", "--report", out / "gibbon.json",
                              "--render", out / "gibbon.png")
    assert rc == 0, err
    assert "character 'Gibbon' (gibbon" in stdout
    report = json.loads((out / "gibbon.json").read_text())
    c = report["character"]
    mapped = ["hips", "spine", "chest", "head"] + [f"{r}.{s}" for s in "LR"
                                                   for r in ("upper_arm", "forearm", "hand", "fingers")]
    assert c["kind"] == "gibbon" and c["preset"] == "GIBBON" and c["blend"] is None
    assert sorted(c["bones_keyed"]) == sorted(mapped)
    frames = SPEC_FRAME_END
    assert (c["frame_start"], c["frame_end"]) == (1, frames)
    assert c["keys_written"] == c["channels"] * frames and c["channels"] >= 4 * len(mapped)
    assert c["held_frames"]["L"] > 10 and c["held_frames"]["R"] > 5  # holder 0, then holder 1
    assert c["palm_holder_error_m"] < PALM_HOLDER_TOL_M            # issue 13 asks 1 cm
    assert c["palm_rig_error_m"] < PALM_SIM_TOL_M
    for side in "LR":  # never bent backwards, never folded beyond the IK's limit
        e = c["elbow_angle_deg"][side]
        assert mods.character.ELBOW_MIN_DEG - 1e-6 <= e["min"] <= e["max"] <= 180.0
    assert c["proportions"]["arm_rest_m"] == pytest.approx(0.6, abs=1e-6)
    assert c["proportions"]["trunk_length_m"] == pytest.approx(0.45, abs=1e-6)
    assert c["rig"]["arm_length_m"] == pytest.approx(0.6, abs=1e-6)      # the spec's, unchanged
    assert c["mass"]["volume_m3"] > 0.005 and c["mass"]["mass_kg"] == pytest.approx(
        1000.0 * c["mass"]["volume_m3"], rel=1e-5)
    assert report["model"]["total_mass_kg"] == pytest.approx(6.0, rel=1e-6)  # estimate only
    assert c["proxy_visible"] is False
    # the summary, events and frames are the rig's bake, as without the character
    assert report["summary"]["holders_reached"] == plain["summary"]["holders_reached"] == [1]

    # the preview: copies of the gibbon's mesh at the sampled frames, the capsules and the
    # gibbon itself hidden; in the image the capsules' orange and blue arms are gone (the palm
    # paths stay) and the gibbon's dark fur is there (measured on bpy 5.0.1: arm hues 13,755 ->
    # 4,180 pixels, dark pixels 43,902 -> 88,208)
    ghosts = [n for n in seen if n.startswith("Gibbon.body@")]
    assert len(ghosts) >= 6 and not [n for n in seen if "@" not in n and "holder" not in n.lower()], seen
    (arms_plain, dark_plain), (arms_gibbon, dark_gibbon) = (
        _pixel_counts(_png(out / "plain.png")), _pixel_counts(_png(out / "gibbon.png")))
    print(f"preview: arm hues {arms_plain} (capsules) -> {arms_gibbon} (gibbon) pixels, dark "
          f"{dark_plain} -> {dark_gibbon}")
    assert arms_gibbon < 0.5 * arms_plain and dark_gibbon > 1.4 * dark_plain

    # OUT.blend: the gibbon keyed at every frame, the capsules hidden
    bpy.ops.wm.open_mainfile(filepath=str(out / "gibbon.blend"))
    scene = bpy.context.scene
    gibbon = bpy.data.objects["Gibbon"]
    rig = gibbon.brachiation_character.sim_rig
    for bone in mapped:
        keys = _curve_keys(gibbon, bone)
        assert keys.get("rotation_quaternion") == frames, (bone, keys)
    for bone in ("neck", "thigh.L", "shin.R"):
        assert not _curve_keys(gibbon, bone), bone
    assert [o.name for o in mods.preview.preview_meshes(scene, rig)] == ["Gibbon.body"]
    assert all(o.hide_render for o in rig.children if o.get("brachiation_part"))

    # the baked .blend (a bound character, no spec): its bake keys the character again
    rc, stdout, err = run_cli("bake", out / "gibbon.blend", "--controller", "low",
                              "--out", out / "again.blend", "--report", out / "again.json")
    assert rc == 0, err
    again = json.loads((out / "again.json").read_text())["character"]
    assert again["name"] == "Gibbon" and again["keys_written"] == c["keys_written"]
    assert again["palm_holder_error_m"] < PALM_HOLDER_TOL_M


def _character_blend(mods, scene, path, scale=1.0):
    """A .blend holding the meta-rig's bones with a 30 L box skinned to it, and a stray cube."""
    character = _metarig_from_table(scene)
    character.scale = (scale,) * 3
    _body_mesh(scene, character)
    stray = bpy.data.objects.new("Stray", bpy.data.meshes.new("Stray"))
    scene.collection.objects.link(stray)
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return character


def test_the_characters_blend_is_an_input_never_an_output(mods, empty_scene, tmp_path, write_json,
                                                         run_cli, error_line):
    """``--out`` (or any output) naming the spec's ``character.blend``, also through a symbolic
    link: refused before any work (exit 2), the character's file untouched."""
    source = tmp_path / "chars" / "hero.blend"
    _character_blend(mods, empty_scene, source)
    before = source.read_bytes()
    link = tmp_path / "link.blend"
    os.symlink(source, link)
    spec = _short_spec(character={"blend": "chars/hero.blend", "armature": "metarig",
                                  "preset": "metarig"})
    del spec["primate"]
    for out in (source, link):
        rc, _, err = run_cli("bake", "--spec", write_json("spec.json", spec), "--controller", "low",
                             "--out", out, "--report", tmp_path / "r.json")
        assert rc == 2, err
        assert "is the input spec.character.blend" in error_line(err)
    assert source.read_bytes() == before and not (tmp_path / "r.json").exists()


def test_spec_binds_an_armature_from_a_blend(mods, empty_scene, tmp_path, write_json, run_cli):
    """``{"blend": ..., "armature": ..., "preset": "metarig"}``: the armature and its mesh appended
    (nothing else), bound with the preset, its proportions and mass setting the primate, its
    mapped bones keyed (the others not), the palms pinned on the holders."""
    _character_blend(mods, empty_scene, tmp_path / "chars" / "human.blend")
    spec = _short_spec(character={"blend": "chars/human.blend", "armature": "metarig",
                                  "preset": "metarig"})
    del spec["primate"]  # the character sets the lengths and masses
    out = tmp_path / "out"
    rc, stdout, err = run_cli("bake", "--spec", write_json("spec.json", spec), "--controller", "low",
                              "--out", out / "b.blend", "--report", out / "r.json",
                              "--render", out / "p.png")
    assert rc == 0, err
    report = json.loads((out / "r.json").read_text())
    c = report["character"]
    shoulder = (np.array(METARIG_BONES[8][1]) + np.array(METARIG_BONES[16][1])) / 2
    trunk = float(np.linalg.norm(shoulder - np.array(METARIG_BONES[0][1])))
    assert c["kind"] == "armature" and c["preset"] == "METARIG"
    assert c["blend"] == str(tmp_path / "chars" / "human.blend")
    assert c["proportions"]["trunk_length_m"] == pytest.approx(trunk, abs=1e-5)
    links = report["model"]["links"]
    assert links["trunk"]["length_m"] == pytest.approx(trunk, abs=1e-5)
    assert links["arm.L"]["length_m"] == pytest.approx(c["rig"]["arm_length_m"], abs=1e-6)
    assert c["rig"]["arm_length_m"] <= c["proportions"]["arm_rest_m"] + 1e-6
    assert c["mass"]["volume_m3"] == pytest.approx(0.03, rel=1e-5)
    assert report["model"]["total_mass_kg"] == pytest.approx(30.0, rel=1e-4)
    mapped = ["spine", "spine.001", "spine.002", "spine.003"] + [
        f"{r}.{s}" for s in "LR" for r in ("upper_arm", "forearm", "hand")]
    assert sorted(c["bones_keyed"]) == sorted(mapped)
    assert c["held_frames"]["L"] > 0 and c["palm_holder_error_m"] < PALM_HOLDER_TOL_M
    assert c["palm_rig_error_m"] < PALM_SIM_TOL_M

    bpy.ops.wm.open_mainfile(filepath=str(out / "b.blend"))
    names = {o.name for o in bpy.data.objects}
    assert {"metarig", "Body"} <= names and "Stray" not in names
    character = bpy.data.objects["metarig"]
    assert character.brachiation_character.is_bound
    for bone in mapped:
        assert _curve_keys(character, bone).get("rotation_quaternion") == SPEC_FRAME_END, bone
    for bone in ("shoulder.L", "thigh.R", "spine.004"):
        assert not _curve_keys(character, bone), bone
    scene = bpy.context.scene
    rig = character.brachiation_character.sim_rig
    assert [o.name for o in mods.preview.preview_meshes(scene, rig)] == ["Body"]

    # the baked file as the character's source: the armature comes bound to that file's rig,
    # which is not appended; it is unbound and bound to the new one
    spec["character"]["blend"] = str(out / "b.blend")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)  # no file loaded
    rc, stdout, err = run_cli("bake", "--spec", write_json("again.json", spec), "--controller", "low",
                              "--out", out / "again.blend", "--report", out / "again.json")
    assert rc == 0, err
    again = json.loads((out / "again.json").read_text())["character"]
    assert again["blend"] == str(out / "b.blend") and sorted(again["bones_keyed"]) == sorted(mapped)
    assert again["palm_holder_error_m"] < PALM_HOLDER_TOL_M
    bpy.ops.wm.open_mainfile(filepath=str(out / "again.blend"))
    rigs = [o for o in bpy.data.objects if mods.rig.is_rig(o)]
    assert len(rigs) == 1 and bpy.data.objects["metarig"].brachiation_character.sim_rig == rigs[0]


def test_spec_binds_an_armature_of_the_blend(mods, empty_scene, tmp_path, write_json, run_cli):
    """Without ``blend`` the armature is the --blend's own; set_proportions / set_mass false keep
    the spec's primate."""
    _character_blend(mods, empty_scene, tmp_path / "scene.blend")
    spec = _short_spec(character={"armature": "metarig", "set_proportions": False,
                                  "set_mass": False})
    rc, stdout, err = run_cli("bake", "--blend", tmp_path / "scene.blend",
                              "--spec", write_json("spec.json", spec),
                              "--out", tmp_path / "o.blend", "--report", tmp_path / "r.json")
    assert rc == 0, err
    report = json.loads((tmp_path / "r.json").read_text())
    c = report["character"]
    assert c["name"] == "metarig" and c["blend"] is None and c["preset"] == "METARIG"  # auto
    assert report["model"]["links"]["arm.L"]["length_m"] == pytest.approx(0.6, abs=1e-6)
    assert report["model"]["total_mass_kg"] == pytest.approx(6.0, rel=1e-6)
    assert c["mass"]["mass_kg"] == pytest.approx(30.0, rel=1e-4)  # estimated, not applied
    # the meta-rig's arms reach less than the rig's 0.6 m plus the grasp tolerance (a grip closes
    # up to 3 cm off the bar): the IK straightens them, the palm stays short of the bar by at
    # most the difference, and the bake says so (measured: reach 0.591 m, palm 3.1 cm off)
    short = c["rig"]["arm_length_m"] + 0.03 - c["proportions"]["arm_reach_m"]
    print(f"arms {c['proportions']['arm_reach_m']:.4f} m on a 0.6 m rig: palm "
          f"{c['palm_holder_error_m']:.4f} m from the holder")
    assert 0.01 < c["palm_holder_error_m"] <= short + 1e-4
    assert 179.9 < c["elbow_angle_deg"]["L"]["max"] <= 180.0  # straight, not beyond
    warning = [w for w in report["summary"]["warnings"] if w.startswith("Character 'metarig'")]
    assert len(warning) == 1 and "set_proportions" in warning[0], report["summary"]["warnings"]
    assert "warning: Character 'metarig': a palm stays" in err


def test_spec_character_errors_name_the_field(mods, empty_scene, tmp_path, write_json, run_cli,
                                              error_line):
    _character_blend(mods, empty_scene, tmp_path / "human.blend")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    small = tmp_path / "tiny.blend"
    _character_blend(mods, bpy.context.scene, small, scale=0.5)  # arms reach 0.5 m: too short
    no_primate = {"primate": None}
    human = str(tmp_path / "human.blend")
    (tmp_path / "text.blend").write_text("not a .blend")
    cases = [
        ({**no_primate, "character": {"armature": "metarig", "blend": str(tmp_path / "text.blend")}},
         "spec.character.blend: cannot read"),
        ({"character": "monkey"}, "spec.character: expected \"gibbon\" or an object"),
        ({"character": {"kind": "robot"}}, "spec.character.kind: expected one of gibbon, armature"),
        ({"character": {}}, "spec.character.kind: required"),
        ({"character": {"kind": "gibbon", "set_mass": False}},
         "spec.character.set_mass: unknown field for kind gibbon"),
        ({"character": {"kind": "gibbon", "head_level": 2}},
         "spec.character.head_level: expected a number from 0 to 1, got 2"),
        ({"character": {"kind": "armature"}}, "spec.character.armature: required"),
        ({"character": {"armature": "metarig", "preset": "maya"}},
         "spec.character.preset: expected one of auto, metarig, rigify, gibbon, custom"),
        ({"character": {"armature": "metarig", "preset": ["metarig"]}},
         "spec.character.preset: expected one of auto"),
        ({"character": {"armature": "metarig", "bone_map": {"spine": "a"}}},
         "spec.character.bone_map.spine: unknown field"),
        ({"character": {"armature": "metarig", "bone_map": {"trunk": []}}},
         "spec.character.bone_map.trunk: expected a list of bone names"),
        ({"character": {"armature": "metarig", "preset": "custom"}},
         "spec.character.bone_map: required by preset \"custom\""),
        ({"character": {"armature": "metarig", "density_kg_m3": -3}},
         "spec.character.density_kg_m3: expected a positive number"),
        ({**no_primate, "character": {"armature": "metarig", "blend": "nowhere.blend"}},
         "spec.character.blend: no such .blend file"),
        ({"character": {"armature": "metarig", "blend": human}},
         "spec.character.set_proportions: the character sets trunk_length_m, arm_length_m, and "
         "spec.primate gives them too"),
        ({"character": {"armature": "metarig", "blend": human, "set_proportions": False}},
         "spec.character.set_mass: the character sets trunk_mass_kg, arm_mass_kg"),
        ({**no_primate, "character": {"armature": "nobody", "blend": human}},
         "spec.character.armature: no object 'nobody' in"),
        ({**no_primate, "character": {"armature": "Body", "blend": human}},
         "spec.character.armature: 'Body' in"),
        ({**no_primate, "character": {"armature": "metarig"}},
         "spec.character.armature: no object 'metarig' in the scene"),
        ({**no_primate, "character": {"armature": "metarig", "blend": human, "preset": "custom",
                                      "bone_map": {"trunk": ["spine"], "upper_arm_L": "arm.L"}}},
         "spec.character.bone_map: character 'metarig'"),
        ({**no_primate, "character": {"armature": "metarig", "blend": human, "preset": "rigify"}},
         "spec.character.preset: character 'metarig' has no bone 'torso'"),
        ({**no_primate, "character": {"armature": "metarig", "blend": str(small)}},
         "spec.character: with the character's proportions"),
    ]
    for extra, expected in cases:
        spec = _short_spec(**extra)
        if spec.get("primate") is None:
            del spec["primate"]
        out = tmp_path / "out"
        rc, stdout, err = run_cli("bake", "--spec", write_json("spec.json", spec), "--controller",
                                  "low", "--out", out / "o.blend", "--report", out / "r.json")
        line = error_line(err)
        print(line)
        assert rc == 2, (extra, line)
        assert expected in line, (expected, line)
        assert not out.exists() or not any(out.iterdir()), line


def test_batch_derived_spec_keeps_the_character_file(mods, tmp_path):
    """A batch row's derived spec (a seed or sweep value) is written into the row's own folder:
    its character.blend, relative to the original spec, becomes absolute."""
    path = tmp_path / "shots" / "spec.json"
    path.parent.mkdir()
    path.write_text(json.dumps(_short_spec(character={"blend": "chars/hero.blend",
                                                      "armature": "hero"})))
    text, err = mods.batch._derived_spec(str(path), lambda data: None)
    assert err is None
    assert json.loads(text)["character"]["blend"] == str(tmp_path / "shots" / "chars" / "hero.blend")
    path.write_text(json.dumps(_short_spec(character="gibbon")))
    text, err = mods.batch._derived_spec(str(path), lambda data: None)
    assert err is None and json.loads(text)["character"] == "gibbon"


def test_two_characters_on_one_rig(mods, grasp_scene):
    """The gibbon and a bound meta-rig on one rig: both baked, the report's section is the first
    by name with the other under ``others``; the preview draws both characters' meshes."""
    scene, rig, hs = grasp_scene
    gibbon = mods.gibbon.build_gibbon(scene, rig)
    human = _metarig_from_table(scene)
    _body_mesh(scene, human)
    mods.character.apply_preset(human, 'METARIG')
    mods.character.bind_character(scene, human, rig, set_proportions=False, set_mass=False)
    mods.bake.simulate_and_bake(scene, rig, "free")
    section = mods.character_scene.bake_characters(scene, rig)["character"]
    assert section["name"] == "Gibbon" and [o["name"] for o in section["others"]] == ["metarig"]
    for c in (section, section["others"][0]):
        assert c["keys_written"] == c["channels"] * 49 and c["held_frames"]["L"] > 0
    assert section["palm_holder_error_m"] < PALM_HOLDER_TOL_M
    assert [o.name for o in mods.preview.preview_meshes(scene, rig)] == ["Gibbon.body", "Body"]
    for name in ("hips", "upper_arm.R"):
        assert _curve_keys(gibbon, name).get("rotation_quaternion") == 49
    assert _curve_keys(human, "spine").get("rotation_quaternion") == 49


def test_spec_binds_a_rigify_rig_from_a_blend(mods, empty_scene, tmp_path, write_json, run_cli):
    """A Rigify-generated rig appended from its .blend with ``"preset": "rigify"``: the torso and
    FK controls keyed, the palms on the holders, its bone shapes (objects not linked to the
    scene) kept with it."""
    scene = empty_scene
    metarig = _metarig(scene)
    metarig.select_set(True)
    bpy.context.view_layer.objects.active = metarig
    assert bpy.ops.pose.rigify_generate() == {'FINISHED'}
    generated = next(o for o in scene.objects if o.type == 'ARMATURE' and o is not metarig
                     and o.data.bones.get("torso") is not None)
    name = generated.name
    assert generated.pose.bones["torso"].custom_shape is not None
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "rigify.blend"), copy=True)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    spec = _short_spec(character={"blend": "rigify.blend", "armature": name, "preset": "rigify"})
    del spec["primate"]
    rc, stdout, err = run_cli("bake", "--spec", write_json("spec.json", spec), "--controller", "low",
                              "--out", tmp_path / "o.blend", "--report", tmp_path / "r.json")
    assert rc == 0, err
    c = json.loads((tmp_path / "r.json").read_text())["character"]
    assert c["preset"] == "RIGIFY" and c["name"] == name
    assert sorted(c["bones_keyed"]) == sorted(["torso"] + [f"{r}_fk.{s}" for s in "LR"
                                                           for r in ("upper_arm", "forearm", "hand")])
    assert c["held_frames"]["L"] > 0 and c["palm_holder_error_m"] < PALM_HOLDER_TOL_M
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "o.blend"))
    character = bpy.data.objects[name]
    assert character.pose.bones["torso"].custom_shape is not None
    assert character.pose.bones["upper_arm_parent.L"]["IK_FK"] == 1.0  # FK while bound
    assert "metarig" not in bpy.data.objects
