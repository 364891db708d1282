"""Batch baking on Dask (issue 15): many bakes, each a fresh ``brachiation bake`` process.

``brachiation batch --jobs JOBS.json --out DIR`` (or ``--sweep SWEEP.json``) runs every job of
JOBS.json as its own bake subprocess (``<python> -m brachiation bake ...``, or the
``--bake-command``, e.g. ``blender --background --command brachiation``) on a Dask distributed
worker: a local cluster of one worker process per core by default, or the running cluster of
``--scheduler tcp://HOST:PORT``.  Blender's state is never shared between jobs.

This module never imports bpy: it only plans jobs, launches processes and collects their
REPORT.json files, so it runs under plain Python with dask as well as inside Blender.  The
function a worker runs (:func:`_run_bake`) is sent to the workers by value (cloudpickle), so
a worker needs dask and a working bake command, not this package importable by name.

Each attempt of a job bakes into its own folder ``DIR/.batch-tmp/<name>.a<N>-<token>/``; only a
complete set of outputs is moved into DIR (REPORT.json, the preview, the .blend last), then
``results.json`` / ``results.csv`` are rewritten atomically.  A worker that dies, or a bake
killed by a signal, gets its job resubmitted (at most :data:`MAX_RETRIES` times, then the job
fails with the reason); a bake that exits with an error fails at once with its one error line.
A rerun skips the jobs whose row in results.json is ``ok`` with the same ``input_hash`` (the
job's settings and the bytes of its spec / .blend / refine files) and whose outputs exist.
"""
from __future__ import annotations

import argparse
import csv
import ctypes
import hashlib
import io
import json
import logging
import math
import os
import re
import shlex
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import uuid
import zlib
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

from .command import Interrupted
from .errors import BrachiationError
from .outputs import write_atomic

#: The bake's controllers (cli.controller_names(); repeated here because the registry lives in
#: bake.py, which needs bpy).  The bake itself validates again.
CONTROLLERS = ("free", "low", "mid", "high", "mid-low", "high-low")
HIGH_CONTROLLERS = ("high", "high-low")
POLICIES = ("all", "best")
JOB_FIELDS = ("name", "spec", "blend", "controller", "refine", "render", "seeds", "policy",
              "description")
#: A job whose worker dies (or whose bake is killed by a signal) is resubmitted at most this
#: many times; after that it fails with the reason.
MAX_RETRIES = 2
EXIT_OK, EXIT_BAD_INPUT, EXIT_JOBS_FAILED, EXIT_INTERRUPTED = 0, 2, 3, 130
TMP_DIR = ".batch-tmp"
LOCK_FILE = ".batch.lock"
RESULTS_VERSION = 1
CSV_FIELDS = ("name", "status", "controller", "seed", "holders_reached", "grasps",
              "grasp_success", "time_per_holder_s", "energy_lost_j", "wall_time_s", "attempts",
              "error", "input_hash")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class BatchError(BrachiationError):
    """Bad JOBS.json / SWEEP.json or batch options (the command prints one line, exit 2)."""


# -- jobs -------------------------------------------------------------------------------------
@dataclass
class Unit:
    """One bake: one subprocess, its outputs named ``name`` (``name.blend``, ...)."""
    name: str
    controller: Optional[str]
    spec: Optional[str] = None          # absolute path of the job's SPEC.json
    blend: Optional[str] = None
    refine: Optional[str] = None
    render: bool = False
    seed: Optional[int] = None          # high / high-low: controller.seed of a derived spec
    spec_text: Optional[str] = None     # the derived spec (seed, sweep) baked instead of ``spec``
    prep_error: Optional[str] = None    # the derived spec could not be made: fail without a bake


@dataclass
class Row:
    """One row of results.json: one unit, or for ``policy: best`` the seeds' units."""
    name: str
    units: List[Unit]
    policy: str = "single"              # "single" or "best"
    controller: Optional[str] = None
    render: bool = False
    grid: Optional[Dict[str, Any]] = None   # sweep coordinates
    input_hash: str = ""


def _fail(where: str, message: str) -> "BatchError":
    return BatchError(f"{where}: {message}")


def _read_json(path: str, label: str) -> Any:
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except OSError as err:
        raise BatchError(f"{label}: cannot read {path}: {err.strerror or err}") from None
    except json.JSONDecodeError as err:
        raise BatchError(f"{label}: {path} is not valid JSON: {err.msg} at line {err.lineno} "
                         f"column {err.colno}") from None


