"""The headless command (brachiation_addon/cli.py): the handler registered with
``bpy.utils.register_cli_command``, called directly (the bpy module never parses argv), and once
through ``python -m brachiation`` in a subprocess."""
import copy
import json
import os
import pathlib
import re
import subprocess
import sys

import bpy
import numpy as np
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
DEMO_SPEC = REPO_ROOT / "demo" / "low_spec.json"  # the low-level demo (make demo: mid level)
SHORT_FRAME_END = 41  # 1.67 s at 24 fps: past the demo's first grasp (about 1.03 s)


@pytest.fixture
def demo_spec():
    with open(DEMO_SPEC, encoding="utf-8") as handle:
        return json.load(handle)


@pytest.fixture
def short_spec(demo_spec):
    spec = copy.deepcopy(demo_spec)
    spec["frame_end"] = SHORT_FRAME_END
    return spec


def test_handler_bakes_spec_and_writes_valid_report(mods, tmp_path, short_spec,
                                                    write_json, run_cli):
    spec = write_json("spec.json", short_spec)
    out, report_path = tmp_path / "out" / "baked.blend", tmp_path / "out" / "report.json"
    rc, stdout, err = run_cli("bake", "--spec", spec, "--controller", "low",
                              "--out", out, "--report", report_path)
    assert rc == 0, err
    assert "grasp" in stdout and out.is_file() and report_path.is_file()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp files left

    report = json.loads(report_path.read_text())
    assert set(report) >= {"summary", "events", "frames", "model", "timings_s"}
    s = report["summary"]
    for key in ("grasp_success", "holders_reached", "min_d_gt_m", "max_kinetic_energy_j",
                "max_potential_energy_j", "max_com_height_m", "max_joint_speed_rad_s"):
        assert key in s, key
    # The demo torques swing the right hand onto holder 1 at about t = 1.03 s.
    assert s["holders_reached"] == [1]
    grasp = [e for e in report["events"] if e["type"] == "grasp"][0]
    assert grasp["hand"] == "R" and grasp["holder"] == 1
    assert 0.9 < grasp["time_s"] < 1.2
    assert grasp["frame"] == pytest.approx(1 + grasp["time_s"] * 24)
    assert 0.0 < grasp["palm_speed_m_s"] <= 2.0 and grasp["kinetic_energy_lost_j"] >= 0.0
    assert {e["type"] for e in report["events"]} <= {"grasp", "release", "miss"}

    f = report["frames"]
    n = SHORT_FRAME_END - 1 + 1
    assert f["frame"] == list(range(1, SHORT_FRAME_END + 1))
    for key in ("time_s", "d_gt_m", "theta_h_deg", "alpha_deg", "gamma_deg", "kinetic_energy_j",
                "potential_energy_j", "com_height_m", "shoulder_L_deg", "shoulder_R_deg",
                "trunk_angle_deg", "state"):
        assert len(f[key]) == n, key
    assert f["time_s"][24] == pytest.approx(1.0, abs=0.001)  # nearest 2 ms physics step
    assert f["theta_h_deg"][0] == pytest.approx(short_spec["start"]["holding_arm_angle_deg"], abs=1e-3)
    assert f["kinetic_energy_j"][0] == pytest.approx(0.0, abs=1e-6)
    assert max(f["kinetic_energy_j"]) == pytest.approx(s["max_kinetic_energy_j"], rel=0.2)
    total_mass = report["model"]["total_mass_kg"]
    for ep, h in zip(f["potential_energy_j"], f["com_height_m"]):
        assert ep == pytest.approx(total_mass * 9.81 * h, rel=1e-6, abs=1e-9)
    assert f["holding_hand"][0] == "L" and f["holding_hand"][-1] == "R"

    links = report["model"]["links"]
    assert links["trunk"]["mass_kg"] == pytest.approx(4.4, rel=1e-6)
    assert links["arm.R"]["length_m"] == pytest.approx(0.6, rel=1e-6)
    assert links["arm.L"]["inertia_kgm2"] == pytest.approx(0.8 * 0.6 ** 2 / 12, rel=1e-5)
    assert report["model"]["holders"]["positions_m"][1] == pytest.approx([0.9, 2.0])
    t = report["timings_s"]
    assert t["physics"] > 0 and t["bake"] > 0 and t["total"] >= t["physics"] + t["bake"]

    # The parameters the report says were simulated reproduce the run outside Blender.
    ph = mods.physics
    model = report["model"]
    keys = short_spec["controller"]["torque_keys"]
    torque = ph.SampledTorque(np.array([k[0] for k in keys["L"]]),
                              np.array([[a[1], b[1]] for a, b in zip(keys["L"], keys["R"])]))
    holders = model["holders"]
    traj = ph.Simulator(
        ph.PrimateParams(**model["primate"]),
        ph.HolderLayout(tuple(map(tuple, holders["positions_m"])), radius_m=holders["radius_m"],
                        start_holder=holders["start_holder"], start_hand=holders["start_hand"]),
        ph.SimSettings(**model["sim"]),
        mods.spec.parse_spec(short_spec).start,
    ).run(torque, (SHORT_FRAME_END - 1) / 24, sample_dt_s=1 / 24)
    # (Blender stores and evaluates the torque keys in float32.)
    np.testing.assert_allclose(f["shoulder_x_m"], traj.qpos[:n, 0], atol=1e-5)
    np.testing.assert_allclose(f["time_s"], traj.time_s[:n], atol=1e-12)
    assert len(traj.events) == len(report["events"])
    for mine, theirs in zip(traj.events, report["events"]):  # torque keys are float32 in Blender
        mine = mine.as_dict()
        for key, value in mine.items():
            if isinstance(value, float):
                assert theirs[key] == pytest.approx(value, rel=1e-4, abs=1e-9), key
            else:
                assert theirs[key] == value, key

    # OUT.blend holds the baked rig and its torque curves.
    bpy.ops.wm.open_mainfile(filepath=str(out))
    rig = mods.rig.find_rig(bpy.context.scene)
    assert len(mods.bake.baked_channels(rig)) > 5
    loc_x = mods.compat.find_fcurve(rig, "location", 0)
    assert len(loc_x.keyframe_points) == n
    assert loc_x.evaluate(25) == pytest.approx(f["shoulder_x_m"][24], abs=1e-5)
    torque_r = mods.torque.torque_fcurve(rig, "R")
    assert len(torque_r.keyframe_points) == len(short_spec["controller"]["torque_keys"]["R"])
    assert [h.name for h in mods.holders.find_holders(bpy.context.scene)]


