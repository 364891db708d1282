"""The command line's ``bake`` action: ``brachiation bake --spec SPEC.json | FILE.blend ...``.

:func:`add_parser` defines its arguments (cli.build_parser), :func:`bake` runs it, in named steps:
resolve and check the paths (no output is an input, every output writable), read the inputs
(SPEC.json, REFINE.json: validated before the Blender file is touched), open or build the
scene, simulate and bake (``bake.simulate_and_bake``, the sidebar's code), then write every
output to a temporary file in its folder and move them all into place together
(:class:`.outputs.OutputSet`), and print the summary and the bake's warnings (the sidebar's).
:func:`default_args` gives the action's arguments without a command line (experiment.py).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from typing import Dict, Iterator, List, NamedTuple, Optional, Tuple

import bpy
import numpy as np

from . import preview
from . import controllers
from .bake import first_edited_frame, simulate_and_bake, simulate_and_bake_combination
from .bake_warnings import bake_warnings
from .character_scene import bake_characters, character_warnings, describe as describe_character
from .command import COMMAND, CommandParser, UsageError, abs_path, check_interrupted
from .errors import BrachiationError
from .midlevel_bake import replay_deviation, torque_keys_section
from .outputs import OutputSet, check_distinct, check_output
from .refine import apply_refine, check_edit_sizes, load_refine
from .report import _clean, build_report, frame_sample_indices, write_json_atomic
from .rig import find_rig, is_rig
from .spec import build_scene, load_spec


def controller_names() -> List[str]:
    """Controllers the bake knows (the registry, :mod:`.controllers`) and their combinations
    (``controllers.COMBINATIONS``: mid-low, high-low)."""
    return controllers.choices()


def _report_sections(rig, result) -> Dict[str, object]:
    """The controller's own REPORT.json sections (``Controller.report``), if it has any."""
    report = controllers.get(result.controller).report
    return report(rig, result) if report is not None else {}


def _frame_or_auto(text: str):
    if text == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frame number or auto, got {text!r}") from None


def add_parser(sub) -> argparse.ArgumentParser:
    """The ``bake`` subcommand's arguments (cli.build_parser)."""
    bake = sub.add_parser(
        "bake", help="build (from SPEC.json) or open a scene, simulate, bake, report",
        description="Simulate and bake a brachiation scene headless and write a JSON report.")
    bake.add_argument("blend_positional", nargs="?", metavar="FILE.blend",
                      help="a .blend to bake (same as --blend)")
    bake.add_argument("--blend", metavar="FILE.blend",
                      help="a .blend whose rig, holders and torque curves are baked")
    bake.add_argument("--spec", metavar="SPEC.json", help="scene description (see README)")
    bake.add_argument("--controller", choices=controller_names(), default=None,
                      help="controller (default: the spec's controller.type, or the rig's setting)")
    bake.add_argument("--refine", metavar="REFINE.json",
                      help="mid-low and high-low only: torque-key edits applied to the baked "
                      "mid-level (high-level) curves before the low-level re-simulation (see README)")
    bake.add_argument("--from-frame", type=_frame_or_auto, default=None, metavar="N|auto",
                      help="low (or free) with a baked .blend: re-simulate from frame N, starting "
                      "from the state that bake recorded there; its keys before N stay; auto: "
                      "from the key before the first torque key edited since the file's mid- or "
                      "high-level bake. With mid-low / high-low: the re-simulation starts at N, "
                      "or (auto) at the key before the first --refine edit")
    bake.add_argument("--out", required=True, metavar="OUT.blend", help="the baked .blend to write")
    bake.add_argument("--report", required=True, metavar="REPORT.json", help="the report to write")
    bake.add_argument("--render", metavar="PREVIEW.png",
                      help="a stroboscopic (onion-skin) preview rendered with Workbench")
    bake.add_argument("--preview-samples", type=int, default=None, metavar="N",
                      help="poses drawn in the preview (default: about one per 0.4 s, 6 to 12, "
                      "plus the grasps)")
    return bake


def default_args(**kw) -> argparse.Namespace:
    """The ``bake`` action's arguments: its parser's defaults (so that a new option cannot be
    missing) with ``kw`` over them."""
    parser = CommandParser(prog=COMMAND)
    add_parser(parser.add_subparsers(dest="action", parser_class=CommandParser))
    base = vars(parser.parse_args(["bake", "--out", "-", "--report", "-"]))
    base.update(out=None, report=None)
    base.update(kw)
    return argparse.Namespace(**base)


