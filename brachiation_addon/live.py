"""Live: with ``rig.brachiation.live`` on, the timeline steps the physics and the rig's pose on
any frame is the simulation's at that frame (like the rigid body world's point cache).

* **Cache.** Per rig (by ``session_uid``) a :class:`physics.live.LiveRun`: the simulator's states
  per frame (qpos, qvel, time, grip, controller state) and checkpoints at the bake's chunk
  boundaries.  Playing forward fills it; scrubbing back reads it; a jump ahead simulates only
  the missing frames.  It reproduces *Simulate and Bake* exactly (same steps, same torques), so
  a frame's live pose is the bake's.  The ``free`` and ``low`` controllers run live (the torque
  F-curves drive ``low``), and so does ``mid``, the closed-loop controller, frame by frame
  (:class:`physics.live.LiveClosedLoop`: forward only, the controller object itself is the
  state; scrubbing back reads the cache; a change of its settings or the setup starts it over;
  its torque curves are written by Bake to Keys, as by its bake).  ``high`` (the optimiser) is
  not live (the panel says so); its result, baked, is edited live with ``low``.
* **Hand-back.** A ``mid`` rig whose torque keys come from a *Sparse Keys* (key-synchronous)
  bake -- its action holds the bake's token, ``handback_bake.TOKEN_KEY``, and the run is in
  memory or re-run and checked as *Re-simulate from First Edit* does (``HandbackRun.base``) --
  poses from a :class:`physics.live.LiveHandback` instead: unedited, the bake's own frames (its
  keys ARE that motion; the controller running live would be a different, dense run); once its
  torque keys are edited (values and handles: ``HandbackRun.edited``; added, deleted or moved
  keys are refused as by the operator, and shown as the error), the hand-back re-simulation
  (``physics.handback.resimulate``'s setup, run frame by frame): the bake's frames up to the
  resume key, the animator's curves (read as the low level reads them,
  ``handback_bake.animator_torques``), then the controller re-planning keys from the hand-back
  key, each planned key evaluated by Blender's F-curves as the operator evaluates it (a scratch
  curve made on the first planned key of an update and removed at its end: no bpy data is held
  between handler calls).  Equal to the operator's result to the bit in qpos and qvel
  (tests/blender/test_live_handback.py).  A further edit keeps the frames up to the first step
  it can change: the same resume key, the first step the animator's torques differ or the
  earlier hand-back; another resume key, the earlier one (the run restarts at its resume key's
  snapshot, so the frames from there up to the kept ones are simulated again and come out the
  same: at most the previous edit's stretch and what was planned after it).  After an edit, with
  the current frame in the animator's stretch, the depsgraph handler poses that frame at once
  from the open-loop rollout of the animator's torques (``LiveHandback.preview_qpos``: the
  run's frame to the bit, checked by bench/bench_live.py and tests/blender/test_live_handback.py)
  and the run itself (the controller shadowing the stretch) fills the cache on the debounce
  timer, or at the next frame change.
  A dense mid bake (no token) keeps the controller live, as the status line says
  (:func:`driven_by`, :data:`DRIVEN_BY_HANDBACK` for the hand-back's lines).
* **Handlers.** ``frame_change_post`` poses every live rig of the scene from its cache, after
  checking for edits (so a frame change after an edit always shows the edited result, also
  headless, where no timer and no ``depsgraph_update_post`` runs; there the frame handler
  evaluates an edit it finds before posing, since the frame change would evaluate it after the
  handler and a rig with baked motion keys would show its keys over the live pose).  ``depsgraph_update_post``
  (and ``undo_post`` / ``redo_post``) checks for edits and re-poses the current frame when
  something changed: at once when that is a short re-simulation, else debounced on a timer
  (:data:`DEBOUNCE_S`) so that a drag does not queue work.
  Nothing else invalidates: the check compares what the physics reads (the torque keys and
  handles, ``read_problem``'s physics inputs, the controller), so the handlers' own pose writes
  can never invalidate anything (no recursion).
* **Invalidation from the first affected frame.** A torque key edit is located by comparing key
  snapshots (co, handles, interpolation, easing; bulk ``foreach_get``): the curve is unchanged up
  to the key BEFORE the first changed one and from the key after the last changed one (AUTO
  handles reshape a key's neighbours, which then show up as changed), so only that window is
  re-sampled; the first step whose torque differs ends the valid frames
  (:meth:`LiveRun.set_plan`).  Muting, modifiers, extrapolation or a changed default torque
  re-sample the whole curve (the comparison still finds the first differing step).  Any change
  of the primate, simulation, start, frame range, controller or holders rebuilds the cache.
* **Ghost.** While a cache is being refilled after an edit, the COM path of the cache before the
  edit is drawn as the curve ``<rig> COM Path (live ghost)`` (:mod:`.com_path`'s drawing); it is
  removed once the new cache covers it, and when Live goes off.
* **Safety.** The frame and depsgraph handlers are installed only while some rig has Live on;
  ``load_post``, ``undo_post`` and ``redo_post`` (persistent, installed with the extension)
  re-install them after a file load or an undo step only if there are live rigs, and
  ``load_post`` removes stale ghosts.  ``unregister`` removes every
  handler.  A failed step keeps the frames before it; the error is shown in the panel
  (:func:`status`) and nothing more is computed until the input changes.
* **Bake to Keys** (:func:`bake_to_keys`): *Simulate and Bake* of the same controller (the same
  keys, output channels, markers and COM path as the sidebar's bake), checked against the
  cache; for the hand-back, *Re-simulate from First Edit*'s bake (``handback`` from the first
  edited frame: the same keys, ``brachiation.out.torque_*`` channels and markers, the
  ``hand-back`` marker with them; unedited, the bake written again); then Live turns off.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import BoolProperty

from ..physics import kinematics as kin
from ..physics.live import LiveClosedLoop, LiveHandback, LiveRun, frame_steps
from . import com_path, compat, controllers, handback_bake
from .bake import first_edited_frame, simulate_and_bake
from .errors import BrachiationError
from .midlevel_bake import FCurveEvaluator, RecordingController
from .problem import Problem, read_problem
from .properties import BrachiationRigSettings
from .rig import BONE_ARM, facing, is_rig, set_pose, torque_data_path
from .torque import sample_torque

#: The controllers Live can run: open loop (the torque is known before the run; edits of the
#: torque curves re-simulate from the first changed step) and the mid-level controller (closed
#: loop, running live frame by frame; a change of its settings or the setup starts it over).
OPEN_LOOP = ("free", "low")
CLOSED_LOOP = ("mid",)
LIVE_CONTROLLERS = OPEN_LOOP + CLOSED_LOOP
#: What the live pose follows, per controller (the sidebar's status line says it: a mid-level rig
#: without a Sparse Keys bake runs its controller, so edits of its torque curves do not show
#: until it is set to Low level; with one, see :data:`DRIVEN_BY_HANDBACK`).
DRIVEN_BY = {
    "free": "No torque: a free swing",
    "low": "The torque curves drive it",
    "mid": "The mid-level controller drives it; edited curves play with Low level",
}
#: ... and for a mid-level rig whose torque keys come from a Sparse Keys bake (the hand-back):
#: unedited, edited (the resume and hand-back frames filled in), edited up to the last key.
DRIVEN_BY_HANDBACK = {
    "bake": "The Sparse Keys bake (its keys are the motion); edits hand back to the controller",
    "edited": "Your edited curves from frame {resume}, then the mid-level controller from "
              "frame {handback}",
    "to_end": "Your edited curves from frame {resume} to the end (the last key is edited: no "
              "hand-back)",
}


def driven_by(rig) -> Optional[str]:
    """The sidebar's line saying what the live pose follows (None before a cache exists)."""
    st = _STATES.get(int(rig.session_uid))
    if st is None or st.run is None:
        return None
    if isinstance(st.run, LiveHandback):
        run, fs, fps = st.run, st.problem.frame_start, st.problem.fps
        if run.setup is None:
            return DRIVEN_BY_HANDBACK["bake"]
        resume = int(fs + round(run.resume_time_s * fps))
        if run.handback_time_s is None:
            return DRIVEN_BY_HANDBACK["to_end"].format(resume=resume)
        return DRIVEN_BY_HANDBACK["edited"].format(
            resume=resume, handback=int(fs + round(run.handback_time_s * fps)))
    line = DRIVEN_BY.get(st.controller)
    if st.controller == "mid" and st.handback_note:
        line = f"{line}; no hand-back: {st.handback_note}"
    return line