def _input_path(base: str, value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise _fail(where, f"expected a file path, got {json.dumps(value)}")
    path = os.path.abspath(os.path.join(base, os.path.expanduser(value)))
    if not os.path.isfile(path):
        raise _fail(where, f"no such file {path}")
    return path


def _derived_spec(spec_path: str, edit) -> Tuple[Optional[str], Optional[str]]:
    """(the spec's JSON text after ``edit(dict)``, None) or (None, the one-line reason)."""
    try:
        with open(spec_path, encoding="utf-8") as handle:
            data = json.load(handle)
        if not isinstance(data, dict):
            raise ValueError("expected a JSON object")
        edit(data)
    except (OSError, ValueError, TypeError, KeyError) as err:
        return None, f"{spec_path}: {' '.join(str(err).split())}"
    character = data.get("character")
    if isinstance(character, dict) and isinstance(character.get("blend"), str) and \
            character["blend"] and not os.path.isabs(character["blend"]):
        # the derived spec is written elsewhere: its character file relative to the original's
        character["blend"] = os.path.join(os.path.dirname(os.path.abspath(spec_path)),
                                          character["blend"])
    return json.dumps(data, indent=1), None


def _set_seed(seed: int):
    def edit(data: Dict[str, Any]) -> None:
        ctl = data.setdefault("controller", {})
        if not isinstance(ctl, dict):
            raise ValueError("spec.controller: expected an object")
        ctl["seed"] = seed
    return edit


def _controller_and_render(entry: Dict[str, Any], where: str) -> Tuple[Optional[str], bool]:
    """A job's (or a sweep's) ``controller`` (None: the spec's) and ``render`` fields, checked."""
    controller = entry.get("controller")
    if controller is not None and controller not in CONTROLLERS:
        raise _fail(f"{where}.controller", f"expected one of {', '.join(CONTROLLERS)}, got "
                    f"{json.dumps(controller)}")
    render = entry.get("render", False)
    if not isinstance(render, bool):
        raise _fail(f"{where}.render", f"expected true or false, got {json.dumps(render)}")
    return controller, render


def parse_jobs(data: Any, base: str, label: str = "jobs") -> List[Row]:
    """The rows of a JOBS.json document (``{"jobs": [...]}``); paths relative to ``base``.
    Raises BatchError naming the field at fault."""
    if not isinstance(data, dict) or not isinstance(data.get("jobs"), list):
        raise BatchError(f'{label}: expected {{"jobs": [...]}}')
    unknown = sorted(set(data) - {"jobs", "description"})
    if unknown:
        raise BatchError(f"{label}: unknown field {unknown[0]!r}")
    if not data["jobs"]:
        raise BatchError(f"{label}: no jobs")
    rows: List[Row] = []
    for i, job in enumerate(data["jobs"]):
        where = f"{label}.jobs[{i}]"
        if not isinstance(job, dict):
            raise _fail(where, "expected an object")
        for key in job:
            if key not in JOB_FIELDS:
                raise _fail(where, f"unknown field {key!r} (known: {', '.join(JOB_FIELDS)})")
        name = job.get("name")
        if not isinstance(name, str) or not _NAME.match(name):
            raise _fail(f"{where}.name", f"expected a file-name-safe name (letters, digits, "
                        f"'.', '_', '-'), got {json.dumps(name)}")
        if "spec" not in job and "blend" not in job:
            raise _fail(where, "needs a spec (SPEC.json) or a blend (.blend)")
        spec = _input_path(base, job["spec"], f"{where}.spec") if "spec" in job else None
        blend = _input_path(base, job["blend"], f"{where}.blend") if "blend" in job else None
        refine = _input_path(base, job["refine"], f"{where}.refine") if "refine" in job else None
        controller, render = _controller_and_render(job, where)
        seeds = job.get("seeds")
        policy = job.get("policy")
        if seeds is None:
            if policy is not None:
                raise _fail(f"{where}.policy", "only with seeds")
            rows.append(Row(name, [Unit(name, controller, spec, blend, refine, render)],
                            controller=controller, render=render))
            continue
        if controller not in HIGH_CONTROLLERS:
            raise _fail(f"{where}.seeds", f"only for the high-level controller (controller "
                        f"high or high-low), not {json.dumps(controller)}")
        if spec is None:
            raise _fail(f"{where}.seeds", "needs a spec (a .blend's seed is its rig's setting)")
        if (not isinstance(seeds, list) or not seeds
                or any(not isinstance(s, int) or isinstance(s, bool) or s < 0 for s in seeds)
                or len(set(seeds)) != len(seeds)):
            raise _fail(f"{where}.seeds", f"expected a list of distinct seeds (integers >= 0), "
                        f"got {json.dumps(seeds)}")
        if policy not in POLICIES:
            raise _fail(f"{where}.policy", f"expected one of {', '.join(POLICIES)}, got "
                        f"{json.dumps(policy)}")
        units = []
        for seed in seeds:
            text, err = _derived_spec(spec, _set_seed(seed))
            units.append(Unit(f"{name}_seed{seed}", controller, spec, blend, refine, render,
                              seed=seed, spec_text=text, prep_error=err))
        if policy == "all":
            rows.extend(Row(u.name, [u], controller=controller, render=render) for u in units)
        else:
            rows.append(Row(name, units, policy="best", controller=controller, render=render))
    seen = set()
    for row in rows:
        if row.name in seen:
            raise BatchError(f"{label}: two jobs write {row.name} (names must be unique, and a "
                             f"seed job's outputs are <name>_seed<N> with policy all)")
        seen.add(row.name)
    units = [u.name for row in rows for u in row.units]
    clash = sorted({n for n in units if units.count(n) > 1})
    if clash:
        raise BatchError(f"{label}: two jobs bake {clash[0]} (a best-of-seeds job bakes "
                         f"<name>_seed<N>: rename the other job)")
    for row in rows:
        row.input_hash = _row_hash(row)
    return rows


def load_jobs(path: str) -> List[Row]:
    path = os.path.abspath(path)
    return parse_jobs(_read_json(path, "--jobs"), os.path.dirname(path),
                      label=os.path.basename(path))


# -- sweeps -----------------------------------------------------------------------------------
#: Sweep axes with a meaning of their own; any other axis is a dotted spec path
#: (``start.holding_arm_angle_deg``, ``primate.arm_length_m``, ``controller.seed``).
SWEEP_SPECIAL = {
    "body_scale": "the primate scaled isometrically (physics PrimateParams.scaled: lengths x s, "
                  "masses x s^3, inertias x s^5, torque limit x s^3); holders unchanged",
    "spacing_m": "holder i moved to x_0 + i * spacing along the row (heights kept)",
    "seed": "controller.seed (high, high-low)",
}
SWEEP_FIELDS = ("name", "spec", "controller", "grid", "render", "description", "refine")


def _primate_params():
    # lazy: importing physics loads numpy, scipy and mujoco, which only a body_scale sweep needs
    try:
        from ..physics.params import PrimateParams
    except (ImportError, ValueError):  # brachiation_addon imported as a top-level package
        from physics.params import PrimateParams
    return PrimateParams


def _apply_axis(data: Dict[str, Any], axis: str, value: Any) -> None:
    if axis == "body_scale":
        primate = data.get("primate") or {}
        if "mass_kg" in primate:
            raise ValueError("body_scale: give the link masses, not spec.primate.mass_kg")
        params = _primate_params()().with_overrides(**primate).scaled(float(value))
        data["primate"] = {k: v for k, v in params.as_dict().items() if v is not None}
    elif axis == "spacing_m":
        holders = data["holders"]
        x0 = float(holders[0][0])
        sign = -1.0 if len(holders) > 1 and float(holders[1][0]) < x0 else 1.0
        data["holders"] = [[x0 + sign * i * float(value), h[1]] for i, h in enumerate(holders)]
    else:
        path = "controller.seed" if axis == "seed" else axis
        node = data
        *parents, leaf = path.split(".")
        for key in parents:
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise ValueError(f"spec.{path}: {key} is not an object")
        node[leaf] = value


def _value_tag(value: Any) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return re.sub(r"[^A-Za-z0-9.-]+", "", text)


def parse_sweep(data: Any, base: str, label: str = "sweep") -> Tuple[List[Row], List[str], Dict]:
    """(rows, the grid's axis names, the grid) of a SWEEP.json document: ``{"name": ...,
    "spec": SPEC.json, "controller": ..., "grid": {axis: [values], ...}}``; one row per grid
    point, named ``<name>-<axis><value>-...`` in the grid's order."""
    if not isinstance(data, dict):
        raise BatchError(f"{label}: expected an object")
    for key in data:
        if key not in SWEEP_FIELDS:
            raise _fail(label, f"unknown field {key!r} (known: {', '.join(SWEEP_FIELDS)})")
    name = data.get("name", "sweep")
    if not isinstance(name, str) or not _NAME.match(name):
        raise _fail(f"{label}.name", f"expected a file-name-safe name, got {json.dumps(name)}")
    spec = _input_path(base, data.get("spec"), f"{label}.spec")
    refine = _input_path(base, data["refine"], f"{label}.refine") if "refine" in data else None
    controller, render = _controller_and_render(data, label)
    grid = data.get("grid")
    if not isinstance(grid, dict) or not grid:
        raise _fail(f"{label}.grid", "expected {axis: [values], ...} with at least one axis")
    for axis, values in grid.items():
        if not isinstance(values, list) or not values:
            raise _fail(f"{label}.grid.{axis}", "expected a non-empty list of values")
        if axis in ("body_scale", "spacing_m") and any(
                not isinstance(v, (int, float)) or isinstance(v, bool) or v <= 0 for v in values):
            raise _fail(f"{label}.grid.{axis}", f"expected positive numbers, got "
                        f"{json.dumps(values)}")
        if axis in ("seed", "controller.seed") and controller not in HIGH_CONTROLLERS:
            raise _fail(f"{label}.grid.{axis}", "seeds only for controller high or high-low")
    axes = list(grid)
    points: List[Dict[str, Any]] = [{}]
    for axis in axes:
        points = [{**p, axis: v} for p in points for v in grid[axis]]
    rows = []
    for point in points:
        tag = "-".join(f"{axis.split('.')[-1]}{_value_tag(v)}" for axis, v in point.items())
        uname = f"{name}-{tag}"

        def edit(d, point=point):
            for axis, v in point.items():
                _apply_axis(d, axis, v)
        text, err = _derived_spec(spec, edit)
        seed = point.get("seed", point.get("controller.seed"))
        unit = Unit(uname, controller, spec, None, refine, render,
                    seed=seed if isinstance(seed, int) else None, spec_text=text, prep_error=err)
        rows.append(Row(uname, [unit], controller=controller, render=render, grid=point))
    if len({r.name for r in rows}) != len(rows):
        raise _fail(f"{label}.grid", "two grid points give the same job name (repeated values?)")
    for row in rows:
        row.input_hash = _row_hash(row)
    return rows, axes, grid


def load_sweep(path: str):
    path = os.path.abspath(path)
    return parse_sweep(_read_json(path, "--sweep"), os.path.dirname(path),
                       label=os.path.basename(path))


# -- content hash -----------------------------------------------------------------------------
def _file_sha(path: Optional[str]) -> Optional[str]:
    if path is None:
        return None
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _spec_data(u: Unit) -> Any:
    try:
        if u.spec_text is not None:
            return json.loads(u.spec_text)
        with open(u.spec, encoding="utf-8") as handle:
            return json.load(handle)
    except (OSError, TypeError, ValueError):
        return None  # (the bake names the problem)


def _spec_hash_and_character(u: Unit) -> Tuple[Optional[str], Optional[str]]:
    """(sha256 of the unit's spec, that of the character .blend the spec names, or None).  A
    derived spec carries the character's path made absolute (_derived_spec): it is hashed with
    that path left out, so that the hash does not depend on where the files are."""
    data = _spec_data(u) if (u.spec or u.spec_text is not None) else None
    character = data.get("character") if isinstance(data, dict) else None
    blend = character.get("blend") if isinstance(character, dict) else None
    blend_sha = None
    if isinstance(blend, str) and blend:
        path = os.path.join(os.path.dirname(u.spec or ""), blend)
        blend_sha = _file_sha(path) if os.path.isfile(path) else None
    if u.spec_text is None:
        return _file_sha(u.spec), blend_sha
    if blend_sha is not None:
        character["blend"] = None
    text = json.dumps(data, sort_keys=True) if data is not None else u.spec_text
    return hashlib.sha256(text.encode()).hexdigest(), blend_sha


def _row_hash(row: Row) -> str:
    """sha256 of what the row's outputs depend on: the controller, render, policy and seeds, and
    the bytes of each input file (or of the derived spec), the character .blend a spec names
    included.  Paths are not part of it."""
    units = []
    for u in row.units:
        spec_sha, character_sha = _spec_hash_and_character(u)
        units.append({"controller": u.controller, "render": u.render, "seed": u.seed,
                      "spec": spec_sha, "character_blend": character_sha,
                      "blend": _file_sha(u.blend), "refine": _file_sha(u.refine),
                      "prep_error": u.prep_error})
    text = json.dumps({"v": RESULTS_VERSION, "policy": row.policy, "units": units},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def row_outputs(out_dir: str, name: str, render: bool) -> Dict[str, str]:
    files = {"report": os.path.join(out_dir, f"{name}_REPORT.json"),
             "blend": os.path.join(out_dir, f"{name}.blend")}
    if render:
        files["render"] = os.path.join(out_dir, f"{name}.png")
    return files


# -- the worker side (sent by value: only the standard library below) ---------------------------
def _die_with_parent_fn():
    """Linux: a preexec function that makes the bake die (SIGKILL) with its worker, so a killed
    worker leaves no bake running on; elsewhere None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    kill = int(signal.SIGKILL)

    def preexec():
        prctl(1, kill)  # PR_SET_PDEATHSIG
    return preexec


def _run_bake(prefix: Optional[List[str]], args: List[str], workdir: str,
              poll_s: float = 0.2) -> Dict[str, Any]:
    """Run one bake process in ``workdir`` (on a Dask worker); return how it ended.

    ``prefix`` None: ``<this Python> -m brachiation`` (BLENDER_USER_RESOURCES dropped from the
    environment: that entry point isolates each process in its own).  The bake's output goes to
    ``workdir/bake.out`` / ``bake.err``.  When ``workdir`` disappears (the batch gave up the job:
    Ctrl+C, another attempt won) the bake is killed.
    """
    t0 = time.perf_counter()
    env = dict(os.environ)
    # Dask's nanny gives its workers MALLOC_TRIM_THRESHOLD_=65536 (its memory management:
    # "distributed.nanny.pre-spawn-environ"); inherited by a bake it makes glibc hand memory
    # back to the kernel all the time: measured on the bench's 10 s mid-level bake, alone on the
    # idle machine, 0.26-0.33 s -> 0.49-0.69 s of system time and 0.1-0.5 s more wall time.
    # The bake process is not a Dask worker: it runs with glibc's defaults, as a bake by hand.
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    if prefix is None:
        prefix = [sys.executable, "-m", "brachiation"]
        env.pop("BLENDER_USER_RESOURCES", None)
    info = {"host": socket.gethostname(), "worker_pid": os.getpid()}
    with open(os.path.join(workdir, "bake.out"), "wb") as out, \
            open(os.path.join(workdir, "bake.err"), "wb") as err:
        proc = subprocess.Popen(list(prefix) + list(args), stdout=out, stderr=err,
                                stdin=subprocess.DEVNULL, env=env,
                                preexec_fn=_die_with_parent_fn(), start_new_session=True)
        info["bake_pid"] = proc.pid
        with open(os.path.join(workdir, "attempt.json"), "w", encoding="utf-8") as handle:
            json.dump(info, handle)
        while True:
            try:
                rc = proc.wait(timeout=poll_s)
                break
            except subprocess.TimeoutExpired:
                if not os.path.isdir(workdir):
                    proc.kill()
                    proc.wait()
                    return {**info, "returncode": None, "abandoned": True,
                            "wall_s": time.perf_counter() - t0}
    lines = []
    try:
        with open(os.path.join(workdir, "bake.err"), encoding="utf-8", errors="replace") as handle:
            lines = [line.strip() for line in handle if line.strip()]
    except OSError:
        pass
    errors = [line for line in lines if line.startswith("brachiation: error:")]
    return {**info, "returncode": rc, "wall_s": time.perf_counter() - t0,
            "error": errors[-1] if errors else (lines[-1] if lines else ""),
            "stderr_tail": lines[-5:]}


# -- results ----------------------------------------------------------------------------------
def report_figures(report: Dict[str, Any]) -> Dict[str, Any]:
    """A row's figures from a REPORT.json: holders reached, grasps, time per holder (the time of
    the last grasp over the number of holders reached, s), energy lost (impact + damping, J)."""
    s = report.get("summary", {})
    reached = list(s.get("holders_reached") or [])
    grasps = [e for e in report.get("events", []) if e.get("type") == "grasp"]
    tph = grasps[-1]["time_s"] / len(reached) if reached and grasps else None
    impact, damping = s.get("impact_loss_j"), s.get("damping_loss_j")
    lost = None if impact is None else float(impact) + float(damping or 0.0)
    out = {"holders_reached": reached, "grasps": s.get("grasps", len(grasps)),
           "grasp_success": s.get("grasp_success"), "time_per_holder_s": tph,
           "energy_lost_j": lost, "impact_loss_j": impact, "damping_loss_j": damping,
           "duration_s": s.get("duration_s")}
    if "high" in report:
        out["high_success"] = report["high"].get("success")
    return out


def best_key(fig: Dict[str, Any]) -> Tuple[float, float]:
    """``policy: best`` orders seeds by this key (smallest first): the most holders grasped,
    then the least time per holder."""
    tph = fig.get("time_per_holder_s")
    return (-len(fig.get("holders_reached") or []), math.inf if tph is None else tph)


def write_results(out_dir: str, rows: Sequence[Dict[str, Any]], meta: Dict[str, Any]) -> None:
    write_atomic(os.path.join(out_dir, "results.json"),
                  json.dumps({"version": RESULTS_VERSION, **meta, "jobs": list(rows)}, indent=1,
                             allow_nan=False) + "\n")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        flat = dict(row)
        flat["holders_reached"] = " ".join(str(h) for h in row.get("holders_reached") or [])
        writer.writerow({k: ("" if flat.get(k) is None else flat.get(k)) for k in CSV_FIELDS})
    write_atomic(os.path.join(out_dir, "results.csv"), buf.getvalue())


def _previous_rows(out_dir: str) -> Dict[str, Dict[str, Any]]:
    path = os.path.join(out_dir, "results.json")
    try:
        with open(path, encoding="utf-8") as handle:
            data = json.load(handle)
        return {r["name"]: r for r in data.get("jobs", []) if isinstance(r, dict) and "name" in r}
    except (OSError, ValueError, AttributeError, KeyError, TypeError):
        return {}


def _is_complete(row: Row, prev: Optional[Dict[str, Any]], out_dir: str) -> bool:
    return (prev is not None and prev.get("status") == "ok"
            and prev.get("input_hash") == row.input_hash
            and all(os.path.isfile(p) for p in row_outputs(out_dir, row.name, row.render).values()))


# -- the run ----------------------------------------------------------------------------------
@dataclass
class _Attempt:
    unit: Unit
    row: Row
    number: int
    workdir: str
    faults: List[str] = field(default_factory=list)


class _Progress:
    """One status line on stderr: done/failed/running/queued and the time left.  On a terminal
    it is redrawn in place; otherwise a line is printed when a count changes."""

    def __init__(self, total: int, skipped: int, stream=None):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.skipped = total, skipped
        self.t0 = time.perf_counter()
        self.last: Optional[Tuple] = None
        self.last_t = 0.0

    def show(self, done: int, failed: int, running: int, queued: int, retries: int,
             force: bool = False) -> None:
        now = time.perf_counter()
        state = (done, failed, running, queued, retries)
        if not force and (state == self.last if not self.tty else now - self.last_t < 0.5):
            return
        self.last, self.last_t = state, now
        elapsed = now - self.t0
        finished = done + failed
        left = self.total - self.skipped - finished
        eta = (f"ETA {elapsed / finished * left:.0f} s" if finished and left
               else ("ETA -" if left else "finished"))
        text = (f"brachiation: batch: {done + self.skipped}/{self.total} done"
                f"{f' ({self.skipped} skipped)' if self.skipped else ''}, {failed} failed, "
                f"{running} running, {queued} queued"
                f"{f', {retries} retried' if retries else ''}, {elapsed:.0f} s, {eta}")
        if self.tty:
            print("\r" + text.ljust(100), end="", file=self.stream, flush=True)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


def _bake_args(unit: Unit, workdir: str) -> List[str]:
    args = ["bake"]
    spec = unit.spec
    if unit.spec_text is not None:
        spec = os.path.join(workdir, "spec.json")
        with open(spec, "w", encoding="utf-8") as handle:
            handle.write(unit.spec_text)
    if spec is not None:
        args += ["--spec", spec]
    if unit.blend is not None:
        args += ["--blend", unit.blend]
    if unit.controller is not None:
        args += ["--controller", unit.controller]
    if unit.refine is not None:
        args += ["--refine", unit.refine]
    outs = row_outputs(workdir, unit.name, unit.render)
    args += ["--out", outs["blend"], "--report", outs["report"]]
    if unit.render:
        args += ["--render", outs["render"]]
    return args


def _lock(out_dir: str) -> str:
    path = os.path.join(out_dir, LOCK_FILE)
    for _ in range(2):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                with open(path, encoding="utf-8") as handle:
                    pid = int(handle.read().strip() or 0)
            except (OSError, ValueError):
                pid = 0
            alive = False
            if pid > 0:
                try:
                    os.kill(pid, 0)
                    alive = True
                except ProcessLookupError:
                    alive = False
                except PermissionError:
                    alive = True
            if alive and pid != os.getpid():
                raise BatchError(f"--out {out_dir}: another batch (process {pid}) is using it")
            os.unlink(path)  # stale: its batch died; its temporary folders go too
            shutil.rmtree(os.path.join(out_dir, TMP_DIR), ignore_errors=True)
            continue
        with os.fdopen(fd, "w") as handle:
            handle.write(str(os.getpid()))
        return path
    raise BatchError(f"--out {out_dir}: cannot lock {path}")


class _ByValue:
    """A function that travels to the workers by value: pickled as ``cloudpickle.loads(blob)``,
    with this module registered for pickling by value, so a worker needs no importable copy of
    the extension (inside Blender this module is ``bl_ext.<repo>.brachiation...``; plain pickle
    would send that name, which a worker cannot import)."""

    def __init__(self, fn):
        cloudpickle = _dask_modules()[2]
        cloudpickle.register_pickle_by_value(sys.modules[__name__])
        try:
            self.blob = cloudpickle.dumps(fn)
        finally:
            cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
        self.fn = fn
        self._loads = cloudpickle.loads

    def __call__(self, *args, **kwargs):
        return self.fn(*args, **kwargs)

    def __reduce__(self):
        return self._loads, (self.blob,)


def _dask_modules():
    """``(dask, distributed, cloudpickle)``; BatchError when one is missing."""
    try:
        # lazy: optional heavy dependencies of the batch command only; this module imports without them
        import dask
        import distributed
        import cloudpickle  # (checked here: the worker function is sent with it)
    except ImportError as err:
        raise BatchError(f"batch needs dask and distributed (pinned in requirements.txt): "
                         f"{err}") from None
    return dask, distributed, cloudpickle


#: Dask settings of the local cluster (see _start_client); the README gives them for a farm.
LOCAL_WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                       "distributed.worker.memory.monitor-interval": "1s",
                       "distributed.admin.tick.interval": "1s",
                       "distributed.admin.system-monitor.interval": "2s"}


def local_start_method() -> str:
    """How the local cluster starts its worker processes: ``"fork"`` on Linux when this process
    has not loaded bpy, else ``"spawn"`` (Dask's default).

    Measured on the idle 2-core machine, in a plain Python process after ``import dask,
    distributed`` (0.7-1.0 s): LocalCluster(n_workers=2, processes=True) and its Client start
    in 1.05-1.16 s with spawn (each worker a new interpreter importing distributed), 0.25 s with
    fork, 1.0-1.4 s with forkserver; and on 2026-12-17 at load 3, alternating, the start
    1.22-1.76 s (spawn) against 0.22-0.25 s (fork), closing 0.38-0.45 s against 0.04-0.06 s.
    Fork copies the client process as it is, so it is used only where that is safe: not with
    bpy loaded (``blender --background --command brachiation batch``, or a script that imported
    bpy: Blender's own threads and state must not be copied), not on macOS (fork is unsafe with
    its system libraries) nor Windows (no fork).  ``python -m brachiation batch`` never loads
    bpy in the client (__main__.py), so it forks.
    """
    if sys.platform.startswith("linux") and "bpy" not in sys.modules:
        return "fork"
    return "spawn"


#: Not empty only while the local cluster forks its workers (:func:`_start_client`): then it
#: holds the PR_SET_PDEATHSIG function (or None) for :func:`_after_fork_in_child`.
_FORKING_WORKERS: List[Any] = []
_AT_FORK: List[bool] = []


def _after_fork_in_child() -> None:
    """In a worker forked by the local cluster, first thing after the fork (os.register_at_fork):

    - the signal handlers of a freshly spawned worker, not the client's (cli.handle's SIGINT /
      SIGTERM handlers raise Interrupted, which would break the worker's event loop instead of
      ending it); SIGINT ignored from the start (the preload does it for spawned workers);
    - the worker dies with the client (PR_SET_PDEATHSIG): a forked worker holds copies of the
      client's file descriptors, the other worker's end of the pipe by which Dask's workers see
      their parent die among them, so that pipe alone may not end it.

    The flag is cleared so that the worker's own forks (its bake processes) are left alone."""
    if _FORKING_WORKERS:
        die_with_client = _FORKING_WORKERS[0]
        _FORKING_WORKERS.clear()
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if die_with_client is not None:
            die_with_client()


def _start_client(scheduler: Optional[str], workers: int):
    dask, distributed, _cloudpickle = _dask_modules()
    # The batch counts and retries worker deaths itself (MAX_RETRIES); the local scheduler
    # reports the first one instead of rescheduling silently.
    dask.config.set({"distributed.scheduler.allowed-failures": 0,
                     "distributed.admin.tick.limit": "60s"})
    if scheduler:
        try:
            client = distributed.Client(scheduler, timeout="15s")
        except (OSError, TimeoutError) as err:
            raise BatchError(f"--scheduler {scheduler}: cannot connect: {err}") from None
        return client, None
    # The local workers only wait on their bake processes: Dask's own sampling of them costs
    # the bakes CPU on a machine with one worker per core.  Measured with two workers each
    # waiting 8 s on the idle 2-core machine: 0.55 s of CPU per worker and 0.76 s in this
    # process with Dask's defaults (its statistical profiler every 10 ms, the memory monitor
    # every 100 ms, the event loop's tick every 20 ms), 0.05 s and 0.12 s with these.
    dask.config.set(LOCAL_WORKER_CONFIG)
    # Worker deaths are the batch's to report (retries, the results' faults), not the log's.
    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    # Ctrl+C is the batch's: it closes the cluster, whose workers (and their restarts) ignore
    # SIGINT instead of each printing a KeyboardInterrupt traceback.
    # (SIGTERM as in a new process: a forked worker would otherwise keep the client's handler.)
    preload_dir = tempfile.mkdtemp(prefix="brachiation_batch_")
    preload = os.path.join(preload_dir, "ignore_sigint.py")
    with open(preload, "w", encoding="utf-8") as handle:
        handle.write("import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\n"
                     "signal.signal(signal.SIGTERM, signal.SIG_DFL)\n")
    method = local_start_method()
    if method == "fork":
        if not _AT_FORK:
            os.register_at_fork(after_in_child=_after_fork_in_child)
            _AT_FORK.append(True)
        # The workers are forked by Dask's process-watching threads while this (main) thread
        # only waits for the cluster: nothing left in the stdio buffers, so that no child
        # inherits a buffer lock held by a write in progress (or prints the text again).
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (AttributeError, OSError, ValueError):
                pass
        # (the fork's parent is Dask's thread that watches the worker process and lives as
        # long as it: the death signal comes when the client process ends)
        _FORKING_WORKERS[:] = [_die_with_parent_fn()]
    try:
        # Only the start forks: the setting is undone once the workers run, so a worker that
        # dies later (killed, out of memory) is restarted by spawn.  A fork then would copy a
        # busier process: this thread printing progress (a held stdio lock), and Dask's offload
        # thread, made at the first submit, which a child would count as idle but not have.
        with dask.config.set({"distributed.worker.multiprocessing-method": method}):
            cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                               processes=True, dashboard_address=None,
                                               host="127.0.0.1", silence_logs=logging.CRITICAL,
                                               preload=[preload])
    except BaseException:
        shutil.rmtree(preload_dir, ignore_errors=True)
        raise
    finally:
        _FORKING_WORKERS.clear()
    cluster._brachiation_tmp = preload_dir
    cluster._brachiation_start_method = method
    return distributed.Client(cluster), cluster