# -- files ---------------------------------------------------------------------------------------
class BakePaths(NamedTuple):
    """Absolute paths of the inputs (None: not given) and outputs (``render`` optional)."""
    blend: Optional[str]
    spec: Optional[str]
    refine: Optional[str]
    out: str
    report: str
    render: Optional[str]


@contextlib.contextmanager
def _quiet_native_output() -> Iterator[List[str]]:
    """Collect what Blender's C code prints on stdout/stderr (file saved, render saved, EGL
    notices) instead of mixing it into the command's own output.  Yields a list that holds the
    collected lines afterwards, for error messages."""
    collected: List[str] = []
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no real file descriptors (embedded); leave output alone
        yield collected
        return
    with tempfile.TemporaryFile(mode="w+b") as sink:
        os.dup2(sink.fileno(), 1)
        os.dup2(sink.fileno(), 2)
        try:
            yield collected
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            collected.extend(sink.read().decode("utf-8", "replace").splitlines())


def _open_blend(path: str) -> None:
    if not os.path.isfile(path):
        raise UsageError(f"{path}: no such .blend file")
    if bpy.data.filepath and os.path.samefile(bpy.data.filepath, path):
        return  # Blender already loaded it (blender --background FILE.blend --command ...)
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    except RuntimeError as err:
        raise BrachiationError(f"{path}: cannot open: {str(err).strip().splitlines()[-1]}") from None


def _save_blend(path: str) -> None:
    result = bpy.ops.wm.save_as_mainfile(filepath=path, copy=True, check_existing=False)
    if 'FINISHED' not in result or not os.path.isfile(path):
        raise BrachiationError(f"could not write {path}")


# -- the steps -----------------------------------------------------------------------------------
def resolve_paths(args: argparse.Namespace) -> BakePaths:
    """The inputs and outputs of ``args``, absolute; the .blend may be the file Blender loaded."""
    if args.blend and args.blend_positional and abs_path(args.blend) != abs_path(args.blend_positional):
        raise UsageError(f"two .blend files given ({args.blend_positional}, {args.blend})")
    blend = abs_path(args.blend or args.blend_positional)
    if blend is None and bpy.data.filepath:
        # ``blender --background FILE.blend --command brachiation ...``: Blender loaded it.
        blend = bpy.data.filepath
    return BakePaths(blend=blend, spec=abs_path(args.spec), refine=abs_path(args.refine),
                     out=abs_path(args.out), report=abs_path(args.report),
                     render=abs_path(args.render))


def check_arguments(args: argparse.Namespace, paths: BakePaths) -> None:
    """UsageError for options that do not fit together, outputs that cannot be written, and
    an output that is an input (or another output): before any work."""
    if paths.blend is None and paths.spec is None:
        raise UsageError("nothing to bake: give --spec SPEC.json or a .blend")
    if paths.blend is not None and not paths.blend.lower().endswith(".blend"):
        raise UsageError(f"{paths.blend}: expected a .blend file")
    check_output("--out", paths.out, ".blend")
    check_output("--report", paths.report, ".json")
    if paths.render is not None:
        check_output("--render", paths.render, ".png")
    check_distinct({"--spec": paths.spec, "--blend": paths.blend, "--refine": paths.refine},
                   {"--out": paths.out, "--report": paths.report, "--render": paths.render})
    if args.preview_samples is not None and not 2 <= args.preview_samples <= 64:
        raise UsageError(f"--preview-samples: expected 2..64, got {args.preview_samples}")
    if args.refine is not None and args.controller not in controllers.COMBINATIONS:
        raise UsageError(f"--refine: only with --controller {' or '.join(controllers.COMBINATIONS)}")
    if args.from_frame is not None and args.controller not in controllers.COMBINATIONS:
        if paths.spec is not None:
            raise UsageError("--from-frame: re-simulates a baked .blend; give the .blend, not --spec "
                             "(or use --controller mid-low / high-low)")
        if args.controller not in (None, "low", "free"):
            raise UsageError(f"--from-frame: only with --controller low, free, mid-low or high-low, "
                             f"not {args.controller}")