GHOST_TAG = "brachiation_live_ghost_of"   # custom property on the ghost curve: its rig's name
GHOST_SUFFIX = " COM Path (live ghost)"
GHOST_STYLE = (0.5 * com_path.BEVEL_DEPTH_M, (0.2, 0.6, 1.0, 1.0))


@dataclass
class _Live:
    """One rig's live state (not saved: rebuilt from the scene when needed)."""
    problem: Optional[Problem] = None
    controller: str = ""
    run: Optional[LiveRun] = None
    step_times_s: Optional[np.ndarray] = None
    raw_plan: Optional[np.ndarray] = None           # torques per step before clipping
    curves: Dict[str, tuple] = field(default_factory=dict)   # hand -> torque signature
    inputs: Optional[tuple] = None                  # _inputs_signature when problem was read
    controller_settings: Optional[tuple] = None     # the controller's settings group values
    error: Optional[str] = None                     # why there is no cache (bad input)
    ghost: Optional[np.ndarray] = None              # qpos (n, 5) of the cache before an edit
    ghost_params: object = None
    invalidations: int = 0                          # edits seen (for tests and the bench)
    token: Optional[str] = None                     # the Sparse Keys bake's token (hand-back)
    evaluator: object = None                        # _LazyEvaluator of the hand-back's planning
    handback_note: Optional[str] = None             # why a mid rig with a token runs its controller


