"""Re-simulation after an edit with the controller taking back over (issue 9), for the sidebar's
*Re-simulate from First Edit*, the command line (``--controller mid-handback``) and the report.

A mid-level bake is key-synchronous (:func:`physics.handback.run_keyed`): its torque keys are what
the physics applied, and the run (with the controller's memory at every key) is remembered here,
under a token stored in the rig's action (``brachiation_keyed_bake``).  :class:`HandbackRun`
re-simulates the animator's edited curves from the key before the first edit, hands back to the
controller at the key after the last edit and re-bakes the keys after it
(:func:`physics.handback.resimulate`).  When the run is not in memory (the file was reloaded, or
the extension re-enabled) it is re-run: the bake is deterministic, and its curves are checked
against the keys the bake wrote before they are trusted.
"""
from __future__ import annotations

import uuid
from collections import OrderedDict
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..physics.curve_fit import BezierKeys
from ..physics.handback import KeyedRun, _cut, edited_keys, merge, resimulate, splice
from ..physics.trajectory import Trajectory
from . import compat
from .errors import BrachiationError
from .fcurve_io import read_bezier_keys
from .midlevel_bake import FCurveEvaluator
from .torque import controller_keys, sample_torque, torque_fcurve

TOKEN_KEY = "brachiation_keyed_bake"
#: runs kept in memory (an undo step back still finds its run)
CACHE_SIZE = 8
_CACHE: "OrderedDict[str, Tuple[KeyedRun, dict]]" = OrderedDict()


def remember(run: KeyedRun, meta: dict, token: Optional[str] = None) -> str:
    """Keep ``run`` under ``token`` (a new one by default) as the most recently used entry; the
    least recently used beyond CACHE_SIZE are dropped."""
    token = token or uuid.uuid4().hex
    _CACHE[token] = (run, meta)
    _CACHE.move_to_end(token)
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return token


def _recall(token: Optional[str]) -> Optional[Tuple[KeyedRun, dict]]:
    """The run remembered under ``token`` (now the most recently used), or None."""
    if token not in _CACHE:
        return None
    _CACHE.move_to_end(token)
    return _CACHE[token]


def token_of(rig) -> Optional[str]:
    action = compat.action_of(rig)
    return None if action is None else action.get(TOKEN_KEY)


def read_curves(rig, frame_start: int, fps: float, key_times_s: np.ndarray) -> Tuple[BezierKeys, ...]:
    """The rig's torque F-curves as BezierKeys in seconds, on the bake's key times (an edit that
    moved, added or deleted keys is refused)."""
    out = []
    for hand in ("L", "R"):
        fc = torque_fcurve(rig, hand)
        if fc is None or not len(fc.keyframe_points) or fc.mute or len(fc.modifiers):
            raise BrachiationError(f"the {hand} torque curve is missing, muted or has modifiers: "
                                   "the hand-back re-simulates edited key values and handles only")
        f, v, lh, rh = read_bezier_keys(fc)
        t = (f - frame_start) / fps
        if t.size != key_times_s.size or np.abs(t - key_times_s).max() > 0.6 / fps:
            raise BrachiationError(
                f"the {hand} torque curve's keys were added, deleted or moved in time: the "
                "hand-back keeps the bake's key times (change values and handles), or bake Mid "
                "level again")
        to_s = lambda h: np.column_stack([(h[:, 0] - frame_start) / fps, h[:, 1]])
        out.append(BezierKeys(key_times_s.copy(), v, to_s(lh), to_s(rh)))
    return tuple(out)


def _same_keys(a: Tuple[BezierKeys, ...], b: Tuple[BezierKeys, ...], tol=1e-4) -> bool:
    return all(len(x) == len(y) and np.abs(x.values - y.values).max() <= tol and
               np.abs(x.left_handles[:, 1] - y.left_handles[:, 1]).max() <= tol and
               np.abs(x.right_handles[:, 1] - y.right_handles[:, 1]).max() <= tol
               for x, y in zip(a, b))


