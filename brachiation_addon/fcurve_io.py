"""Bulk F-curve writing and reading (``foreach_set`` / ``foreach_get``, never per-key inserts).

Writing N keys with ``keyframe_points.add(N)`` plus ``foreach_set`` is one to two orders of
magnitude faster than ``keyframe_insert`` per key (``make bench`` measures it: bench/bench_bake.py).
"""
from __future__ import annotations

from typing import Sequence

import bpy
import numpy as np

_INTERPOLATION_ENUM = {
    item.identifier: item.value
    for item in bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items
}


def write_keys(fc, frames: Sequence[float], values: Sequence[float],
               interpolation: str = 'LINEAR', replace: bool = True) -> None:
    """Write keys ``(frames[i], values[i])`` into F-curve ``fc`` in one bulk operation.

    ``replace`` clears the existing keys first.  ``interpolation`` is a Keyframe interpolation
    identifier ('CONSTANT', 'LINEAR', 'BEZIER').  Values must be finite: a NaN key would poison
    every evaluation of the curve.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64).ravel()
    if frames.shape != values.shape:
        raise ValueError(f"write_keys: {frames.size} frames but {values.size} values")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"write_keys: non-finite value for {fc.data_path}[{fc.array_index}]")
    kp = fc.keyframe_points
    if replace and len(kp):
        kp.clear()
    start = len(kp)
    n = frames.size
    if n == 0:
        return
    kp.add(n)
    co = np.empty(2 * (start + n), dtype=np.float32)
    if start:
        kp.foreach_get("co", co)
    co[2 * start::2] = frames
    co[2 * start + 1::2] = values
    kp.foreach_set("co", co)
    interp = np.empty(start + n, dtype=np.int32)
    if start:
        kp.foreach_get("interpolation", interp)
    interp[start:] = _INTERPOLATION_ENUM[interpolation]
    kp.foreach_set("interpolation", interp)
    fc.update()


def read_keys(fc):
    """The raw keys of ``fc`` as two float arrays ``(frames, values)``."""
    kp = fc.keyframe_points
    co = np.empty(2 * len(kp), dtype=np.float32)
    kp.foreach_get("co", co)
    return co[0::2].astype(np.float64), co[1::2].astype(np.float64)


def sample_fcurve(fc, frames: Sequence[float]) -> np.ndarray:
    """``fc`` evaluated at (sub-)frames: honours handles, interpolation and modifiers."""
    # (the bound method mapped over Python floats: 14 % less than a generator calling it with
    # float(f) each, 300 frames of a 72-key curve, measured in bpy 5.0; the same values)
    return np.array(list(map(fc.evaluate, np.asarray(frames, dtype=np.float64).tolist())),
                    dtype=np.float64).reshape(-1)


def keys_snapshot(fc) -> np.ndarray:
    """Everything about ``fc``'s keys that an animator edits, as one array (for comparisons)."""
    kp = fc.keyframe_points
    n = len(kp)
    out = []
    for prop, width in (("co", 2), ("handle_left", 2), ("handle_right", 2)):
        buf = np.empty(width * n, dtype=np.float32)
        kp.foreach_get(prop, buf)
        out.append(buf)
    buf = np.empty(n, dtype=np.int32)
    kp.foreach_get("interpolation", buf)
    out.append(buf.astype(np.float32))
    return np.concatenate(out) if out else np.empty(0, dtype=np.float32)


_HANDLE_TYPE_ENUM = {
    item.identifier: item.value
    for item in bpy.types.Keyframe.bl_rna.properties["handle_left_type"].enum_items
}


def write_bezier_keys(fc, frames, values, left_handles, right_handles) -> None:
    """Replace ``fc``'s keys with Bezier keys whose handles are given explicitly, in bulk.

    ``frames``, ``values`` (k,); ``left_handles``, ``right_handles`` (k, 2) as (frame, value).
    Handle types are FREE (Blender keeps them as given), interpolation BEZIER.  Written with
    ``foreach_set`` on ``co``, ``handle_left``, ``handle_right``, the handle types and the
    interpolation; never one key at a time.
    """
    frames = np.asarray(frames, dtype=np.float64).ravel()
    values = np.asarray(values, dtype=np.float64).ravel()
    left = np.asarray(left_handles, dtype=np.float64).reshape(-1, 2)
    right = np.asarray(right_handles, dtype=np.float64).reshape(-1, 2)
    n = frames.size
    if values.size != n or left.shape[0] != n or right.shape[0] != n:
        raise ValueError(f"write_bezier_keys: {n} frames, {values.size} values, "
                         f"{left.shape[0]} left and {right.shape[0]} right handles")
    for arr in (values, left, right):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"write_bezier_keys: non-finite key or handle for "
                             f"{fc.data_path}[{fc.array_index}]")
    kp = fc.keyframe_points
    if len(kp):
        kp.clear()
    if n == 0:
        return
    kp.add(n)
    free = _HANDLE_TYPE_ENUM['FREE']
    kp.foreach_set("handle_left_type", np.full(n, free, dtype=np.int32))
    kp.foreach_set("handle_right_type", np.full(n, free, dtype=np.int32))
    kp.foreach_set("interpolation", np.full(n, _INTERPOLATION_ENUM['BEZIER'], dtype=np.int32))
    kp.foreach_set("co", np.stack([frames, values], axis=1).astype(np.float32).ravel())
    kp.foreach_set("handle_left", left.astype(np.float32).ravel())
    kp.foreach_set("handle_right", right.astype(np.float32).ravel())
    fc.update()


def read_bezier_keys(fc):
    """``(frames, values, left_handles, right_handles)`` of ``fc``'s keys as float64 arrays."""
    kp = fc.keyframe_points
    n = len(kp)
    out = []
    for prop in ("co", "handle_left", "handle_right"):
        buf = np.empty(2 * n, dtype=np.float32)
        kp.foreach_get(prop, buf)
        out.append(buf.astype(np.float64).reshape(n, 2))
    co, left, right = out
    return co[:, 0].copy(), co[:, 1].copy(), left, right
