"""The high-level bake (issue 5, Blender side): the optimiser's curves baked as editable torque
keys with the motion, states and markers; the modal operator's progress and cancel (driven
from the test: background bpy has no event loop); H-L with a refinement file; the headless
``--controller high`` / ``high-low`` paths.

One forward swing keeps these fast: the paper's single swing (the demo scene's start: left hand
on holder 0, theta_h -40 deg, at rest; holder 1 0.9 m ahead at the same height), the default
search otherwise; seed 0 grasps holder 1 in about 3-5 s.
"""
import json
import os
import pathlib
import time
import types

import bpy
import numpy as np
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
FPS = 24
#: The optimiser's default search with one forward swing (5 of 5 seeds grasp in 4-6 s on an idle
#: 2-core machine).  A smaller search (population 8, 6 generations) grasped on one machine and
#: on none of 5 seeds on another: the rollouts are chaotic enough that a search must not be
#: sized to pass on one machine's floating-point rounding.
SMALL = dict(max_forward_swings=1, time_budget_s=120.0, swing_retries=2)


def _configure(rig, **over):
    h = rig.brachiation.high
    for name, value in {**SMALL, "seed": 0, "threads": 2, **over}.items():
        setattr(h, name, value)
    rig.brachiation.controller = 'high'


@pytest.fixture
def high_scene(mods, empty_scene):
    """The single-swing setup as a scene: holders (0, 0) and (0.9, 0), the default rig (left
    hand on holder 0 at theta_h -40 deg), frames 1..73 (3 s), high level with a small budget."""
    scene = empty_scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, 1 + 3 * FPS
    mods.holders.add_holder(scene, 0.0, 0.0, 0.02)
    mods.holders.add_holder(scene, 0.9, 0.0, 0.02)
    rig = mods.rig.build_primate(scene, mods.physics.PrimateParams())
    _configure(rig)
    return scene, rig


def _scene_state(mods, scene, rig):
    """Everything a bake could write: every F-curve's keys and handles, markers, the actions."""
    action = mods.compat.action_of(rig)
    curves = {}
    for fc in (mods.compat.fcurves_of(rig) if action is not None else []):
        curves[(fc.data_path, fc.array_index)] = mods.fcurve_io.keys_snapshot(fc).tobytes()
    return {"action": action.name if action else None,
            "actions": sorted(a.name for a in bpy.data.actions),
            "curves": curves,
            "markers": sorted((m.name, m.frame) for m in scene.timeline_markers),
            "results": rig.brachiation.results.has_results,
            "previous": rig.brachiation.previous_action.name if rig.brachiation.previous_action else None}


def test_high_bake_writes_keys_states_and_grasps_within_constraints(mods, high_scene):
    scene, rig = high_scene
    mods.torque.add_default_torque_curve(rig, scene.frame_start, FPS)  # the animator's keys
    result = mods.bake.simulate_and_bake(scene, rig, "high")
    s, high = result.summary, result.high
    r = high.result
    assert r.success, r.message
    assert s["holders_reached"] == [1] and s["grasp_success"]
    # grasps within the constraints: palm speed, joint-speed cap, torque limit, no stops
    params = result.problem.params
    assert r.constraints["feasible"], r.constraints
    g = [e for e in result.trajectory.events if e.type == "grasp"]
    assert len(g) == 1 and g[0].palm_speed_m_s <= result.problem.settings.grasp_max_speed_m_s
    assert np.abs(result.trajectory.torque_nm).max() <= params.torque_limit_nm + 1e-9
    # keys: the optimiser's, FREE Bezier handles, reproducing its curve at every physics step
    keys = r.keys
    free = bpy.types.Keyframe.bl_rna.properties["handle_left_type"].enum_items["FREE"].value
    dt = result.problem.settings.timestep_s
    steps = np.arange(int(round(s["frame_end"] / FPS / dt))) * dt
    sampled = mods.torque.sample_torque(rig, steps, scene.frame_start, FPS).torques_nm
    np.testing.assert_allclose(sampled, keys(steps), atol=2e-3)
    for hand in ("L", "R"):
        fc = mods.torque.torque_fcurve(rig, hand)
        assert len(fc.keyframe_points) == keys.times_s.size
        assert all(kp.handle_left_type == 'FREE' and kp.interpolation == 'BEZIER'
                   for kp in fc.keyframe_points)
        assert free is not None
    # the animator's default torque keys are recoverable: stash and torque backup
    assert result.overwritten and rig.brachiation.torque_backup is not None
    # motion and outputs up to the optimiser's end, states by name, state markers
    assert s["frame_end"] == int(result.frames[-1]) and s["frame_end"] < scene.frame_end
    assert mods.compat.find_fcurve(rig, "location", 0) is not None
    code = mods.compat.find_fcurve(rig, "brachiation.out.state_code", 0)
    assert code is not None and len(code.keyframe_points) > 0
    names = {m.name for m in scene.timeline_markers}
    assert {"SFD", "SFU", "GRP", "HANG"} <= names and any(n.startswith("grasp") for n in names)
    assert rig.brachiation.results.controller == "high"
    assert rig.brachiation.results.optimiser_evaluations == r.evaluations > 0
    # the low-level re-simulation of the unedited keys (H-L) grasps the same holder
    low = mods.bake.simulate_and_bake(scene, rig, "low", frame_end=s["frame_end"])
    assert low.summary["holders_reached"] == [1]