def _unchanged_mask(base: Tuple[BezierKeys, ...], edited: Tuple[BezierKeys, ...]):
    """Edits below float32 noise (the frames' round trip) are no edits: take the base's keys."""
    out = []
    for o, e in zip(base, edited):
        same_v = np.abs(o.values - e.values) <= 1e-5
        same_l = np.abs(o.left_handles[:, 1] - e.left_handles[:, 1]) <= 1e-5
        same_r = np.abs(o.right_handles[:, 1] - e.right_handles[:, 1]) <= 1e-5
        same_lx = np.abs(o.left_handles[:, 0] - e.left_handles[:, 0]) <= 1e-4
        same_rx = np.abs(o.right_handles[:, 0] - e.right_handles[:, 0]) <= 1e-4
        keep = same_v & same_l & same_r & same_lx & same_rx
        v = np.where(keep, o.values, e.values)
        lh = np.where(keep[:, None], o.left_handles, e.left_handles)
        rh = np.where(keep[:, None], o.right_handles, e.right_handles)
        out.append(BezierKeys(o.times_s.copy(), v, lh, rh))
    return tuple(out)


def animator_torques(rig, frame_start: int, fps: float):
    """``times_s -> (n, 2)``: the rig's torque curves as the low level reads them (the edited
    stretch of a hand-back plays exactly these)."""
    return lambda t: sample_torque(rig, t, frame_start, fps).torques_nm


