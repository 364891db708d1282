"""The controller registry: a throw-away controller, registered from outside the extension,
appears everywhere the four built-in ones do (the sidebar enum and its settings, the bake, the
Results panel, the command line's choices) and goes away when unregistered."""
import json
from dataclasses import dataclass

import bpy
import numpy as np
import pytest


@dataclass(frozen=True)
class ConstantTorque:
    torque_L_nm: float = 0.75
    torque_R_nm: float = -0.25


@pytest.fixture
def constant_controller(mods):
    ctl = mods.controllers
    physics = mods.physics

    def make_source(scene, rig, problem, step_times_s):
        s = rig.brachiation.constant
        u = np.tile([s.torque_L_nm, s.torque_R_nm], (step_times_s.size, 1))
        return physics.SampledTorque(step_times_s, u)

    controller = ctl.Controller(
        name="constant", label="Constant", number=90, make_source=make_source,
        description="Constant shoulder torques (a test's throw-away controller)",
        settings=(ConstantTorque,), resumable=True,
        summary=lambda source: {"constant_torque_nm": source.torques_nm[0].tolist()},
        report=lambda rig, result: {"constant": {"torques_nm": result.source.torques_nm[0].tolist()}},
        results_lines=lambda r: [f"Constant torques baked to frame {r.baked_frame_end}"],
        message=lambda s: f"Constant: {s['constant_torque_nm']}")
    ctl.register(controller)
    yield controller
    ctl.unregister("constant")


def test_builtin_controllers_are_registry_entries(mods):
    ctl = mods.controllers
    assert ctl.names()[:4] == ("free", "low", "mid", "high")
    assert [(i[0], i[3]) for i in ctl.enum_items()][:4] == [("free", 0), ("low", 1), ("mid", 2), ("high", 3)]
    assert ctl.choices()[-3:] == ["mid-low", "high-low", "mid-handback"]
    assert ctl.stages("mid-low") == ("mid", "low") and ctl.stages("high") == ("high",)
    with pytest.raises(mods.errors.BrachiationError, match="unknown controller 'nope'; available: free"):
        ctl.get("nope")
    with pytest.raises(ValueError, match="already registered"):
        ctl.register(ctl.get("mid"))


def test_throwaway_controller_everywhere(mods, grasp_scene, constant_controller, draw_panel):
    scene, rig, hs = grasp_scene
    bpy.context.view_layer.objects.active = rig
    # the sidebar enum and the settings group generated from the dataclass
    assert "constant" in [i[0] for i in mods.controllers.enum_items()]
    rig.brachiation.controller = 'constant'
    assert rig.brachiation.controller == 'constant'
    settings = rig.brachiation.constant
    assert settings.torque_L_nm == pytest.approx(0.75)
    assert settings.bl_rna.properties["torque_L_nm"].name == "Torque L (N m)"
    settings.torque_L_nm = 1.5
    log = draw_panel("BRACHIATION_PT_controller")
    assert {"torque_L_nm", "torque_R_nm"} <= set(log)
    # the command line's choices
    assert "constant" in mods.controllers.choices()
    assert "constant" in mods.cli.controller_names()
    args = mods.cli.build_parser().parse_args(["bake", "--spec", "s.json", "--controller", "constant",
                                               "--out", "o.blend", "--report", "r.json"])
    assert args.controller == "constant"
    # the bake: the applied torques are the controller's, its summary fields are in the summary
    result = mods.bake.simulate_and_bake(scene, rig, "constant")
    applied = result.trajectory.torque_nm
    assert np.allclose(applied[:, 0], 1.5) and np.allclose(applied[:, 1], -0.25)
    assert result.summary["constant_torque_nm"] == [1.5, -0.25]
    assert result.summary["controller"] == "constant"
    # the operator's report line and the Results panel's lines come from the controller
    assert bpy.ops.brachiation.simulate_bake() == {'FINISHED'}
    log = draw_panel("BRACHIATION_PT_results")
    assert any(str(t).startswith("Constant torques baked to frame") for t in log), log
    # resumable: re-simulating from a frame of its bake works
    again = mods.bake.simulate_and_bake(scene, rig, "constant", resume_frame=20)
    assert again.summary["resumed_from_frame"] == 20


def test_throwaway_controller_from_the_spec_and_the_command_line(mods, constant_controller, run_cli,
                                                              write_json, tmp_path):
    """SPEC.json configures it by its settings' names; the command line bakes it and REPORT.json
    carries its own section; a bad setting is named."""
    spec = {"holders": [[0.0, 0.0], [0.9, 0.0]], "fps": 24, "frame_start": 1, "frame_end": 13,
            "start": {"holding_arm_angle_deg": -40},
            "controller": {"type": "constant", "torque_L_nm": 2.0}}
    parsed = mods.spec.parse_spec(spec)
    assert parsed.controller == "constant" and parsed.controller_settings == {"torque_L_nm": 2.0}
    with pytest.raises(mods.spec.SpecError, match="spec.controller.torque_R_nm: expected a number"):
        mods.spec.parse_spec({**spec, "controller": {"type": "constant", "torque_R_nm": "x"}})
    with pytest.raises(mods.spec.SpecError, match="gain"):
        mods.spec.parse_spec({**spec, "controller": {"type": "constant", "gain": 1}})
    out, report = tmp_path / "c.blend", tmp_path / "c.json"
    rc, stdout, stderr = run_cli("bake", "--spec", write_json("c_spec.json", spec),
                                 "--out", out, "--report", report)
    assert rc == 0, stderr
    data = json.loads(report.read_text())
    assert data["constant"] == {"torques_nm": [2.0, -0.25]}
    assert all(abs(t - 2.0) < 1e-9 for t in data["frames"]["torque_L_nm"])


def test_unregistered_controller_is_gone(mods, grasp_scene, constant_controller):
    scene, rig, hs = grasp_scene
    mods.controllers.unregister("constant")
    try:
        assert not hasattr(rig.brachiation, "constant")
        assert "constant" not in mods.controllers.choices()
        with pytest.raises(mods.errors.BrachiationError, match="unknown controller 'constant'"):
            mods.bake.simulate_and_bake(scene, rig, "constant")
    finally:
        mods.controllers.register(constant_controller)
