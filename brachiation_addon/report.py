"""REPORT.json: what the headless bake simulated and what came out (README, "Command line").

``build_report`` turns a ``physics.Trajectory`` into a JSON-ready dict with the sections
``summary``, ``events``, ``frames`` (one entry per animation frame), ``model`` (the parameters
actually simulated, per link) and ``timings_s``.  ``write_report`` writes it atomically.

Energies follow physics/: ``kinetic_energy_j`` and ``potential_energy_j`` (relative to the held
holder) and ``com_height_m`` (centre of mass relative to the held holder; the paper's Table 2
E_p column reads like this quantity, an inference).  NaN (e.g. D_gt while no holder is targeted)
becomes JSON ``null``.  No bpy here.
"""
from __future__ import annotations

import json
import math
from typing import Any, Dict, List, Optional

import numpy as np

from .outputs import write_atomic

REPORT_VERSION = 1

#: Per-frame series, name in the report -> (trajectory attribute, scale).
_FRAME_SERIES = (
    ("d_gt_m", "d_gt_m", 1.0),
    ("theta_h_deg", "theta_h_rad", 180.0 / math.pi),
    ("alpha_deg", "alpha_rad", 180.0 / math.pi),
    ("gamma_deg", "gamma_rad", 180.0 / math.pi),
    ("kinetic_energy_j", "kinetic_energy_j", 1.0),
    ("potential_energy_j", "potential_energy_j", 1.0),
    ("total_energy_j", "total_energy_j", 1.0),
    ("com_height_m", "com_height_m", 1.0),
    ("actuator_work_j", "actuator_work_j", 1.0),
)
#: qpos / qvel columns (CONTRACT.md): shoulder x, z, trunk angle phi, shoulder L, shoulder R.
#: (position name, velocity name, column, scale).
_DEG = 180.0 / math.pi
_JOINT_COLUMNS = (
    ("shoulder_x_m", "shoulder_x_speed_m_s", 0, 1.0),
    ("shoulder_z_m", "shoulder_z_speed_m_s", 1, 1.0),
    ("trunk_angle_deg", "trunk_angle_rate_deg_s", 2, _DEG),
    ("shoulder_L_deg", "shoulder_L_rate_deg_s", 3, _DEG),
    ("shoulder_R_deg", "shoulder_R_rate_deg_s", 4, _DEG),
)