def test_blend_input_bakes_the_files_torque_curves(tmp_path, short_spec, write_json, run_cli):
    spec = write_json("spec.json", short_spec)
    first = tmp_path / "first.blend"
    rc, _, err = run_cli("bake", "--spec", spec, "--out", first,
                         "--report", tmp_path / "first.json")
    assert rc == 0, err
    # Blender passes the .blend positionally; --controller defaults to the rig's setting (low).
    rc, _, err = run_cli("bake", first, "--out", tmp_path / "second.blend",
                         "--report", tmp_path / "second.json")
    assert rc == 0, err
    a = json.loads((tmp_path / "first.json").read_text())
    b = json.loads((tmp_path / "second.json").read_text())
    assert b["controller"] == "low"
    assert b["summary"]["holders_reached"] == a["summary"]["holders_reached"] == [1]
    assert b["frames"]["shoulder_x_m"] == pytest.approx(a["frames"]["shoulder_x_m"], abs=1e-9)
    # The file Blender loaded before running the command (blender --background FILE --command).
    bpy.ops.wm.open_mainfile(filepath=str(first))
    rc, _, err = run_cli("bake", "--out", tmp_path / "third.blend",
                         "--report", tmp_path / "third.json")
    assert rc == 0, err
    c = json.loads((tmp_path / "third.json").read_text())
    assert c["inputs"]["blend"] == str(first)
    assert c["frames"]["shoulder_x_m"] == pytest.approx(a["frames"]["shoulder_x_m"], abs=1e-9)
    # Free swing of the same file: no torque, so no grasp of holder 1.
    rc, _, err = run_cli("bake", "--blend", first, "--controller", "free",
                         "--out", tmp_path / "free.blend", "--report", tmp_path / "free.json")
    assert rc == 0, err
    c = json.loads((tmp_path / "free.json").read_text())
    assert c["controller"] == "free" and c["summary"]["holders_reached"] == []
    assert max(abs(u) for u in c["frames"]["torque_R_nm"]) == 0.0


