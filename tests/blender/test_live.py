"""Live (issue 10): with ``rig.brachiation.live`` on, ``scene.frame_set(n)`` poses the rig as a
fresh bake of the same curves would (within 1e-9 in the joint coordinates, read back through
the pose); a torque edit at frame m keeps the frames before it and gives a fresh bake's frames
after it; Live off stops updates; no handler is left behind; undo (as far as the bpy module
can exercise it) restores the previous cache's poses; Bake to Keys writes what Simulate and
Bake writes.

Background bpy never runs ``depsgraph_update_post`` (there is no event loop), so these tests
also show that a frame change alone always shows the edited result."""
import bpy
import numpy as np
import pytest

TOL = 1e-9


@pytest.fixture
def live_scene(mods, grasp_scene):
    """The grasp scene with the default torque curves, low level."""
    scene, rig, hs = grasp_scene
    rig.brachiation.controller = 'low'
    mods.torque.add_default_torque_curve(rig, scene.frame_start, 24.0)
    return scene, rig, hs



def _poses(mods, scene, rig, frames):
    out = {}
    for f in frames:
        scene.frame_set(f)
        out[f] = mods.rig.pose_qpos(rig)
    return out


def _fresh_bake_poses(mods, scene, rig, frames):
    """Live off, Simulate and Bake, and the baked poses at ``frames``."""
    live = rig.brachiation.live
    rig.brachiation.live = False
    mods.bake.simulate_and_bake(scene, rig, controller=rig.brachiation.controller)
    poses = _poses(mods, scene, rig, frames)
    mods.bake.restore_previous_bake(rig)     # (back to the unbaked action: no motion keys)
    rig.brachiation.live = live
    return poses


def _assert_same(a, b, frames):
    worst = max(float(np.abs(a[f] - b[f]).max()) for f in frames)
    assert worst <= TOL, f"largest difference {worst:.3e}"


FRAMES = list(range(1, 50))


def test_live_pose_equals_a_fresh_bake(mods, live_scene):
    scene, rig, _hs = live_scene
    live = mods.live
    assert live.handlers_installed() == live.BASE_HANDLERS
    rig.brachiation.live = True
    assert set(live.handlers_installed()) >= {"frame_change_post", "depsgraph_update_post"}
    # jump ahead, scrub back, play forward, jump to the end: every order gives the same poses
    order = [30, 5, 6, 7, 29, 31] + FRAMES + [49, 1, 40]
    seen = {}
    for f in order:
        scene.frame_set(f)
        q = mods.rig.pose_qpos(rig)
        if f in seen:
            assert np.array_equal(q, seen[f])
        seen[f] = q
    st = live.state_of(rig)
    assert st.run.complete and st.run.error is None
    baked = _fresh_bake_poses(mods, scene, rig, FRAMES)
    _assert_same(seen, baked, FRAMES)
    assert np.abs(seen[49] - seen[1]).max() > 0.1     # (it moved)


def test_a_jump_simulates_only_the_missing_frames(mods, live_scene):
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    scene.frame_set(12)
    run = mods.live.state_of(rig).run
    assert 12 <= run.valid < 49                        # not the whole clip
    chunks = run.chunks_run
    scene.frame_set(3)                                 # scrubbing back reads the cache
    assert run.chunks_run == chunks
    assert np.allclose(mods.rig.pose_qpos(rig), run.qpos[2], atol=1e-6)


