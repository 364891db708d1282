"""The mid-level bake (paper section 4.2) and its torque curves for the M-L combination.

:class:`MidLevelRun` is the ``mid`` controller's source (``controllers/mid.py``): it runs
:func:`physics.traverse.run_traverse` over the scene's holders from the rig's start state and
keeps, besides the trajectory, the controller's torque at EVERY physics step, its state labels
and the traverse statistics.

When the traverse stops: once the last holder is grasped plus ``settle_s`` (the rig's
*Settle Time*, default 1 s), or at the end of the frame range, whichever comes first.  The bake
then keys only up to the frame the simulation stopped at (``BakeResult.summary["frame_end"]``;
Blender holds the last pose afterwards).  A holder the controller cannot reach (farther than two
arm lengths plus ``reach_tolerance_m``, or not grasped within ``swing_budget`` forward swings)
stops the bake with a :class:`BrachiationError` naming it; nothing is written.

Torque curves: the per-step torques are fitted with :func:`fit_torque_keys` (sparse Bezier keys
within ``torque_tolerance_nm`` at every physics step, built on :func:`physics.curve_fit.fit_bezier`)
and written with FREE handles (``fcurve_io.write_bezier_keys``), so that Blender's F-curve
evaluation, which the low-level controller samples at the physics step times, reproduces the
fitted curve.  The mid-level controller's torque jumps at every state change (the PD target
switches; through its low-pass the torque turns sharply) and then decays with the PD's time
constant; the fit therefore splits the curve at those jumps and fits each smooth piece
separately, the pieces sharing one key at the turn (the step before the jump; its FREE handles
break there).

State labels: the controller's ``state`` (SFD, SFU, SBD, SBU, GRP, HANG), with SFD refined to
SFD-U / SFD-L by its ``substate`` (paper Fig. 2).
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..physics.curve_fit import BezierKeys, fit_bezier
from ..physics.handback import run_keyed
from ..physics.midlevel import FLIGHT_GAITS, MidLevelController, MidLevelParams, UnreachableHolder
from ..physics.ricochet import RicochetController
from ..physics.traverse import run_traverse, traverse_stats
from . import compat
from .errors import BrachiationError
from .fcurve_io import read_keys, sample_fcurve, write_bezier_keys
from .torque import torque_fcurve

#: A step-to-step torque change larger than this (N m) and than ``JUMP_RATIO`` times the
#: previous steps' changes splits the fit (a discontinuity of the controller's torque).
JUMP_NM = 1.0
JUMP_RATIO = 3.0

STOP_SETTLED = "last holder grasped + settle time"
STOP_RANGE_END = "end of the frame range"
STOP_FALL = "fall after a missed catch in flight"


def state_label(state: str, substate: str) -> str:
    """SFD refined by its sub-state (SFD-U / SFD-L); any other state as it is."""
    return substate if state == "SFD" and substate in ("SFD-U", "SFD-L") else state


class _Recording:
    """Records what the controller commands at every physics step: ``steps_t`` (s),
    ``steps_u`` ((tau_L, tau_R), clipped to the torque limit as the simulator applies them) and
    ``steps_label`` (:func:`state_label`)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.steps_t: List[float] = []
        self.steps_u: List[Tuple[float, float]] = []
        self.steps_label: List[str] = []
        self._lim = self.params.torque_limit_nm

    def __call__(self, t_s: float, sim):
        u = super().__call__(t_s, sim)
        lim = self._lim
        self.steps_t.append(float(t_s))
        self.steps_u.append((min(max(float(u[0]), -lim), lim), min(max(float(u[1]), -lim), lim)))
        self.steps_label.append(state_label(self.state, getattr(self, "substate", "")))
        return u


class RecordingController(_Recording, MidLevelController):
    """The mid-level controller, recording what it commands at every physics step (see
    :class:`_Recording`)."""


class RecordingRicochetController(_Recording, RicochetController):
    """The mid level with flight (gait "ricochetal" / "auto"), recording likewise."""


def _breaks(u: np.ndarray) -> np.ndarray:
    """Indices where a new smooth piece starts (the torque jumped onto that sample)."""
    d = np.abs(np.diff(u))
    if d.size < 4:
        return np.empty(0, dtype=int)
    prev = np.maximum.reduce([np.roll(d, 1), np.roll(d, 2), np.roll(d, 3)])
    prev[:3] = np.inf  # never split the first steps
    return np.flatnonzero((d > JUMP_NM) & (d > JUMP_RATIO * prev)) + 1