def _mutate(spec, path, value):
    spec = copy.deepcopy(spec)
    node = spec
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return spec


BAD_SPECS = [
    (("holders", 2, 1), "a", r'spec\.holders\[2\]\[1\]: expected a number, got "a"'),
    (("fsp",), 24, r"spec\.fsp: unknown field"),
    (("primate", "arm_mass_kg"), -1.0, r"spec\.primate: arm_mass_kg must be a positive"),
    (("primate", "tail_length_m"), 0.3, r"spec\.primate\.tail_length_m: unknown field"),
    (("primate", "mass_kg"), -3.0, r"spec\.primate\.mass_kg: the body mass must be positive"),
    (("primate",), {"mass_kg": 1.0, "arm_mass_kg": 0.8},
     r"spec\.primate\.mass_kg: 1 kg leaves nothing for the trunk"),
    (("primate",), {"mass_kg": 7.0, "arm_mass_kg": 0.8, "trunk_mass_kg": 4.4},
     r"spec\.primate\.mass_kg: 7 kg, but trunk_mass_kg \+ 2 x arm_mass_kg = 6 kg"),
    (("start", "joint_angles_deg"), [180.0, 250.0],
     r"spec\.start\.joint_angles_deg\[1\]: 250 deg is outside the shoulder range -60\.\.240 deg"),
    (("start", "holding_hand"), "X", r"spec\.start\.holding_hand: expected \"L\" or \"R\""),
    (("controller", "torque_keys", "R", 1, 1), float("nan"),
     r"spec\.controller\.torque_keys\.R\[1\]\[1\]: expected a finite number"),
    (("controller", "torque_keys", "R", 0, 1), 1e7,
     r"spec\.controller\.torque_keys\.R\[0\]\[1\]: 1e\+07 N m is beyond any shoulder torque"),
    # issue 14, defect 6: values Blender cannot hold are refused by name, not clamped
    (("controller", "torque_keys", "R", 0, 1), 1e39,
     r"spec\.controller\.torque_keys\.R\[0\]\[1\]: 1e\+39 is beyond what Blender stores "
     r"\(32-bit floats"),
    (("frame_start",), -5, r"spec\.frame_start: -5 is outside Blender's frame range 0\.\.1048574"),
    (("primate", "arm_mass_kg"), 1e308, r"spec\.primate\.arm_mass_kg: 1e\+308 is beyond what "
                                        r"Blender stores"),
    (("primate", "trunk_length_m"), 1e-300, r"spec\.primate\.trunk_length_m: 1e-300 is too small"),
    (("primate", "arm_length_m"), 1e308, r"spec\.primate\.arm_length_m: 1e\+308 is beyond"),
    (("primate", "arm_length_m"), 10 ** 400, r"spec\.primate\.arm_length_m: inf is beyond"),
    (("frame_end",), 1e308, r"spec\.frame_end: \d+ is beyond what Blender stores \(32-bit integers"),
    (("frame_end",), 10_000_000, r"spec\.frame_end: 10000000 is outside Blender's frame range"),
    (("controller",), {"type": "high", "seed": 2 ** 70},
     r"spec\.controller\.seed: 1180591620717411303424 is beyond what Blender stores"),
    (("fps",), 2 ** 40, r"spec\.fps: 1099511627776 is beyond what Blender stores"),
    # issue 14, defect 5: resource bounds, named with the estimate, before any work
    (("sim", "timestep_s"), 1e-9,
     r"spec \(frame_start, frame_end, fps, sim\.timestep_s\): 1,666,666,667 physics steps "
     r"\(1\.66667 s at a timestep of 1e-09 s\) is beyond the bound of 2,000,000 physics steps"),
    (("frame_end",), 200_000, r"spec \(frame_start, frame_end, fps, sim\.timestep_s\): 200,000 "
                              r"frames to key \(frames 1\.\.200000\) is beyond the bound of "
                              r"100,000 samples"),
    (("controller",), {"type": "high", "population": 10 ** 6},
     r"spec\.controller\.population: population 1000000 is beyond the bound of 1024"),
    (("controller",), {"type": "high", "threads": 100000},
     r"spec\.controller\.threads: threads 100000 is beyond the bound of 64"),
    (("controller",), {"type": "high", "keys_per_state": 5000},
     r"spec\.controller\.keys_per_state: keys_per_state 5000 is beyond the bound of 32"),
    (("controller", "torque_keys", "L", 2, 0), 0.1,
     r"spec\.controller\.torque_keys\.L\[2\]\[0\]: times must increase"),
    (("controller", "torque_keys", "L", 0, 0), -0.5,
     r"spec\.controller\.torque_keys\.L\[0\]\[0\]: time -0\.5 s is before the clip's start"),
    (("controller", "type"), "banana",
     r"spec\.controller\.type: expected one of free, low(, [\w-]+)*, got \"banana\""),
    (("holders",), [[0.0, 2.0]], r"spec\.holders: expected at least 2 holders"),
    (("holders",), [[0.0, 2.0], [1.5, 2.0]], r"spec\.holders\[1\]: 1\.500 m from holders\[0\], "
                                             r"beyond the primate's reach of 1\.200 m"),
    (("holders",), [[0.0, 2.0], [0.9, 2.0], [0.5, 2.0]],
     r"spec\.holders\[2\]\[0\]: holders must be listed in one direction, along \+x"),
    (("frame_end",), 1, r"spec\.frame_end: must be after frame_start"),
    (("sim", "integrator"), "Verlet", r"spec\.sim\.integrator: expected one of"),
    (("sim", "grasp_tolerance_m"), 0.5, r"spec\.sim: grasp_tolerance_m must be at most"),
]