def run_batch(rows: List[Row], out_dir: str, scheduler: Optional[str] = None,
              workers: Optional[int] = None, bake_command: Optional[List[str]] = None,
              log=print, stream=None, extra_meta: Optional[Dict[str, Any]] = None
              ) -> Dict[str, Any]:
    """Bake ``rows`` into ``out_dir`` on Dask; return ``{"jobs": [...], "interrupted": bool,
    "meta": ...}`` (results.json's content).  KeyboardInterrupt stops cleanly: finished rows
    are kept (written), running bakes are killed, temporary folders removed."""
    batch = _Batch(rows, out_dir, bake_command, stream, extra_meta)
    try:
        if batch.todo:
            batch.start(scheduler, workers, log)
            batch.submit_all()
            batch.wait_all()
    except (KeyboardInterrupt, Interrupted):  # Ctrl+C: plain, or through the command's handler
        batch.interrupted = True
    finally:
        final = batch.close()
    return {"jobs": final, "interrupted": batch.interrupted, "meta": batch.meta}


class _Batch:
    """One run of :func:`run_batch`: its rows, the attempts in flight and the results so far."""

    def __init__(self, rows: List[Row], out_dir: str, bake_command: Optional[List[str]],
                 stream, extra_meta: Optional[Dict[str, Any]]):
        out_dir = os.path.abspath(out_dir)
        os.makedirs(out_dir, exist_ok=True)
        self.lock = _lock(out_dir)
        self.rows, self.out_dir, self.bake_command = rows, out_dir, bake_command
        self.tmp_root = os.path.join(out_dir, TMP_DIR)
        self.previous = _previous_rows(out_dir)
        self.results: Dict[str, Dict[str, Any]] = {}
        self.todo: List[Row] = []
        for row in rows:
            if _is_complete(row, self.previous.get(row.name), out_dir):
                self.results[row.name] = self.previous[row.name]
            else:
                self.todo.append(row)
        self.meta = {"out": out_dir, **(extra_meta or {}), "skipped": len(rows) - len(self.todo)}
        self.t_start = time.perf_counter()
        self.progress = _Progress(len(rows), len(rows) - len(self.todo), stream)
        self.client = self.cluster = None
        self.live: Dict[Any, _Attempt] = {}
        self.pending_units: Dict[str, Dict[str, Any]] = {}   # unit name -> its finished attempt
        self.counts = {"done": 0, "failed": 0, "retries": 0}
        self.interrupted = False

    def ordered(self) -> List[Dict[str, Any]]:
        """Rows of this JOBS.json in its order; unfinished ones keep their old row."""
        out = []
        for r in self.rows:
            if r.name in self.results:
                out.append(self.results[r.name])
            elif r.name in self.previous:
                out.append(self.previous[r.name])
        return out

    def start(self, scheduler: Optional[str], workers: Optional[int], log) -> None:
        """Start (or connect to) the cluster; the worker function is made ready to send."""
        rows, todo, meta = self.rows, self.todo, self.meta
        # no more local workers than bakes (a rerun of one job starts one)
        bakes = sum(1 for r in todo for u in r.units if u.prep_error is None)
        n_local = max(1, min(workers or 1, bakes))
        log(f"brachiation: batch: {len(todo)} of {len(rows)} jobs to bake"
            f"{f' ({len(rows) - len(todo)} unchanged and complete: skipped)' if len(todo) < len(rows) else ''}"
            f" on {scheduler or f'a local Dask cluster ({n_local} workers)'}")
        t_client = time.perf_counter()
        self.client, self.cluster = _start_client(scheduler, n_local)
        meta["cluster_start_s"] = time.perf_counter() - t_client
        meta["scheduler"] = scheduler or "local"
        # how the local workers were started (local_start_method), and whether this client had
        # bpy loaded (``python -m brachiation batch`` does not)
        meta["start_method"] = getattr(self.cluster, "_brachiation_start_method", None)
        meta["client_bpy"] = "bpy" in sys.modules
        meta["workers"] = len(self.client.scheduler_info(n_workers=-1).get("workers", {}))
        self.distributed = _dask_modules()[1]
        self.task = _ByValue(_run_bake)

    def submit(self, unit: Unit, row: Row, number: int, faults: List[str]) -> None:
        os.makedirs(self.tmp_root, exist_ok=True)
        workdir = os.path.join(self.tmp_root, f"{unit.name}.a{number}-{uuid.uuid4().hex[:8]}")
        os.makedirs(workdir)
        fut = self.client.submit(self.task, self.bake_command, _bake_args(unit, workdir), workdir,
                                 key=f"bake-{unit.name}-a{number}-{uuid.uuid4().hex[:8]}",
                                 pure=False, retries=0)
        self.live[fut] = _Attempt(unit, row, number, workdir, list(faults))

    def submit_all(self) -> None:
        """Submit every bake to do; a unit that failed its preparation fails at once."""
        for row in self.todo:
            for unit in row.units:
                if unit.prep_error is not None:
                    self.pending_units[unit.name] = {"status": "failed", "error": unit.prep_error,
                                                     "attempts": 0, "wall_time_s": 0.0}
                else:
                    self.submit(unit, row, 1, [])
            _maybe_finish_row(row, self.pending_units, self.results, self.out_dir, self.counts)
        write_results(self.out_dir, self.ordered(), self.meta)

    def show(self, force=False) -> None:
        running = _running(self.client, self.live)
        self.progress.show(self.counts["done"], self.counts["failed"], running,
                           len(self.live) - running, self.counts["retries"], force)

    def wait_all(self) -> None:
        """Collect the bakes as they finish (resubmitting the lost ones) until none is left."""
        distributed = self.distributed
        self.show(force=True)
        while self.live:
            try:
                done, _ = distributed.wait(list(self.live), timeout=1.0, return_when="FIRST_COMPLETED")
            except distributed.TimeoutError:
                done = set()
            for fut in done:
                self.collect(fut)
            self.show()

    def collect(self, fut) -> None:
        """One finished attempt: resubmit it when its worker or bake died, else record it."""
        att = self.live.pop(fut)
        fault, res = None, None
        try:
            res = fut.result()
        except self.distributed.KilledWorker as err:
            where = re.search(r"was (\S+?)\.? ", str(err))
            fault = (f"worker {where.group(1) if where else ''} died during the "
                     f"bake").replace("worker  ", "worker ")
        except Exception as err:  # noqa: BLE001 - any scheduler/worker failure
            fault = f"{type(err).__name__}: {_one_line(err)}"
        if res is not None and res.get("returncode") is not None \
                and res["returncode"] < 0:
            fault = f"bake killed by signal {-res['returncode']} on " \
                    f"{res.get('host')}"
        if fault is not None:
            shutil.rmtree(att.workdir, ignore_errors=True)
            att.faults.append(fault)
            if att.number <= MAX_RETRIES:
                self.counts["retries"] += 1
                self.submit(att.unit, att.row, att.number + 1, att.faults)
                return
            self.pending_units[att.unit.name] = {
                "status": "failed", "attempts": att.number, "wall_time_s": None,
                "error": f"gave up after {att.number} attempts: {att.faults[-1]}",
                "faults": att.faults}
        else:
            self.pending_units[att.unit.name] = _unit_outcome(att, res)
        if _maybe_finish_row(att.row, self.pending_units, self.results, self.out_dir, self.counts):
            write_results(self.out_dir, self.ordered(), self.meta)

    def close(self) -> List[Dict[str, Any]]:
        """Stop the running bakes, close the cluster, remove the temporary folders, write the
        final results and unlock; return the final rows."""
        client, cluster, live = self.client, self.cluster, self.live
        self.progress.close()
        for att in live.values():  # the running bakes see their folder go and stop
            shutil.rmtree(att.workdir, ignore_errors=True)
        for info in self.pending_units.values():
            if info.get("workdir"):
                shutil.rmtree(info["workdir"], ignore_errors=True)
        try:
            if client is not None:
                if self.interrupted and live:
                    client.cancel(list(live), force=True)
                client.close(timeout=10)
            if cluster is not None:
                cluster.close(timeout=10)
                shutil.rmtree(cluster._brachiation_tmp, ignore_errors=True)
        except Exception:  # noqa: BLE001 - closing after Ctrl+C must not mask it
            pass
        shutil.rmtree(self.tmp_root, ignore_errors=True)
        self.meta["wall_time_s"] = time.perf_counter() - self.t_start
        self.meta["interrupted"] = self.interrupted
        final = self.ordered()
        write_results(self.out_dir, final, self.meta)
        os.unlink(self.lock)
        return final