_STATES: Dict[int, _Live] = {}


# -- torque signatures -------------------------------------------------------------------------
def _key_rows(fc) -> np.ndarray:
    """(n, 8) per key: frame, value, left handle (x, y), right handle (x, y), interpolation,
    easing: everything a key contributes to the curve's evaluation between keys."""
    kp = fc.keyframe_points
    n = len(kp)
    out = np.empty((n, 8), dtype=np.float64)
    for prop, cols in (("co", slice(0, 2)), ("handle_left", slice(2, 4)),
                       ("handle_right", slice(4, 6))):
        buf = np.empty(2 * n, dtype=np.float32)
        kp.foreach_get(prop, buf)
        out[:, cols] = buf.reshape(n, 2)
    for prop, col in (("interpolation", 6), ("easing", 7)):
        buf = np.empty(n, dtype=np.int32)
        kp.foreach_get(prop, buf)
        out[:, col] = buf
    return out


def _modifier_signature(mod) -> tuple:
    values = []
    for prop in mod.bl_rna.properties:
        if prop.type in {'BOOLEAN', 'INT', 'FLOAT', 'ENUM'} and prop.identifier != "rna_type":
            value = getattr(mod, prop.identifier)
            values.append(tuple(value) if getattr(prop, "is_array", False) else value)
    return tuple(values)


def _torque_signature(rig, hand: str) -> tuple:
    """What the ``hand`` shoulder's torque depends on: ``(curve-wide settings, key rows)``."""
    fc = compat.find_fcurve(rig, torque_data_path(hand), 0)
    default = float(rig.pose.bones[BONE_ARM[hand]].brachiation.torque_nm)
    if fc is None:
        return (("none", default), None)
    overall = (fc.mute, fc.extrapolation, tuple(_modifier_signature(m) for m in fc.modifiers),
               default if fc.mute else None)
    return (overall, _key_rows(fc))


def _changed_window(old: tuple, new: tuple) -> Optional[Tuple[float, float]]:
    """The frames ``(lo, hi)`` outside which the curve is unchanged (infinite ends: unbounded),
    or None when nothing changed."""
    if old[0] != new[0] or old[1] is None or new[1] is None:
        return None if old[0] == new[0] and old[1] is None and new[1] is None else (-np.inf, np.inf)
    a, b = old[1], new[1]
    if a.shape == b.shape and np.array_equal(a, b):
        return None
    n = min(len(a), len(b))
    same = np.all(a[:n] == b[:n], axis=1)
    first = int(np.argmin(same)) if not same.all() else n
    same_end = np.all(a[len(a) - n:][::-1] == b[len(b) - n:][::-1], axis=1)
    tail = int(np.argmin(same_end)) if not same_end.all() else n
    tail = min(tail, len(b) - first, len(a) - first)   # the two ends must not overlap
    lo = -np.inf if first == 0 else float(b[first - 1, 0])       # the key before the first change
    last_same = len(b) - tail                                     # the key after the last change
    hi = np.inf if tail == 0 else float(b[last_same, 0])
    return lo, hi


# -- the physics inputs, cheaply ---------------------------------------------------------------
_GROUP_PROPS: Dict[type, Tuple[Tuple[str, ...], Tuple[str, ...], Tuple[str, ...]]] = {}


def _group_values(group) -> tuple:
    """Every setting of a PropertyGroup (generic: a setting added later is included); arrays as
    tuples, pointers by identity."""
    cls = type(group)
    names = _GROUP_PROPS.get(cls)
    if names is None:
        props = [p for p in group.bl_rna.properties if p.identifier != "rna_type"]
        names = _GROUP_PROPS[cls] = (
            tuple(p.identifier for p in props if p.type != 'POINTER' and not getattr(p, "is_array", False)),
            tuple(p.identifier for p in props if p.type != 'POINTER' and getattr(p, "is_array", False)),
            tuple(p.identifier for p in props if p.type == 'POINTER'))
    plain, arrays, pointers = names
    out = [getattr(group, n) for n in plain]
    out += [tuple(getattr(group, n)) for n in arrays]
    for n in pointers:
        value = getattr(group, n)
        out.append(("ID", value.name, int(value.session_uid)) if isinstance(value, bpy.types.ID)
                   else None if value is None else _group_values(value))
    return tuple(out)


