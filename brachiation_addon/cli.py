"""The headless command: ``blender --background [file.blend] --command brachiation bake ...``.

:func:`register` registers :func:`handle` with ``bpy.utils.register_cli_command``; the bpy
module (which never parses argv) reaches the same handler through the repository's root
``__main__.py`` (``python -m brachiation bake ...``).  Usage::

    brachiation bake [--spec SPEC.json] [--blend FILE.blend | FILE.blend]
                     [--controller free|low|mid|mid-low|high|high-low] [--refine REFINE.json]
                     --out OUT.blend --report REPORT.json [--render PREVIEW.png]
    brachiation experiment --spec SPEC.json --out FOLDER [--rows FS,L,...]   (experiment.py)

With ``--spec`` the scene is built from SPEC.json (spec.py) in an empty file (or in the given
.blend, which must then have no rig); with a .blend alone, that file's rig, holders and torque
F-curves are baked as they are.  The .blend is ``--blend``, the positional argument, or the file
Blender already loaded (``blender --background FILE.blend --command brachiation ...``).  Then the scene is
simulated and baked with the same ``bake.simulate_and_bake`` the sidebar operator uses, the
report (report.py) and, with ``--render``, a stroboscopic preview (preview.py) are written.

Exit status 0 on success.  On any failure: a single line ``brachiation: error: <reason>`` on
stderr, a non-zero status (2 for bad arguments or input, 1 for an internal error), and no
output file is left half-written: every output goes to a temporary file in its folder first and
is moved into place (``os.replace``) only after all of them succeeded.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from typing import Dict, Iterator, List, Optional, Sequence

import bpy

from .errors import BrachiationError

COMMAND = "brachiation"
EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_BAD_INPUT = 2

_cli_handle = None


class UsageError(BrachiationError):
    """Bad command-line arguments."""


class _Parser(argparse.ArgumentParser):
    """argparse that raises (one line) instead of printing usage and calling sys.exit."""

    def error(self, message: str) -> None:  # noqa: D401 (argparse API)
        raise UsageError(f"{message} (see: {self.prog} --help)")


def controller_names() -> List[str]:
    """Controllers the bake knows (``bake.CONTROLLERS``, the one registry) and their
    combinations (``bake.COMBINATIONS``: mid-low)."""
    from .bake import COMBINATIONS, CONTROLLERS
    return list(CONTROLLERS) + list(COMBINATIONS)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=COMMAND, description="Brachiation for Blender, headless.")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    sub.required = True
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
    from .experiment import add_parser as add_experiment_parser
    add_experiment_parser(sub)  # ``experiment``: the paper's Table 2 / Figure 4 (experiment.py)
    return parser


def _frame_or_auto(text: str):
    if text == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frame number or auto, got {text!r}") from None


# -- the bake action -----------------------------------------------------------------------------
def _abs(path: Optional[str]) -> Optional[str]:
    return None if path is None else os.path.abspath(os.path.expanduser(path))


def _check_output(option: str, path: str, suffix: str) -> None:
    if not path.lower().endswith(suffix):
        raise UsageError(f"{option} {path}: expected a {suffix} file name")
    if os.path.isdir(path):
        raise UsageError(f"{option} {path}: is a directory")
    # before the (maybe long) run: can the file be written there at all?
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", dir=os.path.dirname(path))
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise UsageError(f"{option} {path}: cannot write there ({err.strerror or err})") from None


def _temp_path(path: str, suffix: str) -> str:
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=suffix, dir=folder)
    os.close(fd)
    os.unlink(tmp)  # Blender writes it itself
    return tmp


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


def bake(args: argparse.Namespace, log=print) -> Dict[str, object]:
    """Run ``bake`` for parsed ``args``; return the report dict.  Raises BrachiationError."""
    from .bake import COMBINATIONS, simulate_and_bake
    from .preview import render_preview
    from .report import build_report, write_json_atomic
    from .rig import find_rig, is_rig
    from .spec import build_scene, load_spec

    t_start = time.perf_counter()
    if args.blend and args.blend_positional and _abs(args.blend) != _abs(args.blend_positional):
        raise UsageError(f"two .blend files given ({args.blend_positional}, {args.blend})")
    blend = _abs(args.blend or args.blend_positional)
    if blend is None and bpy.data.filepath:
        # ``blender --background FILE.blend --command brachiation ...``: Blender loaded it.
        blend = bpy.data.filepath
    spec_path = _abs(args.spec)
    out_path, report_path, render_path = _abs(args.out), _abs(args.report), _abs(args.render)
    if blend is None and spec_path is None:
        raise UsageError("nothing to bake: give --spec SPEC.json or a .blend")
    if blend is not None and not blend.lower().endswith(".blend"):
        raise UsageError(f"{blend}: expected a .blend file")
    _check_output("--out", out_path, ".blend")
    _check_output("--report", report_path, ".json")
    if render_path is not None:
        _check_output("--render", render_path, ".png")
    if blend is not None and out_path == blend:
        raise UsageError(f"--out {out_path}: would overwrite the input .blend")
    if len({out_path, report_path, render_path} - {None}) != 3 - (render_path is None):
        raise UsageError("--out, --report and --render must be different files")
    if args.preview_samples is not None and not 2 <= args.preview_samples <= 64:
        raise UsageError(f"--preview-samples: expected 2..64, got {args.preview_samples}")

    if args.refine is not None and args.controller not in COMBINATIONS:
        raise UsageError(f"--refine: only with --controller {' or '.join(COMBINATIONS)}")
    if args.from_frame is not None and args.controller not in COMBINATIONS:
        if spec_path is not None:
            raise UsageError("--from-frame: re-simulates a baked .blend; give the .blend, not --spec "
                             "(or use --controller mid-low / high-low)")
        if args.controller not in (None, "low", "free"):
            raise UsageError(f"--from-frame: only with --controller low, free, mid-low or high-low, "
                             f"not {args.controller}")
    refine_path = _abs(args.refine)
    # Validate the spec (and the refinement file) before touching the Blender file.
    spec = load_spec(spec_path, args.controller, controller_names()) if spec_path else None
    edits = None
    if refine_path is not None:
        from .refine import load_refine
        edits = load_refine(refine_path)

    if blend is not None:
        _open_blend(blend)
    else:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene

    if spec is not None:
        existing = [o.name for o in scene.objects if is_rig(o)]
        if existing:
            raise UsageError(f"{blend} already has a brachiation rig ({', '.join(existing)}): "
                             "give either --spec or the .blend, not both")
        rig = build_scene(scene, spec)
        controller = spec.controller
    else:
        rig = find_rig(scene, prefer=bpy.context.view_layer.objects.active)
        controller = args.controller or ("low" if args.from_frame is not None
                                         else rig.brachiation.controller)
    t_built = time.perf_counter()

    extra: Dict[str, object] = {}
    progress = _HighProgress() if controller in ("high", "high-low") else None
    if controller in COMBINATIONS:
        result = _bake_combination(scene, rig, controller, edits, extra, progress,
                                   resume_frame=args.from_frame)
    else:
        resume = args.from_frame
        if resume == "auto":
            from .bake import first_edited_frame
            resume = first_edited_frame(scene, rig)
            if resume is None:
                raise BrachiationError("--from-frame auto: the torque keys are as the file's "
                                       "mid- or high-level bake wrote them: nothing to re-simulate")
            log(f"{COMMAND}: re-simulating from frame {resume}, the key before the first edit")
        result = simulate_and_bake(scene, rig, controller=controller, progress=progress,
                                   resume_frame=resume)
        if result.mid is not None:
            extra.update(_mid_sections(rig, result))
        if result.high is not None:
            extra.update(_high_sections(rig, result))
    t_baked = time.perf_counter()
    for note in result.notes:
        log(f"{COMMAND}: note: {note}")

    temps: List[str] = []
    try:
        # The .blend first: the preview render changes the scene temporarily.
        tmp_blend = _temp_path(out_path, ".blend")
        temps.append(tmp_blend)
        t0 = time.perf_counter()
        with _quiet_native_output():
            _save_blend(tmp_blend)
        save_s = time.perf_counter() - t0
        render_s = 0.0
        if render_path is not None:
            tmp_png = _temp_path(render_path, ".png")
            temps.append(tmp_png)
            t0 = time.perf_counter()
            with _quiet_native_output():
                render_preview(scene, rig, result.trajectory, tmp_png,
                               frame_start=result.problem.frame_start, fps=result.problem.fps,
                               samples=args.preview_samples)
            render_s = time.perf_counter() - t0

        p = result.problem
        timings = {
            "setup": t_built - t_start,
            "physics": result.timings_s.get("physics", 0.0),
            "bake": result.timings_s.get("write", 0.0),
            "render": render_s,
            "save": save_s,
        }
        timings["total"] = time.perf_counter() - t_start
        report = build_report(
            result.trajectory, p.params, p.holders, p.settings, fps=p.fps,
            frame_start=p.frame_start, frame_end=int(result.summary.get("frame_end", p.frame_end)),
            controller=controller, timings_s=timings,
            inputs={"spec": spec_path, "blend": blend, "out": out_path, "render": render_path,
                    "rig": rig.name, "blender_version": bpy.app.version_string,
                    **({"refine": refine_path} if refine_path else {})},
            first_frame=result.summary.get("resumed_from_frame"))
        _add_mid_sections(report, result, extra)
        tmp_report = _temp_path(report_path, ".json")
        temps.append(tmp_report)
        write_json_atomic(tmp_report, report)
        # Everything is written: move the files into place, the .blend last.
        os.replace(tmp_report, report_path)
        if render_path is not None:
            os.replace(tmp_png, render_path)
        os.replace(tmp_blend, out_path)
    finally:
        for tmp in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)
            backup = tmp + "1"  # Blender's .blend1 backup, should it have made one
            if os.path.exists(backup):
                os.unlink(backup)

    s = report["summary"]
    d = s.get("min_d_gt_m")
    last = p.holders.count - 1
    log(f"brachiation: baked frames {p.frame_start}-{report['frame_end']} with the {controller} "
        f"controller: holders grasped {s['holders_reached'] or 'none'} (row 0-{last}), "
        f"grasp_success {'yes' if s['grasp_success'] else 'no'}, smallest D_gt "
        f"{'n/a' if d is None else f'{d:.3f} m'}, max E_K {s['max_kinetic_energy_j']:.2f} J")
    for e in report["events"]:
        if e["type"] != "release":
            log(f"brachiation:   frame {e['frame']:6.1f} ({e['time_s']:.3f} s): {e['type']} "
                f"{e['hand']} -> holder {e['holder']}, palm {e['palm_speed_m_s']:.2f} m/s, "
                f"E_K lost {e['kinetic_energy_lost_j']:.2f} J")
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
    if "hl_replay" in report:
        r = report["hl_replay"]
        log(f"brachiation: low-level re-simulation ({len(report['refine']['edits'])} edits): "
            f"palms within {100 * r['max_palm_error_first_swing_m']:.3f} cm of the high-level "
            f"motion up to its first grasp ({r['first_swing_end_s']:.2f} s), within 1 cm until "
            f"{r['within_limit_until_s']:.2f} s; grasps {r['replay_grasps'] or 'none'}")
    if "ml_replay" in report:
        r = report["ml_replay"]
        log(f"brachiation: low-level re-simulation ({len(report['refine']['edits'])} edits): "
            f"palms within {100 * r['max_palm_error_first_swing_m']:.3f} cm of the mid-level "
            f"motion up to its first grasp ({r['first_swing_end_s']:.2f} s), within 1 cm until "
            f"{r['within_limit_until_s']:.2f} s; grasps {r['replay_grasps'] or 'none'}")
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
    log(f"brachiation: wrote {out_path}, {report_path}" + (f", {render_path}" if render_path else "")
        + f" in {tm['total']:.1f} s (physics {tm['physics']:.2f} s, bake {tm['bake']:.2f} s, "
        f"render {tm['render']:.1f} s)")
    return report


# -- mid-level and M-L (issue 4) -----------------------------------------------------------------
def _mid_sections(rig, result) -> Dict[str, object]:
    """Report sections of a mid-level bake: ``midlevel`` (how the traverse went and stopped, the
    torque keys' count and fit) and ``torque_keys`` (the baked keys, as REFINE.json indexes them)."""
    from .midlevel_bake import torque_keys_section
    mid, s, p = result.mid, result.summary, result.problem
    st = mid.stats
    return {
        "midlevel": {
            "all_holders_reached": bool(st.get("success")),
            "holders_reached": list(st.get("holders_reached", [])),
            "stop_reason": mid.stop_reason, "frame_end": int(s["frame_end"]),
            "clip_frame_end": int(p.frame_end),
            "torque_tolerance_nm": mid.torque_tolerance_nm,
            "torque_fit_error_nm": mid.fit_error_nm(),
            "torque_keys": {h: len(c) for h, c in mid.curves.items()},
            "physics_steps": int(mid.step_times_s.size),
            "frames": int(len(result.frames)),
            "per_holder": st.get("per_holder", []),
            "forward_swings_first": st.get("forward_swings_first"),
            "forward_swings_later": st.get("forward_swings_later", []),
            "peak_joint_speed_rad_s": st.get("peak_joint_speed_rad_s"),
            "mid_level_params": mid.mid.as_dict(),
            "_substates": list(mid.sample_labels),
        },
        "torque_keys": torque_keys_section(rig, p.frame_start, p.fps),
    }


def _bake_combination(scene, rig, name, edits, extra, progress=None, resume_frame=None):
    """mid-low (high-low): bake mid (high), apply the refinement edits, re-simulate low; fill
    ``extra``."""
    from .bake import simulate_and_bake_combination
    from .midlevel_bake import replay_deviation, torque_keys_section
    from .refine import apply_refine
    applied: List[Dict[str, object]] = []

    def between(rig_, first):
        extra.update(_high_sections(rig_, first) if first.high is not None
                     else _mid_sections(rig_, first))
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


def _add_mid_sections(report, result, extra) -> None:
    """Merge the mid-level sections into ``report``; per-frame states with the SFD sub-states
    as ``frames.substate`` (the mid-level bake's, on the frames it baked)."""
    from .report import _clean, frame_sample_indices
    import numpy as np
    if not extra:
        return
    if "high" in extra:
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


def _high_sections(rig, result) -> Dict[str, object]:
    """Report sections of a high-level bake: ``high`` (OptimiseResult.report(): grasps, objective
    history per state, wall time, evaluations, constraints, keys; plus the bake's warm start,
    config, stop reason, frame_end) and ``torque_keys`` (as REFINE.json indexes them)."""
    from .midlevel_bake import torque_keys_section
    p, s = result.problem, result.summary
    high = result.high.report_section()
    high.update(frame_end=int(s["frame_end"]), clip_frame_end=int(p.frame_end))
    return {"high": high, "torque_keys": torque_keys_section(rig, p.frame_start, p.fps)}


# -- the handler ---------------------------------------------------------------------------------
def _one_line(text: str) -> str:
    return " ".join(str(text).split()) or "unknown error"


def handle(argv: Sequence[str], log=print) -> int:
    """The command handler: ``argv`` is the list of arguments after ``--command brachiation``.

    Returns the exit status; prints one line on stderr on failure.  ``log`` prints the success
    summary (scripts may pass a no-op).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(list(argv))
    except UsageError as err:
        print(f"{COMMAND}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SystemExit as exit_:  # --help
        return int(exit_.code or 0)
    try:
        if args.action == "bake":
            bake(args, log=log)
        elif args.action == "experiment":
            from .experiment import run_experiment
            run_experiment(args, log=log)
        return EXIT_OK
    except BrachiationError as err:
        print(f"{COMMAND}: error: {_one_line(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # a bug: still one line, and no output written
        print(f"{COMMAND}: error: internal error: {type(err).__name__}: {_one_line(err)}",
              file=sys.stderr)
        return EXIT_INTERNAL


def register() -> None:
    global _cli_handle
    if _cli_handle is None:
        _cli_handle = bpy.utils.register_cli_command(COMMAND, handle)


def unregister() -> None:
    global _cli_handle
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