class HandbackRun:
    """The torque source of the ``handback`` controller: ``run_bake`` re-simulates the edited
    curves with the hand-back (see the module docstring).  After it: ``curves`` ({"L", "R"}),
    ``sample_labels``, ``transitions`` (with a ``hand-back`` entry), ``report`` (what the edit
    did), ``run`` (the merged KeyedRun, remembered for the next edit)."""

    writes_keys = True

    def __init__(self, scene, rig, mid_source_factory):
        self.scene, self.rig = scene, rig
        self._mid_factory = mid_source_factory
        self.curves: Dict[str, BezierKeys] = {}
        self.sample_labels: List[str] = []
        self.transitions: List[Tuple[float, str]] = []
        self.report: Dict[str, object] = {}
        self.run = None
        self.keyed = None
        self.resume_time_s = None
        self.stats: Dict[str, object] = {}

    def _base(self, problem) -> Tuple[KeyedRun, dict]:
        found = _recall(token_of(self.rig))
        if found is not None:
            return found
        # not in memory: re-run the deterministic bake and check it made these keys
        mid = self._mid_factory(self.scene, self.rig, problem)
        clip = (problem.frame_end - problem.frame_start) / problem.fps
        mid.run_bake(problem, clip, 1.0 / problem.fps)
        return mid.keyed, {"settle_s": mid.settle_s}

    def base(self, problem) -> Tuple[KeyedRun, dict]:
        """The key-synchronous bake the rig's torque keys came from and its settings
        (``settle_s``): the run remembered under the action's token, or (not in memory) the bake
        run again and checked against the keys it wrote (then remembered under the token).
        BrachiationError when there is none, or the keys are not its."""
        base, meta = self._base(problem)
        stored = controller_keys(self.rig)
        fs, fps = problem.frame_start, problem.fps
        if not stored or base is None:
            raise BrachiationError(f"rig '{self.rig.name}': no key-synchronous mid-level bake to "
                                   "hand back to: bake Mid level first")
        rows_keys = tuple(BezierKeys(base.key_times_s, np.asarray(stored[h])[:, 1],
                                     np.column_stack([(np.asarray(stored[h])[:, 2] - fs) / fps, np.asarray(stored[h])[:, 3]]),
                                     np.column_stack([(np.asarray(stored[h])[:, 4] - fs) / fps, np.asarray(stored[h])[:, 5]]))
                          if len(stored[h]) == len(base.key_times_s) else None for h in ("L", "R"))
        if any(k is None for k in rows_keys) or not _same_keys(rows_keys, base.curves):
            raise BrachiationError("the rig's last mid-level bake cannot be reproduced (settings, "
                                   "holders or the start changed since): bake Mid level again")
        token = token_of(self.rig)
        if token and token not in _CACHE:  # (the re-run checked: found next time)
            remember(base, meta, token)
        return base, meta

    def edited(self, problem, base: KeyedRun) -> Tuple[BezierKeys, ...]:
        """The rig's torque curves now, on ``base``'s key times (edits below float32 noise are
        none: ``base``'s own keys).  BrachiationError for added, deleted, moved keys, a muted
        curve or modifiers."""
        fs, fps = problem.frame_start, problem.fps
        return _unchanged_mask(base.curves, read_curves(self.rig, fs, fps, base.key_times_s))

    def run_bake(self, problem, duration_s: float, sample_dt_s: float):
        base, meta = self.base(problem)
        fs, fps = problem.frame_start, problem.fps
        edited = self.edited(problem, base)
        clip_s = (problem.frame_end - problem.frame_start) / fps
        t_begin = clip_s - duration_s  # where simulate_run resumes (the resume frame's time)
        settle = float(meta.get("settle_s", 1.0))
        span = edited_keys(base.curves, edited)
        if span is None:  # nothing edited: the bake's motion stands
            traj = _from(base.trajectory, t_begin)
            self._finish(base, base, traj, problem, None)
            return traj
        ev = FCurveEvaluator(fs, fps)
        try:
            # the edited stretch: the rig's own curves as the low level reads them; the re-baked
            # keys after the hand-back as they will be written
            res = resimulate(base, edited, problem.params, problem.holders, problem.settings,
                             max_duration_s=clip_s, sample_dt_s=sample_dt_s, settle_s=settle,
                             evaluator=ev,
                             fixed_torques=animator_torques(self.rig, fs, fps))
        finally:
            ev.close()
        t_r = float(res.info["resume_time_s"])
        if t_begin > t_r + 1e-9:
            raise BrachiationError(
                f"the first edited key's segment starts at frame "
                f"{fs + t_r * fps:.1f}: re-simulate from there (or earlier), not from frame "
                f"{fs + t_begin * fps:.0f}")
        traj = splice(base.trajectory, res.trajectory, t_from=t_begin)
        self._finish(base, res, traj, problem, res)
        return traj

    def _finish(self, base: KeyedRun, res: KeyedRun, traj, problem, resim) -> None:
        merged = merge(base, resim) if resim is not None else base
        self.run = merged
        self.keyed = merged
        self.curves = {"L": merged.curves[0], "R": merged.curves[1]}
        st = np.asarray(merged.step_times_s)
        idx = np.clip(np.searchsorted(st, traj.time_s + 1e-9, side="right") - 1, 0, st.size - 1)
        self.sample_labels = [merged.step_labels[i] for i in idx]
        labels = merged.step_labels
        self.transitions = [(float(st[i]), labels[i]) for i in range(len(labels))
                            if (i == 0 or labels[i] != labels[i - 1]) and st[i] >= traj.time_s[0] - 1e-9]
        self.report = edit_report(base, resim, problem) if resim is not None else {"edited": False}
        if resim is not None and resim.handback_time_s is not None:
            self.transitions.append((float(resim.handback_time_s), "hand-back"))
        self.settle_s = 1.0


def _from(traj, t_from: float):
    keep = traj.time_s >= t_from - 1e-9
    return Trajectory(params=traj.params, holders=traj.holders, timestep_s=traj.timestep_s,
                      events=[e for e in traj.events if e.time_s >= t_from - 1e-9], **_cut(traj, keep))


