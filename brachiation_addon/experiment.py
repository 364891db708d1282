"""The paper's experiment (section 6, Table 2, Figure 4), reproducible by one command.

``brachiation experiment --spec demo/experiment_spec.json --out out/experiment`` (``make
experiment``) bakes ONE scene, the single swing-and-grasp of
:func:`physics.optimise.single_swing_setup` (demo/experiment_spec.json), once per row of the
paper's Table 2, each through the headless bake (:func:`.bake_command.bake`, the same code as
``brachiation bake``), and writes per row ``<ROW>.blend``, ``<ROW>_REPORT.json`` and the
onion-skin preview ``fig4_<ROW>.png`` (Workbench), then ``table2.json`` and ``table2.md``.

Rows (:data:`ROWS`):

=====  =============================================================================
FS     free swing: zero torque (``--controller free``)
L      low level: the spec's torque keys, the extension's default torque curve
       (``--controller low``)
M      mid level: the mid-level controller, its torques baked as torque F-curves
       (``--controller mid``)
H      high level: the optimiser (:func:`physics.optimise.optimise`) with :data:`H_SETTINGS`
       (fixed seed, modest budget), its curves baked as torque F-curves (``--controller high``)
M-L    ``--controller mid-low --refine demo/experiment_refine_ml.json``
H-L    ``--controller high-low --refine demo/experiment_refine_hl.json``
=====  =============================================================================

Measures (:func:`measure`), over the swing: from the start to the grasp of the target (the
whole clip when it is never grasped), from a re-run of the row's physics sampled at every step
(the bake's REPORT.json samples once per frame; the physics is the same, only the sampling
differs): E_K (max kinetic energy, J), E_P (max, J, relative to the holder) and the centre of
mass's greatest height relative to the holder (m; the paper's E_p column read as a height:
an inference from the numbers' ranges), smallest D_gt, grasp success, palm speed and kinetic
energy lost at the grasp, time of the grasp, peak shoulder speed, peak torque, actuator work,
and the posture at the grasp (trunk angle from the vertical gamma, shoulder angles).

Any failure raises :class:`BrachiationError` (the command prints one line, exits non-zero).
"""
from __future__ import annotations

import math
import os
import time
from typing import Dict, List, Optional, Sequence

import bpy
import numpy as np

from ..physics.simulator import Simulator
from . import controllers
from .bake_command import bake, default_args
from .command import UsageError, abs_path
from .errors import BrachiationError, read_json_file
from .outputs import OutputSet, check_distinct
from .problem import read_problem
from .refine import load_refine
from .report import write_json_atomic
from .rig import find_rig

#: Table 2's rows, in the paper's order.
ROWS = ("FS", "L", "M", "H", "H-L", "M-L")
#: The bake controller of each row (``brachiation bake --controller ...``).
ROW_CONTROLLER = {"FS": "free", "L": "low", "M": "mid", "H": "high", "H-L": "high-low",
                  "M-L": "mid-low"}
#: The paper's Table 2 (E_k, E_p, grasped, qualitative evaluation).
PAPER_TABLE2 = {
    "FS": (24.7, -0.894, False, "Lack of strength, grasping unsuccessful"),
    "L": (28.1, -0.894, True, "Uniform motion, lack of momentum"),
    "M": (32.6, -0.768, True, "Strong momentum, excessive power"),
    "H": (27.9, -0.707, True, "Grasping posture unnatural"),
    "H-L": (25.8, -0.736, True, "Grasping posture more natural"),
    "M-L": (51.2, -0.779, True, "Realistic motion achieved"),
}
#: The paper states FS's smallest D_gt (0.8); no other row's.
PAPER_FS_MIN_D_GT = 0.8

#: The refinement files' default names, in the spec's folder (demo/).
DEFAULT_REFINE = {"M-L": "experiment_refine_ml.json", "H-L": "experiment_refine_hl.json"}

#: H and H-L: the high-level bake's settings (spec.controller fields of ``type: high``): a fixed
#: seed and a modest budget (one forward swing, at most 60 s; it grasps after 768 candidate
#: evaluations, 10-20 s on 2 shared cores).  The shared spec's ``controller`` section is the L
#: row's (torque keys), which the other controllers reject as unknown fields, so these rows bake
#: ``<ROW>_spec.json``: the same file with only this ``controller`` section (written beside the
#: outputs, for review).
H_SETTINGS = {"seed": 0, "threads": 2, "warm_start": "default", "time_budget_s": 60.0,
              "max_forward_swings": 1}

