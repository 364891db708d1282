"""The centre-of-mass paths: poly curves through the baked centre of mass, one point per frame.

A bake (and *Restore Pre-Bake Action*) redraws the rig's COM path from its baked motion
channels, so it always shows the motion the rig plays, whichever controller made it and
whatever was restored.  The path of the bake before stays beside it as the *previous* COM path
(thinner, grey): after editing a torque key and re-simulating, the two show what the edit
changed; *Restore Pre-Bake Action* swaps them, as it swaps the actions.  Both are ordinary
curve objects (``<rig> COM Path``, ``<rig> COM Path (previous)``) in the rig's collections,
referenced by ``rig.brachiation.com_path`` / ``com_path_previous``, hidden from renders;
``show_com_path`` / ``show_previous_com_path`` turn them off (the next bake removes them).
The stretches in flight (no hand on a holder, from ``brachiation.out.holding_holder``) are
drawn :data:`FLIGHT_RADIUS` times thicker.  Only this module creates, changes or removes them.
"""
from __future__ import annotations

from typing import Optional, Tuple

import bpy
import numpy as np

from ..physics import kinematics as kin
from ..physics.params import PrimateParams
from . import compat
from .channels import OUT_PATH
from .errors import BrachiationError
from .fcurve_io import read_keys
from .rig import facing, motion_map

PATH_TAG = "brachiation_com_path_of"   # custom property on the path objects: their rig's name
BEVEL_DEPTH_M = 0.004                  # a thin tube, visible in solid shading
FLIGHT_RADIUS = 3.0                    # the tube's thickness (x the bevel) while no hand holds


def baked_motion(rig) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """``(frames, qpos (n, 5))`` read in bulk from the keys of the rig's motion channels, or
    None when the rig's action has no complete baked motion (nothing baked, a channel deleted,
    or channels keyed on different frames, e.g. by hand)."""
    frames = None
    cols = {}
    for path, index, col, sign in motion_map(rig):
        fc = compat.find_fcurve(rig, path, index)
        if fc is None or not len(fc.keyframe_points):
            return None
        f, v = read_keys(fc)
        if frames is None:
            frames = f
        elif f.shape != frames.shape or not np.array_equal(f, frames):
            return None
        cols[col] = sign * v
    qpos = np.stack([cols[c] for c in range(5)], axis=1)
    return frames, qpos


def flight_mask(rig, frames: np.ndarray) -> np.ndarray:
    """True at the ``frames`` where the baked ``brachiation.out.holding_holder`` is -1 (no hand
    on a holder: flight); all False without that channel."""
    fc = compat.find_fcurve(rig, OUT_PATH + "holding_holder", 0)
    if fc is None or not len(fc.keyframe_points):
        return np.zeros(len(frames), dtype=bool)
    f, v = read_keys(fc)  # (CONSTANT keys: the value holds from each key to the next)
    at = np.clip(np.searchsorted(f, np.asarray(frames) + 1e-6, side="right") - 1, 0, len(v) - 1)
    return v[at] < 0.0


def com_path_points(rig, params: PrimateParams) -> Optional[np.ndarray]:
    """World positions (n, 3) of the baked centre of mass, or None (see :func:`baked_motion`)."""
    baked = com_path_frames_points(rig, params)
    return None if baked is None else baked[1]


def com_path_frames_points(rig, params: PrimateParams) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """``(frames, world positions (n, 3))`` of the baked centre of mass, or None."""
    baked = baked_motion(rig)
    if baked is None:
        return None
    com = kin.com_pos(baked[1], params)
    y = float(rig.location[1])
    return baked[0], np.stack([facing(rig) * com[:, 0], np.full(len(com), y), com[:, 1]], axis=1)


CURRENT = ("com_path", " COM Path", BEVEL_DEPTH_M, (0.9, 0.75, 0.1, 1.0))
PREVIOUS = ("com_path_previous", " COM Path (previous)", 0.5 * BEVEL_DEPTH_M, (0.55, 0.55, 0.55, 1.0))


