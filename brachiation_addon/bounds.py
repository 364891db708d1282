"""Resource bounds and what Blender's properties can hold: the one place both the command line
(spec.py, refine.py) and the bake (bake.simulate_run, the sidebar's path too) check them, before
any work.

- A bake runs at most :data:`MAX_PHYSICS_STEPS` physics steps and keys at most
  :data:`MAX_SAMPLES` frames (samples); :func:`check_run_size` refuses more, naming the bound and
  the estimate.
- The high-level optimiser's sizes have upper bounds (:data:`OPTIMISER_MAX`: population,
  rollout threads, keys per state); the sidebar's properties use the same numbers as their
  ``max`` (properties.py).
- Blender stores frames as integers in ``MIN_FRAME..MAX_FRAME``, other integers in 32 bits and
  floats in 32 bits (float32): :func:`float32_problem` / :func:`int32_problem` say why a value
  would not survive being stored (Blender would clamp it silently).

No bpy here.
"""
from __future__ import annotations

import json
import math
from typing import Any, Dict, Mapping, Optional

from .errors import BrachiationError, SpecError

#: Blender's frame range (MINFRAME, MAXFRAME in DNA_scene_types.h).
MIN_FRAME = 0
MAX_FRAME = 1048574
INT32_MAX = 2 ** 31 - 1
FLOAT32_MAX = 3.4028234663852886e38
#: The smallest normal float32: a non-zero value below it is stored as 0 or loses its digits.
FLOAT32_TINY = 1.1754943508222875e-38

#: Physics steps per bake: 2,000,000 is 4,000 s of motion at the default 2 ms step; at the
#: closed-loop simulator's 21,600 steps/s (README, Performance) about 1.5 min of physics.
#: (Issue 14: a 1e-9 s timestep asked for 1e10 steps and died allocating 30 GB.)
MAX_PHYSICS_STEPS = 2_000_000
#: Keyed frames (samples) per bake: 100,000 frames are 69 min at 24 fps, each frame a key on
#: every baked channel and a row of REPORT.json's frames.  (Issue 14: 1,048,574 frames had
#: grown to 1.9 GB after 90 s.)
MAX_SAMPLES = 100_000

#: Upper bounds of the high-level optimiser's sizes (spec.controller and the sidebar).
OPTIMISER_MAX: Dict[str, int] = {"population": 1024, "threads": 64, "keys_per_state": 32}


class BoundsError(BrachiationError):
    """A run that would be too large, or a value Blender cannot store."""


def float32_problem(value: float) -> Optional[str]:
    """Why ``value`` (finite) cannot be stored in a float32 property, or None."""
    if abs(value) > FLOAT32_MAX:
        return f"{value:g} is beyond what Blender stores (32-bit floats, at most {FLOAT32_MAX:.4g})"
    if value != 0 and abs(value) < FLOAT32_TINY:
        return (f"{value:g} is too small for what Blender stores (32-bit floats: non-zero "
                f"values from {FLOAT32_TINY:.4g})")
    return None


def int32_problem(value: int) -> Optional[str]:
    """Why ``value`` cannot be stored in an integer property, or None."""
    if not -INT32_MAX - 1 <= value <= INT32_MAX:
        return f"{value} is beyond what Blender stores (32-bit integers, at most {INT32_MAX})"
    return None


def frame_problem(value: int) -> Optional[str]:
    """Why ``value`` is not a frame Blender can hold, or None (Blender would clamp it)."""
    if not MIN_FRAME <= value <= MAX_FRAME:
        return f"{value} is outside Blender's frame range {MIN_FRAME}..{MAX_FRAME}"
    return None


def run_size_problem(frame_start: float, frame_end: float, fps: float,
                     timestep_s: float) -> Optional[str]:
    """Why a bake of ``frame_start..frame_end`` at ``fps`` with ``timestep_s`` is too large
    (the bound and the estimate), or None."""
    samples = frame_end - frame_start + 1
    if samples > MAX_SAMPLES:
        return (f"{samples:,.0f} frames to key (frames {frame_start:.0f}..{frame_end:.0f}) is beyond "
                f"the bound of {MAX_SAMPLES:,} samples per bake; use a shorter frame range")
    duration_s = (frame_end - frame_start) / fps
    steps = math.ceil(duration_s / timestep_s) if timestep_s > 0 else math.inf
    if steps > MAX_PHYSICS_STEPS:
        return (f"{steps:,.0f} physics steps ({duration_s:g} s at a timestep of {timestep_s:g} s) is "
                f"beyond the bound of {MAX_PHYSICS_STEPS:,} physics steps per bake; use a shorter "
                "frame range or a longer timestep")
    return None


def check_run_size(frame_start: float, frame_end: float, fps: float, timestep_s: float,
                   where: str = "") -> None:
    """BoundsError (``where``: prefix naming the scene or the spec) when the run is too large."""
    problem = run_size_problem(frame_start, frame_end, fps, timestep_s)
    if problem:
        raise BoundsError(f"{where}: {problem}" if where else problem)


def optimiser_size_problem(name: str, value: int) -> Optional[str]:
    """Why optimiser setting ``name`` = ``value`` is too large, or None."""
    limit = OPTIMISER_MAX.get(name)
    if limit is not None and value > limit:
        return f"{name} {value} is beyond the bound of {limit}"
    return None


def check_optimiser_sizes(values: Mapping[str, object], where: str = "high-level") -> None:
    """BoundsError naming the first of ``values`` (population, threads, keys_per_state) over its
    bound."""
    for name in OPTIMISER_MAX:
        if name in values and values[name] is not None:
            problem = optimiser_size_problem(name, int(values[name]))
            if problem:
                raise BoundsError(f"{where} {problem}")


def show_value(value: Any, limit: int = 80) -> str:
    """``value`` as JSON for a message, cut to about ``limit`` characters."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError, RecursionError):
        text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def number_problem(value: Any, not_a_number: str = "expected a number") -> Optional[str]:
    """What keeps ``value`` from being a finite number a float32 property holds as given
    (Blender stores floats in 32 bits and would clamp a larger one silently), or None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{not_a_number}, got {show_value(value)}"
    if isinstance(value, int) and abs(value) > FLOAT32_MAX:  # (float() of it may overflow)
        return float32_problem(math.inf)
    if not math.isfinite(value):
        return f"expected a finite number, got {show_value(value)}"
    return float32_problem(float(value))



def spec_number(path: str, value: Any, *, positive: bool = False) -> float:
    """A finite number that a float32 property holds as given (Blender stores floats in 32
    bits and would clamp a larger one silently); SpecError naming ``path`` otherwise."""
    problem = number_problem(value)
    if problem:
        raise SpecError(f"{path}: {problem}")
    if positive and value <= 0:
        raise SpecError(f"{path}: expected a positive number, got {show_value(value)}")
    return float(value)