@pytest.mark.parametrize("path,value,message", BAD_SPECS, ids=[m[0][0] + str(i)
                                                               for i, m in enumerate(BAD_SPECS)])
def test_bad_spec_fails_with_one_line_naming_the_field(tmp_path, short_spec, path, value, message,
                                                       write_json, run_cli, error_line):
    spec = write_json("bad.json", _mutate(short_spec, path, value))
    out = tmp_path / "out.blend"
    rc, _, err = run_cli("bake", "--spec", spec, "--out", out,
                         "--report", tmp_path / "r.json", "--render", tmp_path / "p.png")
    assert rc != 0
    assert re.search(message, error_line(err)), err
    assert list(tmp_path.iterdir()) == [tmp_path / "bad.json"]  # no OUT.blend, nothing else


def test_bad_arguments_and_files_fail_cleanly(tmp_path, short_spec, write_json,
                                              run_cli, error_line):
    spec = write_json("spec.json", short_spec)
    cases = [
        (["bake", "--spec", spec, "--report", tmp_path / "r.json"], "required: --out"),
        (["bake", "--spec", spec, "--out", tmp_path / "o.blend", "--report", tmp_path / "r.json",
          "--controller", "banana"], "--controller: invalid choice"),
        (["bake", "--spec", tmp_path / "missing.json", "--out", tmp_path / "o.blend",
          "--report", tmp_path / "r.json"], "cannot read"),
        (["bake", "--out", tmp_path / "o.blend", "--report", tmp_path / "r.json"], "nothing to bake"),
        (["bake", "--spec", spec, "--out", tmp_path / "o.txt", "--report", tmp_path / "r.json"],
         "expected a .blend"),
        (["bake", tmp_path / "none.blend", "--out", tmp_path / "o.blend",
          "--report", tmp_path / "r.json"], "no such .blend"),
    ]
    (tmp_path / "broken.json").write_text('{"holders": [[0, 2], [0.9, 2]],}')
    cases.append((["bake", "--spec", tmp_path / "broken.json", "--out", tmp_path / "o.blend",
                   "--report", tmp_path / "r.json"], "is not valid JSON"))
    # an output that cannot be written (its folder is a file) fails before the run, by option
    (tmp_path / "afile").write_text("")
    for option in ("--out", "--report", "--render"):
        paths = {"--out": tmp_path / "o.blend", "--report": tmp_path / "r.json"}
        paths[option] = tmp_path / "afile" / {"--out": "o.blend", "--report": "r.json",
                                              "--render": "p.png"}[option]
        argv = ["bake", "--spec", spec] + [a for kv in paths.items() for a in kv]
        cases.append((argv, f"{option} {paths[option]}: cannot write there"))
    for argv, needle in cases:
        rc, _, err = run_cli(*argv)
        assert rc == 2, (argv, err)
        assert needle in error_line(err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "broken.json", "spec.json"]