def test_a_torque_edit_keeps_the_frames_before_and_matches_a_fresh_bake_after(mods, live_scene):
    scene, rig, _hs = live_scene
    live = mods.live
    fc = mods.torque.torque_fcurve(rig, "R")
    fc.auto_smoothing = 'NONE'     # (Continuous Acceleration: one key reshapes the whole curve)
    fc.update()
    rig.brachiation.live = True
    before = _poses(mods, scene, rig, FRAMES)
    kp = fc.keyframe_points
    assert kp[2].handle_left_type == 'AUTO_CLAMPED'
    key_frames = [k.co[0] for k in kp]
    rows_before = mods.live._key_rows(fc)
    kp[4].co[1] += 2.0                                 # edit the last key (frame ~29.8)
    fc.update()                                        # (AUTO handles: its neighbours reshape)
    changed = np.flatnonzero(np.any(mods.live._key_rows(fc) != rows_before, axis=1))
    assert 1 <= changed[0] < 4                         # keys before it got new handles
    c = int(changed[0])
    m = int(np.floor(key_frames[c - 1]))               # the curve is the same up to the key before
    assert m > 1
    st = live.state_of(rig)
    invalidations = st.invalidations
    scene.frame_set(m + 2)                             # one frame change shows the edit
    assert st.invalidations == invalidations + 1
    assert st.run.valid < 49                           # only what was needed is recomputed
    after = _poses(mods, scene, rig, FRAMES)
    untouched = [f for f in FRAMES if f <= m]
    _assert_same(before, after, untouched)
    assert max(float(np.abs(before[f] - after[f]).max()) for f in FRAMES if f > m + 2) > 1e-3
    baked = _fresh_bake_poses(mods, scene, rig, FRAMES)
    _assert_same(after, baked, FRAMES)
    # the first torque step that differs lies after the key before the edited one
    first_changed = min(f for f in FRAMES if np.abs(before[f] - after[f]).max() > 0)
    assert key_frames[c - 1] < first_changed <= key_frames[c] + 1


def test_an_edit_from_the_end_and_a_key_added(mods, live_scene):
    scene, rig, _hs = live_scene
    fc = mods.torque.torque_fcurve(rig, "L")
    fc.auto_smoothing = 'NONE'
    fc.update()
    rig.brachiation.live = True
    before = _poses(mods, scene, rig, FRAMES)
    rows = mods.live._key_rows(fc)
    fc.keyframe_points.insert(40.0, 2.5)               # a new key after the last one
    after = _poses(mods, scene, rig, FRAMES)
    new_rows = mods.live._key_rows(fc)
    c = int(np.flatnonzero(np.any(new_rows[:len(rows)] != rows, axis=1))[0])
    assert c == len(rows) - 1                          # the old last key got a new right handle
    prev_key = rows[c - 1, 0]                          # unchanged up to the key before it
    _assert_same(before, after, [f for f in FRAMES if f <= prev_key])
    assert max(float(np.abs(before[f] - after[f]).max()) for f in FRAMES if f > rows[c, 0]) > 1e-4
    _assert_same(after, _fresh_bake_poses(mods, scene, rig, FRAMES), FRAMES)


def test_continuous_acceleration_reshapes_the_whole_curve(mods, live_scene):
    """With Continuous Acceleration smoothing (the curves' default here) a late key's edit moves
    every handle: the cache is redone from the start, and still equals a fresh bake."""
    scene, rig, _hs = live_scene
    fc = mods.torque.torque_fcurve(rig, "R")
    assert fc.auto_smoothing == 'CONT_ACCEL'
    rig.brachiation.live = True
    before = _poses(mods, scene, rig, FRAMES)
    fc.keyframe_points[4].co[1] += 2.0
    fc.update()
    after = _poses(mods, scene, rig, FRAMES)
    assert np.abs(after[3] - before[3]).max() > 0      # changed from the first segment on
    _assert_same(after, _fresh_bake_poses(mods, scene, rig, FRAMES), FRAMES)


def test_setup_changes_rebuild_the_cache(mods, live_scene):
    """Each change of what read_problem reads rebuilds the cache at the next frame change."""
    scene, rig, hs = live_scene
    rig.brachiation.live = True
    _poses(mods, scene, rig, FRAMES)
    for change in (lambda: setattr(hs[1], "location", (hs[1].location.x + 0.05, 0.0, hs[1].location.z)),
                   lambda: setattr(rig.brachiation.primate, "arm_mass_kg", 0.9),
                   lambda: setattr(rig.brachiation.start, "theta_h_deg", -38.0),
                   lambda: setattr(rig.brachiation.sim, "timestep_s", 0.001),
                   lambda: setattr(rig.brachiation.sim, "integrator", 'Euler'),
                   lambda: setattr(rig.brachiation.primate, "torque_limit_nm", 4.0),
                   lambda: mods.holders.add_holder(scene, 2.7, hs[2].location.z, 0.02),
                   lambda: setattr(hs[2].brachiation_holder, "radius_m", 0.03),
                   lambda: setattr(rig.brachiation, "controller", 'free'),
                   lambda: setattr(scene, "frame_end", 45)):     # (frames after it: its last pose)
        st = mods.live.state_of(rig)
        n = st.invalidations
        change()
        after = _poses(mods, scene, rig, FRAMES)
        assert st.invalidations == n + 1
        _assert_same(after, _fresh_bake_poses(mods, scene, rig, FRAMES), FRAMES)