def edit_report(base: KeyedRun, res: KeyedRun, problem) -> Dict[str, object]:
    """What the edit did: per holder the grasp time shift, palm speed and energy lost at the
    catch (before -> after), forward swings; where the hand-back stepped in and how much the
    re-baked keys changed."""
    fs, fps = problem.frame_start, problem.fps
    t_r = float(res.info["resume_time_s"])
    before = {e.holder: e for e in base.trajectory.grasp_events()}
    # (a catch at the resume time itself happened before the resume)
    after = {e.holder: e for e in base.trajectory.grasp_events() if e.time_s <= t_r + 1e-9}
    after.update({e.holder: e for e in res.trajectory.grasp_events()})
    holders = []
    for h in range(problem.holders.start_holder + 1, problem.holders.count):
        b, a = before.get(h), after.get(h)
        holders.append({
            "holder": h, "grasped_before": b is not None, "grasped_after": a is not None,
            "grasp_s_before": None if b is None else b.time_s,
            "grasp_s_after": None if a is None else a.time_s,
            "grasp_shift_s": None if (a is None or b is None) else a.time_s - b.time_s,
            "palm_speed_m_s_before": None if b is None else b.palm_speed_m_s,
            "palm_speed_m_s_after": None if a is None else a.palm_speed_m_s,
            "energy_lost_j_before": None if b is None else b.kinetic_energy_lost_j,
            "energy_lost_j_after": None if a is None else a.kinetic_energy_lost_j})
    swings_before = [s.get("forward_swings") for s in base.controller.swings]
    swings_after = [s.get("forward_swings") for s in res.controller.swings]
    hb = res.handback_time_s
    rebaked = None
    if hb is not None:
        # the re-baked keys against the bake's keys at the same times (where they exist)
        n = min(len(res.curves[0]), len(base.curves[0]))
        same_t = np.abs(res.curves[0].times_s[:n] - base.curves[0].times_s[:n]) < 1e-9
        k_h = int(res.handback_key)
        later = np.arange(n) > k_h
        if np.any(same_t & later):
            sel = same_t & later
            rebaked = float(max(np.abs(res.curves[j].values[:n][sel] - base.curves[j].values[:n][sel]).max()
                                for j in range(2)))
    grasped_all = all(x["grasped_after"] for x in holders)
    return {
        "edited": True,
        "first_edited_key": res.info["first_edited_key"], "last_edited_key": res.info["last_edited_key"],
        "resume_time_s": t_r, "resume_frame": fs + t_r * fps,
        "animator_stretch_s": [t_r, hb if hb is not None else float(res.trajectory.time_s[-1])],
        "animator_stretch_frames": [fs + t_r * fps,
                                    fs + (hb if hb is not None else float(res.trajectory.time_s[-1])) * fps],
        "handback": hb is not None,
        "handback_time_s": hb, "handback_frame": None if hb is None else fs + hb * fps,
        "handback_key": res.handback_key,
        "keys_rebaked": None if hb is None else int(len(res.curves[0]) - res.handback_key - 1),
        "rebaked_keys_max_change_nm": rebaked,
        "forward_swings_before": swings_before, "forward_swings_after": swings_after,
        "all_holders_grasped": bool(grasped_all),
        "failure": None if res.failure is None else res.failure.as_dict(),
        "holders": holders,
    }


def results_lines(report: Dict[str, object]) -> List[str]:
    """The Results panel's lines for an edit's re-simulation."""
    if not report or not report.get("edited"):
        return ["Hand-back: no key edited (the bake's motion stands)"]
    lines = []
    a, b = report["animator_stretch_frames"]
    lines.append(f"Animator's curves: frames {a:.0f}-{b:.0f}")
    if report["handback"]:
        lines.append(f"Controller from frame {report['handback_frame']:.0f} (marker 'hand-back'), "
                     f"{report['keys_rebaked']} keys re-baked")
    for h in report["holders"]:
        if h["grasped_before"] and h["grasped_after"]:
            lines.append(f"Holder {h['holder']}: grasp {h['grasp_shift_s']:+.2f} s, palm "
                         f"{h['palm_speed_m_s_before']:.2f}->{h['palm_speed_m_s_after']:.2f} m/s, "
                         f"lost {h['energy_lost_j_before']:.2f}->{h['energy_lost_j_after']:.2f} J")
        elif not h["grasped_after"]:
            lines.append(f"Holder {h['holder']}: NOT grasped after the edit")
    if not report["all_holders_grasped"]:
        lines.append("The edit loses the row: the earlier bake is one undo (or Restore "
                     "Previous Bake) away")
    return lines