#: table columns: (key, header, format)
COLUMNS = (
    ("row", "row", "{}"),
    ("controller", "controller", "{}"),
    ("max_kinetic_energy_j", "E_K max (J)", "{:.2f}"),
    ("max_potential_energy_j", "E_P max (J)", "{:.2f}"),
    ("max_com_height_m", "COM height max (m)", "{:.3f}"),
    ("min_d_gt_m", "smallest D_gt (m)", "{:.3f}"),
    ("grasp", "grasp", "{}"),
    ("grasp_time_s", "grasp at (s)", "{:.3f}"),
    ("palm_speed_m_s", "palm speed (m/s)", "{:.2f}"),
    ("kinetic_energy_lost_j", "E_K lost (J)", "{:.2f}"),
    ("peak_joint_speed_rad_s", "peak joint speed (rad/s)", "{:.1f}"),
    ("peak_torque_nm", "peak torque (N m)", "{:.1f}"),
    ("actuator_work_j", "actuator work (J)", "{:.2f}"),
    ("gamma_at_grasp_deg", "trunk from vertical at grasp (deg)", "{:.0f}"),
    ("paper_e_k", "paper E_k", "{:.1f}"),
    ("paper_e_p", "paper E_p", "{:.3f}"),
    ("paper_grasp", "paper grasp", "{}"),
)


# -- measuring -----------------------------------------------------------------------------------
def _first_target_grasp(traj):
    target = traj.holders.target
    for e in traj.events:
        if e.type == "grasp" and (target is None or e.holder == target):
            return e
    return None


def measure(traj) -> Dict[str, object]:
    """Table 2's measures of one row's trajectory (see the module docstring), over the swing:
    from the start to the first grasp of the target (inclusive), or the whole trajectory."""
    g = _first_target_grasp(traj)
    t = np.asarray(traj.time_s, dtype=float)
    t_end = g.time_s if g is not None else float(t[-1])
    m = t <= t_end + 1e-9
    d = np.asarray(traj.d_gt_m, dtype=float)[m]
    d = d[np.isfinite(d)]
    q, qd = np.asarray(traj.qpos)[m], np.asarray(traj.qvel)[m]
    out: Dict[str, object] = {
        "window_end_s": float(t_end),
        "window": "start to the grasp" if g is not None else "whole clip (no grasp)",
        "max_kinetic_energy_j": float(np.max(traj.kinetic_energy_j[m])),
        "max_potential_energy_j": float(np.max(traj.potential_energy_j[m])),
        "max_com_height_m": float(np.max(traj.com_height_m[m])),
        "min_d_gt_m": float(d.min()) if d.size else None,
        "grasp": g is not None,
        "grasp_time_s": float(g.time_s) if g is not None else None,
        "grasp_hand": g.hand if g is not None else None,
        "palm_speed_m_s": float(g.palm_speed_m_s) if g is not None else None,
        "kinetic_energy_lost_j": float(g.kinetic_energy_lost_j) if g is not None else None,
        "peak_joint_speed_rad_s": float(np.abs(qd[:, 3:5]).max()),
        "peak_torque_nm": float(np.abs(np.asarray(traj.torque_nm)[m]).max()),
        "actuator_work_j": float(np.asarray(traj.actuator_work_j)[m][-1]),
        "gamma_at_grasp_deg": None, "shoulder_deg_at_grasp": None,
        "grasps_in_clip": [int(e.holder) for e in traj.grasp_events()],
        "misses": sum(1 for e in traj.events if e.type == "miss"),
    }
    if g is not None:
        k = int(np.flatnonzero(m)[-1])
        out["gamma_at_grasp_deg"] = float(np.degrees(traj.gamma_rad[k]))
        out["shoulder_deg_at_grasp"] = [float(v) for v in np.degrees(q[-1, 3:5])]
    return out


def dense_run(scene, rig, controller: str, frame_end: Optional[int] = None):
    """Re-run the physics of ``rig``'s last bake sampled at every physics step: the same
    controller (:mod:`.controllers`) and inputs as :func:`.bake.simulate_run`,
    only the output sampling differs."""
    problem = read_problem(scene, rig)
    if frame_end is not None and problem.frame_start < frame_end < problem.frame_end:
        problem = problem._replace(frame_end=int(frame_end))
    duration_s = (problem.frame_end - problem.frame_start) / problem.fps
    dt = problem.settings.timestep_s
    step_times_s = np.arange(int(round(duration_s / dt)) + 1) * dt
    torque = controllers.get(controller).make_source(scene, rig, problem, step_times_s)
    if hasattr(torque, "run_bake"):
        return torque.run_bake(problem, duration_s, dt)
    return Simulator(problem.params, problem.holders, problem.settings, problem.start).run(
        torque, duration_s, sample_dt_s=dt)