def open_scene(args: argparse.Namespace, paths: BakePaths, spec):
    """Open the .blend (or an empty file) and build the spec into it; (scene, rig, controller)."""
    if paths.blend is not None:
        _open_blend(paths.blend)
    else:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    if spec is not None:
        existing = [o.name for o in scene.objects if is_rig(o)]
        if existing:
            raise UsageError(f"{paths.blend} already has a brachiation rig ({', '.join(existing)}): "
                             "give either --spec or the .blend, not both")
        return scene, build_scene(scene, spec), spec.controller
    rig = find_rig(scene, prefer=bpy.context.view_layer.objects.active)
    controller = args.controller or ("low" if args.from_frame is not None
                                     else rig.brachiation.controller)
    return scene, rig, controller


def run_bake(scene, rig, controller: str, args: argparse.Namespace, edits, log
             ) -> Tuple[object, Dict[str, object]]:
    """Simulate and bake, then *Bake to Character* for the characters bound to the rig; (the
    final BakeResult, the extra report sections: the controller's and ``character``)."""
    result, extra = _run_rig_bake(scene, rig, controller, args, edits, log)
    extra.update(bake_characters(scene, rig))
    return result, extra


def _run_rig_bake(scene, rig, controller: str, args: argparse.Namespace, edits, log
                  ) -> Tuple[object, Dict[str, object]]:
    extra: Dict[str, object] = {}
    background = any(controllers.get(c).background for c in controllers.stages(controller))
    progress = _HighProgress() if background else None
    if controller in controllers.COMBINATIONS:
        result = _bake_combination(scene, rig, controller, edits, extra, progress,
                                   resume_frame=args.from_frame)
        return result, extra
    resume = args.from_frame
    if resume == "auto":
        resume = first_edited_frame(scene, rig)
        if resume is None:
            raise BrachiationError("--from-frame auto: the torque keys are as the file's "
                                   "mid- or high-level bake wrote them: nothing to re-simulate")
        log(f"{COMMAND}: re-simulating from frame {resume}, the key before the first edit")
    result = simulate_and_bake(scene, rig, controller=controller, progress=progress,
                               resume_frame=resume)
    extra.update(_report_sections(rig, result))
    return result, extra


def write_outputs(scene, rig, result, extra, controller: str, args: argparse.Namespace,
                  paths: BakePaths, warnings: List[str], t_start: float, t_built: float
                  ) -> Dict[str, object]:
    """OUT.blend, the preview and REPORT.json, each to a temporary file in its folder, then all
    moved into place together; returns the report.  The .blend first: the preview render
    changes the scene temporarily."""
    p = result.problem
    with OutputSet() as outputs:
        tmp_blend = outputs.add(paths.out, ".blend", "--out")
        t0 = time.perf_counter()
        with _quiet_native_output():
            _save_blend(tmp_blend)
        check_interrupted()
        save_s = time.perf_counter() - t0
        render_s = 0.0
        if paths.render is not None:
            tmp_png = outputs.add(paths.render, ".png", "--render")
            t0 = time.perf_counter()
            with _quiet_native_output():
                preview.render_preview(scene, rig, result.trajectory, tmp_png,
                                       frame_start=p.frame_start, fps=p.fps,
                                       samples=args.preview_samples)
            render_s = time.perf_counter() - t0
        timings = {"setup": t_built - t_start, "physics": result.timings_s.get("physics", 0.0),
                   "bake": result.timings_s.get("write", 0.0), "render": render_s, "save": save_s}
        timings["total"] = time.perf_counter() - t_start
        report = build_report(
            result.trajectory, p.params, p.holders, p.settings, fps=p.fps,
            frame_start=p.frame_start, frame_end=int(result.summary.get("frame_end", p.frame_end)),
            controller=controller, timings_s=timings,
            inputs={"spec": paths.spec, "blend": paths.blend, "out": paths.out,
                    "render": paths.render, "rig": rig.name,
                    "blender_version": bpy.app.version_string,
                    **({"refine": paths.refine} if paths.refine else {})},
            first_frame=result.summary.get("resumed_from_frame"))
        report["summary"]["warnings"] = list(warnings)
        _add_sections(report, result, extra)
        write_json_atomic(outputs.add(paths.report, ".json", "--report"), report)
        outputs.commit()
    return report


