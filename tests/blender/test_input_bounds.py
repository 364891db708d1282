"""Issue 14, defects 5-8: resource bounds (refused before any work, naming the bound and the
estimate, on the command line and in the sidebar), values Blender cannot hold and files that are
not UTF-8 JSON (named, exit 2), refinement edits beyond the torque limit's order of magnitude
(named), and the command line's warnings (the sidebar's, also in REPORT.json's summary).
The spec fields' own cases are in test_cli.py's BAD_SPECS."""
import copy
import json
import os
import pathlib
import re
import time

import bpy
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
DEMO_SPEC = REPO_ROOT / "demo" / "low_spec.json"


@pytest.fixture
def short_spec():
    with open(DEMO_SPEC, encoding="utf-8") as handle:
        spec = json.load(handle)
    spec["frame_end"] = 41
    return spec


# -- defect 5: bounds, in the sidebar too -------------------------------------------------------
def test_sidebar_bake_refuses_oversized_runs_before_any_work(mods, grasp_scene):
    scene, rig, _hs = grasp_scene
    bpy.context.view_layer.objects.active = rig
    rig.brachiation.sim.timestep_s = 1e-7
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError, match=r"rig '[^']+': 20,000,000 physics steps \(2 s at a "
                       r"timestep of 1e-07 s\) is beyond the bound of 2,000,000 physics steps"):
        bpy.ops.brachiation.simulate_bake()
    assert time.perf_counter() - t0 < 5.0  # refused, not run (the run would take hours)
    assert not rig.brachiation.results.has_results and not mods.bake.baked_channels(rig)
    rig.brachiation.sim.timestep_s = 0.002
    scene.frame_end = 300_000
    with pytest.raises(RuntimeError, match=r"300,000 frames to key \(frames 1\.\.300000\) is beyond "
                       r"the bound of 100,000 samples"):
        bpy.ops.brachiation.simulate_bake()
    assert not rig.brachiation.results.has_results


def test_modal_high_level_job_refuses_an_oversized_run_before_any_work(mods, grasp_scene):
    """The sidebar's background (modal) high-level bake: the same bound, before the optimiser's
    time samples are even allocated (1e-9 s over 2 s would be 16 GB of them)."""
    scene, rig, _hs = grasp_scene
    rig.brachiation.controller = "high"
    rig.brachiation.sim.timestep_s = 1e-9
    t0 = time.perf_counter()
    with pytest.raises(mods.errors.BrachiationError, match=r"rig '[^']+': 2,000,000,\d{3} physics "
                       r"steps .* beyond the bound of 2,000,000 physics steps"):
        mods.highlevel_job.HighLevelJob(scene, rig, "high")
    assert time.perf_counter() - t0 < 5.0
    assert not rig.brachiation.results.has_results


def test_sidebar_optimiser_sizes_have_the_command_lines_bounds(mods, grasp_scene):
    _scene, rig, _hs = grasp_scene
    high = rig.brachiation.high
    for name, bound in mods.bounds.OPTIMISER_MAX.items():
        setattr(high, name, 10 ** 6)
        assert getattr(high, name) == bound, name  # the property's max
    values = mods.highlevel_bake.read_high_settings(high)
    mods.highlevel_bake.make_config(values)  # at the bounds: accepted
    with pytest.raises(mods.errors.BrachiationError, match="high-level population 2000 is beyond "
                       "the bound of 1024"):
        mods.highlevel_bake.make_config(dict(values, population=2000))


def test_blend_with_an_oversized_run_is_refused(tmp_path, short_spec, write_json, run_cli,
                                                error_line):
    blend = tmp_path / "in.blend"
    rc, _, err = run_cli("bake", "--spec", write_json("spec.json", short_spec), "--out", blend,
                         "--report", tmp_path / "r.json")
    assert rc == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    bpy.context.scene.frame_end = 1_048_574  # Blender's last frame
    big = tmp_path / "big.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(big))
    t0 = time.perf_counter()
    rc, _, err = run_cli("bake", big, "--controller", "free", "--out", tmp_path / "o.blend",
                         "--report", tmp_path / "o.json")
    assert rc == 2
    assert "1,048,574 frames to key (frames 1..1048574) is beyond the bound of 100,000 samples" \
        in error_line(err)
    assert time.perf_counter() - t0 < 10.0
    assert not (tmp_path / "o.blend").exists() and not (tmp_path / "o.json").exists()


# -- defect 6: files that are not UTF-8 JSON ---------------------------------------------------
@pytest.mark.parametrize("name, content, words", [
    ("utf16.json", '{"holders": [[0, 2], [0.9, 2]]}'.encode("utf-16"), "is UTF-16 text"),
    ("utf16le.json", '{"holders": [[0, 2], [0.9, 2]]}'.encode("utf-16-le"), "has NUL bytes"),
    ("latin1.json", '{"description": "Gibbon \xe9t\xe9"}'.encode("latin-1"), "is not UTF-8 text"),
    ("nested.json", ("[" * 100_000 + "]" * 100_000).encode(), "nests deeper than 32 levels"),
    ("nested40.json", ('{"description": ' + "[" * 40 + "]" * 40 + "}").encode(),
     "nests deeper than 32 levels"),
    ("digits.json", ('{"fps": ' + "1" * 5000 + "}").encode(), "is not valid JSON: Exceeds the limit"),
])
@pytest.mark.parametrize("option", ["--spec", "--refine"])
def test_unreadable_json_files_are_named(tmp_path, short_spec, write_json, run_cli, error_line,
                                         name, content, words, option):
    path = tmp_path / name
    path.write_bytes(content)
    files = {"--spec": write_json("spec.json", short_spec), option: path}
    rc, _, err = run_cli("bake", "--spec", files["--spec"], "--controller", "mid-low",
                         "--refine", files.get("--refine", write_json("r.json", {"edits": []})),
                         "--out", tmp_path / "o.blend", "--report", tmp_path / "o.json")
    assert rc == 2, err
    line = error_line(err)
    assert line.startswith(f"brachiation: error: {option[2:]}: {path} ") and words in line, line
    assert not (tmp_path / "o.blend").exists()