def test_writing_the_pose_invalidates_nothing(mods, live_scene):
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    _poses(mods, scene, rig, FRAMES)
    st = mods.live.state_of(rig)
    n, chunks = st.invalidations, st.run.chunks_run
    for f in (10, 20, 10):
        scene.frame_set(f)
        mods.live.on_depsgraph_update(scene)            # what a UI session runs after each write
        bpy.context.view_layer.update()
    assert (st.invalidations, st.run.chunks_run) == (n, chunks)


def test_live_off_stops_updates_and_removes_the_handlers(mods, live_scene):
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    scene.frame_set(20)
    posed = mods.rig.pose_qpos(rig)
    rig.brachiation.live = False
    assert mods.live.handlers_installed() == mods.live.BASE_HANDLERS
    assert mods.live.state_of(rig) is None
    scene.frame_set(40)
    assert np.array_equal(mods.rig.pose_qpos(rig), posed)


def test_handlers_follow_files_and_registration(mods, live_scene, tmp_blend, toggle):
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    scene.frame_set(25)
    posed = mods.rig.pose_qpos(rig)
    bpy.ops.wm.save_as_mainfile(filepath=tmp_blend)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)   # no live rigs
    assert mods.live.handlers_installed() == mods.live.BASE_HANDLERS
    bpy.ops.wm.open_mainfile(filepath=tmp_blend)                          # a live rig: back
    assert set(mods.live.handlers_installed()) >= {"frame_change_post", "depsgraph_update_post"}
    scene = bpy.context.scene
    rig = mods.rig.find_rig(scene)
    assert rig.brachiation.live                                           # saved in the .blend
    scene.frame_set(3)
    scene.frame_set(25)
    assert np.abs(mods.rig.pose_qpos(rig) - posed).max() <= TOL
    enable, disable, module = toggle
    disable()
    names = ("frame_change_post", "depsgraph_update_post", "undo_post", "redo_post", "load_post")
    left = [(n, h) for n in names for h in getattr(bpy.app.handlers, n)
            if module in (getattr(h, "__module__", "") or "")]
    assert left == []
    enable()


def test_undo_restores_the_previous_caches_poses(mods, live_scene, tmp_path):
    """Blender's undo of an edit is a memfile step: the main database as it was, read back.  The
    bpy module has no undo stack (see test_persist_undo), so the step is read back the same way:
    the file as it was before the edit."""
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    before = _poses(mods, scene, rig, FRAMES)
    bpy.ops.ed.undo_push(message="before edit")
    real_undo = bpy.ops.ed.undo.poll()
    memfile = str(tmp_path / "undo_memfile.blend")
    if not real_undo:
        bpy.ops.wm.save_as_mainfile(filepath=memfile, copy=True)
    fc = mods.torque.torque_fcurve(rig, "R")
    fc.keyframe_points[1].co[1] -= 3.0
    fc.update()
    edited = _poses(mods, scene, rig, FRAMES)
    assert max(float(np.abs(edited[f] - before[f]).max()) for f in FRAMES) > 1e-3
    if real_undo:
        bpy.ops.ed.undo()
    else:
        bpy.ops.wm.open_mainfile(filepath=memfile)
    scene = bpy.context.scene
    rig = mods.rig.find_rig(scene)
    _assert_same(before, _poses(mods, scene, rig, FRAMES), FRAMES)