def log_summary(report: Dict[str, object], controller: str, paths: BakePaths,
                warnings: List[str], log) -> None:
    """The result summary on stdout, the warnings on stderr (``brachiation: warning: ...``)."""
    s = report["summary"]
    d = s.get("min_d_gt_m")
    last = len(report["model"]["holders"]["positions_m"]) - 1
    log(f"brachiation: baked frames {report['frame_start']}-{report['frame_end']} with the "
        f"{controller} controller: holders grasped {s['holders_reached'] or 'none'} (row 0-{last}), "
        f"grasp_success {'yes' if s['grasp_success'] else 'no'}, smallest D_gt "
        f"{'n/a' if d is None else f'{d:.3f} m'}, max E_K {s['max_kinetic_energy_j']:.2f} J")
    for e in report["events"]:
        if e["type"] != "release":
            log(f"brachiation:   frame {e['frame']:6.1f} ({e['time_s']:.3f} s): {e['type']} "
                f"{e['hand']} -> holder {e['holder']}, palm {e['palm_speed_m_s']:.2f} m/s, "
                f"E_K lost {e['kinetic_energy_lost_j']:.2f} J")
    _log_sections(report, log)
    hb = report.get("refine", {}).get("handback")
    if hb and hb.get("edited"):  # issue 9: what the edit did, where the controller took over
        lost = [h["holder"] for h in hb["holders"] if not h["grasped_after"]]
        shifts = ", ".join(f"{h['holder']}: {h['grasp_shift_s']:+.2f} s" for h in hb["holders"]
                           if h["grasp_shift_s"] is not None)
        log(f"brachiation: hand-back: animator's curves from frame {hb['resume_frame']:.0f}"
            + (f", the controller from frame {hb['handback_frame']:.0f} ({hb['keys_rebaked']} keys "
               f"re-baked)" if hb["handback"] else ", to the end")
            + f"; grasp shifts {shifts or 'none'}"
            + (f"; holders {lost} NOT grasped" if lost else "; every holder grasped"))
    tm = report["timings_s"]
    log(f"brachiation: wrote {paths.out}, {paths.report}"
        + (f", {paths.render}" if paths.render else "")
        + f" in {tm['total']:.1f} s (physics {tm['physics']:.2f} s, bake {tm['bake']:.2f} s, "
        f"render {tm['render']:.1f} s)")
    for warning in warnings:
        print(f"{COMMAND}: warning: {' '.join(warning.split())}", file=sys.stderr, flush=True)


def _log_sections(report: Dict[str, object], log) -> None:
    if "character" in report:
        for line in describe_character(report["character"]):
            log(line)
    if "midlevel" in report:
        m = report["midlevel"]
        log(f"brachiation: mid-level traverse: holders {m['holders_reached'] or 'none'}, "
            f"stopped at frame {m['frame_end']} ({m['stop_reason']}); torque keys "
            f"L {m['torque_keys']['L']} + R {m['torque_keys']['R']} for {m['frames']} frames, "
            f"within {m['torque_fit_error_nm']:.3f} N m (tolerance {m['torque_tolerance_nm']:g})")
    if "high" in report:
        h = report["high"]
        log(f"brachiation: high-level optimiser: {'success' if h['success'] else 'no success'}"
            f"{': ' + h['message'] if h['message'] else ''}; grasps "
            f"{[g['holder'] for g in h['grasps']] or 'none'}, {h['evaluations']} candidate "
            f"evaluations in {h['wall_time_s']:.1f} s (seed {h['seed']}, {h['nthread']} threads, "
            f"warm start {h['warm_start']}); torque keys L {h['torque_keys']['L']} + R "
            f"{h['torque_keys']['R']}, baked to frame {h['frame_end']}")
    for key, level in (("hl_replay", "high-level"), ("ml_replay", "mid-level")):
        if key in report:
            r = report[key]
            log(f"brachiation: low-level re-simulation ({len(report['refine']['edits'])} edits): "
                f"palms within {100 * r['max_palm_error_first_swing_m']:.3f} cm of the {level} "
                f"motion up to its first grasp ({r['first_swing_end_s']:.2f} s), within 1 cm until "
                f"{r['within_limit_until_s']:.2f} s; grasps {r['replay_grasps'] or 'none'}")


