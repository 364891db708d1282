"""The paper's experiment (brachiation_addon/experiment.py, ``brachiation experiment``): the
shared spec is the single swing-and-grasp setup, the FS row falls short and the L row grasps
(real bakes and simulations), the table builder fills every column, and the command with
``--rows FS,L`` writes table2.json / table2.md, the .blend, REPORT.json and Figure 4 per row."""
import json
import os
import math
import pathlib

import pytest

pytestmark = pytest.mark.newest_bpy_only  # (tables and rows; the bakes are tested elsewhere)

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
SPEC = REPO_ROOT / "demo" / "experiment_spec.json"


@pytest.fixture
def exp(mods):
    return mods.experiment


@pytest.fixture
def fs_l_run(mods, tmp_path, capsys):
    """``brachiation experiment --rows FS,L`` in-process (the registered handler)."""
    out = tmp_path / "experiment"
    rc = mods.cli.handle(["experiment", "--spec", str(SPEC), "--out", str(out), "--rows", "fs,L"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return out, captured.out


def test_spec_is_the_single_swing_setup(mods):
    """demo/experiment_spec.json is physics.optimise.single_swing_setup() (holder heights aside:
    both holders at the same height)."""
    setup = mods.physics.optimise.single_swing_setup()
    spec = mods.spec.load_spec(str(SPEC), None, mods.cli.controller_names())
    assert spec.primate == setup.params
    assert spec.holders.positions_m == setup.holders.positions_m
    assert spec.holders.start_hand == setup.holders.start_hand
    assert spec.start == setup.start
    # the L row's keys are the extension's default torque curve (holding shoulder L)
    default = mods.torque.DEFAULT_KEYS
    assert [list(k) for k in spec.torque.keys_s_nm["L"]] == [list(k) for k in default["holding"]]
    assert [list(k) for k in spec.torque.keys_s_nm["R"]] == [list(k) for k in default["grasping"]]


def test_fs_falls_short_l_grasps_and_files_written(fs_l_run):
    out, stdout = fs_l_run
    table = json.loads((out / "table2.json").read_text())
    rows = {r["row"]: r for r in table["rows"]}
    assert list(rows) == ["FS", "L"]
    fs, low = rows["FS"], rows["L"]
    tol = 0.03
    assert fs["grasp"] is False and fs["grasps_in_clip"] == []
    assert fs["min_d_gt_m"] > 10 * tol  # well above the grasp tolerance (measured 0.79 m)
    assert fs["peak_torque_nm"] == 0.0 and fs["actuator_work_j"] == 0.0
    assert low["grasp"] is True and low["grasp_hand"] == "R"
    # per-step re-run: the last sample before the grasp (the grasp fires within the tolerance at
    # the next step)
    assert low["min_d_gt_m"] < tol + 0.005
    assert 0.8 < low["grasp_time_s"] < 1.3 and 0 < low["palm_speed_m_s"] <= 2.0
    assert low["kinetic_energy_lost_j"] >= 0 and low["actuator_work_j"] > 0
    # E_P in J and the COM height in m describe the same thing: E_P = m g h
    mass = 4.4 + 2 * 0.8
    for r in (fs, low):
        assert r["max_potential_energy_j"] == pytest.approx(mass * 9.81 * r["max_com_height_m"], rel=1e-3)
        assert r["max_com_height_m"] < 0  # the COM stays below the holder
    # the per-step measure agrees with the bake's REPORT.json (sampled per frame)
    assert fs["report_summary"]["grasp_success"] is False and low["report_summary"]["grasp_success"]
    assert abs(fs["report_summary"]["min_d_gt_m"] - fs["min_d_gt_m"]) < 0.05
    for name in ("FS", "L"):
        for f in (f"{name}.blend", f"{name}_REPORT.json", f"fig4_{name}.png"):
            assert (out / f).is_file() and (out / f).stat().st_size > 0, f
        report = json.loads((out / f"{name}_REPORT.json").read_text())
        assert report["controller"] == {"FS": "free", "L": "low"}[name]
    md = (out / "table2.md").read_text()
    assert "| FS | free |" in md and "| L | low |" in md and "24.7" in md and "28.1" in md
    assert "table2.json" in stdout
    assert not [n for n in os.listdir(out) if n.startswith(".")]  # no temporary file left


def test_table_builder_has_every_column(exp):
    fake = {}
    for i, name in enumerate(exp.ROWS):
        grasp = name != "FS"
        fake[name] = {"max_kinetic_energy_j": 10.0 + i, "max_potential_energy_j": -30.0 + i,
                      "max_com_height_m": -0.6 + 0.01 * i, "min_d_gt_m": 0.02 if grasp else 0.8,
                      "grasp": grasp, "grasp_time_s": 1.0 if grasp else None,
                      "palm_speed_m_s": 1.0 if grasp else None,
                      "kinetic_energy_lost_j": 0.5 if grasp else None,
                      "peak_joint_speed_rad_s": 12.0, "peak_torque_nm": 5.0 * i,
                      "actuator_work_j": 2.0 * i, "gamma_at_grasp_deg": 3.0 if grasp else None,
                      "controller": exp.ROW_CONTROLLER[name]}
    table = exp.build_table(fake)
    keys = [c["key"] for c in table["columns"]]
    assert {"max_kinetic_energy_j", "max_potential_energy_j", "max_com_height_m", "min_d_gt_m",
            "grasp", "palm_speed_m_s", "kinetic_energy_lost_j", "peak_joint_speed_rad_s",
            "peak_torque_nm", "actuator_work_j", "grasp_time_s", "paper_e_k",
            "paper_e_p"} <= set(keys)
    assert [r["row"] for r in table["rows"]] == list(exp.ROWS)
    for r in table["rows"]:
        assert set(keys) <= set(r)
        assert (r["paper_e_k"], r["paper_e_p"]) == exp.PAPER_TABLE2[r["row"]][:2]
    c = table["comparison"]
    assert c["grasp_pattern_matches"] is True
    assert c["order_max_com_height_m_ours"] == list(exp.ROWS)  # increasing by construction
    md = exp.table_markdown(table)
    lines = [l for l in md.splitlines() if l.startswith("| ")]
    assert len(lines) == 1 + len(exp.ROWS)
    assert all(l.count("|") == len(keys) + 1 for l in lines)
    json.dumps(table, allow_nan=False)  # JSON-ready


def test_measure_window_ends_at_the_grasp(mods, exp):
    """measure() looks at the swing up to the grasp of the target only."""
    ph = mods.physics
    setup = ph.optimise.single_swing_setup()
    traj = ph.Simulator(setup.params, setup.holders, start=setup.start).run(None, 2.0)
    m = exp.measure(traj)
    assert m["grasp"] is False and m["window_end_s"] == pytest.approx(2.0)
    assert m["min_d_gt_m"] > 0.3 and math.isfinite(m["max_kinetic_energy_j"])


@pytest.mark.parametrize("argv, words", [
    (["--rows", "FS,X"], "--rows: unknown row X"),
    (["--refine-ml", "/nonexistent/refine.json", "--rows", "M-L"], "no such file"),
])
def test_experiment_bad_input_one_line(mods, tmp_path, capsys, argv, words):
    rc = mods.cli.handle(["experiment", "--spec", str(SPEC), "--out", str(tmp_path / "o"), *argv])
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert rc == 2 and len(err) == 1 and err[0].startswith("brachiation: error: ")
    assert words in err[0]
    assert not (tmp_path / "o" / "table2.json").exists()


def test_experiment_unwritable_out_folder(mods, tmp_path, capsys):
    (tmp_path / "afile").write_text("")
    out = tmp_path / "afile" / "exp"  # its parent is a file
    rc = mods.cli.handle(["experiment", "--spec", str(SPEC), "--out", str(out), "--rows", "FS"])
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert rc == 2 and len(err) == 1 and f"--out {out}: cannot create the folder" in err[0], err


def test_experiment_missing_spec(mods, tmp_path, capsys):
    rc = mods.cli.handle(["experiment", "--spec", str(tmp_path / "none.json"), "--out", str(tmp_path)])
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert rc == 2 and len(err) == 1 and "no such file" in err[0]


def _table_rows(mods, out, capsys, rows):
    """``brachiation experiment --rows ROWS`` in-process; table2.json's rows by name."""
    rc = mods.cli.handle(["experiment", "--spec", str(SPEC), "--out", str(out), "--rows", rows])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    return {r["row"]: r for r in json.loads((out / "table2.json").read_text())["rows"]}


def test_ml_refinement_softens_the_catch(mods, tmp_path, capsys):
    """The M-L row (mid-level curves + demo/experiment_refine_ml.json, low-level re-simulation)
    still grasps, and its stated intent holds: a softer catch than M's (slower palm, less
    kinetic energy lost).  Fails when a change to the mid-level controller or its key fit moves
    the key the refinement names: then re-do the refinement (README, the paper's experiment)."""
    rows = _table_rows(mods, tmp_path / "ml", capsys, "M,M-L")
    m, ml = rows["M"], rows["M-L"]
    assert m["grasp"] and ml["grasp"]
    assert ml["palm_speed_m_s"] < m["palm_speed_m_s"]
    assert ml["kinetic_energy_lost_j"] < m["kinetic_energy_lost_j"] - 0.1
    assert [e["hand"] for e in ml["refine"]["edits"]] == ["L"]


def test_hl_refinement_makes_the_grasping_posture_more_upright(mods, tmp_path, capsys):
    """The H row (the optimiser, seed 0, one forward swing) grasps, and the H-L row (its curves +
    demo/experiment_refine_hl.json, low-level re-simulation) still grasps with its stated
    intent: the trunk nearer the vertical at the grasp (Table 1's GRP posture).  Fails when a
    change to the optimiser moves the key the refinement names: then re-do the refinement."""
    rows = _table_rows(mods, tmp_path / "hl", capsys, "H,H-L")
    h, hl = rows["H"], rows["H-L"]
    assert h["grasp"] and hl["grasp"]
    assert abs(hl["gamma_at_grasp_deg"]) < abs(h["gamma_at_grasp_deg"]) - 3.0
    assert [e["hand"] for e in hl["refine"]["edits"]] == ["L"]