def fit_torque_curve(times_s: np.ndarray, values: np.ndarray, tolerance_nm: float,
                     cache: Optional[dict] = None) -> BezierKeys:
    """Sparse Bezier keys within ``tolerance_nm`` of ``values`` at every ``times_s`` (the
    physics steps): split at the jumps, each piece fitted by ``physics.curve_fit.fit_bezier``.
    Neighbouring pieces share the sample before the jump (the turn): one key there, holding
    that sample's value, with the left piece's left handle and the right piece's right handle.
    ``cache``: ``fit_bezier``'s tables, shared by the pieces (and by curves on the same steps)."""
    cache = {} if cache is None else cache
    t = np.asarray(times_s, dtype=float)
    y = np.asarray(values, dtype=float)
    br = _breaks(y)
    starts = np.concatenate([[0], br - 1])
    ends = np.concatenate([br, [t.size]])
    parts = [fit_bezier(t[a:b], y[a:b], tolerance_nm, cache=cache) for a, b in zip(starts, ends)]
    # fit_bezier's end keys are the end samples: drop each piece's last key, keeping its left
    # handle for the next piece's first key
    left = [p.left_handles.copy() for p in parts]
    for k in range(1, len(parts)):
        left[k][0] = parts[k - 1].left_handles[-1]
    keep = [slice(None, -1)] * (len(parts) - 1) + [slice(None)]
    keys = BezierKeys(np.concatenate([p.times_s[s] for p, s in zip(parts, keep)]),
                      np.concatenate([p.values[s] for p, s in zip(parts, keep)]),
                      np.concatenate([h[s] for h, s in zip(left, keep)]),
                      np.concatenate([p.right_handles[s] for p, s in zip(parts, keep)]),
                      float(tolerance_nm), 0.0)
    err = float(np.abs(keys.evaluate(t) - y).max()) if t.size else 0.0
    return BezierKeys(keys.times_s, keys.values, keys.left_handles, keys.right_handles,
                      float(tolerance_nm), err)


def fit_torque_keys(times_s, torques_nm, tolerance_nm: float) -> Dict[str, BezierKeys]:
    """Both shoulders: ``{"L": BezierKeys, "R": BezierKeys}`` (see :func:`fit_torque_curve`)."""
    u = np.asarray(torques_nm, dtype=float).reshape(-1, 2)
    cache = {}
    return {hand: fit_torque_curve(times_s, u[:, j], tolerance_nm, cache) for j, hand in enumerate("LR")}


class FCurveEvaluator:
    """Evaluates torque keys (seconds) exactly as the rig's torque F-curves will hold and the
    low level will read them: the keys go through the bake's own conversion to frames
    (:func:`curve_in_frames`, float32 on writing) into a scratch F-curve, which Blender
    evaluates at ``frame_start + t * fps`` (as ``torque.sample_torque`` does).  The physics of a
    key-synchronous bake then applies what a low-level replay of the written keys applies, to
    the last bit.  ``close()`` removes the scratch data."""

    def __init__(self, frame_start: int, fps: float):
        import bpy
        self.frame_start, self.fps = frame_start, fps
        self.obj = bpy.data.objects.new("brachiation_scratch_curve", None)
        compat.ensure_action(self.obj, "brachiation_scratch_curve")
        self.fc = compat.ensure_fcurve(self.obj, '["scratch"]', 0, "")

    def __call__(self, keys: BezierKeys, times_s) -> np.ndarray:
        write_bezier_keys(self.fc, *curve_in_frames(keys, self.frame_start, self.fps))
        return sample_fcurve(self.fc, self.frame_start + np.asarray(times_s, dtype=float) * self.fps)

    def close(self) -> None:
        import bpy
        action = compat.action_of(self.obj)
        bpy.data.objects.remove(self.obj)
        if action is not None and action.users == 0:
            bpy.data.actions.remove(action)


