"""The high-level bake (paper section 4.3) and its torque curves for the H-L combination.

:class:`HighLevelRun` is the ``high`` controller's source (``controllers/high.py``).  Its :meth:`optimise` runs
:func:`physics.optimise.optimise` (per-state CMA-ES over the torque keys, Table 1 objectives)
for the scene's holders from the rig's start state.  That part touches no Blender data, so the
modal operator runs it in a worker thread (:class:`.highlevel_job.HighLevelJob`); :meth:`run_bake` then
re-simulates the optimised curve at the frame rate on the main thread, and ``bake.py`` writes
the keys exactly as for the mid-level bake: the torque curves (``TorqueKeys.fcurve_keys``,
Bezier keys with FREE flat handles a third of the way to the neighbouring keys, which reproduce
the optimiser's smoothstep segments exactly), the motion, the outputs, ``state_code`` and one
timeline marker per state (SFD, SFU, SBD, SBU, GRP, HANG).

State labels come from the optimiser's committed keys: each key belongs to one state (it ends
that state's interval or lies inside it), so the stretch between two keys carries the later
key's state; after the last key it is HANG.  After the last grasp the optimiser's keys go on in
state HANG (``OptimiserConfig.hang_key_times_s``: the released arm brought under control by
keys tracking the mid-level controller's hang, physics/optimise/hang.py), so the stretch from
the grasp to the end is HANG and its keys are baked like the others.

Warm starts (``rig.brachiation.high.warm_start``): ``DEFAULT`` (zero torque, the optimiser's
default), ``PREVIOUS`` (each swing from the previous swing's curve, mirrored), ``MIDLEVEL``
(each swing from the mid-level controller's curve from that swing's start), ``CURVES`` (the
rig's current torque F-curves, sampled at the physics steps, e.g. an earlier bake refined).
The bake defaults to ``PREVIOUS``: for the first swing it is the same as ``DEFAULT``, and along a
row it is what lets the optimiser cross the demo row (physics/optimise/, docs/controllers.md).
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, fields
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from ..physics.curve_fit import BezierKeys
from ..physics.optimise import (OptimisationCancelled, OptimiseResult, OptimiserConfig, TorqueKeys,
                                optimise)
from ..physics.simulator import Simulator
from .bounds import check_optimiser_sizes
from .errors import BrachiationError

#: Warm-start choices: (identifier, label, description); the spec uses the lower-case names.
WARM_START_ITEMS = [
    ('DEFAULT', "Default", "Start every state from zero torque (the optimiser's default)"),
    ('PREVIOUS', "Previous Swing", "Start each swing from the previous swing's curve (mirrored "
     "left/right when the hands swap); the first swing from zero torque"),
    ('MIDLEVEL', "Mid-level Curve", "Start each swing from the mid-level controller's torque "
     "curve from that swing's start"),
    ('CURVES', "Current Curves", "Start from the rig's current torque F-curves (for example an "
     "earlier bake you refined, or the default torque curve)"),
]
WARM_STARTS = tuple(item[0].lower() for item in WARM_START_ITEMS)  # default previous midlevel curves

#: OptimiserConfig fields the sidebar's High-level panel (and SPEC.json) expose, in that order.
CONFIG_FIELDS = ("time_budget_s", "keys_per_state", "population", "max_generations",
                 "grp_max_generations", "max_forward_swings", "swing_retries", "max_backtracks",
                 "midlevel_fallback")
#: The bake's own settings (not OptimiserConfig fields).
BAKE_FIELDS = ("seed", "warm_start", "threads", "max_grasps")

STOP_DONE = "last holder grasped + hang time"
STOP_RANGE_END = "end of the frame range"
STOP_FAILED = "optimiser stopped"


def config_defaults() -> Dict[str, object]:
    return {f.name: f.default for f in fields(OptimiserConfig)}


def read_high_settings(settings) -> Dict[str, object]:
    """The bake settings and OptimiserConfig overrides stored on ``rig.brachiation.high``."""
    out: Dict[str, object] = {}
    defaults = config_defaults()
    for name in CONFIG_FIELDS:
        value = getattr(settings, name)
        default = defaults[name]
        if isinstance(default, bool):
            value = bool(value)
        elif isinstance(default, int):
            value = int(value)
        else:
            value = float(str(np.float32(value)))  # as typed, not float32 noise
        out[name] = value
    out["seed"] = int(settings.seed)
    out["warm_start"] = str(settings.warm_start).lower()
    out["threads"] = int(settings.threads)
    out["max_grasps"] = int(settings.max_grasps)
    return out


def make_config(values: Dict[str, object]) -> OptimiserConfig:
    """OptimiserConfig from the CONFIG_FIELDS in ``values``; BrachiationError names a bad one."""
    kw = {k: values[k] for k in CONFIG_FIELDS if k in values}
    check_optimiser_sizes(values)  # bounds.py: the spec and the sidebar's bounds
    for name, value in kw.items():
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value < 0:
            raise BrachiationError(f"high-level {name} must not be negative, got {value!r}")
    try:
        return OptimiserConfig(**kw)
    except ValueError as err:
        raise BrachiationError(f"high-level settings: {err}") from None


def keys_to_bezier(keys: TorqueKeys) -> Dict[str, BezierKeys]:
    """``{"L", "R"}`` -> BezierKeys (times in s from the clip's start) of ``keys.fcurve_keys``."""
    out = {}
    for hand in ("L", "R"):
        fk = keys.fcurve_keys(hand)
        out[hand] = BezierKeys(np.array([k["time_s"] for k in fk]), np.array([k["value_nm"] for k in fk]),
                               np.array([k["handle_left"] for k in fk], dtype=float).reshape(-1, 2),
                               np.array([k["handle_right"] for k in fk], dtype=float).reshape(-1, 2),
                               0.0, 0.0)
    return out


def state_schedule(keys: TorqueKeys, times_s: np.ndarray) -> List[str]:
    """The optimiser's state at each of ``times_s``: the state of the first key at or after it
    (HANG after the last key; the start key takes the state after it)."""
    states = list(keys.states)
    if len(states) > 1 and states[0] in ("start", ""):
        states[0] = states[1]
    idx = np.searchsorted(keys.times_s, np.asarray(times_s, dtype=float) - 1e-9, side="left")
    return [states[i] if i < len(states) else "HANG" for i in idx]


class HighLevelRun:
    """One high-level optimisation for a bake (see the module docstring).

    Construct with the settings (:func:`read_high_settings`), optionally a warm-start curve
    (the rig's torque curves, for ``warm_start="curves"``), ``progress(state, generation,
    best_objective)`` and ``cancel`` (a ``threading.Event``).  After :meth:`optimise`: ``result``
    (OptimiseResult), ``problem`` (what it was optimised for).  After :meth:`run_bake`:
    ``trajectory``, ``curves``, ``sample_labels``, ``transitions``, ``stop_reason``, ``stats``.
    """

    torque_tolerance_nm = 0.0  # the keys are the optimiser's own: exact, nothing fitted

    def __init__(self, values: Dict[str, object], warm_curve=None,
                 progress: Optional[Callable[[str, int, float], None]] = None, cancel=None):
        self.values = dict(values)
        self.config = make_config(self.values)
        self.seed = int(self.values.get("seed", 0))
        self.warm_start = str(self.values.get("warm_start", "previous")).lower()
        if self.warm_start not in WARM_STARTS:
            raise BrachiationError(f"high-level warm_start: expected one of {', '.join(WARM_STARTS)}, "
                                   f"got {self.warm_start!r}")
        if self.warm_start == "curves" and warm_curve is None:
            raise BrachiationError("high-level warm start 'curves': the rig has no torque curves")
        threads = int(self.values.get("threads", 2))
        if threads < 0:
            raise BrachiationError(f"high-level threads must not be negative, got {threads}")
        self.nthread = threads or max(1, os.cpu_count() or 1)
        self.max_grasps = int(self.values.get("max_grasps", 0)) or None
        self.warm_curve = warm_curve
        self.progress = progress
        self.cancel = cancel
        self.problem = None
        self.result: Optional[OptimiseResult] = None
        self.trajectory = None
        self.curves: Dict[str, BezierKeys] = {}
        self.sample_labels: List[str] = []
        self.transitions: List[Tuple[float, str]] = []
        self.stop_reason = ""
        self.stats: Dict[str, object] = {}

    # -- the optimisation (no bpy: safe in a worker thread) ------------------------------------
    def optimise(self, problem) -> OptimiseResult:
        """Run the optimiser for ``problem``.  Raises OptimisationCancelled when cancelled,
        BrachiationError for input the optimiser rejects."""
        warm = {"default": None, "previous": "previous", "midlevel": "midlevel",
                "curves": self.warm_curve}[self.warm_start]
        try:
            self.result = optimise(problem.params, problem.holders, problem.settings, problem.start,
                                   config=self.config, warm_start=warm, seed=self.seed,
                                   nthread=self.nthread, progress=self.progress, cancel=self.cancel,
                                   max_grasps=self.max_grasps)
        except OptimisationCancelled:
            raise
        except ValueError as err:
            raise BrachiationError(f"high-level optimiser: {err}") from None
        self.problem = problem
        return self.result

    # -- the bake (main thread) ----------------------------------------------------------------
    def run_bake(self, problem, duration_s: float, sample_dt_s: float):
        """The trajectory to bake: the optimised curve re-simulated for ``problem`` (optimised
        first unless :meth:`optimise` already ran for the same problem), sampled every
        ``sample_dt_s``, up to the optimiser's end (last grasp plus its hang time) or
        ``duration_s``, whichever comes first."""
        if self.result is None:
            self.optimise(problem)
        elif self.problem is not None and tuple(self.problem[:4]) != tuple(problem[:4]):
            raise BrachiationError("the scene changed while the high-level optimiser ran "
                                   "(primate, holders, simulation or start); bake again")
        r = self.result
        end_s = float(r.torque.times_s[-1])
        fps = 1.0 / sample_dt_s
        t_end = min(duration_s, math.floor(end_s * fps + 1e-6) / fps)
        t_end = max(t_end, sample_dt_s)
        sim = Simulator(problem.params, problem.holders, problem.settings, problem.start)
        traj = sim.run(r.torque, t_end, sample_dt_s=sample_dt_s)
        labels = state_schedule(r.keys, traj.time_s)
        traj.state = list(labels)
        self.trajectory = traj
        self.sample_labels = labels
        self.curves = keys_to_bezier(r.keys)
        dt = problem.settings.timestep_s
        steps = np.arange(int(round(t_end / dt)) + 1) * dt
        step_labels = state_schedule(r.keys, steps)
        self.transitions = [(float(steps[i]), step_labels[i]) for i in range(len(steps))
                            if i == 0 or step_labels[i] != step_labels[i - 1]]
        if not r.success:
            self.stop_reason = f"{STOP_FAILED}: {r.message or 'not every holder grasped'}"
        elif t_end < duration_s - 0.5 * sample_dt_s:
            self.stop_reason = STOP_DONE
        else:
            self.stop_reason = STOP_RANGE_END
        self.stats = {"success": bool(r.success),
                      "holders_reached": [int(e.holder) for e in traj.grasp_events()]}
        return traj

    def torque_key_count(self) -> int:
        return sum(len(c) for c in self.curves.values())

    def fit_error_nm(self) -> float:
        return 0.0

    def report_section(self) -> Dict[str, object]:
        """REPORT.json's ``high`` section: OptimiseResult.report() plus the bake's settings."""
        r = self.result
        out = dict(r.report())
        out.update(warm_start=self.warm_start, max_grasps=self.max_grasps,
                   stop_reason=self.stop_reason, config=asdict(self.config),
                   torque_keys={h: len(c) for h, c in self.curves.items()})
        return out
