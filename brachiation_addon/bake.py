"""Simulate and Bake: run the physics over the frame range, then key the result on the rig.

What a bake writes: 1 and 2 on the rig object's action, 3 in the scene's timeline, 4 as one object:

1. the motion, keyed per frame with bulk writes: ``location[0]``, ``location[2]`` (the shoulder
   x, z) and ``rotation_euler[1]`` (the trunk angle) of the rig object, and the hinge rotation
   of ``pose.bones["arm.L"]`` / ``["arm.R"]`` (the shoulder angles).  The shoulder is the rig's
   root, so the motion stays continuous as the grip passes from holder to holder;
2. the state outputs as F-curves ``brachiation.out.<channel>`` (channels.CHANNELS:
   E_K, E_P, D_gt, theta_h, alpha, gamma, joint angles, velocities, accelerations, torques);
3. timeline markers ``"grasp R->2"``, ``"release L->1"``, ``"miss R->2"`` at the event frames;
4. outside the action, the COM path curve (:mod:`.com_path`), redrawn from the baked motion
   (the one before stays as the previous COM path).

A controller that ``writes_torque_keys`` (mid, :mod:`.midlevel_bake`; high,
:mod:`.highlevel_bake`) also writes 5. the controller's
torques as the rig's torque F-curves (sparse Bezier keys with FREE handles, within the rig's
``mid.torque_tolerance_nm``), REPLACING the torque keys that were there (they stay in the
pre-bake stash, below), 6. the per-frame state as ``brachiation.out.state_code`` (legend
``channels.STATE_LEGEND``, shown by name as ``brachiation.out.state``) and 7. a timeline marker
per state transition (``SFD-U``, ``SFD-L``, ``SFU``, ``SBD``, ``SBU``, ``GRP``, ``HANG``).  Its
run stops at the last holder plus the settle time or at the end of the frame range, whichever
comes first; keys end at the frame it stopped at.  Only such controllers write torque keys.

Bookkeeping, so that a re-bake replaces ONLY what the previous bake wrote:
the action's custom property ``"brachiation_baked_channels"`` (JSON) lists the (data_path,
index) pairs the bake wrote into it (so the list travels with a stashed action), and
``rig.brachiation.baked_markers`` the (name, frame) markers of the last bake.  The torque
F-curves (``torque.TORQUE_GROUP``) are written only by those controllers.

A way back: before writing, the rig's current action is copied to ``<action>.before_bake``
(fake user, referenced by ``rig.brachiation.previous_action``; one copy, the latest).
:func:`restore_previous_bake` swaps it back in.  Operators add the undo step (one per bake).

Controllers are looked up in the registry (:mod:`.controllers`, one module each): a
controller's ``make_source`` gives the physics torque source for the run, and one that
``writes_torque_keys`` (mid, high) also bakes its curves.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import bpy
import numpy as np

from ..physics import kinematics as kin
from ..physics.simulator import SimulationDiverged, Simulator
from ..physics.trajectory import Event, Flight, Trajectory
from . import compat, controllers
from .com_path import update_com_path
from .bounds import check_run_size
from .errors import BrachiationError
from .fcurve_io import read_keys, write_bezier_keys, write_keys
from .channels import OUT_PATH
from .midlevel_bake import curve_in_frames, transition_markers
from .problem import Problem, frame_range, read_problem
from .channels import BY_NAME, output_values
from .properties import EVENT_FIELDS
from .rig import BONE_ARM, face, facing, motion_map, read_params, sync_proportions, torque_data_path
from . import handback_bake
from .torque import MID_TORQUE_KEYS, TORQUE_GROUP, controller_keys, key_rows

#: Energy lost at the shoulder stops (J, the summary's -energy_unaccounted_j) above which a bake
#: warns and the Results panel shows it (the bookkeeping's own residual stays under 1e-4 J).
STOP_LOSS_WARN_J = 0.05

MOTION_GROUP = "Brachiation Motion"
OUTPUT_GROUP = "Brachiation Outputs"




@dataclass
class BakeResult:
    """What :func:`simulate_and_bake` produced.

    ``frames`` (n,) holds the frame of each trajectory sample; ``summary`` is
    ``Trajectory.summary()`` plus ``controller`` and ``frame_start``/``frame_end``/``fps``;
    ``timings_s`` splits the time into ``physics`` and ``write``.
    """

    trajectory: Trajectory
    summary: Dict[str, object]
    frames: np.ndarray
    problem: Problem
    controller: str
    timings_s: Dict[str, float] = field(default_factory=dict)
    markers: List[Tuple[str, int]] = field(default_factory=list)
    #: Motion channels that held keys not written by a bake (the animator's); now baked over,
    #: the old keys are in ``rig.brachiation.previous_action``.
    overwritten: List[str] = field(default_factory=list)
    #: What the bake did besides writing keys that the animator should know (a shared action
    #: copied for the rig), for the operator's report.
    notes: List[str] = field(default_factory=list)
    #: The controller's torque source for the run (``Controller.make_source``'s result: None,
    #: a SampledTorque, a MidLevelRun, a HighLevelRun, ...).
    source: object = None

    @property
    def mid(self):
        """The mid-level run (torque curves, state labels, traverse statistics), else None."""
        return self.source if self.controller == "mid" else None

    @property
    def high(self):
        """The high-level run (``.result`` is the OptimiseResult), else None."""
        return self.source if self.controller == "high" else None


def event_frame(event: Event, frame_start: int, fps: float) -> int:
    """The (nearest) frame of a physics event."""
    return int(frame_start + round(event.time_s * fps))


def event_marker_name(event: Event, flights: Sequence[Flight] = ()) -> str:
    """``grasp R->2``, ``release L->1``, ``miss R->2``; a release into flight (no hand holding
    after it) is ``release L->1 (flight)``, the grasp that ends a flight ``grasp R->2 (catch)``,
    and the end of a run in a fall ``fall``."""
    if event.type == "fall":
        return "fall"
    name = f"{event.type} {event.hand}->{event.holder}"
    for f in flights:
        if event.type == "release" and abs(f.release_time_s - event.time_s) < 1e-9:
            return f"{name} (flight)"
        if (event.type == "grasp" and f.catch_time_s is not None
                and abs(f.catch_time_s - event.time_s) < 1e-9):
            return f"{name} (catch)"
    return name


# -- running -----------------------------------------------------------------------------------
def simulate(scene, rig, controller: str = "low") -> Tuple[Trajectory, Problem, np.ndarray]:
    """Run the physics for ``rig`` over its frame range; return (trajectory, problem, frames)."""
    return simulate_run(scene, rig, controller)[:3]


def baked_state_at(rig, problem: Problem, frame: int):
    """The physics state the last bake recorded at ``frame``, read back from the rig's baked
    channels: ``(qpos, qvel, time_s, holding_hand, holding_holder)``.  The shoulder's velocity
    is rebuilt from the angular rates (the holding palm is at rest).  BrachiationError names
    what is missing (no bake, the frame outside it, no hand holding there)."""
    baked = set(baked_channels(rig))

    def channel(path, index):
        fc = compat.find_fcurve(rig, path, index)
        if fc is None or not len(fc.keyframe_points) or (path, index) not in baked:
            raise BrachiationError(
                f"rig '{rig.name}' has no baked {path}[{index}] to resume from: bake first, "
                "then re-simulate from a frame of that bake")
        f = fc.keyframe_points[0].co[0], fc.keyframe_points[len(fc.keyframe_points) - 1].co[0]
        if not f[0] <= frame <= f[1]:
            raise BrachiationError(f"resume frame {frame} is outside the last bake (frames "
                                   f"{f[0]:.0f}..{f[1]:.0f})")
        return float(fc.evaluate(float(frame)))

    qpos = np.zeros(5)
    for path, index, col, sign in motion_map(rig):
        qpos[col] = sign * channel(path, index)
    rates = np.radians([channel(OUT_PATH + n, 0) for n in
                        ("trunk_rate_deg_s", "shoulder_L_rate_deg_s", "shoulder_R_rate_deg_s")])
    holder = int(round(channel(OUT_PATH + "holding_holder", 0)))
    if not 0 <= holder < problem.holders.count:
        raise BrachiationError(f"no hand holds a holder at frame {frame} of the last bake: "
                               "resume from a frame where the primate hangs from a holder")
    target = np.asarray(problem.holders.positions_m[holder], dtype=float)
    hand = min(("L", "R"), key=lambda h: float(np.hypot(*(kin.palm_pos(qpos, problem.params, h) - target))))
    qvel = kin.pinned_qvel(qpos, rates, problem.params, hand)
    # a frame's sample is the physics step nearest its time: resume at that step's time, so
    # that the torque curves line up with the state (a fraction of a step off drifts visibly)
    dt = problem.settings.timestep_s
    time_s = round((frame - problem.frame_start) / problem.fps / dt) * dt
    return qpos, qvel, time_s, hand, holder


def simulate_run(scene, rig, controller: str = "low", frame_end: Optional[int] = None,
                 source=None, progress=None, cancel=None, resume_frame: Optional[int] = None):
    """:func:`simulate` plus the torque source (a MidLevelRun for "mid", a HighLevelRun for
    "high").  ``frame_end`` (optional) ends the run earlier than the rig's frame range.
    ``source``: a torque source already made (e.g. a HighLevelRun the modal operator optimised
    in the background) instead of the controller's factory; ``progress`` / ``cancel`` are handed
    to a source that takes them (the high-level optimiser's callback and cancel flag).
    ``resume_frame``: start from the state the last bake recorded at that frame
    (:func:`baked_state_at`) instead of the start state; the run covers that frame to the end
    (``free`` and ``low`` only)."""
    ctrl = controllers.get(controller)
    problem = read_problem(scene, rig)
    if frame_end is not None and problem.frame_start < frame_end < problem.frame_end:
        problem = problem._replace(frame_end=int(frame_end))
    resume = None
    t_begin = 0.0
    if resume_frame is not None:
        resume_frame = int(resume_frame)
        if not ctrl.resumable:
            resumable = [c.name for c in controllers.controllers() if c.resumable]
            raise BrachiationError(f"re-simulating from a frame works with the "
                                   f"{' and '.join(resumable)} controllers, not {controller!r}")
        if not problem.frame_start <= resume_frame < problem.frame_end:
            raise BrachiationError(f"resume frame {resume_frame} must lie inside the frame range "
                                   f"{problem.frame_start}..{problem.frame_end}")
        if resume_frame > problem.frame_start:  # (at the first frame: the start state, as a bake)
            resume = baked_state_at(rig, problem, resume_frame)
            t_begin = resume[2]
    duration_s = (problem.frame_end - problem.frame_start) / problem.fps - t_begin
    dt = problem.settings.timestep_s
    check_run_size(resume_frame or problem.frame_start, problem.frame_end, problem.fps, dt,
                   f"rig '{rig.name}'")  # before any work (bounds.py; the spec is checked alike)
    nsteps = int(round(duration_s / dt))
    step_times_s = t_begin + np.arange(nsteps + 1) * dt
    torque = source if source is not None else ctrl.make_source(scene, rig, problem, step_times_s)
    if progress is not None and hasattr(torque, "progress"):
        torque.progress = progress
    if cancel is not None and hasattr(torque, "cancel"):
        torque.cancel = cancel
    try:
        if hasattr(torque, "run_bake"):
            traj = torque.run_bake(problem, duration_s, 1.0 / problem.fps)
        else:
            sim = Simulator(problem.params, problem.holders, problem.settings, problem.start)
            if resume is not None:
                try:
                    sim.resume(*resume)
                except ValueError as err:
                    raise BrachiationError(f"cannot resume from frame {resume_frame}: {err} "
                                           "(were holders moved since the bake?)") from None
            phase = 0.0 if resume is None else (resume_frame - problem.frame_start) / problem.fps - t_begin
            traj = sim.run(torque, duration_s, sample_dt_s=1.0 / problem.fps, sample_phase_s=phase)
    except SimulationDiverged as err:
        frame = problem.frame_start + err.time_s * problem.fps
        raise BrachiationError(f"{err} (frame {frame:.1f}); try a smaller timestep or "
                               "gentler torques") from None
    except ValueError as err:
        raise BrachiationError(str(err)) from None
    frames = problem.frame_start + np.rint(traj.time_s * problem.fps)
    return traj, problem, frames, torque


def simulate_and_bake(scene, rig, controller: str = "low",
                      frame_end: Optional[int] = None, source=None, progress=None,
                      cancel=None, resume_frame: Optional[int] = None) -> BakeResult:
    """Simulate ``rig`` in ``scene`` with ``controller`` ("free", "low", "mid" or "high") and
    bake the result (``frame_end``: stop before the rig's frame range ends; ``source``,
    ``progress``, ``cancel``: see :func:`simulate_run`).

    Raises BrachiationError (naming the problem) for bad input; then nothing is written.  A
    cancelled high-level run raises ``physics.optimise.OptimisationCancelled``, also before
    anything is written.

    ``resume_frame`` (``free`` / ``low``): re-simulate from the state the last bake recorded at
    that frame; the bake's keys and markers before it stay, those from it on are replaced, and
    the summary covers the re-simulated frames (``resumed_from_frame``).
    """
    ctrl = controllers.get(controller)
    t0 = time.perf_counter()
    traj, problem, frames, source = simulate_run(scene, rig, controller, frame_end, source,
                                                 progress, cancel, resume_frame)
    t1 = time.perf_counter()
    markers, overwritten, notes = bake_trajectory(
        scene, rig, traj, frames, problem, mid=source if ctrl.writes_torque_keys else None,
        keep_before_frame=resume_frame)
    t2 = time.perf_counter()
    summary = dict(traj.summary())
    summary.update(controller=controller, frame_start=problem.frame_start,
                   frame_end=int(frames[-1]), fps=problem.fps,
                   clip_frame_end=problem.frame_end)
    if resume_frame is not None:
        summary["resumed_from_frame"] = int(resume_frame)
    summary.update(ctrl.summary(source))
    _store_results(rig, summary, traj.events, problem, resume_frame)
    return BakeResult(trajectory=traj, summary=summary, frames=frames, problem=problem,
                      controller=controller, markers=markers, overwritten=overwritten, notes=notes,
                      timings_s={"physics": t1 - t0, "write": t2 - t1}, source=source)


def simulate_and_bake_combination(scene, rig, name: str = "mid-low",
                                  between: Optional[Callable] = None, progress=None,
                                  cancel=None, resume_frame: Optional[int] = None
                                  ) -> Tuple[BakeResult, BakeResult]:
    """The M-L (H-L) combination: bake the mid-level traverse (the high-level optimisation),
    call ``between(rig, first_result)`` (the animator's edits of the torque curves, e.g.
    ``refine.apply_refine``), then re-simulate with the low-level controller over the same
    frames and bake that.  Returns both results; the rig's pre-bake stash then holds the first
    bake (unedited curves).  ``progress`` / ``cancel`` go to the high-level optimiser.
    ``resume_frame``: the re-simulation starts there, from the first bake's state (keys before
    it are the first bake's), instead of from the start; ``"auto"``: at
    :func:`first_edited_frame` (the key before the first edit; no edit: from the start)."""
    if name not in controllers.COMBINATIONS:
        raise BrachiationError(f"unknown combination {name!r}; available: "
                               f"{', '.join(controllers.COMBINATIONS)}")
    first, second = controllers.COMBINATIONS[name]
    a = simulate_and_bake(scene, rig, first, progress=progress, cancel=cancel)
    if between is not None:
        between(rig, a)
    if resume_frame == "auto":  # from the key before the first edit (no edit: the whole replay)
        resume_frame = first_edited_frame(scene, rig)
    # (the hand-back may need longer than the first bake: a lost catch is pumped for again)
    end = None if second == "handback" else int(a.summary["frame_end"])
    b = simulate_and_bake(scene, rig, second, frame_end=end, resume_frame=resume_frame)
    return a, b


# -- writing -----------------------------------------------------------------------------------
def motion_channels(rig, traj: Trajectory) -> List[Tuple[str, int, str, np.ndarray]]:
    """(data_path, index, group, values per sample) for the rig's motion (:func:`rig.motion_map`)."""
    return [(path, index, path.split('"')[1] if path.startswith("pose.bones") else MOTION_GROUP,
             sign * traj.qpos[:, col]) for path, index, col, sign in motion_map(rig)]


def _own_action(rig) -> Optional[str]:
    """Make the rig's action its own before a bake writes into it.  An action shared with other
    users (a linked duplicate of the rig, an NLA strip, another object) would take the bake's
    keys for all of them: the rig gets a copy to write into instead, and the shared one is left
    as it was.  Returns a note for the operator's report, or None."""
    action = compat.action_of(rig)
    if action is None:
        return None
    users = action.users - int(action.use_fake_user)
    if users <= 1:
        return None
    copy = action.copy()
    copy.name = f"{action.name}.{rig.name}"
    copy.use_fake_user = False
    compat.assign_action(rig, copy)
    return (f"the rig's action '{action.name}' was shared ({users} users); the bake wrote into "
            f"'{copy.name}', a copy for '{rig.name}', and left '{action.name}' as it was")


def _stash_action(rig) -> None:
    action = compat.action_of(rig)
    s = rig.brachiation
    if action is None:
        return
    old = s.previous_action
    if old is not None and old != action:
        # Keep one stash: drop the older one unless something else still uses it.
        s.previous_action = None
        if old.users <= int(old.use_fake_user):
            bpy.data.actions.remove(old)
    copy = action.copy()
    copy.name = f"{action.name}.before_bake"
    copy.use_fake_user = True
    s.previous_action = copy


BAKED_CHANNELS_KEY = "brachiation_baked_channels"


def baked_channels(rig) -> List[Tuple[str, int]]:
    """The (data_path, index) pairs the last bake wrote into the rig's current action."""
    action = compat.action_of(rig)
    if action is None:
        return []
    return [(p, int(i)) for p, i in json.loads(action.get(BAKED_CHANNELS_KEY, "[]"))]


#: The torque F-curves' data paths: never removed or replaced as a bake's channels.
TORQUE_PATHS = frozenset(torque_data_path(h) for h in BONE_ARM)


def _previous_bake_before(scene, rig, frame: int):
    """The last bake's keys (per baked channel, torque curves aside) and markers before
    ``frame``: ``({(path, index): (frames, values)}, [(name, frame)])``."""
    kept = {}
    for path, index in baked_channels(rig):
        fc = compat.find_fcurve(rig, path, index)
        if path in TORQUE_PATHS or fc is None:
            continue
        f, v = read_keys(fc)
        before = f < frame - 0.5
        kept[(path, index)] = (f[before], v[before])
    previous = json.loads(rig.brachiation.baked_markers or "[]")
    markers = [(name, int(f)) for name, f in previous if int(f) < frame]
    return kept, markers


def _remove_previous_bake(scene, rig) -> None:
    s = rig.brachiation
    for path, index in baked_channels(rig):
        if path in TORQUE_PATHS:
            continue  # never, whatever the bookkeeping says
        fc = compat.find_fcurve(rig, path, index)
        if fc is not None:
            compat.remove_fcurve(rig, fc)
    previous = {(name, int(frame)) for name, frame in json.loads(s.baked_markers or "[]")}
    markers = scene.timeline_markers
    for m in [m for m in markers if (m.name, m.frame) in previous]:
        markers.remove(m)
    s.baked_markers = "[]"


def _first_changed_key(old: Optional[np.ndarray], fc) -> Optional[int]:
    """Index of the first key of ``fc`` that differs from the stored rows ``old`` (a key added
    or deleted counts at its place; modifiers or mute, and no stored rows, count from key 0);
    None when ``fc`` holds exactly the stored keys."""
    if old is None or (fc is not None and (fc.mute or len(fc.modifiers))):
        return 0
    new = key_rows(fc) if fc is not None else np.empty((0, 7))
    n = min(len(old), len(new))
    differ = np.flatnonzero(np.any(np.abs(old[:n] - new[:n]) > 1e-5, axis=1))
    if differ.size:
        return int(differ[0])
    return n if len(old) != len(new) else None


def has_controller_keys(rig) -> bool:
    """True when a mid- or high-level bake wrote the rig's torque curves (in its current action)."""
    action = compat.action_of(rig)
    return action is not None and bool(action.get(MID_TORQUE_KEYS))


def first_edited_frame(scene, rig) -> Optional[int]:
    """The frame from which the rig's torque curves differ from what the last mid- or
    high-level bake wrote, or None when they are as baked.  A Bezier segment depends on both
    its keys, so the curve (and the motion) stays the bake's up to the key BEFORE the first
    changed one: that key's frame (rounded down) is returned, or the clip's first frame when
    the first key changed.  Added, deleted, moved keys and changed handles or interpolation all
    count; a curve given modifiers or muted counts from its start.  BrachiationError when no
    mid- or high-level bake wrote the curves."""
    stored = controller_keys(rig)
    if not stored:
        raise BrachiationError(f"rig '{rig.name}': no mid- or high-level bake wrote its torque "
                               "curves; use Re-simulate Curves from Here at a frame you choose")
    first = int(frame_range(scene, rig)[0])
    frames = []
    for hand, old in stored.items():
        k = _first_changed_key(old, compat.find_fcurve(rig, torque_data_path(hand), 0))
        if k is not None:
            frames.append(float(first) if k == 0 else float(old[k - 1, 0]))
    return max(int(math.floor(min(frames))), first) if frames else None


def _write_mid_torque(rig, mid, problem: Problem, overwritten: List[str]) -> None:
    """Replace the torque F-curves with the mid-level run's fitted keys (after the stash).

    Keys that differ from what the last mid-level bake wrote (the animator's, or edited) are
    reported in ``overwritten``; they are in the stash.  Modifiers are removed and the curves
    unmuted, so that the low-level re-simulation replays exactly the baked keys."""
    action = compat.action_of(rig)
    previous = controller_keys(rig)
    rows = {}
    replaced = []
    for hand in mid.curves:
        path = torque_data_path(hand)
        existing = compat.find_fcurve(rig, path, 0)
        if existing is not None and len(existing.keyframe_points) and \
                _first_changed_key(previous.get(hand), existing) is not None:
            replaced.append(f"{path}[0]")
    if replaced:
        # The animator's (or edited) torque keys: besides the one-deep pre-bake stash, keep a
        # copy that later bakes never drop (replaced only by the next such copy).
        _backup_torque_action(rig, action)
        overwritten.extend(replaced)
    for hand, keys in mid.curves.items():
        path = torque_data_path(hand)
        fc = compat.ensure_fcurve(rig, path, 0, TORQUE_GROUP)
        for mod in list(fc.modifiers):
            fc.modifiers.remove(mod)
        fc.mute = False
        write_bezier_keys(fc, *curve_in_frames(keys, problem.frame_start, problem.fps))
        rows[hand] = key_rows(fc).tolist()
    compat.action_of(rig)[MID_TORQUE_KEYS] = json.dumps(rows)
    # a key-synchronous run (its keys are what the physics applied): remembered for the hand-back
    keyed = getattr(mid, "keyed", None)
    if keyed is not None:
        compat.action_of(rig)[handback_bake.TOKEN_KEY] = handback_bake.remember(
            keyed, {"settle_s": float(getattr(mid, "settle_s", 1.0))})
    elif handback_bake.TOKEN_KEY in compat.action_of(rig):
        del compat.action_of(rig)[handback_bake.TOKEN_KEY]


def _backup_torque_action(rig, action) -> None:
    """Copy ``action`` (holding torque keys a mid-level bake is about to replace) to
    ``<action>.torque_keys`` with a fake user, referenced by ``rig.brachiation.torque_backup``;
    the previous such copy is dropped unless something else uses it."""
    s = rig.brachiation
    old = s.torque_backup
    copy = action.copy()
    copy.name = f"{action.name}.torque_keys"
    copy.use_fake_user = True
    s.torque_backup = copy
    if old is not None and old.users <= int(old.use_fake_user):
        bpy.data.actions.remove(old)


def bake_trajectory(scene, rig, traj: Trajectory, frames: np.ndarray, problem: Problem,
                    mid=None, keep_before_frame: Optional[int] = None):
    """Key ``traj`` (sampled at ``frames``) on ``rig`` and add event markers; with ``mid``
    (a mid-level run) also its torque curves, state codes and state-transition markers.
    ``keep_before_frame``: the previous bake's keys and markers before that frame stay (a run
    resumed there); from it on they are replaced.

    Returns (markers written as (name, frame), channels whose non-bake keys were overwritten:
    those keys survive in the pre-bake stash, notes for the report: a shared action copied).
    """
    sync_proportions(scene, rig, problem.params)
    shared = _own_action(rig)
    _stash_action(rig)
    kept, kept_markers = ({}, []) if keep_before_frame is None else \
        _previous_bake_before(scene, rig, keep_before_frame)
    _remove_previous_bake(scene, rig)

    def merged(key, new_frames, new_values):
        old_f, old_v = kept.pop(key, (np.empty(0), np.empty(0)))
        return (np.concatenate([old_f, np.asarray(new_frames, dtype=float)]),
                np.concatenate([old_v, np.asarray(new_values, dtype=float)]), old_f.size > 0)
    face(rig, facing(rig))
    for bone in BONE_ARM.values():
        rig.pose.bones[bone].rotation_mode = 'XYZ'

    written: List[Tuple[str, int]] = []
    overwritten: List[str] = []
    if mid is not None:
        _write_mid_torque(rig, mid, problem, overwritten)
    for path, index, group, values in motion_channels(rig, traj):
        existing = compat.find_fcurve(rig, path, index)
        if existing is not None and len(existing.keyframe_points):
            overwritten.append(f"{path}[{index}]")  # the animator's keys (kept in the stash)
        fc = compat.ensure_fcurve(rig, path, index, group)
        f, v, _ = merged((path, index), frames, values)
        write_keys(fc, f, v, interpolation='LINEAR')
        written.append((path, index))
    labels = mid.sample_labels if mid is not None else None
    for name, values in output_values(traj, labels).items():
        values = np.asarray(values, dtype=float)
        ok = np.isfinite(values)
        f, v, had_old = merged((OUT_PATH + name, 0), frames[ok], values[ok])
        if not had_old and (not ok.any() or (name == "state_code" and not values.any())):
            continue
        fc = compat.ensure_fcurve(rig, OUT_PATH + name, 0, OUTPUT_GROUP)
        write_keys(fc, f, v, interpolation=BY_NAME[name].interpolation)
        written.append((OUT_PATH + name, 0))
    for (path, index), (f, v) in kept.items():  # baked before, not written now: keep the start
        fc = compat.ensure_fcurve(rig, path, index, OUTPUT_GROUP if path.startswith(OUT_PATH)
                                  else MOTION_GROUP)
        write_keys(fc, f, v, interpolation='LINEAR')
        written.append((path, index))

    markers = []
    for name, frame in kept_markers:
        scene.timeline_markers.new(name, frame=frame)
        markers.append((name, frame))
    for event in traj.events:
        name = event_marker_name(event, traj.flights or ())
        frame = event_frame(event, problem.frame_start, problem.fps)
        scene.timeline_markers.new(name, frame=frame)
        markers.append((name, frame))
    if mid is not None:
        for name, frame in transition_markers(mid.transitions, problem.frame_start, problem.fps):
            scene.timeline_markers.new(name, frame=frame)
            markers.append((name, frame))
    compat.action_of(rig)[BAKED_CHANNELS_KEY] = json.dumps(written)
    rig.brachiation.baked_markers = json.dumps(markers)
    update_com_path(rig, problem.params, previous="shift")
    rig.update_tag()
    return markers, overwritten, [shared] if shared else []


def _store_results(rig, summary: Dict[str, object], events: List[Event], problem: Problem,
                   resume_frame: Optional[int] = None) -> None:
    r = rig.brachiation.results
    kept = [] if resume_frame is None else [  # a resumed bake keeps the events before its frame
        {k: getattr(e, k) for k in EVENT_FIELDS} for e in r.events if e.frame < resume_frame]
    r.events.clear()
    for row in kept + [{"frame": event_frame(e, problem.frame_start, problem.fps),
                        "time_s": e.time_s, "kind": e.type, "hand": e.hand, "holder": e.holder,
                        "palm_speed_m_s": e.palm_speed_m_s,
                        "kinetic_energy_lost_j": e.kinetic_energy_lost_j} for e in events]:
        item = r.events.add()
        for k, v in row.items():
            setattr(item, k, v)
    r.active_event = -1
    r.has_results = True
    r.controller = str(summary.get("controller", ""))
    r.grasp_success = bool(summary["grasp_success"])
    r.holders_reached = len(summary["holders_reached"])
    d = summary.get("min_d_gt_m")
    r.min_d_gt_m = float(d) if d is not None and math.isfinite(d) else -1.0
    r.max_kinetic_energy_j = float(summary["max_kinetic_energy_j"])
    r.max_potential_energy_j = float(summary["max_potential_energy_j"])
    r.stop_loss_j = max(0.0, -float(summary.get("energy_unaccounted_j") or 0.0))
    reached = ", ".join(str(h) for h in summary["holders_reached"]) or "none"
    r.message = (f"{'grasp success' if r.grasp_success else 'no grasp of the target'}; "
                 f"holders reached: {reached}")
    r.baked_frame_end = int(summary.get("frame_end", 0))
    r.stop_reason = str(summary.get("stop_reason", ""))
    r.torque_key_count = int(summary.get("torque_keys", 0))
    r.torque_fit_error_nm = float(summary.get("torque_fit_error_nm", 0.0))
    pace = summary.get("mean_seconds_per_holder")
    r.seconds_per_holder = float(pace) if pace is not None else -1.0
    speed = summary.get("forward_speed_m_s")
    r.forward_speed_m_s = float(speed) if speed is not None else -1.0
    r.optimiser_message = str(summary.get("optimiser_message", ""))
    r.optimiser_wall_time_s = float(summary.get("optimiser_wall_time_s", 0.0))
    r.optimiser_evaluations = int(summary.get("optimiser_evaluations", 0))


def is_baked_channel(rig, data_path: str, index: int) -> bool:
    """True when the last bake wrote ``data_path[index]``."""
    return (data_path, index) in baked_channels(rig)


def restore_previous_bake(rig) -> None:
    """Swap the stashed pre-bake action (``previous_action``) back in; stash the current one.

    Raises BrachiationError when there is nothing to restore.
    """
    s = rig.brachiation
    old = s.previous_action
    if old is None:
        raise BrachiationError(f"rig '{rig.name}' has no action stashed before a bake")
    current = compat.action_of(rig)
    compat.assign_action(rig, None)
    compat.assign_action(rig, old)
    old.use_fake_user = False
    s.previous_action = current
    if current is not None:
        current.use_fake_user = True
    update_com_path(rig, read_params(rig), previous="swap")
    # The restored action carries its own channel bookkeeping; markers stay as they are.
