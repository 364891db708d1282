"""Panels draw without errors (through a recording layout, conftest.RecordingLayout: background
bpy has no editor areas)."""
import bpy

PANELS = ("BRACHIATION_PT_main", "BRACHIATION_PT_parameters", "BRACHIATION_PT_torque",
          "BRACHIATION_PT_bake", "BRACHIATION_PT_results")


def _draw_all(draw_panel):
    log = []
    for name in PANELS:
        got = draw_panel(name)
        log += [f"hidden {name}"] if got is None else got
    return log


def test_panels_draw_empty_and_baked(mods, grasp_scene, draw_panel):
    log = _draw_all(draw_panel)
    assert "brachiation.add_primate" in log
    scene, rig, hs = grasp_scene
    bpy.context.view_layer.objects.active = rig
    log = _draw_all(draw_panel)
    assert "Not baked yet" in log
    assert "brachiation.simulate_bake" in log
    assert "brachiation.resimulate_from_frame" in log
    mods.bake.simulate_and_bake(scene, rig, "free")
    log = _draw_all(draw_panel)
    assert any(str(t).startswith("Smallest D_gt") for t in log)
    assert "kinetic_energy_j" in log and "torque_nm" in log


def test_add_menu_entries(mods, draw_panel):
    class Menu:
        layout = draw_panel.Layout()

    mods.operators.build.menu_add(Menu(), bpy.context)
    assert "brachiation.add_primate" in Menu.layout.log
    assert "brachiation.add_holders" in Menu.layout.log


def test_results_list_the_events_and_jump_to_them(mods, grasp_scene, draw_panel):
    """The Results panel lists the bake's events (the same as the markers and REPORT.json);
    selecting one moves the timeline to its frame; a row draws its palm speed and cost."""
    scene, rig, hs = grasp_scene
    bpy.context.view_layer.objects.active = rig
    result = mods.bake.simulate_and_bake(scene, rig, "free")
    r = rig.brachiation.results
    events = result.trajectory.events
    assert len(r.events) == len(events) == r.event_count >= 2
    for item, e in zip(r.events, events):
        assert (item.kind, item.hand, item.holder) == (e.type, e.hand, e.holder)
        assert item.frame == mods.bake.event_frame(e, 1, 24.0)
        assert abs(item.palm_speed_m_s - e.palm_speed_m_s) < 1e-6
        assert abs(item.kinetic_energy_lost_j - e.kinetic_energy_lost_j) < 1e-6
    assert sorted((f"{i.kind} {i.hand}->{i.holder}", i.frame) for i in r.events) == \
        sorted((m.name, m.frame) for m in scene.timeline_markers)
    grasp = next(i for i, item in enumerate(r.events) if item.kind == "grasp")
    scene.frame_set(1)
    r.active_event = grasp
    assert scene.frame_current == r.events[grasp].frame > 1
    assert "events" in _draw_all(draw_panel)
    rows = draw_panel.Layout()
    ul = bpy.types.BRACHIATION_UL_events
    ul.draw_item(None, bpy.context, rows, r, r.events[grasp], 0, r, "active_event")
    assert "grasp R->1" in rows.log
    assert any(t.endswith(" J") and "m/s" in t for t in rows.log), rows.log
    # a re-bake replaces the list
    rig.brachiation.use_scene_range = False
    rig.brachiation.frame_start, rig.brachiation.frame_end = 1, 12  # before the grasp
    mods.bake.simulate_and_bake(scene, rig, "free")
    assert len(r.events) == 0 and r.event_count == 0
