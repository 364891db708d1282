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


def test_rebake_reuses_the_path_and_restore_redraws_it(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    obj = rig.brachiation.com_path
    first = _points(obj)
    n_objects, n_curves = len(bpy.data.objects), len(bpy.data.curves)
    # a different clip: 25 frames
    rig.brachiation.use_scene_range = False
    rig.brachiation.frame_start, rig.brachiation.frame_end = 1, 25
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert rig.brachiation.com_path == obj
    assert (len(bpy.data.objects), len(bpy.data.curves)) == (n_objects, n_curves)
    assert len(_points(obj)) == 25
    assert _points(obj) == pytest.approx(first[:25], abs=1e-6)
    # Restore Pre-Bake Action brings the 49-frame bake back, and its path
    mods.bake.restore_previous_bake(rig)
    assert len(_points(rig.brachiation.com_path)) == 49


def test_show_com_path_off_removes_it(mods, grasp_scene):
    scene, rig, hs = grasp_scene
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    name = rig.brachiation.com_path.name
    rig.brachiation.show_com_path = False
    mods.bake.simulate_and_bake(scene, rig, controller="free")
    assert rig.brachiation.com_path is None and name not in bpy.data.objects
    # nothing baked to draw from (the motion channels deleted by hand): no path, no error
    rig.brachiation.show_com_path = True
    fc = mods.compat.find_fcurve(rig, "location", 0)
    mods.compat.remove_fcurve(rig, fc)
    assert mods.com_path.update_com_path(rig, mods.physics.PrimateParams()) is None
    assert rig.brachiation.com_path is None