def _one_line(err: Any) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _running(client, live) -> int:
    """Bakes executing now: tasks on workers, at most one per worker thread."""
    try:
        processing = client.processing()
        nthreads = client.nthreads()
    except Exception:  # noqa: BLE001
        return 0
    keys = {f.key for f in live}
    return sum(min(nthreads.get(w, 1), sum(1 for k in ks if k in keys))
               for w, ks in processing.items())


def _unit_outcome(att: _Attempt, res: Dict[str, Any]) -> Dict[str, Any]:
    info = {"attempts": att.number, "wall_time_s": res.get("wall_s"),
            "worker": f"{res.get('host')}:{res.get('worker_pid')}"}
    if att.faults:
        info["faults"] = att.faults
    if res.get("returncode") != 0:
        return {**info, "status": "failed",
                "error": res.get("error") or f"bake exited with status {res.get('returncode')}"}
    files = row_outputs(att.workdir, att.unit.name, att.unit.render)
    missing = [os.path.basename(p) for p in files.values() if not os.path.isfile(p)]
    if missing:
        return {**info, "status": "failed",
                "error": f"the bake exited 0 but did not write {', '.join(missing)}"}
    try:
        with open(files["report"], encoding="utf-8") as handle:
            report = json.load(handle)
    except (OSError, ValueError) as err:
        return {**info, "status": "failed", "error": f"unreadable REPORT.json: {_one_line(err)}"}
    return {**info, "status": "ok", "workdir": att.workdir, "files": files, "report": report,
            "figures": report_figures(report), "unit": att.unit}