def test_undo_post_resyncs_a_stale_cache(mods, live_scene):
    """What undo_post does when undo brings back older curves in the same session: the handler
    finds the curves differ from the cache and re-simulates from there."""
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    before = _poses(mods, scene, rig, FRAMES)
    fc = mods.torque.torque_fcurve(rig, "R")
    old = fc.keyframe_points[3].co[1]
    fc.keyframe_points[3].co[1] = old + 1.5
    fc.update()
    _poses(mods, scene, rig, FRAMES)
    fc.keyframe_points[3].co[1] = old                    # (what the undo step restores)
    fc.update()
    mods.live.on_undo_redo(scene)
    _assert_same(before, {f: mods.rig.pose_qpos(rig) for f in [scene.frame_current]}, [scene.frame_current])
    _assert_same(before, _poses(mods, scene, rig, FRAMES), FRAMES)


def test_a_failed_step_keeps_the_good_frames_and_shows_the_error(mods, live_scene, monkeypatch):
    """A step that fails (here: the simulator reports a divergence from step 300 on, as it would
    for a runaway swing; tests/physics/test_live.py fails a real one with a NaN torque)."""
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    live_run = mods.physics.live.LiveRun
    real_chunk = live_run._chunk

    def failing(self, a, b):
        if b > 300:
            raise mods.physics.SimulationDiverged(a * self.dt, "angular speed 2e3 rad/s exceeds 1e3 rad/s")
        return real_chunk(self, a, b)
    monkeypatch.setattr(live_run, "_chunk", failing)
    scene.frame_set(49)
    line, error = mods.live.status(rig)
    assert error and "exceeds" in error and "frames before stay" in error
    run = mods.live.state_of(rig).run
    good = run.valid
    assert 1 <= good < 49 and run.steps[good - 1] <= 300
    assert np.allclose(mods.rig.pose_qpos(rig), run.qpos[good - 1], atol=1e-6)  # the last good frame
    scene.frame_set(45)
    assert run.valid == good and mods.live.status(rig)[1]      # stopped until the input changes
    monkeypatch.setattr(live_run, "_chunk", real_chunk)
    rig.brachiation.sim.grasp_max_speed_m_s *= 1.01            # an edit: it runs again
    scene.frame_set(49)
    assert mods.live.status(rig)[1] is None and mods.live.state_of(rig).run.complete
    # bad input (no start holder): no cache, the error in the panel, nothing crashes
    rig.brachiation.start.holder = None
    scene.frame_set(10)
    line, error = mods.live.status(rig)
    assert line == "Live: stopped" and "start holder" in error


def test_high_level_is_not_live(mods, live_scene):
    scene, rig, _hs = live_scene
    rig.brachiation.controller = 'high'
    rig.brachiation.live = True
    scene.frame_set(5)
    assert "not 'high'" in mods.live.status(rig)[1]


def test_mid_level_runs_live_and_equals_its_bake(mods, live_scene):
    """The mid-level controller live: frame by frame (forward only; scrubbing back reads the
    cache) it gives the traverse a mid-level bake keys, and a change of its settings starts it
    over; Bake to Keys writes the mid-level bake."""
    scene, rig, _hs = live_scene
    rig.brachiation.controller = 'mid'
    rig.brachiation.live = True
    order = [20, 3] + FRAMES
    seen = {}
    for f in order:
        scene.frame_set(f)
        seen[f] = mods.rig.pose_qpos(rig)
    st = mods.live.state_of(rig)
    assert st.run.error is None and st.run.complete
    assert any(s for s in st.run.state[:st.run.valid])          # the controller's states
    assert "mid-level controller drives it" in mods.live.driven_by(rig)  # the panel says so
    baked = _fresh_bake_poses(mods, scene, rig, FRAMES)
    _assert_same(seen, baked, FRAMES)
    st = mods.live.state_of(rig)
    n = st.invalidations
    rig.brachiation.mid.energy_margin_j += 0.5                  # a controller setting
    again = _poses(mods, scene, rig, FRAMES)
    assert mods.live.state_of(rig).invalidations == n + 1
    _assert_same(again, _fresh_bake_poses(mods, scene, rig, FRAMES), FRAMES)
    bpy.context.view_layer.objects.active = rig
    assert bpy.ops.brachiation.live_bake_to_keys() == {'FINISHED'}
    assert not rig.brachiation.live
    assert mods.bake.has_controller_keys(rig)                   # the mid bake's torque keys
    _assert_same(again, _poses(mods, scene, rig, FRAMES), FRAMES)