# -- defect 7: refinement edits --------------------------------------------------------------------
@pytest.mark.parametrize("edit, words", [
    ({"hand": "L", "key": 1, "set_nm": 1e39},
     r"refine\.edits\[1\]\.set_nm: 1e\+39 is beyond what Blender stores \(32-bit floats"),
    ({"hand": "L", "key": 1, "add_nm": 1e300},
     r"refine\.edits\[1\]\.add_nm: 1e\+300 is beyond what Blender stores"),
    ({"hand": "R", "time_s": 0.5, "add_nm": 1e6},
     r"refine\.edits\[1\]\.add_nm: 1e\+06 N m is beyond 10 x the torque limit \(400 N m; the "
     r"physics clips the torque to 40 N m\)"),
    ({"hand": "R", "key": 0, "set_nm": -401.0}, r"refine\.edits\[1\]\.set_nm: -401 N m is beyond 10 x"),
    ({"hand": "R", "key": 2 ** 40, "set_nm": 1.0}, r"refine\.edits\[1\]\.key: 1099511627776 is beyond"),
])
def test_refine_edits_beyond_the_torque_limit_are_named(tmp_path, short_spec, write_json, run_cli,
                                                        error_line, edit, words):
    refine = write_json("refine.json", {"edits": [{"hand": "L", "key": 0, "add_nm": 1.0}, edit]})
    t0 = time.perf_counter()
    rc, _, err = run_cli("bake", "--spec", write_json("spec.json", short_spec), "--controller",
                         "mid-low", "--refine", refine, "--out", tmp_path / "o.blend",
                         "--report", tmp_path / "o.json")
    assert rc == 2, err
    assert re.search(words, error_line(err)), err
    assert time.perf_counter() - t0 < 5.0  # before the mid-level bake
    assert sorted(os.listdir(tmp_path)) == ["refine.json", "spec.json"]


def test_refine_edit_whose_sum_is_beyond_the_bound_is_named(mods, grasp_scene):
    """Two edits of one key that together pass the bound: the second is named."""
    _scene, rig, _hs = grasp_scene
    mods.torque.write_torque_keys(rig, "L", [1, 13, 25], [0.0, 5.0, 0.0])
    edits = mods.refine.parse_refine({"edits": [{"hand": "L", "key": 1, "add_nm": 300.0},
                                                {"hand": "L", "key": 1, "add_nm": 300.0}]})
    with pytest.raises(mods.refine.RefineError, match=r"refine\.edits\[1\]\.add_nm: the key's new "
                       r"value 605 N m is beyond 10 x the torque limit"):
        mods.refine.apply_refine(rig, edits, 1, 24.0)
    assert mods.torque.torque_fcurve(rig, "L").keyframe_points[1].co[1] == 5.0  # unchanged


# -- defect 8: the command line's warnings are the sidebar's --------------------------------------------
class _Reports:
    """Stands in for an operator: records ``self.report`` calls."""

    def __init__(self):
        self.reports = []

    def report(self, level, text):
        self.reports.append((set(level), text))


def test_command_line_prints_the_sidebars_warnings(mods, tmp_path, short_spec, write_json,
                                                   run_cli):
    """Full torque on both shoulders, the same direction, for 1.6 s: the arms whirl past the
    joint-speed cap and into their stops.  The command prints the warnings the sidebar's bake
    gives, one ``brachiation: warning:`` line each, and REPORT.json's summary lists them."""
    spec = copy.deepcopy(short_spec)
    spec["controller"]["torque_keys"] = {"L": [[0.0, 40.0], [1.6, 40.0]],
                                         "R": [[0.0, 40.0], [1.6, 40.0]]}
    out, report_path = tmp_path / "o.blend", tmp_path / "r.json"
    rc, stdout, err = run_cli("bake", "--spec", write_json("spec.json", spec), "--out", out,
                              "--report", report_path)
    assert rc == 0, err
    warnings = json.loads(report_path.read_text())["summary"]["warnings"]
    assert any(w.startswith("The shoulder stops took ") for w in warnings), warnings
    assert any(w.startswith("A shoulder turned faster than the 15 rad/s cap") for w in warnings)
    assert [line for line in err.splitlines() if line.strip()] == \
        [f"brachiation: warning: {w}" for w in warnings]
    # the sidebar's operator, baking the same file, reports the same words
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rig = mods.rig.find_rig(bpy.context.scene)
    result = mods.bake.simulate_and_bake(bpy.context.scene, rig, "low")
    op = _Reports()
    mods.operators.bake.report_bake(op, rig, result)
    assert [text for level, text in op.reports if level == {'WARNING'}] == warnings