def _install(info: Dict[str, Any], unit: Unit, out_dir: str, name: str) -> Dict[str, str]:
    """Move a finished bake's outputs into ``out_dir`` as ``name``: the REPORT.json (its
    ``inputs`` naming the final paths and the job's spec), the preview, the .blend last."""
    final = row_outputs(out_dir, name, unit.render)
    report = info["report"]
    inputs = report.get("inputs")
    if isinstance(inputs, dict):
        inputs.update(out=final["blend"], render=final.get("render"))
        if unit.spec_text is not None:
            inputs["spec"] = unit.spec
            inputs["spec_derived"] = {"seed": unit.seed} if unit.seed is not None else True
    tmp_report = info["files"]["report"] + ".final"
    with open(tmp_report, "w", encoding="utf-8") as handle:
        json.dump(report, handle, indent=1, allow_nan=False)
        handle.write("\n")
    os.replace(tmp_report, final["report"])
    if unit.render:
        os.replace(info["files"]["render"], final["render"])
    os.replace(info["files"]["blend"], final["blend"])
    shutil.rmtree(info["workdir"], ignore_errors=True)
    return final


def _remove_outputs(out_dir: str, row: Row) -> None:
    for path in row_outputs(out_dir, row.name, True).values():
        if os.path.exists(path):
            os.unlink(path)


