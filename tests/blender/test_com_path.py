"""The COM path: the curve a bake draws through the baked centre of mass."""
import bpy
import mujoco
import numpy as np
import pytest


def _points(obj):
    spline = obj.data.splines[0]
    co = np.empty(4 * len(spline.points), dtype=np.float32)
    spline.points.foreach_get("co", co)
    return co.reshape(-1, 4)[:, :3].astype(float)


def _mujoco_com(mods, problem, qpos):
    """The whole-body COM from MuJoCo's own subtree COM (independent of physics.kinematics)."""
    built = mods.physics.model.build_model(problem.params, problem.holders, problem.settings)
    data = mujoco.MjData(built.model)
    trunk = mujoco.mj_name2id(built.model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    out = np.empty((len(qpos), 2))
    for i, q in enumerate(qpos):
        data.qpos[:5] = q
        mujoco.mj_forward(built.model, data)
        out[i] = data.subtree_com[trunk][[0, 2]]
    return out


def test_bake_draws_the_com_path_through_the_grasp(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    assert rig.brachiation.com_path is None
    result = mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert result.summary["holders_reached"] == [1]
    obj = rig.brachiation.com_path
    assert obj is not None and obj.type == 'CURVE' and obj.name in scene.objects
    assert obj.hide_render and obj.data.splines[0].type == 'POLY'
    pts = _points(obj)
    assert len(pts) == len(result.frames) == 49
    com = _mujoco_com(mods, result.problem, result.trajectory.qpos)
    assert pts[:, 0] == pytest.approx(com[:, 0], abs=2e-5)
    assert pts[:, 2] == pytest.approx(com[:, 1], abs=2e-5)
    assert pts[:, 1] == pytest.approx(np.full(49, rig.location.y), abs=1e-6)
    # the swing lowers and raises the COM: the path is not a constant
    assert np.ptp(pts[:, 2]) > 0.1 and np.ptp(pts[:, 0]) > 0.3


def test_rebake_keeps_the_previous_path_and_restore_swaps_them(mods, grasp_scene):
    """The bake before stays as the previous path (to compare an edit with); a third bake
    replaces it, so there are never more than two; Restore Pre-Bake Action swaps them."""
    scene, rig, hs = grasp_scene
    s = rig.brachiation
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    first = _points(s.com_path)
    assert s.com_path_previous is None
    # a different clip: 25 frames
    s.use_scene_range = False
    s.frame_start, s.frame_end = 1, 25
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert len(_points(s.com_path)) == 25
    assert _points(s.com_path) == pytest.approx(first[:25], abs=1e-6)
    prev = s.com_path_previous
    assert prev is not None and prev.name == "Brachiator COM Path (previous)" and prev.hide_render
    np.testing.assert_array_equal(_points(prev), first)
    assert s.com_path.name == "Brachiator COM Path"
    n_objects, n_curves = len(bpy.data.objects), len(bpy.data.curves)
    s.frame_end = 37
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert (len(bpy.data.objects), len(bpy.data.curves)) == (n_objects, n_curves)
    assert (len(_points(s.com_path)), len(_points(s.com_path_previous))) == (37, 25)
    # Restore Pre-Bake Action brings the 25-frame bake back, and its path; the 37-frame one
    # becomes the previous
    mods.bake.restore_previous_bake(rig)
    assert (len(_points(s.com_path)), len(_points(s.com_path_previous))) == (25, 37)
    assert (s.com_path.name, s.com_path_previous.name) == ("Brachiator COM Path",
                                                           "Brachiator COM Path (previous)")
    # and the previous path can be turned off
    s.show_previous_com_path = False
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert s.com_path_previous is None and "Brachiator COM Path (previous)" not in bpy.data.objects


def test_show_com_path_off_removes_it(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    name = rig.brachiation.com_path.name
    rig.brachiation.show_com_path = False
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert rig.brachiation.com_path is None and name not in bpy.data.objects
    assert rig.brachiation.com_path_previous is None
    # nothing baked to draw from (the motion channels deleted by hand): no path, no error
    rig.brachiation.show_com_path = True
    fc = mods.compat.find_fcurve(rig, "location", 0)
    mods.compat.remove_fcurve(rig, fc)
    assert mods.com_path.update_com_path(rig, mods.physics.PrimateParams()) is None
    assert rig.brachiation.com_path is None