# -- the table -----------------------------------------------------------------------------------
def build_table(measured: Dict[str, Dict[str, object]]) -> Dict[str, object]:
    """table2.json: one entry per measured row (in :data:`ROWS` order) with every column of
    :data:`COLUMNS` (None where it does not apply), the paper's numbers beside ours, and the
    qualitative comparison (:func:`compare`)."""
    rows = []
    for name in ROWS:
        if name not in measured:
            continue
        r = dict(measured[name])
        e_k, e_p, grasp, words = PAPER_TABLE2[name]
        r.update(row=name, controller=r.get("controller", ROW_CONTROLLER[name]), paper_e_k=e_k,
                 paper_e_p=e_p, paper_grasp=grasp, paper_evaluation=words)
        for key, _h, _f in COLUMNS:
            r.setdefault(key, None)
        rows.append(r)
    return {
        "columns": [{"key": k, "header": h} for k, h, _f in COLUMNS],
        "rows": rows,
        "paper": {"table2": {k: {"e_k": v[0], "e_p": v[1], "grasp": v[2], "evaluation": v[3]}
                             for k, v in PAPER_TABLE2.items()},
                  "fs_min_d_gt_m": PAPER_FS_MIN_D_GT,
                  "reading": ("E_k read as joules (max kinetic energy over the swing); E_p read as "
                              "the centre of mass's greatest height relative to the holder, in m "
                              "(potential energy per unit weight). Both are inferences from the "
                              "numbers' ranges, the paper does not say")},
        "window": "each row from its start to the grasp of holder 1 (FS: the whole clip)",
        "comparison": compare(rows),
    }


def compare(rows: Sequence[Dict[str, object]]) -> Dict[str, object]:
    """What agrees with the paper qualitatively and what does not (computed, not asserted)."""
    by = {r["row"]: r for r in rows}
    out: Dict[str, object] = {}
    out["grasp_pattern_matches"] = all(bool(r["grasp"]) == bool(r["paper_grasp"]) for r in rows)
    out["grasp_mismatches"] = [r["row"] for r in rows if bool(r["grasp"]) != bool(r["paper_grasp"])]
    if "FS" in by and by["FS"]["min_d_gt_m"] is not None:
        out["fs_min_d_gt_m"] = by["FS"]["min_d_gt_m"]
    for key, paper_key in (("max_kinetic_energy_j", "paper_e_k"), ("max_com_height_m", "paper_e_p")):
        names = [r["row"] for r in rows]
        ours = sorted(names, key=lambda n: by[n][key])
        theirs = sorted(names, key=lambda n: by[n][paper_key])
        out[f"order_{key}_ours"] = ours
        out[f"order_{key}_paper"] = theirs
        out[f"order_{key}_matches"] = ours == theirs
        pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]
                 if by[a][paper_key] != by[b][paper_key]]
        agree = sum(1 for a, b in pairs
                    if (by[a][key] - by[b][key]) * (by[a][paper_key] - by[b][paper_key]) > 0)
        out[f"pairs_{key}_same_order"] = f"{agree}/{len(pairs)}"
    return out


def _cell(value, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float) and not math.isfinite(value):
        return "-"
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def table_markdown(table: Dict[str, object]) -> str:
    """table2.md: the measured table beside the paper's numbers, and the comparison."""
    cols = COLUMNS
    lines = ["# Table 2, measured (beside the paper's numbers)", "",
             f"Window: {table['window']}. Paper columns: {table['paper']['reading']}.", "",
             "| " + " | ".join(h for _k, h, _f in cols) + " |",
             "|" + "---|" * len(cols)]
    for r in table["rows"]:
        lines.append("| " + " | ".join(_cell(r.get(k), f) for k, _h, f in cols) + " |")
    c = table["comparison"]
    lines += ["", "Paper's qualitative evaluation: " + "; ".join(
        f"{r['row']}: {r['paper_evaluation']}" for r in table["rows"]) + ".", ""]
    lines.append(f"- grasp pattern as in the paper (FS fails, the others grasp): "
                 f"{'yes' if c['grasp_pattern_matches'] else 'no, rows ' + ', '.join(c['grasp_mismatches'])}")
    for key, label in (("max_kinetic_energy_j", "E_K"), ("max_com_height_m", "COM height (E_p)")):
        lines.append(f"- {label} order, low to high: ours {' < '.join(c[f'order_{key}_ours'])}; "
                     f"paper {' < '.join(c[f'order_{key}_paper'])}; row pairs in the same order "
                     f"{c[f'pairs_{key}_same_order']}")
    for name, r in ((r["row"], r) for r in table["rows"]):
        if r.get("refine"):
            lines.append(f"- {name} refinement ({r['refine'].get('file')}): "
                         f"{r['refine'].get('description', '')}")
    return "\n".join(lines) + "\n"