def _maybe_finish_row(row: Row, units: Dict[str, Dict[str, Any]], results: Dict[str, Any],
                      out_dir: str, counts: Dict[str, int]) -> bool:
    """When every unit of ``row`` has finished: install its outputs, make its results row."""
    if row.name in results or any(u.name not in units for u in row.units):
        return False
    base = {"name": row.name, "controller": row.controller, "policy": row.policy,
            "input_hash": row.input_hash}
    if row.grid is not None:
        base["grid"] = row.grid
    outcomes = [(u, units[u.name]) for u in row.units]
    ok = [(u, o) for u, o in outcomes if o["status"] == "ok"]
    if row.policy == "best":
        candidates = [{"seed": u.seed, "status": o["status"],
                       **({k: o["figures"][k] for k in ("holders_reached", "time_per_holder_s")}
                          if o["status"] == "ok" else {"error": o.get("error")})}
                      for u, o in outcomes]
        base["candidates"] = candidates
        base["wall_time_s"] = sum(o.get("wall_time_s") or 0.0 for _, o in outcomes)
        base["attempts"] = sum(o.get("attempts", 0) for _, o in outcomes)
        if ok:
            unit, chosen = min(ok, key=lambda uo: best_key(uo[1]["figures"]))  # first on ties
        else:
            unit, chosen = None, None
    else:
        unit, chosen = outcomes[0]
        base["wall_time_s"] = chosen.get("wall_time_s")
        base["attempts"] = chosen.get("attempts")
        if chosen.get("faults"):
            base["faults"] = chosen["faults"]
        if chosen["status"] != "ok":
            unit, chosen = None, None
    if chosen is None:
        errors = [o.get("error", "") for _, o in outcomes]
        base.update(status="failed", error=errors[0] if len(errors) == 1 else "; ".join(
            f"seed {u.seed}: {o.get('error')}" for u, o in outcomes))
        if len(outcomes) == 1 and outcomes[0][1].get("faults"):
            base["faults"] = outcomes[0][1]["faults"]
        _remove_outputs(out_dir, row)   # DIR holds what results.json says, nothing stale
        counts["failed"] += 1
    else:
        files = _install(chosen, unit, out_dir, row.name)
        base.update(status="ok", seed=unit.seed, worker=chosen.get("worker"),
                    **chosen["figures"], outputs={k: os.path.basename(v) for k, v in files.items()},
                    error=None)
        counts["done"] += 1
    for u, o in outcomes:  # the seeds not chosen: their outputs go
        if o.get("workdir"):
            shutil.rmtree(o["workdir"], ignore_errors=True)
            o.pop("workdir", None)
    results[row.name] = base
    return True


