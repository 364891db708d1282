"""The spec's reach check (issue 12, item 3): a holder beyond two arm lengths is accepted when
the mid level's gait can fly there (gait "auto" or "ricochetal"), up to the ballistic reach
(physics.ricochet.ballistic_reach_m); beyond it, or without a flight gait, a one-line error
names the holder and the reach."""
import re

import pytest


def _spec(holders, controller):
    return {"holders": holders, "controller": controller}


def test_flight_gait_accepts_a_far_holder_and_refuses_beyond_the_ballistic_reach(mods):
    reach = mods.physics.ricochet.ballistic_reach_m(mods.physics.PrimateParams())
    spec = mods.spec.parse_spec(_spec([[0.0, 0.0], [1.7, 0.0]], {"type": "mid", "gait": "auto"}))
    assert spec.holders.positions_m[1] == (1.7, 0.0) and spec.mid["gait"] == "auto"
    spec = mods.spec.parse_spec(_spec([[0.0, 0.0], [1.9, 0.1]], {"type": "mid-low", "gait": "ricochetal"}))
    assert spec.controller == "mid-low"
    far = reach + 0.05
    with pytest.raises(mods.spec.SpecError, match=re.escape(
            f"spec.holders[1]: {far:.3f} m from holders[0], beyond the primate's ballistic reach "
            f"of {reach:.3f} m")):
        mods.spec.parse_spec(_spec([[0.0, 0.0], [far, 0.0]], {"type": "mid", "gait": "auto"}))


def test_contact_gait_still_refuses_beyond_two_arm_lengths_and_names_the_flight_reach(mods):
    reach = mods.physics.ricochet.ballistic_reach_m(mods.physics.PrimateParams())
    for controller in ({"type": "mid"}, {"type": "mid", "gait": "pumping"}, {"type": "free"}):
        with pytest.raises(mods.spec.SpecError, match=re.escape(
                "spec.holders[1]: 1.700 m from holders[0], beyond the primate's reach of 1.200 m "
                f"(2 x arm_length_m); a mid-level gait with flight (gait \"auto\" or \"ricochetal\") "
                f"reaches {reach:.3f} m")):
            mods.spec.parse_spec(_spec([[0.0, 0.0], [1.7, 0.0]], controller))


def test_mid_bake_with_the_ricochetal_gait_flies_and_catches(mods, tmp_path, write_json, run_cli):
    """The bake runs the flight gait end to end: from a forward swing the mid level with
    ``gait="ricochetal"`` releases into flight and catches holder 1, 1.6 m away; the report
    has the release and the catch, and the per-holder record the flight's release."""
    import json
    spec = {"holders": [[0.0, 2.0], [1.6, 2.0], [2.6, 2.0]],
            "start": {"holding_hand": "L", "holding_arm_angle_deg": -30.0, "holding_arm_rate_deg_s": 290.0,
                      "joint_angles_deg": [180.0, 90.0]},
            "controller": {"type": "mid", "gait": "ricochetal"}, "fps": 24, "frame_start": 1, "frame_end": 25}
    out, report_path = tmp_path / "out.blend", tmp_path / "report.json"
    png = tmp_path / "preview.png"
    rc, _, err = run_cli("bake", "--spec", write_json("spec.json", spec), "--out", out,
                         "--report", report_path, "--render", png)
    assert rc == 0, err
    assert png.stat().st_size > 0  # (the preview draws the flight: its COM path thicker)
    report = json.loads(report_path.read_text())
    types = [e["type"] for e in report["events"]]
    assert types[:2] == ["release", "grasp"], types
    grasp = report["events"][1]
    assert grasp["holder"] == 1 and grasp["hand"] == "R" and grasp["palm_speed_m_s"] <= 2.0
    first = report["midlevel"]["per_holder"][0]
    assert first["flight"] is True and first["release_s"] == report["events"][0]["time_s"]
    # in Blender: the release into flight and the catch are marked as such, and the COM path
    # is drawn thicker over the flight (the frames with no hand on a holder), thin elsewhere
    import bpy
    import numpy as np
    bpy.ops.wm.open_mainfile(filepath=str(out))
    release, catch = report["events"][0], report["events"][1]
    names = {m.name: m.frame for m in bpy.context.scene.timeline_markers}
    assert names.get(f"release {release['hand']}->{release['holder']} (flight)") == \
        round(release["frame"])
    assert names.get("grasp R->1 (catch)") == round(catch["frame"])
    rig = mods.rig.find_rig(bpy.context.scene)
    spline = rig.brachiation.com_path.data.splines[0]
    radius = np.empty(len(spline.points), dtype=np.float32)
    spline.points.foreach_get("radius", radius)
    frames, _ = mods.com_path.baked_motion(rig)
    airborne = (frames > release["frame"] + 1e-6) & (frames < catch["frame"] - 1e-6)
    assert airborne.sum() >= 3  # (0.3-0.6 s of flight at 24 fps)
    assert np.all(radius[airborne] == mods.com_path.FLIGHT_RADIUS)
    assert np.all(radius[frames < release["frame"] - 1e-6] == 1.0)
    releases = [e["frame"] for e in report["events"][2:] if e["type"] == "release"]
    next_release = releases[0] if releases else np.inf  # (the gait may fly on at once)
    held = (frames > catch["frame"] + 1e-6) & (frames < next_release - 1e-6)
    assert held.any() and np.all(radius[held] == 1.0)
