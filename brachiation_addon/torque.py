"""The animator's shoulder-torque F-curves (low-level control, paper section 4.1).

Each shoulder has one animatable torque, ``pose.bones["arm.L"].brachiation.torque_nm`` (and
``arm.R``), keyed on the rig object's action in the "Brachiation Torque" group.  The physics
runs at its own timestep; :func:`sample_torque` evaluates the curves at those sub-frame times
(``fc.evaluate`` honours Bezier handles and modifiers).  Nothing here ever changes torque keys
except :func:`add_default_torque_curve`, which the animator asks for explicitly.
"""
from __future__ import annotations

import json
from typing import Dict, List, Optional, Sequence

import numpy as np

from ..physics.torque import SampledTorque
from . import compat
from .errors import BrachiationError
from .fcurve_io import keys_snapshot, read_keys, sample_fcurve, write_keys
from .rig import BONE_ARM, torque_data_path

TORQUE_GROUP = "Brachiation Torque"

#: The default torque curve as (time_s, torque_nm) Bezier keys per role, a starting point to
#: edit.  With the default scene (Add Holders: spacing 0.9 m, level; Add Primate: left hand on
#: the first holder, swinging back from theta_h = -40 deg) it brings the right hand onto the next
#: holder at about 1.0 s, also with a 0.001 s timestep or the start angle 1 deg off.  Open-loop
#: keys depend on the physics: after a model change re-run ``tools/tune_default_torque.py``
#: (Nelder-Mead over these ten values, rounded to 0.1 N m).
DEFAULT_KEYS = {
    "holding": [(0.0, 7.1), (0.3, 0.3), (0.6, -0.3), (0.9, -0.2), (1.2, 1.3)],
    "grasping": [(0.0, -5.2), (0.3, -1.6), (0.6, 0.3), (0.9, 1.4), (1.2, 1.7)],
}


def torque_fcurve(rig, hand: str):
    """The torque F-curve of the ``hand`` shoulder, or None when it is not animated."""
    return compat.find_fcurve(rig, torque_data_path(hand), 0)


def torque_fcurves(rig) -> Dict[str, object]:
    return {hand: torque_fcurve(rig, hand) for hand in ("L", "R")}


def add_default_torque_curve(rig, frame_start: int, fps: float, replace: bool = False,
                             keys: Optional[Dict[str, Sequence]] = None) -> List[object]:
    """Key a few Bezier torque keys per shoulder, starting at ``frame_start``; return the curves.

    The roles follow the rig's start holding hand.  An existing torque curve is kept unless
    ``replace`` is true (then its keys are replaced).  ``keys`` overrides :data:`DEFAULT_KEYS`.
    """
    keys = keys or DEFAULT_KEYS
    holding = rig.brachiation.start.holding_hand
    out = []
    for hand in ("L", "R"):
        role = "holding" if hand == holding else "grasping"
        fc = torque_fcurve(rig, hand)
        if fc is not None and len(fc.keyframe_points) and not replace:
            out.append(fc)
            continue
        fc = compat.ensure_fcurve(rig, torque_data_path(hand), 0, TORQUE_GROUP)
        t = np.array([k[0] for k in keys[role]], dtype=float)
        v = np.array([k[1] for k in keys[role]], dtype=float)
        write_keys(fc, frame_start + t * fps, v, interpolation='BEZIER')
        out.append(fc)
    return out


def write_torque_keys(rig, hand: str, frames: Sequence[float], torques_nm: Sequence[float],
                      interpolation: str = 'BEZIER'):
    """Replace the ``hand`` shoulder's torque keys (for scripts and the headless command)."""
    fc = compat.ensure_fcurve(rig, torque_data_path(hand), 0, TORQUE_GROUP)
    write_keys(fc, frames, torques_nm, interpolation=interpolation)
    return fc


def check_torque_keys(rig) -> None:
    """Raise BrachiationError naming the channel and frame of any NaN/infinite torque key."""
    for hand, fc in torque_fcurves(rig).items():
        if fc is None:
            continue
        frames, values = read_keys(fc)
        bad = ~np.isfinite(values) | ~np.isfinite(frames)
        if bad.any():
            i = int(np.argmax(bad))
            raise BrachiationError(
                f"torque channel {fc.data_path} ({BONE_ARM[hand]}) has a non-finite key "
                f"{values[i]!r} at frame {frames[i]:g}: fix or delete that key")


def sample_torque(rig, times_s: np.ndarray, frame_start: int, fps: float) -> SampledTorque:
    """The rig's torque curves evaluated at ``times_s`` (s after ``frame_start``), as SampledTorque.

    A shoulder without a torque curve uses its (unanimated) property value.  Non-finite keys or
    evaluations raise BrachiationError naming the channel and the frame.
    """
    check_torque_keys(rig)
    times_s = np.asarray(times_s, dtype=float)
    frames = frame_start + times_s * fps
    cols = []
    for hand in ("L", "R"):
        fc = torque_fcurve(rig, hand)
        if fc is None or fc.mute:
            value = rig.pose.bones[BONE_ARM[hand]].brachiation.torque_nm
            cols.append(np.full(times_s.size, float(value)))
            continue
        u = sample_fcurve(fc, frames)
        bad = ~np.isfinite(u)
        if bad.any():
            i = int(np.argmax(bad))
            raise BrachiationError(
                f"torque channel {fc.data_path} evaluates to {u[i]!r} at frame {frames[i]:.3f}")
        cols.append(u)
    return SampledTorque(times_s=times_s, torques_nm=np.stack(cols, axis=1))


#: The torque keys the last mid- or high-level bake wrote, per hand: rows of (frame, value,
#: left handle x, y, right handle x, y, interpolation); what tells edits from the bake's keys.
MID_TORQUE_KEYS = "brachiation_mid_torque_keys"


def key_rows(fc) -> np.ndarray:
    """(n, 7): frame, value, left handle (x, y), right handle (x, y), interpolation per key."""
    snap = keys_snapshot(fc).astype(np.float64)
    n = len(fc.keyframe_points)
    co, left, right, interp = (snap[:2 * n], snap[2 * n:4 * n], snap[4 * n:6 * n], snap[6 * n:])
    return np.column_stack([co.reshape(n, 2), left.reshape(n, 2), right.reshape(n, 2), interp])


def controller_keys(rig) -> Dict[str, np.ndarray]:
    """The stored rows of :data:`MID_TORQUE_KEYS` per hand ({} when no mid/high bake wrote them)."""
    action = compat.action_of(rig)
    stored = json.loads(action.get(MID_TORQUE_KEYS, "{}")) if action is not None else {}
    return {hand: np.asarray(rows, dtype=np.float64).reshape(-1, 7) for hand, rows in stored.items()}