# -- the sweep plot ---------------------------------------------------------------------------
_FONT = {  # 5x7 glyphs, rows top to bottom, '#' = ink
    "0": ".###.#...##..###.#.###..##...#.###.", "1": "..#...##....#....#....#....#...###.",
    "2": ".###.#...#....#...#...#...#....#####", "3": "#####...#...#.....#....##...#.###.",
    "4": "...#...##..#.#.#..#.#####...#....#.", "5": "#####....####.....#....##...#.###.",
    "6": "..##..#...#....####.#...##...#.###.", "7": "#####....#...#...#...#....#....#...",
    "8": ".###.#...##...#.###.#...##...#.###.", "9": ".###.#...##...#.####....#...#..##..",
    ".": "..........................##...##..", "-": "...............###...............",
    "/": ".....#...#...#...#...#.............", ":": "......##...##.........##...##.....",
    "_": "..............................#####", " ": "." * 35, "%": "##...##..#...#...#...#..##...##...",
    "A": ".###.#...##...#######...##...##...#", "B": "####.#...##...#####.#...##...#####.",
    "C": ".###.#...##....#....#....#...#.###.", "D": "####.#...##...##...##...##...#####.",
    "E": "######....#....####.#....#....#####", "F": "######....#....####.#....#....#....",
    "G": ".###.#...##....#.####...##...#.####", "H": "#...##...##...#######...##...##...#",
    "I": ".###...#....#....#....#....#...###.", "J": "..###...#....#....#....##..#.##...",
    "K": "#...##..#.#.#..##...#.#..#..#.#...#", "L": "#....#....#....#....#....#....#####",
    "M": "#...###.###.#.##...##...##...##...#", "N": "#...##...###..##.#.##..###...##...#",
    "O": ".###.#...##...##...##...##...#.###.", "P": "####.#...##...#####.#....#....#....",
    "Q": ".###.#...##...##...##.#.##..#..##.#", "R": "####.#...##...#####.#.#..#..#.#...#",
    "S": ".####.....#.....###.....#....#####.", "T": "#####..#....#....#....#....#....#..",
    "U": "#...##...##...##...##...##...#.###.", "V": "#...##...##...##...##...#.#.#...#..",
    "W": "#...##...##...##.#.##.#.##.#.#.#.#.", "X": "#...##...#.#.#...#...#.#.#...##...#",
    "Y": "#...##...#.#.#...#....#....#....#..", "Z": "#####....#...#...#...#...#....#####",
}


def _text(img, x: int, y: int, text: str, color, scale: int = 2) -> None:
    for ch in text.upper():
        glyph = _FONT.get(ch, _FONT[" "])
        for i, c in enumerate(glyph):
            if c == "#":
                r, q = divmod(i, 5)
                y0, x0 = y + r * scale, x + q * scale
                if 0 <= y0 and y0 + scale <= len(img) and 0 <= x0 and x0 + scale <= len(img[0]):
                    for yy in range(y0, y0 + scale):
                        img[yy][x0:x0 + scale] = [color] * scale
        x += 6 * scale


def _text_width(text: str, scale: int = 2) -> int:
    return 6 * scale * len(text)


