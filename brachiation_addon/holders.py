"""Holders (bars or branches) the primate swings between.

A holder is any object with ``brachiation_holder.is_holder`` set; its world X and Z are the
holder centre (x_m, z_m) and ``brachiation_holder.radius_m`` its radius.  New holders go into
the "Brachiation Holders" collection, but the animator may move, add or delete them freely:
they are found by the marker property, never by name or collection.
"""
from __future__ import annotations

import math
import random
from typing import List

import bpy
import numpy as np

from ..physics.canopy import canopy_points
from .errors import BrachiationError
from .orientation import facing

HOLDER_COLLECTION = "Brachiation Holders"
HOLDER_DEPTH_M = 0.5
HOLDER_COLOR = (0.25, 0.35, 0.20, 1.0)


def _holder_collection(scene):
    for coll in scene.collection.children_recursive:
        if coll.get("brachiation_collection") == HOLDER_COLLECTION:
            return coll
    coll = bpy.data.collections.new(HOLDER_COLLECTION)
    coll["brachiation_collection"] = HOLDER_COLLECTION
    scene.collection.children.link(coll)
    return coll


def _bar_mesh(radius_m: float, segments: int = 16):
    """A unit-free bar along Y (depth) with the holder's radius, centred on the origin."""
    ang = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    half = HOLDER_DEPTH_M / 2.0
    ring = np.stack([radius_m * np.cos(ang), np.zeros_like(ang), radius_m * np.sin(ang)], axis=1)
    verts = np.concatenate([ring + (0, -half, 0), ring + (0, half, 0)])
    faces = [(i, (i + 1) % segments, segments + (i + 1) % segments, segments + i)
             for i in range(segments)]
    faces.append(tuple(range(segments - 1, -1, -1)))
    faces.append(tuple(range(segments, 2 * segments)))
    mesh = bpy.data.meshes.new("BrachiationHolder")
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.update()
    return mesh


def add_holder(scene, x_m: float, z_m: float, radius_m: float) -> "bpy.types.Object":
    """Add one holder centred at (x_m, z_m) with radius ``radius_m``; return its object."""
    if not (math.isfinite(x_m) and math.isfinite(z_m)):
        raise BrachiationError(f"holder position must be finite, got ({x_m!r}, {z_m!r})")
    if not (math.isfinite(radius_m) and radius_m > 0.0):
        raise BrachiationError(f"holder radius_m must be positive, got {radius_m!r}")
    obj = bpy.data.objects.new("Holder", _bar_mesh(radius_m))
    obj.location = (float(x_m), 0.0, float(z_m))
    obj.brachiation_holder.is_holder = True
    obj.brachiation_holder.radius_m = float(radius_m)
    obj.color = HOLDER_COLOR
    _holder_collection(scene).objects.link(obj)
    # Rigs without a start holder get the first holder along the way they face.
    for rig in scene.objects:
        if rig.type == 'ARMATURE' and rig.brachiation.is_rig and rig.brachiation.start.holder is None:
            try:
                direction = facing(rig)
            except BrachiationError:
                direction = 1.0
            rig.brachiation.start.holder = find_holders(scene, direction)[0]
    return obj


def add_holder_row(scene, count: int, spacing_m: float, height_m: float,
                   height_variation_m: float = 0.0, radius_m: float = 0.02, seed: int = 0,
                   start_x_m: float = 0.0, direction: float = 1.0) -> List["bpy.types.Object"]:
    """Add ``count`` holders along +x (``direction`` -1: along -x) from ``start_x_m``,
    ``spacing_m`` apart, at ``height_m``.

    Each height is offset by a uniform random amount in +-``height_variation_m`` (reproducible
    with ``seed``; the first holder keeps ``height_m``).
    """
    if int(count) < 1:
        raise BrachiationError(f"holder count must be at least 1, got {count!r}")
    if not (math.isfinite(spacing_m) and spacing_m > 0.0):
        raise BrachiationError(f"holder spacing_m must be positive, got {spacing_m!r}")
    if not (math.isfinite(height_variation_m) and height_variation_m >= 0.0):
        raise BrachiationError(f"height_variation_m must be non-negative, got {height_variation_m!r}")
    rng = random.Random(seed)
    out = []
    for i in range(int(count)):
        dz = 0.0 if i == 0 or height_variation_m == 0.0 else rng.uniform(-height_variation_m,
                                                                         height_variation_m)
        out.append(add_holder(scene, start_x_m + (1.0 if direction >= 0 else -1.0) * i * spacing_m,
                              height_m + dz, radius_m))
    return out


def add_canopy_row(scene, count: int, spacing_min_m: float, spacing_max_m: float,
                   max_step_deg: float, height_m: float, radius_m: float = 0.02, seed: int = 0,
                   start_x_m: float = 0.0, direction: float = 1.0) -> List["bpy.types.Object"]:
    """*Add Holders*' Canopy preset: ``count`` holders from (``start_x_m``, ``height_m``) along
    +x (``direction`` -1: -x), each gap uniform in ``spacing_min_m .. spacing_max_m`` and each
    step at an angle uniform within +-``max_step_deg`` (physics/canopy.py; reproducible with
    ``seed``)."""
    try:
        pts, _gaps, _angles = canopy_points(np.random.default_rng(int(seed)), int(count),
                                            (spacing_min_m, spacing_max_m), max_step_deg)
    except ValueError as err:
        raise BrachiationError(str(err)) from None
    sign = 1.0 if direction >= 0 else -1.0
    return [add_holder(scene, start_x_m + sign * x, height_m + z, radius_m) for x, z in pts]


def is_holder(obj) -> bool:
    return obj is not None and obj.brachiation_holder.is_holder


def holder_position_m(obj):
    """The holder centre (x_m, z_m): its world-space X and Z.

    Unparented holders use their own transform (valid before any depsgraph update); parented
    ones use ``matrix_world`` as last evaluated.
    """
    t = (obj.matrix_basis if obj.parent is None else obj.matrix_world).translation
    return float(t.x), float(t.z)


def find_holders(scene, direction: float = 1.0) -> List["bpy.types.Object"]:
    """All holder objects in ``scene``, sorted along +x (``direction`` -1: along -x), then by z,
    then by name for ties."""
    holders = [o for o in scene.objects if is_holder(o)]

    def key(o):
        x, z = holder_position_m(o)
        return direction * x, z, o.name
    return sorted(holders, key=key)
