"""Live (issue 10) for a mid-level rig whose torque keys come from a Sparse Keys bake: unedited,
the live pose is the bake; after an edit of a torque key, ``scene.frame_set(n)`` gives the pose
*Re-simulate from First Edit* computes for that edit (the bake's before the resume key, the
animator's curves, then the controller taking back over), to the bit in the cached states; a
second edit invalidates from its own first affected frame; Bake Live to Keys writes what
Re-simulate from First Edit writes; Live off stops updates; no handler is left after
unregister.

The Sparse Keys bake is made once (a 3-holder row, 10 s clip) and saved; each test opens it (the
bake's run stays in memory under the token its action holds, as in a session)."""
import importlib

import bpy
import numpy as np
import pytest

MODULE = "bl_ext.dev.brachiation"
FPS = 24
ROW = [(0.0, 2.0), (0.9, 2.0), (1.8, 2.0)]


def _m(name):
    return importlib.import_module(f"{MODULE}.brachiation_addon.{name}")


@pytest.fixture(scope="module")
def sparse_blend(tmp_path_factory):
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, 1 + 10 * FPS
    ph = importlib.import_module(f"{MODULE}.physics")
    for x, z in ROW:
        _m("holders").add_holder(scene, x, z, 0.02)
    rig = _m("rig").build_primate(scene, ph.PrimateParams())
    rig.brachiation.start.theta_h_deg = -50.0
    rig.brachiation.start.shoulder_R_deg = 120.0
    rig.brachiation.controller = 'mid'
    rig.brachiation.mid.settle_s = 0.3
    rig.brachiation.mid.sparse_keys = True
    result = _m("bake").simulate_and_bake(scene, rig, "mid")
    assert result.summary["holders_reached"] == [1, 2]
    path = str(tmp_path_factory.mktemp("live_handback") / "sparse.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    return path


@pytest.fixture
def sparse(mods, sparse_blend):
    bpy.ops.wm.open_mainfile(filepath=sparse_blend)
    scene = bpy.context.scene
    rig = mods.rig.find_rig(scene)
    bake = mods.handback_bake._CACHE[mods.handback_bake.token_of(rig)][0]
    bpy.context.view_layer.objects.active = rig
    return scene, rig, bake



def _reference(mods, scene, rig):
    """What Re-simulate from First Edit computes for the rig's curves now (not written): its
    trajectory, frames (cache indices) and torque source."""
    frame = mods.bake.first_edited_frame(scene, rig)
    traj, problem, frames, source = mods.bake.simulate_run(scene, rig, "handback", resume_frame=frame)
    return traj, (frames - problem.frame_start).astype(int), source


def _assert_cache_is(run, bake, ref):
    """Cache = the bake before the re-simulation's first frame, the re-simulation from it: qpos
    and qvel to the bit."""
    traj, j, _source = ref
    assert np.array_equal(j, np.arange(j[0], j[0] + j.size))
    assert run.error is None and run.valid == j[-1] + 1   # (the cache and the reference end together)
    n = run.valid - j[0]
    np.testing.assert_array_equal(run.qpos[:j[0]], bake.trajectory.qpos[:j[0]])
    np.testing.assert_array_equal(run.qpos[j[0]:j[0] + n], traj.qpos[:n])
    np.testing.assert_array_equal(run.qvel[j[0]:j[0] + n], traj.qvel[:n])


#: the edited key: this long after the first grasp (the first grasp at 0.75 s, the second at
#: 5.08 s; a late edit keeps the re-simulations, and the tests, short)
AFTER_S = 2.3


def _edit_after_first_grasp(mods, rig, bake, hand="R", add=1.0, after_s=AFTER_S, key=None):
    g1 = bake.trajectory.grasp_events()[0].time_s
    if key is None:
        key = int(np.flatnonzero(bake.key_times_s > g1 + after_s)[0])
    mods.refine.apply_refine(rig, [{"hand": hand, "key": key, "add_nm": add}], 1, FPS)
    return key


def test_live_is_the_bake_then_the_handback_of_an_edit(mods, sparse):
    scene, rig, bake = sparse
    live = mods.live
    rig.brachiation.live = True
    for f in (40, 3, 100):
        scene.frame_set(f)
    st = live.state_of(rig)
    run = st.run
    assert isinstance(run, mods.physics.live.LiveHandback) and run.setup is None
    assert run.chunks_run == 0                          # unedited: the bake's frames, no physics
    n = len(bake.trajectory.time_s)
    np.testing.assert_array_equal(run.qpos[:n], bake.trajectory.qpos)
    assert "Sparse Keys bake" in live.driven_by(rig)
    # an edit after the first grasp; the current frame after it
    k = _edit_after_first_grasp(mods, rig, bake)
    key_frame = 1 + bake.key_times_s[k] * FPS
    m = int(key_frame) + 20
    scene.frame_set(m)
    assert st.invalidations == 1 and run.setup is not None
    assert m - 1 < run.valid < 200                      # only what was needed is simulated
    resume = run.setup.k_r
    assert run.setup.resume_key == k - 1
    kept = int(np.searchsorted(run.steps, resume, side="right"))
    np.testing.assert_array_equal(run.qpos[:kept], bake.trajectory.qpos[:kept])
    posed = mods.rig.pose_qpos(rig)
    chunks = run.chunks_run
    scene.frame_set(10)                                 # scrubbing back reads the cache
    scene.frame_set(m)
    assert run.chunks_run == chunks and np.array_equal(mods.rig.pose_qpos(rig), posed)
    scene.frame_set(scene.frame_end)
    ref = _reference(mods, scene, rig)
    _assert_cache_is(run, bake, ref)
    # the status line says what drives the pose, the hand-back frame as the marker's
    hb = next(t for t, label in ref[2].transitions if label == "hand-back")
    rep = ref[2].report                                  # (the Results panel's frames)
    line = live.driven_by(rig)
    assert line == live.DRIVEN_BY_HANDBACK["edited"].format(
        resume=round(rep["resume_frame"]), handback=int(1 + round(hb * FPS))), line
    assert round(rep["handback_frame"]) == int(1 + round(hb * FPS))
    # the edit changed the motion after the hand-back
    j = int(1 + hb * FPS) + 10
    assert np.abs(run.qpos[j] - bake.trajectory.qpos[j]).max() > 1e-4
    # a second edit, later (after the first edit's hand-back): kept up to its first affected step
    k_h = run.setup.k_h
    before = run.qpos[:run.valid].copy()
    k2 = run.setup.handback_key + 2
    _edit_after_first_grasp(mods, rig, bake, hand="L", add=-0.5, key=k2)
    live.sync(scene, rig)
    first = int(np.searchsorted(run.steps, k_h, side="right"))
    assert st.invalidations == 2 and run.valid == first
    np.testing.assert_array_equal(run.qpos[:first], before[:first])
    scene.frame_set(scene.frame_end)
    _assert_cache_is(run, bake, _reference(mods, scene, rig))
    assert run.recomputed[1] == 0
    # Live off stops updates: the rig's keys (the bake's motion) pose it again
    j = m - 1
    live_pose = run.qpos[j].copy()
    rig.brachiation.live = False
    assert live.state_of(rig) is None and live.handlers_installed() == live.BASE_HANDLERS
    scene.frame_set(m + 1)
    scene.frame_set(m)
    keyed = mods.rig.pose_qpos(rig)
    assert np.abs(keyed - bake.trajectory.qpos[j]).max() < 1e-5      # (float32 keys)
    assert np.abs(keyed - live_pose).max() > 1e-4


def test_bake_live_to_keys_writes_what_resimulate_from_first_edit_writes(mods, sparse, tmp_path, toggle):
    scene, rig, bake = sparse
    _edit_after_first_grasp(mods, rig, bake)
    edited_file = str(tmp_path / "edited.blend")
    bpy.ops.wm.save_as_mainfile(filepath=edited_file, copy=True)
    rig.brachiation.live = True
    scene.frame_set(scene.frame_end)
    live_poses = {}
    for f in range(1, scene.frame_end + 1, 7):
        scene.frame_set(f)
        live_poses[f] = mods.rig.pose_qpos(rig)
    assert 'UNDO' in bpy.types.BRACHIATION_OT_live_bake_to_keys.bl_options  # one undo step
    assert bpy.ops.brachiation.live_bake_to_keys() == {'FINISHED'}
    assert not rig.brachiation.live and mods.live.handlers_installed() == mods.live.BASE_HANDLERS
    assert rig.brachiation.results.controller == "handback"

    def written():
        rig = mods.rig.find_rig(bpy.context.scene)
        curves = {(fc.data_path, fc.array_index): mods.fcurve_io.keys_snapshot(fc).tobytes()
                  for fc in mods.compat.fcurves_of(rig)}
        return curves, sorted((m.name, m.frame) for m in bpy.context.scene.timeline_markers)
    from_live = written()
    assert any(p.startswith("brachiation.out.torque_") for p, _ in from_live[0])
    assert any(name == "hand-back" for name, _ in from_live[1])
    worst = max(float(np.abs(mods.rig.pose_qpos(rig) - live_poses[f]).max())
                for f in live_poses if scene.frame_set(f) is None)
    assert worst <= 1e-9, worst                          # the keys pose the rig as Live did
    # the same edit, Re-simulate from First Edit
    bpy.ops.wm.open_mainfile(filepath=edited_file)
    rig = mods.rig.find_rig(bpy.context.scene)
    rig.brachiation.live = False
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.brachiation.resimulate_from_edit() == {'FINISHED'}
    assert written() == from_live
    # no handler left after unregister
    rig.brachiation.live = True
    bpy.context.scene.frame_set(30)
    enable, disable, module = toggle
    disable()
    names = ("frame_change_post", "depsgraph_update_post", "undo_post", "redo_post", "load_post")
    assert [(n, h) for n in names for h in getattr(bpy.app.handlers, n)
            if module in (getattr(h, "__module__", "") or "")] == []
    enable()


def test_an_undone_edit_gives_the_bake_back_and_a_moved_key_is_refused(mods, sparse, draw_panel):
    scene, rig, bake = sparse
    live = mods.live
    rig.brachiation.live = True
    scene.frame_set(2)
    fc = mods.torque.torque_fcurve(rig, "R")
    saved = [(tuple(k.co), tuple(k.handle_left), tuple(k.handle_right)) for k in fc.keyframe_points]
    k = _edit_after_first_grasp(mods, rig, bake)
    m = int(1 + bake.key_times_s[k] * FPS) + 3
    scene.frame_set(m)
    run = live.state_of(rig).run
    assert run.setup is not None
    assert np.abs(run.qpos[m - 1] - bake.trajectory.qpos[m - 1]).max() > 0
    log = [str(t) for t in draw_panel("BRACHIATION_PT_bake")]      # the sidebar says it
    assert live.driven_by(rig) in log and live.driven_by(rig).startswith("Your edited curves from frame")
    for kp, (co, hl, hr) in zip(fc.keyframe_points, saved):   # (what the undo step restores)
        kp.co, kp.handle_left, kp.handle_right = co, hl, hr
    fc.update()
    live.on_undo_redo(scene)
    run = live.state_of(rig).run
    assert run.setup is None and run.valid == len(bake.trajectory.time_s)
    np.testing.assert_array_equal(run.qpos[:run.valid], bake.trajectory.qpos)
    assert "Sparse Keys bake" in live.driven_by(rig)
    fc.keyframe_points[k].co[0] += 2.0                  # a key moved in time: refused, said so
    fc.update()
    scene.frame_set(m + 1)
    line, error = live.status(rig)
    assert line == "Live: stopped" and "moved in time" in error


def test_a_dense_mid_bake_keeps_the_controller_live(mods, sparse):
    """Without the Sparse Keys bake's token (a dense bake deletes it), the controller runs live
    as before, and the status line says edits play with Low level."""
    scene, rig, _bake = sparse
    action = mods.compat.action_of(rig)
    del action[mods.handback_bake.TOKEN_KEY]
    rig.brachiation.live = True
    scene.frame_set(5)
    assert isinstance(mods.live.state_of(rig).run, mods.physics.live.LiveClosedLoop)
    assert "edited curves play with Low level" in mods.live.driven_by(rig)


def test_a_bake_not_in_memory_is_run_again(mods, sparse):
    """As after reopening the file in a new session: the token's run is not in memory; Live runs
    the Sparse Keys bake again (as Re-simulate from First Edit does), checks it made these keys,
    and poses from it (the same frames: the bake is deterministic)."""
    scene, rig, bake = sparse
    hb = mods.handback_bake
    token = hb.token_of(rig)
    del hb._CACHE[token]
    rig.brachiation.live = True
    scene.frame_set(20)
    run = mods.live.state_of(rig).run
    assert isinstance(run, mods.physics.live.LiveHandback) and run.bake is not bake
    np.testing.assert_array_equal(run.qpos[:run.valid], bake.trajectory.qpos)
    assert hb._CACHE[token][0] is run.bake             # found next time


def test_an_edit_poses_its_stretch_at_once_and_the_timer_fills_the_cache(mods, sparse):
    """The depsgraph handler after an edit, the current frame on the edited key (inside the
    animator's stretch): the rig shows the open-loop preview at once, the run is left to the
    debounce timer; the timer's run gives that frame the same state, to the bit, and the same
    pose, as a headless frame_set of the same edit does."""
    scene, rig, bake = sparse
    live = mods.live
    rig.brachiation.live = True
    k = int(np.flatnonzero(bake.key_times_s > bake.trajectory.grasp_events()[0].time_s + AFTER_S)[0])
    m = int(round(1 + bake.key_times_s[k] * FPS))
    scene.frame_set(m)
    run = live.state_of(rig).run
    _edit_after_first_grasp(mods, rig, bake, key=k)
    live.on_depsgraph_update(scene)
    j = m - 1
    assert run.setup is not None and run.valid <= j           # the run has not reached the frame
    assert bpy.app.timers.is_registered(live._debounced_pose)
    shown = mods.rig.pose_qpos(rig)
    preview = run.preview_qpos(j)
    assert np.abs(preview - bake.trajectory.qpos[j]).max() > 1e-4  # (the edit moved this frame)
    live._debounced_pose()
    bpy.app.timers.unregister(live._debounced_pose)
    assert run.valid > j
    np.testing.assert_array_equal(run.qpos[j], preview)
    np.testing.assert_array_equal(mods.rig.pose_qpos(rig), shown)
    scene.frame_set(scene.frame_end)
    _assert_cache_is(run, bake, _reference(mods, scene, rig))