def _inputs_signature(scene, rig) -> tuple:
    """Everything :func:`problem.read_problem` reads (a change of any of it means reading the
    problem again), at a fraction of its cost: the rig's primate, simulation and start settings
    (every property), frame range and rate, controller, transform checks (parent, scale, which
    way it faces; not the location and trunk angle Live writes), bones, and every holder's
    identity, position and radius."""
    s = rig.brachiation
    try:
        facing_ = facing(rig)
    except BrachiationError as err:
        facing_ = str(err)
    holders = tuple((int(o.session_uid), o.name, o.parent is None,
                     tuple(o.matrix_basis.translation if o.parent is None else o.matrix_world.translation),
                     o.brachiation_holder.radius_m)
                    for o in scene.objects if o.brachiation_holder.is_holder)
    return (scene.name, rig.name, scene.objects.get(rig.name) == rig, scene.render.fps,
            scene.render.fps_base, scene.frame_start, scene.frame_end, s.use_scene_range,
            s.frame_start, s.frame_end, s.controller, rig.parent is None, tuple(rig.scale),
            facing_, tuple(rig.pose.bones.keys()), _group_values(s.primate), _group_values(s.sim),
            _group_values(s.start), _controller_settings(rig), holders)


def _controller_settings(rig) -> Optional[tuple]:
    group = getattr(rig.brachiation, rig.brachiation.controller, None)
    return _group_values(group) if isinstance(group, bpy.types.PropertyGroup) else None


# -- building and checking the cache ----------------------------------------------------------
def _make_plan(scene, rig, problem: Problem, controller: str, step_times_s) -> np.ndarray:
    source = controllers.get(controller).make_source(scene, rig, problem, step_times_s)
    if source is None:
        return np.zeros((step_times_s.size, 2))
    return np.asarray(source.at(step_times_s), dtype=float)


def _build(scene, rig, st: _Live, problem: Problem, controller: str) -> None:
    _keep_ghost(st)
    _drop_run(st)
    st.problem, st.controller, st.error = problem, controller, None
    st.run = None
    st.curves = {h: _torque_signature(rig, h) for h in BONE_ARM}
    st.controller_settings = _controller_settings(rig)
    st.token = handback_bake.token_of(rig) if controller == "mid" else None
    st.evaluator = st.handback_note = None
    n_frames = problem.frame_end - problem.frame_start
    nsteps, _ = frame_steps(n_frames, problem.fps, problem.settings.timestep_s)
    st.step_times_s = np.arange(nsteps + 1) * problem.settings.timestep_s
    if controller in CLOSED_LOOP:
        st.raw_plan = None
        if st.token:
            try:
                st.run = _handback_run(scene, rig, st, problem, n_frames)
                return
            except _NoHandback as err:   # (the bake is gone: the controller, as without one)
                st.handback_note = str(err)
        st.run = _closed_loop_run(scene, rig, problem, controller, n_frames, st.step_times_s)
        return
    st.raw_plan = _make_plan(scene, rig, problem, controller, st.step_times_s)
    st.run = LiveRun(problem.params, problem.holders, problem.settings, problem.start, n_frames,
                     problem.fps, st.raw_plan)


def _closed_loop_run(scene, rig, problem: Problem, controller: str, n_frames: int, step_times_s):
    """The mid-level controller live: the bake's controller (``MidLevelRun.run_bake``: the same
    controller class, settings and stop test as ``physics.traverse.run_traverse``)."""
    source = controllers.get(controller).make_source(scene, rig, problem, step_times_s)
    try:
        source.mid.check_against(problem.params)
    except ValueError as err:
        raise BrachiationError(f"mid-level settings: {err}") from None
    ctrl = RecordingController(problem.params, problem.holders, source.mid, problem.settings)
    settle_s = source.settle_s
    done_at = [None]

    def stop(sim, time_s):  # run_traverse's stop test, on the continuous run's clock
        if ctrl.failure is not None:
            return True
        if ctrl.done or sim.target is None:
            if done_at[0] is None:
                done_at[0] = time_s
            return time_s - done_at[0] >= settle_s
        return False
    return LiveClosedLoop(problem.params, problem.holders, problem.settings, problem.start,
                          n_frames, problem.fps, ctrl, stop)


class _NoHandback(Exception):
    """The rig's Sparse Keys bake cannot be found nor reproduced."""


class _LazyEvaluator:
    """The hand-back's planned keys evaluated as Blender's F-curves (``FCurveEvaluator``, as
    *Re-simulate from First Edit* evaluates them), its scratch curve made on first use and
    removed after each live update (:func:`_close_evaluator`): no bpy data is held between
    handler calls (an undo step would invalidate it)."""

    def __init__(self, frame_start: int, fps: float):
        self.frame_start, self.fps = frame_start, fps
        self.ev = None

    def __call__(self, keys, times_s):
        if self.ev is None:
            self.ev = FCurveEvaluator(self.frame_start, self.fps)
        return self.ev(keys, times_s)

    def close(self) -> None:
        if self.ev is not None:
            ev, self.ev = self.ev, None
            ev.close()


def _close_evaluator(st: _Live) -> None:
    if st.evaluator is not None:
        st.evaluator.close()


