"""REFINE.json: torque-key edits applied to baked mid-level torque curves (the M-L combination).

The headless ``--controller mid-low --refine REFINE.json`` bakes the mid-level traverse, applies
these edits to the rig's torque F-curves (as an animator would in the Graph Editor), then
re-simulates with the low-level controller.  The file is data to review::

    {"edits": [{"hand": "L", "time_s": 1.2, "set_nm": 5.0},
               {"hand": "R", "key": 3, "add_nm": -2.0}]}

Each edit names one key of one shoulder's torque curve, either by ``key`` (its index, 0-based,
in time order, as REPORT.json's ``torque_keys`` lists them) or by ``time_s`` (the key nearest
that time, counted from ``frame_start``, which must lie within half a frame of it), and changes
its value by ``set_nm`` (new value) or ``add_nm`` (offset).  The key's handles move with it,
as grabbing a key in the Graph Editor does.  An edit that names a missing key is an error, and
nothing is written.  Edits apply in order.  ``description`` is free text.
"""
from __future__ import annotations

from typing import Any, Dict, List

from .bounds import int32_problem, number_problem
from .bounds import show_value as _show
from .errors import BrachiationError, read_json_file
from .fcurve_io import read_keys
from .torque import torque_fcurve

_EDIT_FIELDS = ("hand", "key", "time_s", "set_nm", "add_nm")


class RefineError(BrachiationError):
    """REFINE.json is malformed or names a missing key; the message names the edit."""


def _number(path: str, value: Any) -> float:
    problem = number_problem(value, "expected a finite number")
    if problem:
        raise RefineError(f"{path}: {problem}")
    return float(value)


#: An edit may move a key to at most this many times the primate's torque limit (the physics
#: clips the torque to the limit anyway): anything larger is a typo, and Blender's float32 keys
#: would overflow into NaN on the way (the torque channel evaluates to nan).
TORQUE_LIMIT_FACTOR = 10.0


def parse_refine(data: Any) -> List[Dict[str, Any]]:
    """Validate a decoded REFINE.json; return its edits as dicts (hand, key | time_s,
    set_nm | add_nm)."""
    if not isinstance(data, dict):
        raise RefineError("refine: expected an object {\"edits\": [...]}")
    for name in data:
        if name not in ("edits", "description"):
            raise RefineError(f"refine.{name}: unknown field; known fields: edits, description")
    edits = data.get("edits")
    if not isinstance(edits, list):
        raise RefineError("refine.edits: expected a list of edits")
    out = []
    for i, edit in enumerate(edits):
        path = f"refine.edits[{i}]"
        if not isinstance(edit, dict):
            raise RefineError(f"{path}: expected an object, got {_show(edit)}")
        for name in edit:
            if name not in _EDIT_FIELDS:
                raise RefineError(f"{path}.{name}: unknown field; known fields: "
                                  f"{', '.join(_EDIT_FIELDS)}")
        if edit.get("hand") not in ("L", "R"):
            raise RefineError(f"{path}.hand: expected \"L\" or \"R\", got "
                              f"{_show(edit.get('hand'))}")
        clean: Dict[str, Any] = {"hand": edit["hand"]}
        if ("key" in edit) == ("time_s" in edit):
            raise RefineError(f"{path}: give exactly one of key (index) or time_s")
        if "key" in edit:
            k = edit["key"]
            if isinstance(k, bool) or not isinstance(k, int) or k < 0:
                raise RefineError(f"{path}.key: expected a key index >= 0, got {_show(k)}")
            if int32_problem(k):
                raise RefineError(f"{path}.key: {int32_problem(k)}")
            clean["key"] = k
        else:
            clean["time_s"] = _number(f"{path}.time_s", edit["time_s"])
        if ("set_nm" in edit) == ("add_nm" in edit):
            raise RefineError(f"{path}: give exactly one of set_nm or add_nm")
        op = "set_nm" if "set_nm" in edit else "add_nm"
        clean[op] = _number(f"{path}.{op}", edit[op])
        out.append(clean)
    return out


def load_refine(path: str) -> List[Dict[str, Any]]:
    """Read and validate REFINE.json at ``path``."""
    return parse_refine(read_json_file(path, "refine", RefineError))


