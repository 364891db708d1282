"""``make demo``'s bake (demo/gait_spec.json, the mid level's continuous gait with the gibbon)
gives the figures the README's Quick start states."""
import json
import pathlib

import numpy as np
import pytest

pytestmark = pytest.mark.newest_bpy_only  # (the motion's figures; the bake paths run on all three)

DEMO = pathlib.Path(__file__).resolve().parents[2] / "demo" / "gait_spec.json"


def test_the_demo_flows_a_holder_per_swing_at_a_gibbons_pace(tmp_path, run_cli):
    rc, _out, err = run_cli("bake", "--spec", DEMO, "--controller", "mid",
                            "--out", tmp_path / "demo.blend", "--report", tmp_path / "r.json")
    assert rc == 0, err
    report = json.loads((tmp_path / "r.json").read_text())
    grasps = [e for e in report["events"] if e["type"] == "grasp"]
    assert [e["holder"] for e in grasps] == [1, 2, 3, 4, 5, 6, 7]
    assert report["frame_end"] == 422 and 9.7 < grasps[0]["time_s"] < 9.9  # README: 9.8 s, 422 frames
    times = np.array([e["time_s"] for e in grasps])
    per_holder = np.diff(times)[1:]  # holders 3..7, catch to catch
    assert per_holder.min() >= 0.80 and per_holder.max() <= 0.86, per_holder  # README: 0.81-0.85 s
    later = grasps[2:]
    assert max(e["palm_speed_m_s"] for e in later) <= 0.46  # README: at most 0.45 m/s
    assert max(e["kinetic_energy_lost_j"] for e in later) <= 0.37  # README: at most 0.36 J
    assert report["character"]["name"] == "Gibbon" and report["character"]["keys_written"] > 0
