"""Save and reload keeps settings and curves; undo after a bake restores the scene.

Undo in background bpy: there is no undo stack without a window (``bpy.ops.ed.undo.poll()`` is
False even after ``bpy.ops.ed.undo_push``; verified on bpy 4.2.23 and 5.0.1).  Blender's global
undo for an operator with ``bl_options={'UNDO'}`` is a memfile: the main database serialised
like a .blend before the step and read back on undo.  The undo test therefore checks what that
relies on: the bake is one operator call whose every effect lives in the main database, so
reading back the database as it was before the call restores everything.  If a future bpy
offers an undo stack in background, the test uses the real ``bpy.ops.ed.undo`` instead.
"""
import bpy
import numpy as np
import pytest


def _scene_state(mods, scene):
    rig = mods.rig.find_rig(scene)
    curves = {}
    for obj in scene.objects:
        for fc in mods.compat.fcurves_of(obj):
            curves[(obj.name, fc.data_path, fc.array_index)] = mods.fcurve_io.keys_snapshot(fc).tobytes()
    s = rig.brachiation
    return {
        "objects": sorted(o.name for o in scene.objects),
        "actions": sorted(a.name for a in bpy.data.actions),
        "curves": curves,
        "markers": sorted((m.name, m.frame) for m in scene.timeline_markers),
        "results": (s.results.has_results, s.results.grasp_success, round(s.results.min_d_gt_m, 6)),
        "settings": (s.primate.arm_mass_kg, s.sim.timestep_s, s.controller, s.start.theta_h_deg,
                     s.start.holding_hand, s.start.holder.name if s.start.holder else None),
        "holders": [h.name for h in mods.holders.find_holders(scene)],
    }


def test_save_reload_keeps_settings_and_curves(mods, grasp_scene, tmp_blend):
    scene, rig, hs = grasp_scene
    s = rig.brachiation
    s.primate.arm_mass_kg = 0.85
    s.sim.timestep_s = 0.001
    s.sim.integrator = 'Euler'
    s.controller = 'mid'  # the registry's enum keeps its stored number
    s.mid.swing_budget = 7  # controller settings live at rig.brachiation.<controller>
    s.high.seed = 3
    mods.torque.add_default_torque_curve(rig, scene.frame_start, 24.0)
    result = mods.bake.simulate_and_bake(scene, rig, controller="low")
    before = _scene_state(mods, scene)
    bpy.ops.wm.save_as_mainfile(filepath=tmp_blend)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert not any(o.brachiation.is_rig for o in bpy.context.scene.objects)
    bpy.ops.wm.open_mainfile(filepath=tmp_blend)
    scene = bpy.context.scene
    assert _scene_state(mods, scene) == before
    rig = mods.rig.find_rig(scene)
    assert rig.brachiation.sim.integrator == 'Euler'
    assert rig.brachiation.controller == 'mid'
    assert (rig.brachiation.mid.swing_budget, rig.brachiation.high.seed) == (7, 3)
    assert rig.brachiation.primate.arm_mass_kg == pytest.approx(0.85)
    assert len(mods.torque.torque_fcurve(rig, "R").keyframe_points) >= 2
    assert mods.bake.baked_channels(rig)
    path = rig.brachiation.com_path  # the COM path object, still referenced, one point per frame
    assert path is not None and len(path.data.splines[0].points) == len(result.frames)
    # The reloaded scene reproduces the same simulation.
    again = mods.bake.simulate(scene, rig, "low")[0]
    assert np.allclose(again.qpos, result.trajectory.qpos, atol=1e-6)


def test_undo_after_bake_restores_scene(mods, grasp_scene, tmp_path):
    scene, rig, hs = grasp_scene
    mods.torque.add_default_torque_curve(rig, scene.frame_start, 24.0)
    rig.brachiation.controller = 'low'
    bpy.context.view_layer.objects.active = rig
    before = _scene_state(mods, scene)

    bpy.ops.ed.undo_push(message="before bake")
    real_undo = bpy.ops.ed.undo.poll()
    memfile = str(tmp_path / "undo_memfile.blend")
    if not real_undo:
        bpy.ops.wm.save_as_mainfile(filepath=memfile, copy=True)
    assert 'UNDO' in bpy.types.BRACHIATION_OT_simulate_bake.bl_options
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}      # one operator call = one step
    baked = _scene_state(mods, bpy.context.scene)
    assert baked != before and baked["results"][0]

    if real_undo:
        bpy.ops.ed.undo()
    else:
        bpy.ops.wm.open_mainfile(filepath=memfile)
    assert _scene_state(mods, bpy.context.scene) == before