def test_ghost_shows_the_previous_cache_until_the_new_one_covers_it(mods, live_scene):
    scene, rig, _hs = live_scene
    rig.brachiation.live = True
    _poses(mods, scene, rig, FRAMES)
    assert mods.live._ghost_object(rig) is None
    old_com = mods.physics.kinematics.com_pos(mods.live.cached_qpos(rig), mods.rig.read_params(rig))
    fc = mods.torque.torque_fcurve(rig, "R")
    fc.keyframe_points[2].co[1] += 2.0
    fc.update()
    scene.frame_set(20)
    ghost = mods.live._ghost_object(rig)
    assert ghost is not None and ghost.hide_render
    pts = np.array([p.co[:] for p in ghost.data.splines[0].points])
    assert len(pts) == 49
    np.testing.assert_allclose(pts[:, [0, 2]], old_com, atol=1e-5)
    scene.frame_set(49)                                   # the new cache covers it: gone
    assert mods.live._ghost_object(rig) is None


@pytest.mark.parametrize("controller", ["low", "free"])
def test_bake_to_keys_writes_what_simulate_and_bake_writes(mods, live_scene, controller):
    scene, rig, _hs = live_scene
    rig.brachiation.controller = controller
    rig.brachiation.live = True
    scene.frame_set(10)
    live_poses = _poses(mods, scene, rig, FRAMES)
    bpy.context.view_layer.objects.active = rig
    assert 'UNDO' in bpy.types.BRACHIATION_OT_live_bake_to_keys.bl_options  # one undo step
    assert bpy.ops.brachiation.live_bake_to_keys() == {'FINISHED'}
    assert not rig.brachiation.live and mods.live.handlers_installed() == mods.live.BASE_HANDLERS

    def written():
        curves = {(fc.data_path, fc.array_index): mods.fcurve_io.keys_snapshot(fc).tobytes()
                  for fc in mods.compat.fcurves_of(rig)}
        return curves, sorted((m.name, m.frame) for m in scene.timeline_markers)
    from_live = written()
    assert any(p.startswith("brachiation.out.") for p, _ in from_live[0])
    if controller == "free":
        assert from_live[1]                               # the grasp's markers
    _assert_same(live_poses, _poses(mods, scene, rig, FRAMES), FRAMES)
    mods.bake.simulate_and_bake(scene, rig, controller=controller)
    assert written() == from_live


def test_the_sidebar_shows_the_toggle_the_cache_and_the_error(mods, live_scene, draw_panel):
    scene, rig, _hs = live_scene
    bpy.context.view_layer.objects.active = rig
    log = draw_panel("BRACHIATION_PT_bake")
    assert "live" in log and "brachiation.live_bake_to_keys" not in log
    rig.brachiation.live = True
    scene.frame_set(20)
    log = draw_panel("BRACHIATION_PT_bake")
    assert "brachiation.live_bake_to_keys" in log
    assert any(str(t).startswith("Live: ") and "frames cached" in str(t) for t in log)
    assert "The torque curves drive it" in [str(t) for t in log]   # what the pose follows
    rig.brachiation.start.holder = None                 # bad input: the error line
    scene.frame_set(21)
    log = draw_panel("BRACHIATION_PT_bake")
    assert any("start holder" in str(t) for t in log)