def _stub_operator():
    reports = []
    op = types.SimpleNamespace(report=lambda level, text: reports.append((set(level), text)))
    return op, reports


def _event(kind, value='NOTHING'):
    return types.SimpleNamespace(type=kind, value=value)


def test_modal_high_bake_progress_then_cancel_leaves_the_scene_unchanged(mods, high_scene):
    """Drive the operator's modal functions (start, timer steps, Esc) as Blender would; the
    background module has no window, so no timer is registered and the test sends the events."""
    op_bake = mods.operators.bake
    scene, rig = high_scene
    mods.torque.add_default_torque_curve(rig, scene.frame_start, FPS)
    _configure(rig, time_budget_s=60.0, max_generations=40, grp_max_generations=60)
    before = _scene_state(mods, scene, rig)
    default_keys = mods.fcurve_io.keys_snapshot(mods.torque.torque_fcurve(rig, "L")).tobytes()
    job = mods.highlevel_job.HighLevelJob(scene, rig)
    op, reports = _stub_operator()
    assert op_bake.modal_start(op, bpy.context, job) == {'RUNNING_MODAL'}
    # timer events while the optimiser runs: progress with the state and objective
    deadline = time.time() + 30
    while job.generations < 3 and time.time() < deadline:
        assert op_bake.modal_step(op, bpy.context, _event('TIMER')) == {'RUNNING_MODAL'}
        time.sleep(0.05)
    text = job.status_text()
    assert "generation" in text and "best objective" in text and "Esc" in text
    assert job.latest[0] in ("SFD", "SFU", "GRP", "SBD", "SBU")
    assert op_bake.modal_step(op, bpy.context, _event('MOUSEMOVE')) == {'PASS_THROUGH'}
    # while it runs, the operators that write this rig's keys are disabled
    bpy.context.view_layer.objects.active = rig
    assert op_bake.busy(rig)
    assert not bpy.ops.brachiation.simulate_bake.poll()
    t_esc = time.perf_counter()
    assert op_bake.modal_step(op, bpy.context, _event('ESC', 'PRESS')) == {'CANCELLED'}
    latency = time.perf_counter() - t_esc
    print(f"\nhigh-level cancel: {job.generations} generations ran; Esc returned after "
          f"{1000 * latency:.0f} ms; status: {text}")
    assert latency < 10.0  # the flag is checked once per generation
    assert not job.thread.is_alive() and job.run.result is None
    assert any("cancelled" in t for _, t in reports)
    assert not op_bake.busy(rig) and rig.session_uid not in op_bake.RUNNING
    assert bpy.ops.brachiation.simulate_bake.poll()
    # nothing written: same keys, markers, actions, results as before
    assert _scene_state(mods, scene, rig) == before
    assert mods.fcurve_io.keys_snapshot(mods.torque.torque_fcurve(rig, "L")).tobytes() == default_keys
    assert not any(m.name in ("SFD", "GRP") for m in scene.timeline_markers)
    assert mods.compat.find_fcurve(rig, "location", 0) is None


def _run_to_the_end(op_bake, op, timeout_s=60.0):
    """Send timer events until the modal bake ends; its last status."""
    status = {'RUNNING_MODAL'}
    deadline = time.time() + timeout_s
    while status == {'RUNNING_MODAL'} and time.time() < deadline:
        time.sleep(0.1)
        status = op_bake.modal_step(op, bpy.context, _event('TIMER'))
    return status


def test_modal_high_bake_finishes_and_bakes(mods, high_scene):
    op_bake = mods.operators.bake
    scene, rig = high_scene
    job = mods.highlevel_job.HighLevelJob(scene, rig)
    op, reports = _stub_operator()
    op_bake.modal_start(op, bpy.context, job)
    assert mods.compat.find_fcurve(rig, "location", 0) is None  # nothing until it finishes
    status = _run_to_the_end(op_bake, op)
    assert status == {'FINISHED'}, reports
    assert any("High level: holders 1 grasped" in t for _, t in reports), reports
    assert len(mods.torque.torque_fcurve(rig, "L").keyframe_points) > 3
    assert rig.brachiation.results.holders_reached == 1