def _clean(value: Any) -> Any:
    """JSON-safe copy: numpy scalars and arrays become Python, NaN/inf become None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def _nanmax(values) -> Optional[float]:
    values = np.asarray(values, dtype=float)
    finite = values[np.isfinite(values)]
    return float(finite.max()) if finite.size else None


def _nanmin(values) -> Optional[float]:
    values = np.asarray(values, dtype=float)
    finite = values[np.isfinite(values)]
    return float(finite.min()) if finite.size else None


def frame_sample_indices(time_s: np.ndarray, frames: np.ndarray, frame_start: int,
                         fps: float) -> np.ndarray:
    """Index of the trajectory sample that lands on each frame.

    A sample at ``t`` lands on frame ``frame_start + rint(t * fps)``, the rule the bake keys with
    (bake.simulate); frames no sample lands on take the sample nearest in time.
    """
    time_s = np.asarray(time_s, dtype=float)
    sample_frame = frame_start + np.rint(time_s * fps)
    idx = np.searchsorted(sample_frame, frames, side="left")
    idx = np.clip(idx, 0, len(time_s) - 1)
    missing = sample_frame[idx] != frames
    if missing.any():
        want_s = (frames[missing] - frame_start) / fps
        idx[missing] = np.abs(time_s[None, :] - want_s[:, None]).argmin(axis=1)
    return idx


def summarize(traj, holders) -> Dict[str, Any]:
    """The report's ``summary`` section: ``Trajectory.summary()`` (the same figures the sidebar
    shows; ``holders_reached`` lists the grasped holder indices in order) plus the start target."""
    summary = dict(traj.summary())
    summary["target_holder"] = holders.target
    return summary


def events_section(traj, fps: float, frame_start: int) -> List[Dict[str, Any]]:
    """Grasp / release / miss events with the (fractional) frame they happen on."""
    out = []
    for e in traj.events:
        out.append({
            "frame": frame_start + e.time_s * fps,
            "time_s": e.time_s,
            "type": e.type,
            "hand": e.hand,
            "holder": int(e.holder) if e.holder is not None else None,
            "palm_speed_m_s": e.palm_speed_m_s,
            "kinetic_energy_lost_j": e.kinetic_energy_lost_j,
        })
    return out


def frames_section(traj, fps: float, frame_start: int, frame_end: int,
                   first_frame: Optional[int] = None) -> Dict[str, Any]:
    """Per-frame arrays, one value per frame ``first_frame..frame_end`` (``first_frame``
    defaults to ``frame_start``, the clip's start; later for a run resumed at a frame).

    A frame's values are those of the physics sample the bake keys on that frame (the physics
    samples on its own step grid, so within half a timestep of the frame's time); ``time_s`` is
    that sample's time.
    """
    frames = np.arange(frame_start if first_frame is None else first_frame, frame_end + 1)
    t = np.asarray(traj.time_s, dtype=float)
    idx = frame_sample_indices(t, frames, frame_start, fps)
    out: Dict[str, Any] = {"frame": frames, "time_s": t[idx]}
    for name, attr, scale in _FRAME_SERIES:
        out[name] = np.asarray(getattr(traj, attr), dtype=float)[idx] * scale
    qpos = np.asarray(traj.qpos, dtype=float)[idx]
    qvel = np.asarray(traj.qvel, dtype=float)[idx]
    for name, rate, col, scale in _JOINT_COLUMNS:
        out[name] = qpos[:, col] * scale
        out[rate] = qvel[:, col] * scale
    torque = np.asarray(traj.torque_nm, dtype=float)[idx]
    out["torque_L_nm"] = torque[:, 0]
    out["torque_R_nm"] = torque[:, 1]
    out["holding_hand"] = [traj.holding_hand[i] for i in idx]
    out["holding_holder"] = [int(traj.holding_holder[i]) for i in idx]
    out["state"] = [str(traj.state[i]) for i in idx]
    return out


def model_section(params, holders, settings) -> Dict[str, Any]:
    """The parameters actually simulated."""
    return {
        "links": params.links(),
        "total_mass_kg": params.total_mass_kg,
        "primate": params.as_dict(),
        "holders": {"positions_m": [list(p) for p in holders.positions_m],
                    "radius_m": holders.radius_m, "start_holder": holders.start_holder,
                    "start_hand": holders.start_hand, "target_holder": holders.target},
        "sim": settings.as_dict(),
    }


def build_report(traj, params, holders, settings, *, fps: float, frame_start: int,
                 frame_end: int, controller: str, timings_s: Dict[str, float],
                 inputs: Optional[Dict[str, Any]] = None,
                 first_frame: Optional[int] = None) -> Dict[str, Any]:
    """The whole REPORT.json as a JSON-ready dict (``first_frame``: see :func:`frames_section`;
    a resumed run's summary also says ``resumed_from_frame``)."""
    report = {
        "report_version": REPORT_VERSION,
        "controller": controller,
        "inputs": inputs or {},
        "fps": fps, "frame_start": frame_start, "frame_end": frame_end,
        "summary": {**summarize(traj, holders),
                    **({} if first_frame is None else {"resumed_from_frame": int(first_frame)})},
        "events": events_section(traj, fps, frame_start),
        "frames": frames_section(traj, fps, frame_start, frame_end, first_frame),
        "model": model_section(params, holders, settings),
        "timings_s": dict(timings_s),
    }
    return _clean(report)


def write_json_atomic(path: str, data: Dict[str, Any]) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file in the same folder."""
    write_atomic(path, json.dumps(data, indent=1, allow_nan=False) + "\n")