def _drop_run(st: _Live, data_valid: bool = True) -> None:
    """Before the cache is replaced or dropped: the hand-back's scratch curve and rollout
    threads released (``data_valid`` False after a file load or on unregister: the scratch
    curve's ID data is not touched, only forgotten)."""
    if data_valid:
        _close_evaluator(st)
    elif st.evaluator is not None:
        st.evaluator.ev = None
    if isinstance(st.run, LiveHandback):
        st.run.close()


def _forget_all() -> None:
    """Every rig's live state dropped (after a file load, on unregister)."""
    for st in _STATES.values():
        _drop_run(st, data_valid=False)
    _STATES.clear()


def _handback_run(scene, rig, st: _Live, problem: Problem, n_frames: int) -> LiveHandback:
    """The live cache of the rig's Sparse Keys bake (the one *Re-simulate from First Edit* hands
    back from: ``HandbackRun.base``, re-run when not in memory) with the rig's edits applied."""
    hb = _handback_source(scene, rig, problem)
    try:
        base, meta = hb.base(problem)
    except BrachiationError as err:
        raise _NoHandback(str(err)) from None
    st.evaluator = _LazyEvaluator(problem.frame_start, problem.fps)
    try:
        run = LiveHandback(base, problem.params, problem.holders, problem.settings, problem.start,
                           n_frames, problem.fps, settle_s=float(meta.get("settle_s", 1.0)),
                           evaluator=st.evaluator)
    except ValueError as err:
        raise _NoHandback(str(err)) from None
    _set_edit(st, run, hb.edited(problem, base), rig)
    return run


def _set_edit(st: _Live, run: LiveHandback, edited, rig) -> Optional[int]:
    """``run.set_edit`` with the rig's curves as the low level reads them (a ValueError of the
    physics becomes the panel's error)."""
    problem = st.problem
    try:
        return run.set_edit(edited, handback_bake.animator_torques(rig, problem.frame_start, problem.fps))
    except ValueError as err:
        raise BrachiationError(f"hand-back: {err}") from None
    finally:
        _close_evaluator(st)


def _handback_source(scene, rig, problem: Problem):
    """The HandbackRun of *Re-simulate from First Edit* for ``rig`` (made per use: it holds bpy
    references, which an undo step invalidates)."""
    return controllers.get("handback").make_source(scene, rig, problem, None)


def _rehandback(scene, rig, st: _Live) -> bool:
    """The torque curves changed: hand the new edit to the cache (it keeps the frames up to the
    first it can change); True when the cache was invalidated.  BrachiationError for an edit
    the hand-back does not take (keys added, deleted, moved; a muted curve, modifiers)."""
    new = {h: _torque_signature(rig, h) for h in BONE_ARM}
    if all(_changed_window(st.curves[h], new[h]) is None for h in BONE_ARM):
        return False
    st.curves = new
    run, problem = st.run, st.problem
    edited = _handback_source(scene, rig, problem).edited(problem, run.bake)
    old_valid = run.valid
    old_qpos = run.qpos[:old_valid].copy()
    first = _set_edit(st, run, edited, rig)
    if first is None:
        return False
    if run.valid < old_valid:
        _keep_ghost(st, old_qpos)
    st.invalidations += 1
    return True


def _keep_ghost(st: _Live, qpos: Optional[np.ndarray] = None) -> None:
    """Remember the cache about to be invalidated (``qpos``: its valid frames; default: the
    current cache's) as the ghost, unless a ghost of an earlier, fuller cache is still waiting
    to be covered."""
    if qpos is None:
        if st.run is None:
            return
        qpos = st.run.qpos[:st.run.valid]
    if len(qpos) < 2 or (st.ghost is not None and len(st.ghost) >= len(qpos)):
        return
    st.ghost = np.array(qpos, copy=True)
    st.ghost_params = st.problem.params


def _retorque(scene, rig, st: _Live) -> bool:
    """Re-sample the torque where the curves changed; True when the cache was invalidated."""
    new = {h: _torque_signature(rig, h) for h in BONE_ARM}
    windows = [w for h in BONE_ARM if (w := _changed_window(st.curves[h], new[h])) is not None]
    if not windows:
        return False
    problem = st.problem
    lo = min(w[0] for w in windows)
    hi = max(w[1] for w in windows)
    frames = problem.frame_start + st.step_times_s * problem.fps
    pick = np.flatnonzero((frames >= lo) & (frames <= hi))
    if st.controller == "low" and pick.size:
        part = sample_torque(rig, st.step_times_s[pick], problem.frame_start, problem.fps)
        st.raw_plan[pick] = part.torques_nm
    st.curves = new
    run = st.run
    old_valid = run.valid
    old_qpos = run.qpos[:old_valid].copy()
    if run.set_plan(st.raw_plan) is None:
        return False
    if run.valid < old_valid:
        _keep_ghost(st, old_qpos)
    st.invalidations += 1
    return True


