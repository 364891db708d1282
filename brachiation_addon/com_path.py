"""The centre-of-mass path: a poly curve through the baked centre of mass, one point per frame.

A bake (and *Restore Pre-Bake Action*) redraws it from the rig's baked motion channels, so it
always shows the motion the rig plays, whichever controller made it and whatever was restored.
It is an ordinary curve object (``<rig> COM Path``) beside the rig, referenced by
``rig.brachiation.com_path``, hidden from renders; ``rig.brachiation.show_com_path`` turns it
off (the next bake then removes it).  Only this module creates, changes or removes it.
"""
from __future__ import annotations

from typing import Optional, Tuple

import bpy
import numpy as np

from ..physics import kinematics as kin
from ..physics.params import PrimateParams
from . import compat
from .fcurve_io import read_keys
from .rig import motion_map

PATH_TAG = "brachiation_com_path_of"   # custom property on the path object: its rig's name
BEVEL_DEPTH_M = 0.004                  # a thin tube, visible in solid shading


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


def com_path_points(rig, params: PrimateParams) -> Optional[np.ndarray]:
    """World positions (n, 3) of the baked centre of mass, or None (see :func:`baked_motion`)."""
    baked = baked_motion(rig)
    if baked is None:
        return None
    com = kin.com_pos(baked[1], params)
    y = float(rig.location[1])
    return np.stack([com[:, 0], np.full(len(com), y), com[:, 1]], axis=1)


def remove_com_path(rig) -> None:
    s = rig.brachiation
    obj = s.com_path
    s.com_path = None
    if obj is not None:
        curve = obj.data
        bpy.data.objects.remove(obj)
        if curve is not None and curve.users == 0:
            bpy.data.curves.remove(curve)


def update_com_path(rig, params: PrimateParams):
    """Redraw (create, or remove) the rig's COM path from its baked motion; returns the object
    or None."""
    s = rig.brachiation
    points = com_path_points(rig, params) if s.show_com_path else None
    if points is None or len(points) < 2:
        remove_com_path(rig)
        return None
    obj = s.com_path
    if obj is None or obj.type != 'CURVE':
        name = f"{rig.name} COM Path"
        curve = bpy.data.curves.new(name, 'CURVE')
        curve.dimensions = '3D'
        curve.bevel_depth = BEVEL_DEPTH_M
        obj = bpy.data.objects.new(name, curve)
        obj.hide_render = True
        obj.color = (0.9, 0.75, 0.1, 1.0)
        for coll in rig.users_collection:
            coll.objects.link(obj)
        s.com_path = obj
    obj[PATH_TAG] = rig.name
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
    curve.update_tag()
    return obj