def test_deleted_holder_in_blend_fails_cleanly(mods, tmp_path, short_spec, write_json,
                                               run_cli, error_line):
    spec = write_json("spec.json", short_spec)
    baked = tmp_path / "baked.blend"
    rc, _, err = run_cli("bake", "--spec", spec, "--out", baked,
                         "--report", tmp_path / "r.json")
    assert rc == 0, err
    bpy.ops.wm.open_mainfile(filepath=str(baked))
    scene = bpy.context.scene
    for holder in mods.holders.find_holders(scene)[1:]:
        bpy.data.objects.remove(holder)
    broken = tmp_path / "broken.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(broken))
    out = tmp_path / "out.blend"
    rc, _, err = run_cli("bake", broken, "--out", out, "--report", tmp_path / "r2.json")
    assert rc == 2
    assert "1 holder(s); at least two" in error_line(err)
    assert not out.exists() and not (tmp_path / "r2.json").exists()
    # A spec on top of a file that already has a rig is refused too.
    rc, _, err = run_cli("bake", baked, "--spec", spec, "--out", out,
                         "--report", tmp_path / "r2.json")
    assert rc == 2 and "already has a brachiation rig" in error_line(err)
    assert not out.exists()


def test_demo_spec_is_valid(mods, demo_spec):
    spec = mods.spec.parse_spec(demo_spec)
    assert spec.controller == "low" and spec.holders.count >= 2
    assert spec.fps == 24 and spec.frame_end > spec.frame_start