# -- running the rows ----------------------------------------------------------------------------
def _write_high_spec(spec_path: str, path: str, controller: str) -> None:
    """``path``: the spec at ``spec_path`` with the controller section ``{"type": controller,
    **H_SETTINGS}`` (the scene itself unchanged)."""
    data = read_json_file(spec_path, "spec")
    if not isinstance(data, dict):
        raise BrachiationError(f"spec: {spec_path}: expected an object")
    data["controller"] = {"type": controller, **H_SETTINGS}
    data["description"] = (f"{data.get('description', '')} [{os.path.basename(path)}: written by "
                           f"'brachiation experiment' from {os.path.basename(spec_path)}, controller "
                           "section replaced by the high-level settings]").strip()
    write_json_atomic(path, data)


def _row_paths(name: str, out_dir: str) -> Dict[str, str]:
    """The files row ``name`` writes in ``out_dir`` (H and H-L: their spec too)."""
    paths = {"blend": os.path.join(out_dir, f"{name}.blend"),
             "report": os.path.join(out_dir, f"{name}_REPORT.json"),
             "render": os.path.join(out_dir, f"fig4_{name}.png")}
    if ROW_CONTROLLER[name] in ("high", "high-low"):
        paths["spec"] = os.path.join(out_dir, f"{name}_spec.json")
    return paths


def run_row(name: str, spec_path: str, out_dir: str, refine_path: Optional[str], cache: Dict,
            log=print) -> Dict[str, object]:
    """Bake one row (files in ``out_dir``) and measure it; returns the row's table entry."""
    controller = ROW_CONTROLLER[name]
    paths = _row_paths(name, out_dir)
    edits = load_refine(refine_path) if refine_path else None
    t0 = time.perf_counter()
    row_spec = paths.get("spec", spec_path)
    if "spec" in paths:
        _write_high_spec(spec_path, row_spec, controller)
    # an empty file first: cli.bake would otherwise bake the file the previous row opened
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    report = bake(default_args(spec=row_spec, controller=controller, refine=refine_path,
                                 out=paths["blend"], report=paths["report"],
                                 render=paths["render"]), log=log)
    # M-L / H-L: the bake ends with the low-level re-simulation of the (edited) curves; H: the
    # baked keys replay the optimised curve exactly (FREE flat handles), so it is re-run as "low"
    # rather than optimised again
    measure_controller = {"mid-low": "low", "high-low": "low", "high": "low"}.get(controller,
                                                                                 controller)
    scene = bpy.context.scene
    rig = find_rig(scene, prefer=bpy.context.view_layer.objects.active)
    traj = dense_run(scene, rig, measure_controller, int(report["frame_end"]))
    row = measure(traj)
    # the dense re-run is the bake's physics: the same grasps (within a frame)
    baked = [(e["holder"], e["time_s"]) for e in report["events"] if e["type"] == "grasp"]
    dense = [(int(e.holder), e.time_s) for e in traj.grasp_events()]
    if [h for h, _ in baked] != [h for h, _ in dense] or any(
            abs(a - b) > 1.0 / report["fps"] for (_h, a), (_k, b) in zip(baked, dense)):
        raise BrachiationError(f"experiment row {name}: the per-step re-run grasps {dense}, the "
                               f"bake {baked}")
    row.update(controller=controller, seconds=time.perf_counter() - t0,
               files={k: os.path.relpath(v) for k, v in paths.items()},
               report_summary={k: report["summary"].get(k) for k in (
                   "grasp_success", "holders_reached", "min_d_gt_m", "max_kinetic_energy_j")})
    if edits is not None:
        description = read_json_file(refine_path, "refine").get("description", "")
        row["refine"] = {"file": os.path.relpath(refine_path), "description": description,
                         "edits": report.get("refine", {}).get("edits", [])}
    if "high" in report:
        h = report["high"]
        row["high"] = {k: h.get(k) for k in ("success", "seed", "nthread", "wall_time_s",
                                              "evaluations", "config", "warm_start", "message")}
    if name == "M" and "midlevel" in report:
        row["torque_keys"] = report["midlevel"].get("torque_keys")
    return row