def _remove(rig, which) -> None:
    s = rig.brachiation
    obj = getattr(s, which[0])
    setattr(s, which[0], None)
    if obj is not None:
        curve = obj.data
        bpy.data.objects.remove(obj)
        if curve is not None and curve.users == 0:
            bpy.data.curves.remove(curve)


def remove_com_path(rig) -> None:
    """Remove both paths."""
    _remove(rig, CURRENT)
    _remove(rig, PREVIOUS)


def _style(rig, obj, which) -> None:
    obj.name = obj.data.name = f"{rig.name}{which[1]}"
    obj.data.bevel_depth = which[2]
    obj.color = which[3]
    obj[PATH_TAG] = rig.name
    setattr(rig.brachiation, which[0], obj)


def draw_points(rig, obj, name: str, points: np.ndarray, bevel_depth: float, color,
                radius: Optional[np.ndarray] = None):
    """Fill the curve object ``obj`` (None or not a curve: a new one, linked to the rig's
    collections, hidden from renders) with one POLY spline through ``points`` (n, 3) in world
    space; name, bevel and colour it; ``radius`` (n,): the tube's thickness per point (x the
    bevel).  Returns the object.  (The COM paths and Live's ghost.)"""
    if obj is None or obj.type != 'CURVE':
        curve = bpy.data.curves.new(name, 'CURVE')
        curve.dimensions = '3D'
        obj = bpy.data.objects.new(curve.name, curve)
        obj.hide_render = True
        for coll in rig.users_collection:
            coll.objects.link(obj)
    obj.name = obj.data.name = name
    obj.data.bevel_depth = bevel_depth
    obj.color = color
    obj.location = (0.0, 0.0, 0.0)
    obj.rotation_euler = (0.0, 0.0, 0.0)
    obj.scale = (1.0, 1.0, 1.0)
    curve = obj.data
    curve.splines.clear()
    spline = curve.splines.new('POLY')
    spline.points.add(len(points) - 1)
    co = np.ones((len(points), 4), dtype=np.float32)
    co[:, :3] = points
    spline.points.foreach_set("co", co.ravel())
    if radius is not None:
        spline.points.foreach_set("radius", np.asarray(radius, dtype=np.float32))
    curve.update_tag()
    return obj


def _draw(rig, points: np.ndarray, radius: Optional[np.ndarray] = None):
    obj = draw_points(rig, rig.brachiation.com_path, f"{rig.name}{CURRENT[1]}", points,
                      CURRENT[2], CURRENT[3], radius)
    _style(rig, obj, CURRENT)
    return obj


def update_com_path(rig, params: PrimateParams, previous: str = "keep"):
    """Redraw the rig's COM path from its baked motion; returns the object or None.

    ``previous``: ``"keep"`` leaves the previous path alone, ``"shift"`` (a new bake) first turns
    the current path into the previous one, ``"swap"`` (Restore Pre-Bake Action) exchanges them
    before the current one is redrawn from the restored keys."""
    s = rig.brachiation
    if not s.show_com_path:
        remove_com_path(rig)
        return None
    if previous == "shift" and s.com_path is not None:
        _remove(rig, PREVIOUS)
        _style(rig, s.com_path, PREVIOUS)
        s.com_path = None
    elif previous == "swap":
        cur, prev = s.com_path, s.com_path_previous
        s.com_path = s.com_path_previous = None
        if cur is not None:
            cur.name = f"{cur.name}.swap"  # free the name for the other one
        if prev is not None:
            _style(rig, prev, CURRENT)
        if cur is not None:
            _style(rig, cur, PREVIOUS)
    if not s.show_previous_com_path:
        _remove(rig, PREVIOUS)
    try:
        baked = com_path_frames_points(rig, params)
    except BrachiationError:  # turned out of the swing plane: nothing meaningful to draw
        baked = None
    if baked is None or len(baked[1]) < 2:
        _remove(rig, CURRENT)
        return None
    # the flight stretches (no hand on a holder) drawn thicker
    return _draw(rig, baked[1], np.where(flight_mask(rig, baked[0]), FLIGHT_RADIUS, 1.0))