class MidLevelRun:
    """One mid-level traverse for a bake (see the module docstring).

    After :meth:`run_bake`: ``trajectory``, ``stats`` (``run_traverse``'s), ``step_times_s``
    and ``step_torques_nm`` (n, 2), ``curves`` (``{"L", "R"}`` -> BezierKeys, times in s from
    the clip's start), ``sample_labels`` (one state label per trajectory sample),
    ``transitions`` ([(time_s, label)], the first at t = 0) and ``stop_reason``.
    """

    def __init__(self, mid: MidLevelParams, torque_tolerance_nm: float, settle_s: float,
                 sparse: bool = True):
        if not (torque_tolerance_nm > 0 and math.isfinite(torque_tolerance_nm)):
            raise BrachiationError(f"mid-level torque_tolerance_nm must be positive, got "
                                   f"{torque_tolerance_nm!r}")
        if not (settle_s >= 0 and math.isfinite(settle_s)):
            raise BrachiationError(f"mid-level settle_s must not be negative, got {settle_s!r}")
        self.mid = mid
        self.torque_tolerance_nm = float(torque_tolerance_nm)
        self.settle_s = float(settle_s)
        self.trajectory = None
        self.stats: Dict[str, object] = {}
        self.curves: Dict[str, BezierKeys] = {}
        self.sample_labels: List[str] = []
        self.transitions: List[Tuple[float, str]] = []
        self.stop_reason = ""
        #: sparse: the key-synchronous bake (physics.handback.run_keyed: the physics applies
        #: the sparse keys, at most 4 per shoulder per second); else the controller's own torques,
        #: fitted within ``torque_tolerance_nm`` afterwards (dense)
        self.sparse = bool(sparse)
        self.keyed = None

    def run_bake(self, problem, duration_s: float, sample_dt_s: float):
        """Run the traverse for ``problem`` (at most ``duration_s``), sampled every
        ``sample_dt_s``; fit the torque keys.  Returns the trajectory."""
        try:
            self.mid.check_against(problem.params)
        except ValueError as err:
            raise BrachiationError(f"mid-level settings: {err}") from None
        flight = self.mid.gait in FLIGHT_GAITS
        if self.sparse and flight:
            raise BrachiationError(f"mid-level settings: sparse_keys does not run the gait "
                                   f"{self.mid.gait!r} (flight) yet; turn sparse_keys off")
        if self.sparse:
            return self._run_keyed(problem, duration_s, sample_dt_s)
        cls = RecordingRicochetController if flight else RecordingController
        ctrl = cls(problem.params, problem.holders, self.mid, problem.settings)
        try:
            traj, stats = run_traverse(problem.params, problem.holders, problem.start,
                                       self.mid, problem.settings, max_duration_s=duration_s,
                                       sample_dt_s=sample_dt_s, settle_s=self.settle_s,
                                       controller=ctrl)
        except UnreachableHolder as err:
            frame = problem.frame_start + err.time_s * problem.fps
            hint = ("raise swing_budget or the energy margin, or move the holder closer"
                    if "swing budget" in err.reason else "move the holder closer")
            raise BrachiationError(f"mid-level traverse stopped: {err} (frame {frame:.0f}); "
                                   f"{hint} (nothing was baked)") from None
        self.trajectory, self.stats = traj, stats
        t = np.asarray(ctrl.steps_t)
        u = np.asarray(ctrl.steps_u).reshape(-1, 2)
        self.step_times_s, self.step_torques_nm = t, u
        self.curves = fit_torque_keys(t, u, self.torque_tolerance_nm)
        idx = np.clip(np.searchsorted(t, traj.time_s + 1e-9, side="right") - 1, 0, t.size - 1)
        self.sample_labels = [ctrl.steps_label[i] for i in idx]
        labels = ctrl.steps_label
        self.transitions = [(float(t[i]), labels[i]) for i in range(len(labels))
                            if i == 0 or labels[i] != labels[i - 1]]
        ended_early = traj.time_s[-1] < duration_s - 0.5 * sample_dt_s
        self.stop_reason = STOP_SETTLED if (ended_early and stats.get("success")) else STOP_RANGE_END
        fall = stats.get("fall")
        if fall:
            x, z = fall["position_m"]
            self.stop_reason = (f"{STOP_FALL} at t={fall['time_s']:.2f} s (COM at x {x:.2f} m, "
                                f"z {z:.2f} m)")
        return traj

    def _run_keyed(self, problem, duration_s: float, sample_dt_s: float):
        ev = FCurveEvaluator(problem.frame_start, problem.fps)
        try:
            run = run_keyed(problem.params, problem.holders, problem.start, self.mid,
                            problem.settings, max_duration_s=duration_s, sample_dt_s=sample_dt_s,
                            settle_s=self.settle_s, evaluator=ev)
        finally:
            ev.close()
        if run.failure is not None:
            err = run.failure
            frame = problem.frame_start + err.time_s * problem.fps
            hint = ("raise swing_budget or the energy margin, or move the holder closer"
                    if "swing budget" in err.reason else "move the holder closer")
            raise BrachiationError(f"mid-level traverse stopped: {err} (frame {frame:.0f}); "
                                   f"{hint} (nothing was baked)")
        traj = run.trajectory
        self.keyed = run
        self.trajectory = traj
        self.stats = traverse_stats(traj, run.controller)
        self.stats["timed_out"] = not self.stats["success"]
        t = run.step_times_s
        self.step_times_s, self.step_torques_nm = t, run.step_torques_nm
        # max_error: the keys (clipped to the torque limit, as the physics clips any curve)
        # against what the physics applied: exact but for rounding
        lim = problem.params.torque_limit_nm
        self.curves = {h: replace(c, max_error=float(np.abs(np.clip(c.evaluate(t), -lim, lim)
                                                            - self.step_torques_nm[:, j]).max()))
                       for j, (h, c) in enumerate(zip("LR", run.curves))}
        idx = np.clip(np.searchsorted(t, traj.time_s + 1e-9, side="right") - 1, 0, t.size - 1)
        labels = run.step_labels
        self.sample_labels = [labels[i] for i in idx]
        self.transitions = [(float(t[i]), labels[i]) for i in range(len(labels))
                            if i == 0 or labels[i] != labels[i - 1]]
        ended_early = traj.time_s[-1] < duration_s - 0.5 * sample_dt_s
        self.stop_reason = STOP_SETTLED if (ended_early and self.stats.get("success")) else STOP_RANGE_END
        return traj

    def torque_key_count(self) -> int:
        return sum(len(c) for c in self.curves.values())

    def fit_error_nm(self) -> float:
        return max((c.max_error for c in self.curves.values()), default=0.0)