def test_modal_high_bake_follows_a_renamed_rig(mods, high_scene):
    """The rig is tracked by identity: renamed while the optimiser runs, it stays busy (no second
    bake can start on it) and receives the result; a new rig given the old name gets nothing."""
    op_bake = mods.operators.bake
    scene, rig = high_scene
    # (the impostor is built before the optimiser's thread starts: only renames happen meanwhile)
    impostor = mods.rig.build_primate(scene, mods.physics.PrimateParams(), name="Other")
    job = mods.highlevel_job.HighLevelJob(scene, rig)
    op, reports = _stub_operator()
    op_bake.modal_start(op, bpy.context, job)
    rig.name = "Renamed"
    impostor.name = "Brachiator"
    assert impostor.name == "Brachiator" and rig.name == "Renamed"
    bpy.context.view_layer.objects.active = rig
    assert op_bake.busy(rig) and not bpy.ops.brachiation.simulate_bake.poll()
    assert not op_bake.busy(impostor)
    status = _run_to_the_end(op_bake, op)
    assert status == {'FINISHED'}, reports
    assert rig.brachiation.results.holders_reached == 1
    assert len(mods.torque.torque_fcurve(rig, "L").keyframe_points) > 3
    assert not impostor.brachiation.results.has_results
    assert mods.torque.torque_fcurve(impostor, "L") is None
    assert not op_bake.busy(rig)


def test_modal_high_bake_of_a_deleted_rig_bakes_nothing(mods, high_scene):
    op_bake = mods.operators.bake
    scene, rig = high_scene
    job = mods.highlevel_job.HighLevelJob(scene, rig)
    op, reports = _stub_operator()
    op_bake.modal_start(op, bpy.context, job)
    bpy.data.objects.remove(rig)
    status = _run_to_the_end(op_bake, op)
    assert status == {'CANCELLED'}
    errors = [t for level, t in reports if 'ERROR' in level]
    assert errors and "was deleted" in errors[0] and "nothing was baked" in errors[0], reports


def test_modal_high_bake_refuses_a_scene_changed_meanwhile(mods, high_scene):
    """The sidebar stays usable while the optimiser runs; if the animator moves a holder (or
    changes a parameter) meanwhile, the result no longer fits the scene: nothing is baked and
    the error names the change."""
    op_bake = mods.operators.bake
    scene, rig = high_scene
    before = _scene_state(mods, scene, rig)
    job = mods.highlevel_job.HighLevelJob(scene, rig)
    op, reports = _stub_operator()
    op_bake.modal_start(op, bpy.context, job)
    holder = mods.holders.find_holders(scene)[1]
    holder.location.x += 0.05
    status = _run_to_the_end(op_bake, op)
    assert status == {'CANCELLED'}, reports
    errors = [t for level, t in reports if 'ERROR' in level]
    assert errors and "holder 1 moved" in errors[0] and "nothing was baked" in errors[0], reports
    assert _scene_state(mods, scene, rig) == before
    # what else is named: parameters, frame range, holders added
    p0 = mods.problem.read_problem(scene, rig)
    rig.brachiation.primate.arm_mass_kg += 0.1
    scene.frame_end += 10
    mods.holders.add_holder(scene, 2.0, 0.0, 0.02)
    changed = mods.problem.problem_changes(p0, mods.problem.read_problem(scene, rig))
    assert changed[0].startswith("holders added or removed (2 -> 3)")
    assert "the primate's parameters" in changed and any(c.startswith("the frame range") for c in changed)
    assert mods.problem.problem_changes(p0, p0) == []


def _run_cli(mods, argv):
    lines = []
    code = mods.cli.handle(argv, log=lines.append)
    return code, lines


def _spec(tmp_path, **controller):
    spec = {"holders": [[0.0, 0.0], [0.9, 0.0]],
            "start": {"holding_arm_angle_deg": -40.0, "joint_angles_deg": [180.0, 0.0]},
            "frame_end": 1 + 3 * FPS,
            "controller": {"type": "high", "seed": 0, **SMALL, "threads": 2, **controller}}
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    return str(path)


