"""High level: the optimiser (paper section 4.3) finds torque curves that grasp holder after
holder and bakes them as editable keys (:class:`..highlevel_bake.HighLevelRun`); in the sidebar
it runs in the background (:class:`..highlevel_job.HighLevelJob`).

Its settings (``rig.brachiation.high``): the seed, warm start, threads and grasps of the bake,
and the ``physics.optimise.OptimiserConfig`` fields an animator tunes (same names, same units).
"""
from __future__ import annotations

from dataclasses import fields
from typing import Dict, List

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ...physics.optimise import OptimiserConfig
from ..bounds import OPTIMISER_MAX
from ..highlevel_bake import CONFIG_FIELDS, WARM_START_ITEMS, HighLevelRun, read_high_settings
from ..midlevel_bake import torque_keys_section
from ..torque import sample_torque, torque_fcurve
from .base import Controller


def _settings_group():
    d = {f.name: f.default for f in fields(OptimiserConfig)}
    ann = {
        "seed": IntProperty(name="Seed", default=0, min=0,
                            description="The optimiser's random seed: the same seed gives the same curves"),
        "warm_start": EnumProperty(name="Warm Start", items=WARM_START_ITEMS, default='PREVIOUS',
                                   description="The torque curve the search starts from"),
        "threads": IntProperty(name="Threads", default=2, min=0, max=OPTIMISER_MAX["threads"],
                               description="Threads for the candidate rollouts (0 = every core)"),
        "max_grasps": IntProperty(name="Grasps", default=0, min=0,
                                  description="Stop after this many grasps (0 = every holder of "
                                  "the row)"),
        "time_budget_s": FloatProperty(name="Budget (s)", default=float(d["time_budget_s"]),
                                       min=1.0, soft_max=1800.0,
                                       description="Wall-time budget of the whole optimisation; "
                                       "when exceeded it stops and bakes what it found"),
        "keys_per_state": IntProperty(name="Keys per State", default=d["keys_per_state"], min=1,
                                      soft_max=8, max=OPTIMISER_MAX["keys_per_state"],
                                      description="Torque keys per shoulder in each "
                                      "swing state's interval (the search variables)"),
        "population": IntProperty(name="Population", default=d["population"], min=4, soft_max=64,
                                  max=OPTIMISER_MAX["population"],
                                  description="Candidate curves per generation (CMA-ES)"),
        "max_generations": IntProperty(name="Generations per State", default=d["max_generations"],
                                       min=1, soft_max=200,
                                       description="Most generations for SFD, SFU, SBD, SBU"),
        "grp_max_generations": IntProperty(name="GRP Generations", default=d["grp_max_generations"],
                                           min=1, soft_max=400,
                                           description="Most generations per grasp attempt"),
        "max_forward_swings": IntProperty(name="Forward Swings", default=d["max_forward_swings"],
                                          min=1, soft_max=10,
                                          description="Forward swings per holder before it gives up"),
        "swing_retries": IntProperty(name="Swing Retries", default=d["swing_retries"], min=0,
                                     soft_max=10, description="A failed swing is retried this often "
                                     "(fresh samples)"),
        "max_backtracks": IntProperty(name="Backtracks", default=d["max_backtracks"], min=0,
                                      soft_max=10, description="When every try of a swing fails, "
                                      "redo the swing before it (the grasp may be what doomed it); "
                                      "at most this many times per bake"),
        "midlevel_fallback": BoolProperty(name="Mid-level Fallback", default=d["midlevel_fallback"],
                                          description="When a swing fails, retry it warm-started from "
                                          "the mid-level controller's curve"),
    }
    return type("BrachiationHighLevelSettings", (bpy.types.PropertyGroup,), {
        "__doc__": "The high-level bake's settings: seed, warm start, threads, grasps, and the "
                   "OptimiserConfig fields an animator tunes (same names, same units).",
        "__annotations__": ann})


SettingsGroup = _settings_group()

#: The sidebar's rows: the bake's own settings, then the optimiser's.
BAKE_ROWS = ("seed", "warm_start", "max_grasps", "threads")
OPTIMISER_ROWS = CONFIG_FIELDS


def make_source(scene, rig, problem, step_times_s) -> HighLevelRun:
    """The optimiser with the rig's ``brachiation.high`` settings; warm start "curves" samples
    the rig's torque F-curves at the physics steps."""
    values = read_high_settings(rig.brachiation.high)
    warm = None
    if values["warm_start"] == "curves" and any(
            torque_fcurve(rig, h) is not None and len(torque_fcurve(rig, h).keyframe_points)
            for h in ("L", "R")):
        warm = sample_torque(rig, step_times_s, problem.frame_start, problem.fps)
    return HighLevelRun(values, warm_curve=warm)


def summary(run: HighLevelRun) -> Dict[str, object]:
    r = run.result
    return dict(stop_reason=run.stop_reason, torque_keys=run.torque_key_count(),
                torque_tolerance_nm=0.0, torque_fit_error_nm=0.0,
                all_holders_reached=bool(r.success), optimiser_success=bool(r.success),
                optimiser_message=r.message, optimiser_wall_time_s=r.wall_time_s,
                optimiser_evaluations=int(r.evaluations))


def report(rig, result) -> Dict[str, object]:
    """REPORT.json sections of a high-level bake: ``high`` (OptimiseResult.report(): grasps,
    objective history per state, wall time, evaluations, constraints, keys; plus the bake's warm
    start, config, stop reason, frame_end) and ``torque_keys`` (as REFINE.json indexes them)."""
    p, s = result.problem, result.summary
    high = result.source.report_section()
    high.update(frame_end=int(s["frame_end"]), clip_frame_end=int(p.frame_end))
    return {"high": high, "torque_keys": torque_keys_section(rig, p.frame_start, p.fps)}


def results_lines(r) -> List[str]:
    return [f"Stopped at frame {r.baked_frame_end}: {r.stop_reason}",
            f"Torque keys: {r.torque_key_count}",
            f"Optimiser: {r.optimiser_evaluations} candidates, {r.optimiser_wall_time_s:.1f} s"]


def message(s) -> str:
    reached = ", ".join(str(h) for h in s["holders_reached"]) or "none"
    how = "every one asked for" if s["optimiser_success"] else s["optimiser_message"] or "not all"
    return (f"High level: holders {reached} grasped ({how}); {s['optimiser_evaluations']} "
            f"candidates in {s['optimiser_wall_time_s']:.1f} s; {s['torque_keys']} torque keys, "
            f"baked to frame {s['frame_end']}")


CONTROLLER = Controller(
    name="high", label="High level", number=3, make_source=make_source,
    property_group=SettingsGroup, settings_sections=(("Bake", BAKE_ROWS), ("Optimiser", OPTIMISER_ROWS)),
    writes_torque_keys=True, background=True, summary=summary,
    report=report, results_lines=results_lines, message=message,
    description="The high-level optimiser (paper section 4.3) finds torque curves that grasp "
                "holder after holder (per-state objectives of the paper's Table 1, within every "
                "constraint) and bakes them as editable torque F-curves (they REPLACE the torque "
                "keys; the old ones stay in the pre-bake action). Runs in the background: Esc "
                "cancels")