def bake(args: argparse.Namespace, log=print) -> Dict[str, object]:
    """Run ``bake`` for parsed ``args``; return the report dict.  Raises BrachiationError."""
    t_start = time.perf_counter()
    paths = resolve_paths(args)
    check_arguments(args, paths)
    # Validate the spec (and the refinement file) before touching the Blender file.
    spec = load_spec(paths.spec, args.controller, controller_names()) if paths.spec else None
    character_blend = getattr(getattr(spec, "character", None), "blend", None)
    if character_blend:  # an input named inside the spec: never an output either
        check_distinct({"spec.character.blend": character_blend},
                       {"--out": paths.out, "--report": paths.report, "--render": paths.render})
    edits = load_refine(paths.refine) if paths.refine is not None else None
    scene, rig, controller = open_scene(args, paths, spec)
    if edits:  # edits beyond the torque limit's order of magnitude: refused before the bake
        check_edit_sizes(edits, rig.brachiation.primate.torque_limit_nm)
    t_built = time.perf_counter()
    result, extra = run_bake(scene, rig, controller, args, edits, log)
    warnings = bake_warnings(rig, result) + list(character_warnings(extra))
    report = write_outputs(scene, rig, result, extra, controller, args, paths, warnings,
                           t_start, t_built)
    log_summary(report, controller, paths, warnings, log)
    return report


# -- combinations (M-L, H-L) ------------------------------------------------------------------
def _bake_combination(scene, rig, name, edits, extra, progress=None, resume_frame=None):
    """mid-low (high-low): bake mid (high), apply the refinement edits, re-simulate low; fill
    ``extra``."""
    applied: List[Dict[str, object]] = []

    def between(rig_, first):
        extra.update(_report_sections(rig_, first))
        if edits:
            applied.extend(apply_refine(rig_, edits, first.problem.frame_start, first.problem.fps))

    first, second = simulate_and_bake_combination(scene, rig, name, between, progress=progress,
                                                  resume_frame=resume_frame)
    extra["refine"] = {"edits": applied}
    if isinstance(getattr(second.source, "report", None), dict):  # the hand-back's (issue 9)
        extra["refine"]["handback"] = second.source.report
    replay = "hl_replay" if first.high is not None else "ml_replay"
    extra[replay] = replay_deviation(first.trajectory, second.trajectory)
    extra["torque_keys"] = torque_keys_section(rig, second.problem.frame_start, second.problem.fps)
    for key in ("physics", "write"):
        second.timings_s[key] = second.timings_s.get(key, 0.0) + first.timings_s.get(key, 0.0)
    return second


def _add_sections(report, result, extra) -> None:
    """Merge the controller's sections into ``report``; after a mid-level bake, per-frame
    states with the SFD sub-states as ``frames.substate`` (on the frames it baked)."""
    if not extra:
        return
    if "midlevel" not in extra:
        report.update(_clean(extra))
        return
    mid = dict(extra["midlevel"])
    labels = mid.pop("_substates")
    if result.mid is not None:
        traj, p = result.trajectory, result.problem
        frames = np.asarray(report["frames"]["frame"], dtype=float)
        idx = frame_sample_indices(np.asarray(traj.time_s), frames, p.frame_start, p.fps)
        report["frames"]["substate"] = [labels[i] for i in idx]
    report.update(_clean({**extra, "midlevel": mid}))


# -- high-level and H-L (issue 5) ------------------------------------------------------------------
class _HighProgress:
    """The optimiser's progress callback: one line on stderr per generation, at most one every
    ``interval_s`` (and always when the state changes):
    ``brachiation: high-level: SFU generation 7: best objective -12.3456 (2.1 s)``."""

    def __init__(self, interval_s: float = 0.5, stream=None):
        self.interval_s = interval_s
        self.stream = stream
        self.t0 = time.perf_counter()
        self.last_t = -1e9
        self.last_state = None

    def __call__(self, state: str, generation: int, best: float) -> None:
        now = time.perf_counter()
        if state == self.last_state and now - self.last_t < self.interval_s:
            return
        self.last_t, self.last_state = now, state
        stream = self.stream or sys.stderr
        print(f"{COMMAND}: high-level: {state} generation {generation + 1}: best objective "
              f"{best:.6g} ({now - self.t0:.1f} s)", file=stream, flush=True)