def apply_refine(rig, edits: List[Dict[str, Any]], frame_start: int, fps: float) -> List[Dict[str, Any]]:
    """Apply ``edits`` to ``rig``'s torque F-curves; return what was done, per edit: hand, key,
    time_s, before_nm, after_nm.  Raises RefineError (naming the edit) for a missing key; the
    curves are then unchanged."""
    plan = []
    for i, edit in enumerate(edits):
        path = f"refine.edits[{i}]"
        hand = edit["hand"]
        fc = torque_fcurve(rig, hand)
        if fc is None or not len(fc.keyframe_points):
            raise RefineError(f"{path}: the {hand} shoulder has no torque keys to edit")
        frames, values = read_keys(fc)
        n = len(frames)
        if "key" in edit:
            k = edit["key"]
            if k >= n:
                raise RefineError(f"{path}.key: no key {k}: the {hand} torque curve has {n} keys "
                                  f"(0..{n - 1})")
        else:
            want = frame_start + edit["time_s"] * fps
            k = int(abs(frames - want).argmin())
            if abs(frames[k] - want) > 0.5 + 1e-6:
                near = (frames[k] - frame_start) / fps
                raise RefineError(f"{path}.time_s: no {hand} torque key within half a frame of "
                                  f"{edit['time_s']:g} s (the nearest is key {k} at {near:.3f} s)")
        plan.append((edit, fc, k))
    _check_magnitudes(rig, plan)
    done = []
    for edit, fc, k in plan:
        kp = fc.keyframe_points[k]
        before = float(kp.co[1])
        after = edit["set_nm"] if "set_nm" in edit else before + edit["add_nm"]
        dv = after - before
        kp.co[1] = after
        kp.handle_left[1] += dv
        kp.handle_right[1] += dv
        fc.update()
        done.append({"hand": edit["hand"], "key": k, "time_s": (float(kp.co[0]) - frame_start) / fps,
                     "before_nm": before, "after_nm": float(kp.co[1])})
    return done


def check_edit_sizes(edits: List[Dict[str, Any]], torque_limit_nm: float) -> None:
    """RefineError naming the first edit whose ``set_nm`` / ``add_nm`` is beyond
    :data:`TORQUE_LIMIT_FACTOR` times ``torque_limit_nm``: checked before the bake runs (the
    keys' new values are checked again when the edits apply)."""
    bound_nm = TORQUE_LIMIT_FACTOR * float(torque_limit_nm)
    for i, edit in enumerate(edits):
        op = "set_nm" if "set_nm" in edit else "add_nm"
        if not abs(edit[op]) <= bound_nm:
            raise RefineError(
                f"refine.edits[{i}].{op}: {edit[op]:g} N m is beyond {TORQUE_LIMIT_FACTOR:g} x the "
                f"torque limit ({bound_nm:g} N m; the physics clips the torque to "
                f"{float(torque_limit_nm):g} N m)")


def _check_magnitudes(rig, plan) -> None:
    """RefineError naming the first edit whose value, or whose key's new value, is beyond
    :data:`TORQUE_LIMIT_FACTOR` times the rig's torque limit (the edits applied in order)."""
    limit_nm = float(rig.brachiation.primate.torque_limit_nm)
    check_edit_sizes([edit for edit, _fc, _k in plan], limit_nm)
    bound_nm = TORQUE_LIMIT_FACTOR * limit_nm
    values = {}
    for i, (edit, fc, k) in enumerate(plan):
        op = "set_nm" if "set_nm" in edit else "add_nm"
        before = values.get((edit["hand"], k), float(fc.keyframe_points[k].co[1]))
        after = edit["set_nm"] if op == "set_nm" else before + edit["add_nm"]
        if not abs(after) <= bound_nm:
            raise RefineError(
                f"refine.edits[{i}].{op}: the key's new value {after:g} N m is beyond "
                f"{TORQUE_LIMIT_FACTOR:g} x the torque limit ({bound_nm:g} N m; the physics clips "
                f"the torque to {limit_nm:g} N m)")
        values[(edit["hand"], k)] = after