def test_python_m_brachiation_subprocess(tmp_path, short_spec, write_json, error_line):
    """``python -m brachiation`` (root __main__.py) enables the extension as Blender does and
    runs the same handler: here with a render, and once failing."""
    link_parent = tmp_path / "src"
    link_parent.mkdir()
    os.symlink(REPO_ROOT, link_parent / "brachiation", target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(link_parent))
    env.pop("BLENDER_USER_RESOURCES", None)
    spec = write_json("spec.json", short_spec)
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "brachiation", "bake", "--spec", spec, "--controller", "low",
         "--out", out / "demo.blend", "--report", out / "demo.json", "--render", out / "demo.png",
         "--preview-samples", "4"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "demo.json").read_text())
    assert report["summary"]["holders_reached"] == [1]
    assert report["inputs"]["blender_version"] == bpy.app.version_string
    png = (out / "demo.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert (out / "demo.blend").read_bytes()[:4] in (b"BLEN", b"\x28\xb5\x2f\xfd")  # plain, zstd

    bad = write_json("bad.json", _mutate(short_spec, ("holders", 2, 1), "a"))
    proc = subprocess.run(
        [sys.executable, "-m", "brachiation", "bake", "--spec", bad, "--out", out / "bad.blend",
         "--report", out / "bad.json"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert error_line(proc.stderr) == \
        'brachiation: error: spec.holders[2][1]: expected a number, got "a"'
    assert not (out / "bad.blend").exists()


def test_late_failure_leaves_no_output(mods, tmp_path, short_spec, monkeypatch,
                                       write_json, run_cli, error_line):
    """A failure after the physics ran and OUT.blend went to its temporary file (here the preview
    render) still leaves no output at all."""
    out, report, png = tmp_path / "o" / "out.blend", tmp_path / "o" / "r.json", tmp_path / "o" / "p.png"

    def broken_render(*_args, **_kwargs):
        raise mods.errors.BrachiationError("preview render failed: no GPU backend (test)")

    monkeypatch.setattr(mods.preview, "render_preview", broken_render)
    rc, _, err = run_cli("bake", "--spec", write_json("spec.json", short_spec),
                         "--out", out, "--report", report, "--render", png)
    assert rc == 2 and error_line(err).endswith("no GPU backend (test)")
    assert list((tmp_path / "o").iterdir()) == []


def test_spec_body_mass_splits_into_link_masses(mods):
    """``primate.mass_kg`` is the whole body: alone it scales the default link masses (4.4 +
    2 x 0.8 = 6 kg); with one link mass the other links take the rest."""
    base = {"holders": [[0.0, 0.0], [0.9, 0.0]], "controller": {"type": "free"}}
    p = mods.spec.parse_spec({**base, "primate": {"mass_kg": 12.0}}).primate
    assert (p.trunk_mass_kg, p.arm_mass_kg) == pytest.approx((8.8, 1.6))
    p = mods.spec.parse_spec({**base, "primate": {"mass_kg": 8.0, "arm_mass_kg": 1.0}}).primate
    assert (p.trunk_mass_kg, p.arm_mass_kg) == pytest.approx((6.0, 1.0))
    p = mods.spec.parse_spec({**base, "primate": {"mass_kg": 8.0, "trunk_mass_kg": 5.0}}).primate
    assert (p.trunk_mass_kg, p.arm_mass_kg) == pytest.approx((5.0, 1.5))
    assert p.arm.inertia_kgm2 == pytest.approx(1.5 * 0.6 ** 2 / 12.0)  # derived from the new mass


def test_from_frame_resimulates_a_baked_blend(mods, tmp_path, short_spec, write_json, run_cli,
                                              error_line):
    """``bake FILE.blend --from-frame N``: the low level from the state the file's bake recorded
    at frame N; the keys before N are the file's, the report covers N on."""
    spec = write_json("spec.json", short_spec)
    first = tmp_path / "first.blend"
    rc, _, err = run_cli("bake", "--spec", spec, "--out", first, "--report", tmp_path / "first.json")
    assert rc == 0, err
    rc, out, err = run_cli("bake", first, "--from-frame", 12, "--out", tmp_path / "second.blend",
                           "--report", tmp_path / "second.json")
    assert rc == 0, err
    a = json.loads((tmp_path / "first.json").read_text())
    b = json.loads((tmp_path / "second.json").read_text())
    assert b["summary"]["resumed_from_frame"] == 12
    assert b["frames"]["frame"][0] == 12 and b["frames"]["frame"][-1] == a["frames"]["frame"][-1]
    # the same curves from the same state: the same motion (within 0.1 mm) and the same grasp
    k = a["frames"]["frame"].index(12)
    assert b["frames"]["shoulder_x_m"] == pytest.approx(a["frames"]["shoulder_x_m"][k:], abs=1e-4)
    assert [e["holder"] for e in b["events"] if e["type"] == "grasp"] == \
        [e["holder"] for e in a["events"] if e["type"] == "grasp" and e["frame"] >= 12]
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "second.blend"))
    rig = mods.rig.find_rig(bpy.context.scene)
    f2, v2 = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    bpy.ops.wm.open_mainfile(filepath=str(first))
    rig = mods.rig.find_rig(bpy.context.scene)
    f1, v1 = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    np.testing.assert_array_equal(f2, f1)
    np.testing.assert_array_equal(v2[f2 < 12], v1[f1 < 12])
    for argv, words in (
            (["--spec", spec, "--from-frame", 12], "--from-frame: re-simulates a baked .blend"),
            ([first, "--from-frame", 12, "--controller", "mid"], "only with --controller low, free, mid-low or high-low"),
            ([first, "--from-frame", 9999], "resume frame 9999 must lie inside the frame range")):
        rc, _, err = run_cli("bake", *argv, "--out", tmp_path / "x.blend", "--report", tmp_path / "x.json")
        assert rc != 0 and words in error_line(err), err
    assert not (tmp_path / "x.blend").exists()


def test_spec_holders_listed_along_minus_x_bake_the_mirrored_swing(mods, tmp_path, short_spec,
                                                                   write_json, run_cli):
    """Holders listed along -x build the rig turned round; the bake is the +x bake mirrored: the
    same events at the same frames, the same state outputs, the rig's x keys negated."""
    mirrored = copy.deepcopy(short_spec)
    mirrored["holders"] = [[-x, z] for x, z in short_spec["holders"]]
    runs = {}
    for name, spec in (("plus", short_spec), ("minus", mirrored)):
        rc, _, err = run_cli("bake", "--spec", write_json(f"{name}.json", spec), "--controller", "low",
                             "--out", tmp_path / f"{name}.blend",
                             "--report", tmp_path / f"{name}_report.json")
        assert rc == 0, err
        with open(tmp_path / f"{name}_report.json", encoding="utf-8") as handle:
            runs[name] = json.load(handle)
    plus, minus = runs["plus"], runs["minus"]
    assert minus["summary"]["holders_reached"] == plus["summary"]["holders_reached"] == [1]
    assert [(e["frame"], e["type"], e["hand"], e["holder"]) for e in minus["events"]] == \
        [(e["frame"], e["type"], e["hand"], e["holder"]) for e in plus["events"]]
    for key in ("d_gt_m", "theta_h_deg", "kinetic_energy_j"):
        np.testing.assert_allclose(np.array(minus["frames"][key], dtype=float),
                                   np.array(plus["frames"][key], dtype=float), atol=1e-9, equal_nan=True)
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "minus.blend"))
    rig = mods.rig.find_rig(bpy.context.scene)
    assert mods.rig.facing(rig) == -1.0
    xs = [h.location.x for h in mods.holders.find_holders(bpy.context.scene, -1.0)]
    assert xs == pytest.approx([x for x, _ in mirrored["holders"]])
    f, v = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "plus.blend"))
    rig = mods.rig.find_rig(bpy.context.scene)
    f0, v0 = mods.fcurve_io.read_keys(mods.compat.find_fcurve(rig, "location", 0))
    np.testing.assert_array_equal(f, f0)
    assert v == pytest.approx(-v0, abs=1e-6)
    # a list that turns back is refused by name
    zigzag = copy.deepcopy(mirrored)
    zigzag["holders"] = [[0.0, 2.0], [-0.9, 2.0], [-0.5, 2.0]]
    rc, _, err = run_cli("bake", "--spec", write_json("zig.json", zigzag), "--out", tmp_path / "z.blend",
                         "--report", tmp_path / "z.json")
    assert rc == 2 and "spec.holders[2][0]: holders must be listed in one direction, along -x" in err
