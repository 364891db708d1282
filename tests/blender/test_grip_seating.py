"""Grip seating in Blender (SimSettings.grip_seat_s, docs/physics.md "The grip: seating"): the
spec's ``sim.grip_seat_s`` and the rig's *Simulation > Grip Seating (s)* reach the physics; with
it the holding hand ends on the holder's centre instead of up to the grasp tolerance beside it,
and the grip's work is in the report's energy ledger; the high level refuses it by name."""
import json

import numpy as np
import pytest

#: The demo row's first three holders from its swinging start: the mid level catches holder 1
#: with the right hand at t = 0.74 s (frame 18.7), 2.9 cm from the holder's centre.
SPEC = {"primate": {"trunk_mass_kg": 4.4, "arm_mass_kg": 0.8, "trunk_length_m": 0.45, "arm_length_m": 0.6},
        "holders": [[0.0, 2.0], [0.9, 2.0], [1.8, 2.0]], "holder_radius_m": 0.02,
        "start": {"holding_hand": "L", "holding_arm_angle_deg": -50.0, "holding_arm_rate_deg_s": 0.0,
                  "joint_angles_deg": [180.0, 120.0], "joint_velocities_deg_s": [0.0, 0.0]},
        "controller": {"type": "mid", "torque_tolerance_nm": 0.5, "settle_s": 1.0},
        "sim": {"timestep_s": 0.002, "integrator": "RK4", "grasp_tolerance_m": 0.03},
        "fps": 24, "frame_start": 1, "frame_end": 49}


def _palm_to_holder_xz(mods, blend, frame):
    """In the baked .blend at ``frame``: the right arm's tip (its bone's tail, the palm) to the
    centre of holder 1, in the swing plane (m)."""
    import bpy
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    scene.frame_set(frame)
    rig = mods.rig.find_rig(scene)
    palm = rig.matrix_world @ rig.pose.bones["arm.R"].tail
    holder = bpy.data.objects["Holder.001"].matrix_world.translation
    return float(np.hypot(palm.x - holder.x, palm.z - holder.z))


def test_seating_puts_the_hand_on_the_bar_and_books_its_work(mods, tmp_path, write_json, run_cli):
    spec = json.loads(json.dumps(SPEC))
    parsed = mods.spec.parse_spec(dict(spec, sim=dict(spec["sim"], grip_seat_s=0.15)))
    assert parsed.settings.grip_seat_s == 0.15
    reports = {}
    for seat in (0.0, 0.15):
        spec["sim"]["grip_seat_s"] = seat
        out, report_path = tmp_path / f"seat{seat}.blend", tmp_path / f"report{seat}.json"
        rc, _, err = run_cli("bake", "--spec", write_json(f"seat{seat}.json", spec), "--out", out,
                             "--report", report_path)
        assert rc == 0, err
        reports[seat] = json.loads(report_path.read_text())
    results = {}
    for seat, report in reports.items():
        grasp = report["events"][0]
        assert (grasp["type"], grasp["hand"], grasp["holder"]) == ("grasp", "R", 1)
        # 0.33 s after the catch (the seating takes 0.15 s, the palm follows within 20 ms)
        gap = _palm_to_holder_xz(mods, tmp_path / f"seat{seat}.blend", round(grasp["frame"]) + 8)
        import bpy
        rig = mods.rig.find_rig(bpy.context.scene)
        assert rig.brachiation.sim.grip_seat_s == pytest.approx(seat)  # (stored in the .blend)
        results[seat] = (gap, report["summary"])
    gap_off, summary_off = results[0.0]
    gap_on, summary_on = results[0.15]
    assert 0.02 < gap_off <= 0.031, gap_off     # the grip stays where the hand closed
    assert gap_on < 0.002, gap_on                # seated: the palm on the holder's centre
    assert summary_off["grip_work_j"] == 0.0
    assert summary_on["grip_work_j"] > 0.1       # the grip lifted and pulled the body onto the bar
    assert abs(summary_on["energy_unaccounted_j"]) < 0.05  # the ledger books it (docs: 3e-3 J at 0.15 s)


def test_bad_or_unsupported_seating_is_refused_by_name(mods, tmp_path, write_json, run_cli, error_line):
    spec = json.loads(json.dumps(SPEC))
    spec["sim"]["grip_seat_s"] = -0.1
    with pytest.raises(mods.spec.SpecError, match="grip_seat_s"):
        mods.spec.parse_spec(spec)
    spec["sim"]["grip_seat_s"] = 0.15
    spec["controller"] = {"type": "high"}
    out = tmp_path / "high.blend"
    rc, _, err = run_cli("bake", "--spec", write_json("high_spec.json", spec), "--out", out,
                         "--report", tmp_path / "high.json")
    assert rc != 0
    assert "grip seating" in error_line(err) and "high level" in err
    assert not out.exists() and not (tmp_path / "high.json").exists()