def test_cli_high_report_has_objective_history_and_wall_time(mods, tmp_path, capfd):
    out, report = str(tmp_path / "out.blend"), str(tmp_path / "report.json")
    code, lines = _run_cli(mods, ["bake", "--spec", _spec(tmp_path), "--controller", "high",
                                  "--out", out, "--report", report])
    err = capfd.readouterr().err
    assert code == 0, err
    rep = json.loads(pathlib.Path(report).read_text())
    h = rep["high"]
    assert h["success"] and [g["holder"] for g in h["grasps"]] == [1]
    assert h["wall_time_s"] > 0 and h["evaluations"] > 0 and h["warm_start"] == "previous"
    hist = h["objective_history"]
    assert {"SFD", "SFU", "GRP"} <= {x["state"] for x in hist}
    assert all(len(x["history"]) == x["generations"] > 0 for x in hist)
    assert rep["summary"]["holders_reached"] == [1]
    assert {"SFD", "GRP"} <= set(rep["frames"]["state"])
    assert len(rep["torque_keys"]["L"]) == len(h["keys"]["times_s"])
    # progress lines on stderr: state, generation, best objective
    progress = [ln for ln in err.splitlines() if ln.startswith("brachiation: high-level:")]
    assert progress and "generation" in progress[0] and "best objective" in progress[0]
    assert os.path.isfile(out)


def test_cli_high_low_with_refine_resimulates(mods, tmp_path, capfd):
    refine = tmp_path / "refine.json"
    refine.write_text(json.dumps({"edits": [{"hand": "L", "key": 2, "add_nm": 3.0}]}))
    out, report = str(tmp_path / "out.blend"), str(tmp_path / "report.json")
    code, lines = _run_cli(mods, ["bake", "--spec", _spec(tmp_path), "--controller", "high-low",
                                  "--refine", str(refine), "--out", out, "--report", report])
    err = capfd.readouterr().err
    assert code == 0, err
    rep = json.loads(pathlib.Path(report).read_text())
    assert rep["controller"] == "high-low" and rep["high"]["success"]
    e = rep["refine"]["edits"][0]
    assert e["hand"] == "L" and e["key"] == 2 and abs(e["after_nm"] - e["before_nm"] - 3.0) < 1e-4
    assert rep["torque_keys"]["L"][2][1] == pytest.approx(e["after_nm"], abs=1e-4)
    r = rep["hl_replay"]
    # the re-simulation is of the EDITED curves: it departs from the optimised motion
    assert r["reference_grasps"] == [1] and r["max_palm_error_m"] > 1e-4
    assert rep["frame_end"] == rep["high"]["frame_end"]


def test_spec_high_fields_are_validated_by_name(mods, tmp_path):
    parse = mods.spec.parse_spec
    names = mods.cli.controller_names()
    base = {"holders": [[0, 0], [0.9, 0]]}
    s = parse({**base, "controller": {"type": "high", "seed": 3, "warm_start": "midlevel",
                                      "population": 12}}, None, names)
    assert s.controller == "high" and s.high == {"seed": 3, "warm_start": "midlevel", "population": 12}
    for field, value, text in (("population", 2, "spec.controller.population: population must be at least 4"),
                               ("warm_start", "best", "spec.controller.warm_start: expected one of"),
                               ("seed", -1, "spec.controller.seed: expected an integer >= 0"),
                               ("time_budget_s", "a", "spec.controller.time_budget_s: expected a number"),
                               ("sigma0", 0.3, "spec.controller.sigma0: unknown field")):
        with pytest.raises(mods.spec.SpecError, match=text.replace("(", r"\(")):
            parse({**base, "controller": {"type": "high", field: value}}, None, names)
    with pytest.raises(mods.spec.SpecError, match="spec.controller.torque_keys: required"):
        parse({**base, "controller": {"type": "high", "warm_start": "curves"}}, None, names)


def test_operator_headless_runs_synchronously_and_panels_draw(mods, high_scene, draw_panel):
    """Invoked without an event loop (background), the bake operator runs the optimiser
    synchronously.  A budget too small to grasp still bakes what it found, with a warning."""
    scene, rig = high_scene
    bpy.context.view_layer.objects.active = rig
    _configure(rig, max_generations=1, grp_max_generations=1, swing_retries=0, population=8)
    log = draw_panel("BRACHIATION_PT_controller")
    assert set(mods.highlevel_bake.CONFIG_FIELDS) | {"seed", "warm_start", "threads", "max_grasps"} <= set(log)
    assert bpy.ops.brachiation.simulate_bake('INVOKE_DEFAULT') == {'FINISHED'}
    r = rig.brachiation.results
    assert r.controller == "high" and r.optimiser_evaluations > 0
    assert len(mods.torque.torque_fcurve(rig, "L").keyframe_points) >= 2
    log = draw_panel("BRACHIATION_PT_results")
    assert "state" in log and any(str(t).startswith("Optimiser:") for t in log)