def png_bytes(img: List[List[Tuple[int, int, int]]]) -> bytes:
    """An RGB image (rows of (r, g, b) tuples) as PNG bytes (zlib + struct, no dependency)."""
    h, w = len(img), len(img[0])
    raw = b"".join(b"\x00" + bytes(c for px in row for c in px) for row in img)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(
            ">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def sweep_cells(rows: Sequence[Dict[str, Any]], axes: Sequence[str], grid: Dict[str, list]):
    """Per (x, y) cell of the first two axes (the other axes pooled): (runs, successes, mean
    time per holder or None).  Success: the bake finished and grasped the target
    (``summary.grasp_success``)."""
    xs = grid[axes[0]]
    ys = grid[axes[1]] if len(axes) > 1 else [None]
    cells = {}
    for yi, yv in enumerate(ys):
        for xi, xv in enumerate(xs):
            pool = [r for r in rows if r.get("grid") and r["grid"].get(axes[0]) == xv
                    and (yv is None or r["grid"].get(axes[1]) == yv)]
            succ = sum(1 for r in pool if r.get("status") == "ok" and r.get("grasp_success"))
            times = [r["time_per_holder_s"] for r in pool
                     if r.get("status") == "ok" and r.get("time_per_holder_s") is not None]
            cells[(xi, yi)] = (len(pool), succ, sum(times) / len(times) if times else None)
    return xs, ys, cells


def sweep_plot(rows: Sequence[Dict[str, Any]], axes: Sequence[str], grid: Dict[str, list],
               path: str) -> None:
    """Two panels over the grid's first two axes (others pooled): success (successes/runs,
    green by the fraction) and mean time per holder (s, blue, darker = slower); grey = none."""
    xs, ys, cells = sweep_cells(rows, axes, grid)
    cw, ch, pad = 84, 40, 12
    left = max([_text_width(_value_tag(v)) for v in ys if v is not None] + [0]) + 2 * pad
    panel_w = left + cw * len(xs) + pad
    width = 2 * panel_w + pad
    top = 3 * pad + 14
    height = top + ch * len(ys) + 5 * pad + 28
    white = (255, 255, 255)
    img = [[white] * width for _ in range(height)]
    times = [c[2] for c in cells.values() if c[2] is not None]
    t_lo, t_hi = (min(times), max(times)) if times else (0.0, 1.0)
    for p, title in enumerate(("SUCCESS", "TIME PER HOLDER S")):
        x_off = p * panel_w + pad
        _text(img, x_off + left, pad, title, (0, 0, 0))
        for (xi, yi), (n, succ, tph) in cells.items():
            x0, y0 = x_off + left + xi * cw, top + yi * ch
            if p == 0:
                frac = succ / n if n else 0.0
                color = (int(235 - 180 * frac), int(235 - 60 * frac), int(235 - 180 * frac)) \
                    if n else (200, 200, 200)
                label = f"{succ}/{n}"
            else:
                if tph is None:
                    color, label = (200, 200, 200), "-"
                else:
                    u = 0.0 if t_hi == t_lo else (tph - t_lo) / (t_hi - t_lo)
                    color = (int(200 - 150 * u), int(220 - 140 * u), 255)
                    label = f"{tph:.2f}"
            for yy in range(y0 + 1, y0 + ch - 1):
                img[yy][x0 + 1:x0 + cw - 1] = [color] * (cw - 2)
            ink = (0, 0, 0) if (p == 0 or tph is None or (tph - t_lo) <= 0.5 * (t_hi - t_lo)) \
                else white
            _text(img, x0 + (cw - _text_width(label)) // 2, y0 + (ch - 14) // 2, label, ink)
        for xi, xv in enumerate(xs):
            tag = _value_tag(xv)
            _text(img, x_off + left + xi * cw + (cw - _text_width(tag)) // 2,
                  top + ch * len(ys) + pad, tag, (0, 0, 0))
        _text(img, x_off + left, top + ch * len(ys) + 3 * pad, axes[0][-20:], (0, 0, 0))
        for yi, yv in enumerate(ys):
            if yv is not None:
                _text(img, x_off + pad, top + yi * ch + (ch - 14) // 2, _value_tag(yv),
                      (0, 0, 0))
        if len(axes) > 1:
            _text(img, x_off + pad, top - pad - 2, axes[1][-12:], (90, 90, 90), scale=1)
    write_atomic(path, png_bytes(img))


# -- the command ------------------------------------------------------------------------------
def add_parser(sub) -> None:
    """The ``batch`` subcommand's arguments (cli.build_parser)."""
    p = sub.add_parser("batch", help="bake many jobs (JOBS.json) or a sweep on a Dask cluster",
                       description="Run each job of JOBS.json (or each point of a SWEEP.json "
                       "grid) as its own bake process on Dask workers; write DIR/<name>.* and "
                       "DIR/results.json, results.csv.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--jobs", metavar="JOBS.json", help="the jobs (see README, Batch baking)")
    src.add_argument("--sweep", metavar="SWEEP.json", help="a grid of one spec's variations")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                   help="a running Dask scheduler (default: a local cluster on this machine)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local cluster: worker processes (default: one per core)")
    p.add_argument("--bake-command", default=None, metavar="CMD",
                   help="how a worker starts a bake (default: '<its python> -m brachiation'; "
                   "e.g. 'blender --background --command brachiation')")


def default_bake_command() -> Optional[List[str]]:
    """Inside Blender (``blender --background --command brachiation batch``): this Blender's
    binary, ``[blender, --background, --command, brachiation]``; with the bpy module (no binary:
    ``python -m brachiation batch``) None, i.e. each worker's ``<python> -m brachiation``.
    Reads bpy only if it is already loaded (this module never imports it)."""
    app = getattr(sys.modules.get("bpy"), "app", None)
    binary = getattr(app, "binary_path", "") if app is not None else ""
    return [binary, "--background", "--command", "brachiation"] if binary else None


def run_command(args: argparse.Namespace, log=print) -> int:
    """``brachiation batch``: returns the exit status (0 all ok, 3 some jobs failed, 130 Ctrl+C);
    raises BatchError for bad input."""
    if args.workers is not None and args.workers < 1:
        raise BatchError(f"--workers: expected at least 1, got {args.workers}")
    if args.scheduler and not re.match(r"^(tcp|tls|inproc|ws|wss)://", args.scheduler):
        raise BatchError(f"--scheduler {args.scheduler}: expected tcp://HOST:PORT")
    prefix = shlex.split(args.bake_command) if args.bake_command else default_bake_command()
    axes = grid = None
    if args.jobs:
        rows = load_jobs(args.jobs)
        meta = {"jobs_file": os.path.abspath(args.jobs)}
    else:
        rows, axes, grid = load_sweep(args.sweep)
        meta = {"sweep_file": os.path.abspath(args.sweep), "axes": axes}
    out_dir = os.path.abspath(os.path.expanduser(args.out))
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise BatchError(f"--out {out_dir}: not a folder")
    workers = args.workers or os.cpu_count() or 1
    res = run_batch(rows, out_dir, scheduler=args.scheduler, workers=workers,
                    bake_command=prefix, log=log, extra_meta=meta)
    jobs = res["jobs"]
    if axes is not None and jobs:
        plot = os.path.join(out_dir, "sweep.png")
        sweep_plot(jobs, axes, grid, plot)
        log(f"brachiation: batch: sweep plot {plot}")
    ok = sum(1 for r in jobs if r.get("status") == "ok")
    failed = [r for r in jobs if r.get("status") == "failed"]
    for r in failed:
        log(f"brachiation: batch: {r['name']} failed: {r.get('error')}")
    skipped = res["meta"].get("skipped", 0)
    log(f"brachiation: batch: {ok} ok{f' ({skipped} skipped: unchanged and complete)' if skipped else ''}, "
        f"{len(failed)} failed of {len(rows)} jobs in "
        f"{res['meta']['wall_time_s']:.1f} s; {os.path.join(out_dir, 'results.json')}")
    if res["interrupted"]:
        print(f"brachiation: error: interrupted: {ok} finished jobs kept, the rest not baked",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_JOBS_FAILED if failed or ok < len(rows) else EXIT_OK