def parse_rows(text: Optional[str]) -> List[str]:
    """``--rows FS,L,...`` -> row names (case-insensitive), in :data:`ROWS` order."""
    if not text:
        return list(ROWS)
    want = [w.strip().upper() for w in text.split(",") if w.strip()]
    bad = [w for w in want if w not in ROWS]
    if bad or not want:
        raise UsageError(f"--rows: unknown row {', '.join(bad) or repr(text)}; rows: {', '.join(ROWS)}")
    return [r for r in ROWS if r in want]


def run_experiment(args, log=print) -> Dict[str, object]:
    """The ``experiment`` action: every requested row, then table2.json / table2.md."""
    t0 = time.perf_counter()
    spec_path = abs_path(args.spec)
    if not spec_path or not os.path.isfile(spec_path):
        raise UsageError(f"--spec {args.spec}: no such file")
    out_dir = abs_path(args.out)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise UsageError(f"--out {args.out}: not a folder")
    rows = parse_rows(args.rows)
    refine = {"M-L": args.refine_ml, "H-L": args.refine_hl}
    for name in ("M-L", "H-L"):
        path = abs_path(refine[name]) if refine[name] else os.path.join(
            os.path.dirname(spec_path), DEFAULT_REFINE[name])
        if name in rows and not os.path.isfile(path):
            raise UsageError(f"the {name} refinement file {path}: no such file")
        refine[name] = path if name in rows else None
    check_distinct({"--spec": spec_path, "--refine-ml": refine["M-L"], "--refine-hl": refine["H-L"]},
                   {f"--out (its {os.path.basename(path)})": path for path in
                    [p for n in rows for p in _row_paths(n, out_dir).values()]
                    + [os.path.join(out_dir, "table2.json"), os.path.join(out_dir, "table2.md")]})
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out {out_dir}: cannot create the folder ({err.strerror or err})") from None
    measured: Dict[str, Dict[str, object]] = {}
    cache: Dict[str, object] = {}
    for name in rows:
        log(f"brachiation: experiment row {name} ({ROW_CONTROLLER[name]})")
        try:
            measured[name] = run_row(name, spec_path, out_dir, refine.get(name), cache, log)
        except BrachiationError as err:
            if str(err).startswith("experiment row"):
                raise
            raise BrachiationError(f"experiment row {name}: {err}") from None
    table = build_table(measured)
    table.update(spec=os.path.relpath(spec_path), seconds=time.perf_counter() - t0)
    md = table_markdown(table)
    with OutputSet() as outputs:  # both tables or neither; no temporary file left (outputs.py)
        write_json_atomic(outputs.add(os.path.join(out_dir, "table2.json"), ".json"), table)
        tmp_md = outputs.add(os.path.join(out_dir, "table2.md"), ".md")  # (noted before created)
        with open(tmp_md, "w", encoding="utf-8") as handle:
            handle.write(md)
        outputs.commit()
    log(md)
    log(f"brachiation: experiment: {len(rows)} rows in {table['seconds']:.0f} s; wrote "
        f"{os.path.join(out_dir, 'table2.json')} and table2.md")
    return table


def add_parser(sub) -> None:
    """The ``experiment`` subcommand's arguments (cli.build_parser)."""
    p = sub.add_parser("experiment", help="the paper's experiment: Table 2 and Figure 4",
                       description="Bake the paper's single swing-and-grasp once per Table 2 row "
                       "(FS, L, M, H, H-L, M-L), render Figure 4, write table2.json/.md.")
    p.add_argument("--spec", required=True, metavar="SPEC.json",
                   help="the experiment scene (demo/experiment_spec.json)")
    p.add_argument("--out", required=True, metavar="FOLDER", help="output folder")
    p.add_argument("--rows", default=None, metavar="FS,L,...",
                   help=f"rows to run (default all: {','.join(ROWS)})")
    p.add_argument("--refine-ml", default=None, metavar="REFINE.json",
                   help=f"M-L's torque-key edits (default: {DEFAULT_REFINE['M-L']} beside the spec)")
    p.add_argument("--refine-hl", default=None, metavar="REFINE.json",
                   help=f"H-L's torque-key edits (default: {DEFAULT_REFINE['H-L']} beside the spec)")