def sync(scene, rig) -> _Live:
    """Bring ``rig``'s live cache up to date with the scene (build it, rebuild it after a change
    of the physics inputs, invalidate from the first changed torque step); returns the state."""
    uid = int(rig.session_uid)
    st = _STATES.get(uid)
    if st is None:
        st = _STATES[uid] = _Live()
    controller = rig.brachiation.controller
    try:
        if controller not in LIVE_CONTROLLERS:
            raise BrachiationError(
                f"Live runs the {', '.join(LIVE_CONTROLLERS)} controllers, not {controller!r}: "
                "bake it, then switch to Low level to edit its torque curves live")
        inputs = _inputs_signature(scene, rig)
        token = handback_bake.token_of(rig) if controller == "mid" else None
        if st.run is not None and inputs == st.inputs and token == st.token:
            _retorque_any(scene, rig, st)
            return st
        problem = read_problem(scene, rig)
        st.inputs = inputs
        if st.run is None or st.problem != problem or st.controller != controller or \
                st.controller_settings != _controller_settings(rig) or token != st.token:
            if st.run is not None:
                st.invalidations += 1
            _build(scene, rig, st, problem, controller)
        else:
            _retorque_any(scene, rig, st)
    except BrachiationError as err:
        _keep_ghost(st)
        _drop_run(st)
        st.run, st.problem, st.error, st.inputs = None, None, str(err), None
    return st


def _retorque_any(scene, rig, st: _Live) -> None:
    """The torque curves' edits reach the cache: open loop (re-sampled), the hand-back (a new
    edit); the closed-loop controller does not read them."""
    if st.controller in OPEN_LOOP:
        _retorque(scene, rig, st)
    elif isinstance(st.run, LiveHandback):
        _rehandback(scene, rig, st)


def frame_index(st: _Live, frame: int) -> int:
    """The cache index of scene frame ``frame`` (clamped to the clip)."""
    n = st.run.steps.size - 1
    return min(max(int(frame) - st.problem.frame_start, 0), n)


def pose_frame(scene, rig, frame: Optional[int] = None, depsgraph=None) -> bool:
    """Sync the cache, simulate what is missing up to ``frame`` (default: the current frame) and
    pose the rig there.  False when there is no valid state for that frame (an error: the rig is
    posed at the last good frame).  ``depsgraph`` (the frame handler's): headless, an edit this
    call found is evaluated first (see :func:`on_frame_change`)."""
    old = _STATES.get(int(rig.session_uid))
    before = None if old is None else (old.invalidations, old.run is None)
    st = sync(scene, rig)
    if st.run is None:
        return False
    if depsgraph is not None and bpy.app.background and (st.invalidations, False) != before:
        depsgraph.update()
    frame = scene.frame_current if frame is None else frame
    j = frame_index(st, frame)
    try:
        ok = st.run.ensure(j)
    finally:
        _close_evaluator(st)
    j = min(j, st.run.valid - 1)   # (a failed step, or a mid-level run that ended: its last frame)
    set_pose(rig, st.run.qpos[j])
    _update_ghost(rig, st)
    return ok


# -- the ghost ---------------------------------------------------------------------------------
def _ghost_object(rig):
    for obj in bpy.data.objects:
        if obj.get(GHOST_TAG) == rig.name:
            return obj
    return None


def remove_ghost(rig) -> None:
    obj = _ghost_object(rig)
    if obj is not None:
        curve = obj.data
        bpy.data.objects.remove(obj)
        if curve is not None and curve.users == 0:
            bpy.data.curves.remove(curve)
    st = _STATES.get(int(rig.session_uid))
    if st is not None:
        st.ghost = None


def _update_ghost(rig, st: _Live) -> None:
    """Draw the ghost while the new cache has not caught up with it; remove it after."""
    if st.ghost is None:
        return
    run = st.run
    if run is not None and (run.valid >= len(st.ghost) or run.complete):
        remove_ghost(rig)
        return
    obj = _ghost_object(rig)
    if obj is not None and obj.get("brachiation_ghost_frames") == len(st.ghost):
        return  # already drawn
    com = kin.com_pos(st.ghost, st.ghost_params)
    points = np.stack([facing(rig) * com[:, 0], np.full(len(com), float(rig.location[1])),
                       com[:, 1]], axis=1)
    obj = com_path.draw_points(rig, obj, f"{rig.name}{GHOST_SUFFIX}", points, *GHOST_STYLE)
    obj[GHOST_TAG] = rig.name
    obj["brachiation_ghost_frames"] = len(st.ghost)


# -- status for the panel ----------------------------------------------------------------------
def status(rig) -> Tuple[str, Optional[str]]:
    """``(line, error)`` for the sidebar: how much is cached, and the error (None when fine)."""
    st = _STATES.get(int(rig.session_uid))
    if st is None:
        return "Live: not computed yet", None
    if st.run is None:
        return "Live: stopped", st.error
    run = st.run
    line = f"Live: {run.valid} of {run.steps.size} frames cached"
    if run.error is not None:
        frame = st.problem.frame_start + (run.error_frame or run.valid)
        return line, f"{run.error} (frame {frame}); the frames before stay; fix the input"
    return line, None