def curve_in_frames(keys: BezierKeys, frame_start: float, fps: float):
    """(frames, values, left_handles, right_handles) of ``keys`` on the timeline."""
    def to_frames(h):
        h = np.array(h, dtype=float)
        h[:, 0] = frame_start + h[:, 0] * fps
        return h
    return (frame_start + keys.times_s * fps, keys.values, to_frames(keys.left_handles),
            to_frames(keys.right_handles))


def transition_markers(transitions: Sequence[Tuple[float, str]], frame_start: int,
                       fps: float) -> List[Tuple[str, int]]:
    """(name, frame) timeline markers of the state transitions (one per name and frame)."""
    out: List[Tuple[str, int]] = []
    seen = set()
    for time_s, label in transitions:
        if not label:
            continue
        frame = int(frame_start + round(time_s * fps))
        if (label, frame) not in seen:
            seen.add((label, frame))
            out.append((label, frame))
    return out


def replay_deviation(reference, replay, limit_m: float = 0.01) -> Dict[str, object]:
    """How far ``replay``'s palm paths (the low-level re-simulation of the baked curves) stray
    from ``reference``'s (the mid-level traverse), sample by sample (both sampled on the frames'
    times; a replay resumed at a frame is compared from there, ``from_s``).
    ``first_swing_end_s`` is the reference's first grasp after that (or its end);
    ``max_palm_error_first_swing_m`` the largest distance of either palm up to then;
    ``within_limit_until_s`` the time up to which both palms stay within ``limit_m``."""
    t_ref = np.asarray(reference.time_s, dtype=float)
    k0 = int(np.argmin(np.abs(t_ref - float(replay.time_s[0]))))
    n = min(len(t_ref) - k0, len(replay.time_s))
    t = t_ref[k0:k0 + n]
    err = np.linalg.norm(np.asarray(reference.palm_pos_m[k0:k0 + n]) - np.asarray(replay.palm_pos_m[:n]),
                         axis=2).max(axis=1)
    grasps = [e.time_s for e in reference.events if e.type == "grasp" and e.time_s > t[0]]
    end = float(grasps[0]) if grasps else float(t[-1])
    swing = t <= end + 1e-9
    over = np.flatnonzero(err > limit_m)
    return {"from_s": float(t[0]),
            "first_swing_end_s": end,
            "max_palm_error_first_swing_m": float(err[swing].max()),
            "max_palm_error_m": float(err.max()),
            "within_limit_until_s": float(t[over[0]]) if over.size else float(t[-1]),
            "limit_m": float(limit_m),
            "reference_grasps": [int(e.holder) for e in reference.events if e.type == "grasp"],
            "replay_grasps": [int(e.holder) for e in replay.events if e.type == "grasp"]}


def torque_keys_section(rig, frame_start: int, fps: float) -> Dict[str, object]:
    """The rig's torque keys as REPORT.json lists them (``{"L": [[time_s, torque_nm], ...]}``,
    key indices as REFINE.json counts them)."""
    out: Dict[str, object] = {}
    for hand in ("L", "R"):
        fc = torque_fcurve(rig, hand)
        if fc is None:
            out[hand] = []
            continue
        frames, values = read_keys(fc)
        out[hand] = [[(f - frame_start) / fps, v] for f, v in zip(frames, values)]
    return out