def test_a_long_resimulation_after_an_edit_waits_for_the_debounce_timer(mods, live_scene):
    """The depsgraph handler re-poses at once when little is missing, else on one timer (which
    the bpy module never runs: the test calls it); a frame change never waits for it."""
    scene, rig, _hs = live_scene
    live = mods.live
    fc = mods.torque.torque_fcurve(rig, "R")
    fc.auto_smoothing = 'NONE'
    fc.update()
    rig.brachiation.live = True
    scene.frame_set(49)
    fc.keyframe_points[1].co[1] += 2.0                   # early edit, current frame at the end
    fc.update()
    posed = mods.rig.pose_qpos(rig)
    live.on_depsgraph_update(scene)
    assert bpy.app.timers.is_registered(live._debounced_pose)
    assert np.array_equal(mods.rig.pose_qpos(rig), posed)       # not yet re-posed
    live._debounced_pose()
    bpy.app.timers.unregister(live._debounced_pose)
    edited = mods.rig.pose_qpos(rig)
    assert np.abs(edited - posed).max() > 1e-3
    fc.keyframe_points[1].co[1] -= 2.0                   # again, and a frame change right away
    fc.update()
    live.on_depsgraph_update(scene)
    scene.frame_set(49)
    assert np.abs(mods.rig.pose_qpos(rig) - edited).max() > 1e-3
    rig.brachiation.live = False                         # Live off: no timer left either
    assert not bpy.app.timers.is_registered(live._debounced_pose)
    rig.brachiation.live = True
    scene.frame_set(20)
    fc.keyframe_points[1].co[1] += 0.5                   # near the current frame: at once
    fc.update()
    before = mods.rig.pose_qpos(rig)
    live.on_depsgraph_update(scene)
    assert not bpy.app.timers.is_registered(live._debounced_pose)
    assert np.abs(mods.rig.pose_qpos(rig) - before).max() > 1e-4


def test_render_animation_gives_the_frames_playback_and_a_bake_give(mods, live_scene, tmp_path):
    """Rendering the animation (Workbench, tiny) with Live on gives the same images as rendering
    the baked keys: the renderer sees the live pose of every frame."""
    scene, rig, _hs = live_scene
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = (0.4, -4.0, -0.6)
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.render.resolution_x, scene.render.resolution_y = 48, 32
    scene.render.image_settings.file_format = 'PNG'
    scene.frame_step = 16                                 # frames 1, 17, 33, 49

    def render(tag):
        scene.render.filepath = str(tmp_path / f"{tag}_")
        assert bpy.ops.render.render(animation=True) == {'FINISHED'}
        out = {}
        for f in (1, 17, 33, 49):
            img = bpy.data.images.load(str(tmp_path / f"{tag}_{f:04d}.png"))
            px = np.empty(len(img.pixels), dtype=np.float32)
            img.pixels.foreach_get(px)
            out[f] = px
            bpy.data.images.remove(img)
        return out
    rig.brachiation.live = True
    live_imgs = render("live")
    assert mods.live.state_of(rig).run.valid == 49
    rig.brachiation.live = False
    mods.bake.simulate_and_bake(scene, rig, controller="low")
    baked_imgs = render("baked")
    for f in live_imgs:
        assert np.array_equal(live_imgs[f], baked_imgs[f]), f
    assert not np.array_equal(live_imgs[17], live_imgs[33])   # (the rig moved between them)


def test_undo_redo_install_or_remove_the_handlers_as_the_restored_data_says(mods, live_scene):
    """An undo step restores ``live`` without its update callback: undo_post (installed with the
    extension) installs the live handlers when the restored data has a live rig and removes them
    when it has none."""
    scene, rig, _hs = live_scene
    live = mods.live
    rig.brachiation.live = True
    scene.frame_set(30)
    posed = mods.rig.pose_qpos(rig)
    live.uninstall()                    # as after toggling Live off, then undoing that toggle
    scene.frame_set(1)
    live.on_undo_redo(scene)
    assert set(live.handlers_installed()) >= {"frame_change_post", "depsgraph_update_post"}
    scene.frame_set(30)
    assert np.array_equal(mods.rig.pose_qpos(rig), posed)
    live.install()
    for name, fn in live._base_handlers():
        assert fn in getattr(bpy.app.handlers, name)
    rig.brachiation.live = False
    live.install()                      # as after undoing "Live on": data says off
    live.on_undo_redo(scene)
    assert live.handlers_installed() == live.BASE_HANDLERS