def cached_qpos(rig) -> Optional[np.ndarray]:
    """The valid cached qpos (n, 5) of ``rig``, from the clip's first frame, or None."""
    st = _STATES.get(int(rig.session_uid))
    if st is None or st.run is None:
        return None
    return st.run.qpos[:st.run.valid].copy()


def state_of(rig) -> Optional[_Live]:
    return _STATES.get(int(rig.session_uid))


# -- handlers ----------------------------------------------------------------------------------
def _live_rigs(scene) -> List["bpy.types.Object"]:
    return [o for o in scene.objects if is_rig(o) and o.brachiation.live]


def _forget_dead() -> None:
    alive = {int(o.session_uid) for o in bpy.data.objects if is_rig(o) and o.brachiation.live}
    for uid in [u for u in _STATES if u not in alive]:
        _drop_run(_STATES.pop(uid))


def on_frame_change(scene, depsgraph=None) -> None:
    """Pose every live rig.  Headless (no event loop evaluates an edit when it is made), a frame
    change right after an edit of a rig's curves would evaluate that edit in the same
    frame_set's second pass, after this handler, and a rig with baked motion keys (a Sparse Keys
    bake's) would show its keys instead of the live pose: the edit is evaluated first."""
    for rig in _live_rigs(scene):
        pose_frame(scene, rig, depsgraph=depsgraph)


#: After an edit the depsgraph handler re-poses the current frame at once when that takes at
#: most this many physics steps; a longer re-simulation (the current frame far after the edit)
#: waits :data:`DEBOUNCE_S` for the edit (a drag) to pause, on a timer.  An edit of a hand-back's
#: curves with the current frame in the animator's stretch poses that frame at once from the
#: open-loop preview (:func:`_pose_preview`) and leaves the run to the timer too.  Either way a
#: frame change re-simulates whatever is still missing, so correctness never waits for the timer.
IMMEDIATE_STEPS = 500
DEBOUNCE_S = 0.15
_PENDING: Dict[int, str] = {}   # rig session_uid -> scene name, re-pose waiting for the timer


def on_depsgraph_update(scene, _depsgraph=None) -> None:
    _check_edits(scene, debounce=True)


def _check_edits(scene, debounce: bool) -> None:
    for rig in _live_rigs(scene):
        st = _STATES.get(int(rig.session_uid))
        before = None if st is None else (st.invalidations, st.run is None, st.error)
        st = sync(scene, rig)
        if (st.invalidations, st.run is None, st.error) == before:
            continue
        if debounce and st.run is not None and _steps_missing(scene, st) and _pose_preview(scene, rig, st):
            _defer(scene, rig)        # (the run itself fills the cache on the timer)
        elif debounce and st.run is not None and _steps_missing(scene, st) > IMMEDIATE_STEPS:
            _defer(scene, rig)
        else:
            pose_frame(scene, rig)


def _defer(scene, rig) -> None:
    """Pose ``rig`` from its run on the debounce timer."""
    _PENDING[int(rig.session_uid)] = scene.name
    if not bpy.app.timers.is_registered(_debounced_pose):
        bpy.app.timers.register(_debounced_pose, first_interval=DEBOUNCE_S)


def _pose_preview(scene, rig, st: _Live) -> bool:
    """After an edit of a hand-back's curves, pose the current frame at once from the open-loop
    preview of the animator's stretch (``LiveHandback.preview_qpos``: the run's frame, bit for
    bit, unless the controller's stop test ends the run inside the stretch); True when it did.
    The run (the controller shadowing the stretch, its planning after) then fills the cache on
    the debounce timer, which poses the frame again from the cache."""
    if not isinstance(st.run, LiveHandback):
        return False
    qpos = st.run.preview_qpos(frame_index(st, scene.frame_current))
    if qpos is None:
        return False
    set_pose(rig, qpos)
    _update_ghost(rig, st)
    return True


def _steps_missing(scene, st: _Live) -> int:
    """Physics steps to simulate before the current frame can be posed."""
    run = st.run
    j = frame_index(st, scene.frame_current)
    return 0 if j < run.valid else int(run.steps[j] - run.frontier_step)


def _debounced_pose() -> None:
    """The timer: pose the rigs whose re-simulation was deferred (once; returns None)."""
    pending = dict(_PENDING)
    _PENDING.clear()
    for uid, scene_name in pending.items():
        scene = bpy.data.scenes.get(scene_name)
        rig = next((o for o in scene.objects if int(o.session_uid) == uid), None) if scene else None
        if rig is not None and is_rig(rig) and rig.brachiation.live:
            pose_frame(scene, rig)
    return None


@persistent
def on_undo_redo(scene, _depsgraph=None) -> None:
    """Undo / redo (installed with the extension: an undo step can turn Live on or off without
    the toggle's update): install or remove the live handlers as the restored data says, and
    re-pose the current frame at once (one discrete step, nothing to debounce)."""
    _forget_dead()
    if not any_live():
        uninstall()
        return
    install()
    _check_edits(bpy.context.scene if scene is None else scene, debounce=False)


#: Installed while some rig has Live on.
_HANDLERS = (("frame_change_post", on_frame_change), ("depsgraph_update_post", on_depsgraph_update))


def handlers_installed() -> List[str]:
    """The handler lists holding one of Live's handlers (for tests and the panel)."""
    out = []
    for name, fn in _HANDLERS + _base_handlers():
        if any(getattr(h, "__name__", "") == fn.__name__ and getattr(h, "__module__", "") == fn.__module__
               for h in getattr(bpy.app.handlers, name)):
            out.append(name)
    return out


def install() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        if fn not in lst:
            lst.append(fn)


def uninstall() -> None:
    for name, fn in _HANDLERS:
        lst = getattr(bpy.app.handlers, name)
        while fn in lst:
            lst.remove(fn)
    _PENDING.clear()
    if bpy.app.timers.is_registered(_debounced_pose):
        bpy.app.timers.unregister(_debounced_pose)


def any_live() -> bool:
    return any(is_rig(o) and o.brachiation.live for o in bpy.data.objects)


def _base_handlers():
    """Installed with the extension (persistent): file load, undo, redo."""
    return (("load_post", on_load_post), ("undo_post", on_undo_redo), ("redo_post", on_undo_redo))


#: The handler lists :func:`handlers_installed` names while no rig is live.
BASE_HANDLERS = ["load_post", "undo_post", "redo_post"]


@persistent
def on_load_post(*_args) -> None:
    """After a file load: forget every cache, remove saved ghosts, install the live handlers
    only when the file has rigs with Live on."""
    _forget_all()
    for obj in [o for o in bpy.data.objects if o.get(GHOST_TAG) is not None]:
        curve = obj.data
        bpy.data.objects.remove(obj)
        if curve is not None and curve.users == 0:
            bpy.data.curves.remove(curve)
    if any_live():
        install()
    else:
        uninstall()


def _on_toggle(self, context) -> None:
    rig = self.id_data
    if self.live:
        install()
        scene = context.scene if context is not None and context.scene is not None else None
        if scene is not None and scene.objects.get(rig.name) == rig:
            pose_frame(scene, rig)
    else:
        st = _STATES.pop(int(rig.session_uid), None)
        if st is not None:
            _drop_run(st)
        remove_ghost(rig)
        if not any_live():
            uninstall()


def set_live(rig, on: bool) -> None:
    """Turn Live on or off for ``rig`` (as the sidebar toggle does)."""
    rig.brachiation.live = bool(on)


# -- Bake to Keys ------------------------------------------------------------------------------
def bake_to_keys(scene, rig):
    """*Simulate and Bake* the live controller (the same keys, output channels, markers and COM
    path as the sidebar's bake), then turn Live off.  Returns ``(BakeResult, max difference)``:
    the largest |qpos| difference between the bake and the live cache over the clip (0 when the
    cache is the bake, as it should be).  BrachiationError (nothing written) when the input is
    bad or the simulation fails."""
    st = sync(scene, rig)
    if st.run is None:
        raise BrachiationError(st.error or f"rig '{rig.name}': nothing to bake")
    try:
        st.run.ensure(st.run.steps.size - 1)
    finally:
        _close_evaluator(st)
    if st.run.error is not None:
        raise BrachiationError(status(rig)[1])
    if isinstance(st.run, LiveHandback):
        # what Re-simulate from First Edit writes (the same call); unedited, the bake again
        run = st.run
        resume = first_edited_frame(scene, rig) if run.setup is not None else None
        result = simulate_and_bake(scene, rig, controller="handback", resume_frame=resume)
    else:
        run = st.run
        result = simulate_and_bake(scene, rig, controller=st.controller)
    j = np.rint(result.frames - st.problem.frame_start).astype(int)
    ok = (j >= 0) & (j < run.valid)
    diff = float(np.abs(result.trajectory.qpos[ok] - run.qpos[j[ok]]).max()) if ok.any() else 0.0
    set_live(rig, False)
    return result, diff


# -- registration ------------------------------------------------------------------------------
def register() -> None:
    BrachiationRigSettings.live = BoolProperty(
        name="Live", default=False, update=_on_toggle,
        description="Step the physics with the timeline: the rig's pose on every frame is the "
                    "simulation's (free, low and mid level), re-simulated from the first frame an "
                    "edit of the torque curves or the setup affects")
    for name, fn in _base_handlers():
        lst = getattr(bpy.app.handlers, name)
        if fn not in lst:
            lst.append(fn)
    if any_live():
        install()


def unregister() -> None:
    uninstall()
    for name, fn in _base_handlers():
        lst = getattr(bpy.app.handlers, name)
        while fn in lst:
            lst.remove(fn)
    _forget_all()
    del BrachiationRigSettings.live
