"""A per-frame cache of an open-loop run that is, frame for frame, the run a bake makes.

The Live mode (brachiation_addon/live.py) poses the rig from simulator states cached per frame.
For the live pose to equal a bake's (``Simulator.run`` over the whole clip with a
``SampledTorque`` sampled on the step grid, ``sample_dt_s = 1 / fps``) to the last bit, the
cache steps the SAME arithmetic: ``Simulator.run`` feeds open-loop torques to MuJoCo's
``rollout`` in chunks of ``simulator.ROLLOUT_CHUNK`` steps, each chunk starting from the
constraint-solver warm start the step before left, and a grasp ends a chunk (the next one starts
right after it).  The chunking and the warm start change the solver's answer within its
tolerance and the swing amplifies that
(chunk boundaries 237 steps apart instead of 250 leave the 10 s clip 1e-6 m off; measured
while writing this module).  So :class:`LiveRun` runs one chunk at a time, from a checkpoint
(the simulator's ``save_state``, the warm start included) at every chunk boundary of the bake's run, and records the
frames inside each chunk: then the states are the bake's exactly (tests/physics/test_live.py).

Editing the torque from step ``p`` on (:meth:`LiveRun.set_plan`) keeps every frame at or before
step ``p`` (a state depends only on the torques of the steps before it) and every checkpoint at
or before it; the run continues from the last such checkpoint.

The chunked run calls the simulator's :meth:`~.simulator.Simulator.rollout_steps` (the same code
as ``Simulator.run``, never a copy of it), one chunk per call.

:class:`LiveClosedLoop` is the cache of the mid-level controller running live (forward only), and
:class:`LiveHandback` the cache of a key-synchronous mid-level bake and of the hand-back
re-simulation of an edit of its keys (``physics.handback``: the same setup as ``resimulate``,
run frame by frame; bit for bit its result).
"""
from __future__ import annotations

import math
from typing import List, Optional, Tuple

import mujoco
import numpy as np

from .handback import edited_keys, handback_setup, preview_simulator
from .params import HolderLayout, PrimateParams, SimSettings, StartState
from .simulator import ROLLOUT_CHUNK, SimulationDiverged, Simulator, StepRecord


def frame_steps(n_frames: int, fps: float, dt: float) -> Tuple[int, np.ndarray]:
    """``(nsteps, steps)``: the physics steps of a clip of ``n_frames`` frame intervals at
    ``fps`` and the step of each of its ``n_frames + 1`` frames, as ``Simulator.run`` with
    ``sample_dt_s = 1 / fps`` picks them (the bake's samples)."""
    duration_s = n_frames / fps
    nsteps = int(round(duration_s / dt))
    sample_dt = 1.0 / fps
    n_samples = int(math.floor(duration_s / sample_dt + 1e-9)) + 1
    steps = np.unique(np.clip(np.round((0.0 + np.arange(n_samples) * sample_dt) / dt).astype(int),
                              0, nsteps))
    return nsteps, steps


class _FrameCache:
    """What both caches hold and how they are read: the simulator, the clip's frame steps and,
    per frame, ``qpos``, ``qvel`` (5,), ``time_s``, ``holding_hand`` ("L", "R", ""),
    ``holding_holder`` (-1: none) and ``state`` (the controller's state label; "" for open
    loop); frame 0 is the start state.  ``valid``: frames ``0 .. valid - 1`` are computed.
    ``error``: the message of the step that failed, else None (``error_frame`` where)."""

    def __init__(self, params: PrimateParams, holders: HolderLayout, settings: SimSettings,
                 start: StartState, n_frames: int, fps: float):
        self.sim = Simulator(params, holders, settings, start)
        self.dt = self.sim.settings.timestep_s
        self.nsteps, self.steps = frame_steps(int(n_frames), float(fps), self.dt)
        n = self.steps.size
        self.qpos = np.full((n, 5), np.nan)
        self.qvel = np.full((n, 5), np.nan)
        self.time_s = self.steps * self.dt
        self.holding_hand: List[str] = [""] * n
        self.holding_holder = np.full(n, -1, dtype=int)
        self.state: List[str] = [""] * n
        self.error: Optional[str] = None
        self.error_frame: Optional[int] = None
        d, sim = self.sim.data, self.sim
        self._put(0, d.qpos, d.qvel, sim.holding_hand,
                  sim.holding[sim.holding_hand] if sim.holding_hand else -1, "")
        self.valid = 1
        #: runs (a chunk of the low level; one frame or a jump ahead for the closed loop and the
        #: hand-back) simulated since construction: the work done
        self.chunks_run = 0

    def _put(self, j, qpos, qvel, hand, holder, state) -> None:
        self.qpos[j] = qpos
        self.qvel[j] = qvel
        self.holding_hand[j] = hand
        self.holding_holder[j] = holder
        self.state[j] = state

    def frame_state(self, frame: int) -> dict:
        """The cached state of frame ``frame`` (it must be valid)."""
        if not 0 <= frame < self.valid:
            raise IndexError(f"frame {frame} is not computed (valid: 0..{self.valid - 1})")
        return {"qpos": self.qpos[frame].copy(), "qvel": self.qvel[frame].copy(),
                "time_s": float(self.time_s[frame]), "holding_hand": self.holding_hand[frame],
                "holding_holder": int(self.holding_holder[frame]), "state": self.state[frame]}


class LiveRun(_FrameCache):
    """The states of an open-loop run at every frame of a clip, computed on demand.

    ``plan`` (nsteps + 1, 2): the shoulder torques per step (N m, clipped to the torque limit
    here, as ``Simulator.run`` clips them).  Frame ``j`` (0-based from the clip's first frame)
    is the state at step ``steps[j]``.  Per valid frame: ``qpos``, ``qvel`` (5,), ``time_s``,
    ``holding_hand`` ("L", "R", ""), ``holding_holder`` (-1: none), ``state`` (the controller's
    state label; "" for open loop).  ``valid``: frames ``0 .. valid - 1`` are computed.
    ``error``: the message of the step that failed (divergence, a bad value), else None; the
    frames before it stay, and nothing more is computed until the plan changes.
    """

    def __init__(self, params: PrimateParams, holders: HolderLayout, settings: SimSettings,
                 start: StartState, n_frames: int, fps: float, plan: Optional[np.ndarray] = None):
        super().__init__(params, holders, settings, start, n_frames, fps)
        if plan is None:
            plan = np.zeros((self.nsteps + 1, 2))
        self.plan = self._clip(plan)
        # checkpoints at the chunk boundaries of the bake's run: (step, Simulator.save_state())
        self._checkpoints: List[Tuple[int, tuple]] = [(0, self.sim.save_state())]
        self._sim_at_frontier = True  # the simulator stands at the last checkpoint

    # -- the torque plan -----------------------------------------------------------------------
    def _clip(self, plan) -> np.ndarray:
        plan = np.asarray(plan, dtype=float)
        if plan.shape != (self.nsteps + 1, 2):
            raise ValueError(f"plan must have shape ({self.nsteps + 1}, 2), got {plan.shape}")
        lim = self.sim.params.torque_limit_nm
        return np.clip(plan, -lim, lim)

    def set_plan(self, plan: np.ndarray, from_step: int = 0) -> Optional[int]:
        """Replace the torques (``plan`` (nsteps + 1, 2); with ``from_step``, ``plan`` holds rows
        ``from_step ..`` only and the rows before stay).  Frames after the first step whose
        torque differs are invalidated; returns that step, or None when nothing changed."""
        plan = np.asarray(plan, dtype=float)
        new = self.plan.copy()
        new[from_step:] = plan.reshape(-1, 2)
        new = self._clip(new)
        differ = np.flatnonzero(np.any(new != self.plan, axis=1))
        if not differ.size:
            return None
        p = int(differ[0])
        self.plan = new
        self.invalidate_from_step(p)
        return p

    def invalidate_from_step(self, p: int) -> None:
        """The torque of step ``p`` (and later) changed: states after step ``p`` are stale.
        Frames up to the last checkpoint at or before ``p`` stay; a failed run is retried."""
        self._checkpoints = [c for c in self._checkpoints if c[0] <= p] or self._checkpoints[:1]
        frontier = self._checkpoints[-1][0]
        self.valid = int(np.searchsorted(self.steps, frontier, side="right"))
        self.error = self.error_frame = None
        self._sim_at_frontier = False

    def first_frame_after_step(self, p: int) -> int:
        """The first frame index whose state depends on the torque of step ``p``."""
        return int(np.searchsorted(self.steps, p, side="right"))

    # -- stepping ------------------------------------------------------------------------------
    @property
    def complete(self) -> bool:
        return self.valid >= self.steps.size

    @property
    def frontier_step(self) -> int:
        return self._checkpoints[-1][0]

    def ensure(self, frame: int) -> bool:
        """Compute frames up to ``frame`` (clamped to the clip); True when it is available.
        A failure sets :attr:`error` (and :attr:`error_frame`) and returns False."""
        frame = min(max(int(frame), 0), self.steps.size - 1)
        while self.valid <= frame:
            if self.error is not None:
                return False
            self._advance()
        return True

    def _advance(self) -> None:
        """One chunk of the bake's run from the last checkpoint (shorter when a grasp ends it)."""
        a, saved = self._checkpoints[-1]
        sim = self.sim
        if not self._sim_at_frontier:
            sim.restore_state(saved)
        self._sim_at_frontier = False
        b = min(a + ROLLOUT_CHUNK, self.nsteps)
        try:
            rec = self._chunk(a, b)  # (it stops at a grasp: the bake's chunk ends there too)
            grasp = [e for e in sim.events[len(saved[8]):] if e.type == "grasp"]
            if grasp:
                b = min(b, int(round(grasp[0].time_s / self.dt)))
        except (SimulationDiverged, ValueError) as err:
            mujoco.mj_resetData(sim.model, sim.data)  # (clears MuJoCo's sticky warnings too)
            sim.restore_state(saved)
            self.error = str(err)
            t = getattr(err, "time_s", a * self.dt)
            self.error_frame = int(np.searchsorted(self.steps, round(t / self.dt), side="left"))
            return
        self.chunks_run += 1
        for i in range(1, rec.i):  # (record 0 is the chunk's start, already known)
            k = a + int(rec.step[i])
            j = int(np.searchsorted(self.steps, k))
            if j < self.steps.size and self.steps[j] == k:
                self._put(j, rec.qpos[i], rec.qvel[i], rec.hold[i], int(rec.holder[i]), rec.state[i])
        self._checkpoints.append((b, sim.save_state()))
        self._sim_at_frontier = True
        self.valid = int(np.searchsorted(self.steps, b, side="right"))

    def _chunk(self, a: int, b: int) -> StepRecord:
        """Steps ``a .. b`` through the simulator's rollout path, recording the frames inside."""
        inside = self.steps[(self.steps > a) & (self.steps <= b)] - a
        return self.sim.rollout_steps(self.plan[a:b + 1], np.concatenate([[0], inside]).astype(int),
                                      end_at_grasp=True)

class _ForwardCache(_FrameCache):
    """A cache filled forward only, frame by frame (``_advance``), until the run ends
    (``ended``: its stop test, a fall) or the clip does."""

    ended = False

    @property
    def complete(self) -> bool:
        return self.ended or self.valid >= self.steps.size

    def ensure(self, frame: int) -> bool:
        """Compute frames up to ``frame`` (clamped to the clip); True when it is available."""
        frame = min(max(int(frame), 0), self.steps.size - 1)
        while self.valid <= frame and not self.ended:
            if self.error is not None:
                return False
            self._advance(frame)
        return self.error is None or frame < self.valid

    def _advance(self, frame: int) -> None:
        """Simulate further, toward ``frame`` (at least one frame)."""
        raise NotImplementedError


class _Replay:
    """Wraps a closed-loop controller for a run paused at a frame and resumed: the simulator
    calls its torque source again at the step it paused on; the wrapper answers that call with
    the torque the controller gave there (so the controller sees every step exactly once, as in
    one continuous run) and passes every other call, the ``state`` and ``on_event`` through."""

    def __init__(self, controller):
        self.controller = controller
        self.last = None
        self.resume = False

    def __call__(self, t_s, sim):
        if self.resume:
            self.resume = False
            return self.last
        self.last = self.controller(t_s, sim)
        return self.last

    @property
    def state(self):
        return getattr(self.controller, "state", "")

    def on_event(self, event, sim):
        hook = getattr(self.controller, "on_event", None)
        if hook is not None:
            hook(event, sim)


class _Samples:
    """The samples of a run as the caches read them: ``n`` of them, ``qpos``, ``qvel``,
    ``hand`` (the holding hand), ``holder``, ``state``; from a Trajectory, or from the
    StepRecord a failed run leaves on its exception (the samples before the failure)."""

    __slots__ = ("n", "qpos", "qvel", "hand", "holder", "state")

    def __init__(self, n, qpos, qvel, hand, holder, state):
        self.n, self.qpos, self.qvel, self.hand, self.holder, self.state = n, qpos, qvel, hand, holder, state

    @classmethod
    def of(cls, tr) -> "_Samples":
        return cls(tr.time_s.size, tr.qpos, tr.qvel, tr.holding_hand, tr.holding_holder, tr.state)


def _samples(err: Exception) -> _Samples:
    """The samples a failed ``Simulator.run`` recorded before it failed (none if it failed
    before its loop)."""
    rec = getattr(err, "samples", None)
    if rec is None:
        return _Samples(0, None, None, None, None, None)
    return _Samples(rec.i, rec.qpos, rec.qvel, rec.hold, rec.holder, rec.state)


class LiveClosedLoop(_ForwardCache):
    """The per-frame cache of a closed-loop run (the mid-level controller running live), filled
    forward only: the controller object is stateful and nothing but a change of its settings or
    the setup (which rebuilds the cache) invalidates it, so no earlier state is ever needed.

    ``Simulator.run`` with the controller from the last frame to the one asked (one frame when
    playing forward, the missing frames in one run for a jump ahead), sampled at the frames'
    steps on the continuous run's clock (``clock``), the pause on a frame's step and the
    :class:`_Replay` of the controller's torque there make the run the same step for step as one
    continuous ``Simulator.run(controller, ..., sample_dt_s=1/fps, stop)``: the samples are the
    same states (tests/physics/test_live.py).  ``stop(sim, time_s)`` ends the run (checked at
    every frame, as the continuous run checks it at every sample); the frames after it hold its
    last state (:attr:`ended`); ``time_s`` is the step's time ``k * dt``.  A run that fails keeps
    the frames it reached before the failure (``error_frame`` is the first it could not reach).
    Same reading interface as :class:`LiveRun`."""

    def __init__(self, params: PrimateParams, holders: HolderLayout, settings: SimSettings,
                 start: StartState, n_frames: int, fps: float, controller, stop=None):
        super().__init__(params, holders, settings, start, n_frames, fps)
        self.controller = controller
        self._source = _Replay(controller)
        dt = self.dt
        self._stop = None if stop is None else (
            lambda sim: stop(sim, 0.0 + int(round(sim.time_s / dt)) * dt))
        self.ended = False


    @property
    def frontier_step(self) -> int:
        return int(self.steps[max(self.valid - 1, 0)])


    def _advance(self, frame: int) -> None:
        """Simulate from the last frame's step up to ``frame`` (at least one frame further) in
        one ``Simulator.run`` sampled at the frames' steps, on the continuous run's clock
        (``clock``: step ``k`` at ``k * dt``, whatever pieces the cache was filled in): playing
        forward runs a frame per call, a jump ahead the missing frames in one call (about
        1.2 ms less per frame than a call per frame)."""
        j = self.valid
        last = min(max(int(frame), j), self.steps.size - 1)
        a, b = int(self.steps[j - 1]), int(self.steps[last])
        try:
            tr = self.sim.run(self._source, (b - a) * self.dt, stop=self._stop, clock=(0.0, a),
                              sample_at=self.steps[j - 1:last + 1] - a)
        except (SimulationDiverged, ValueError) as err:
            # the frames the run reached before it failed stay (a jump ahead as frame by frame)
            self._keep(j, _samples(err))
            self.error = str(err)
            self.error_frame = self.valid
            return
        self._source.resume = True
        self.chunks_run += 1
        n = self._keep(j, _Samples.of(tr))
        if n < last - j + 1:        # the stop test ended the run at a frame
            self.ended = True

    def _keep(self, j: int, smp: "_Samples") -> int:
        """Frames ``j ..`` from the samples of a run that started at frame ``j - 1``; returns
        how many."""
        if smp.n and j == 1:
            self.state[0] = smp.state[0]
        n = max(smp.n - 1, 0)       # frames j .. j + n - 1 (the first sample is frame j - 1)
        for i in range(1, n + 1):
            f = j - 1 + i
            self.qpos[f] = smp.qpos[i]
            self.qvel[f] = smp.qvel[i]
            self.holding_hand[f] = smp.hand[i]
            self.holding_holder[f] = int(smp.holder[i])
            self.state[f] = smp.state[i]
        self.valid = j + n
        return n


class LiveHandback(_ForwardCache):
    """The per-frame cache of a key-synchronous mid-level bake (``physics.handback.run_keyed``)
    and, once its torque curves are edited, of the hand-back re-simulation
    (``physics.handback.resimulate``) of that edit, frame by frame.

    Unedited (:meth:`set_edit` with None, or curves equal to the bake's), the frames are the
    bake's trajectory (its samples are the frames; after its settle stop the frames hold its
    last state, :attr:`ended`): the keys ARE that motion, nothing to simulate.  Edited, the run
    is :func:`physics.handback.handback_setup`'s, the same setup as ``resimulate``'s: the frames
    up to the resume key are the bake's, and from there the setup's run is stepped toward the
    frame asked (a frame when playing forward, the missing ones in one run for a jump ahead;
    a failed run keeps the frames before its failure) through ``Simulator.run`` with the
    continuous run's clock (``clock``), the two-part
    call pattern of ``resimulate`` (to the first frame step, then the sampled run) and the
    :class:`_Replay` of the torque source at a paused frame's step: the samples are
    ``resimulate``'s, bit for bit (tests/physics/test_live_handback.py).  The controller's
    planning after the hand-back happens as the frames reach it (``evaluator``: how the planned
    keys are evaluated, e.g. Blender's F-curves, see ``_KeyedSource``).

    Scrubbing back reads the cache; a jump ahead simulates from where the run stands.  A further
    edit (:meth:`set_edit`) keeps the frames up to the first step the new run can differ from
    the current one (both resume from the same bake snapshot: the first step their animator's
    torques differ, or the earlier hand-back; another resume key: the earlier of the two; never
    before the new edit's resume key), and the new run starts at its resume key's snapshot; the
    frames it recomputes below the kept ones come out the same (:attr:`recomputed`, counted
    ``(equal, different)``; different would be a bug).  Same reading interface as
    :class:`LiveRun`."""

    def __init__(self, bake, params: PrimateParams, holders: HolderLayout, settings: SimSettings,
                 start: StartState, n_frames: int, fps: float, settle_s: float = 1.0,
                 evaluator=None):
        super().__init__(params, holders, settings, start, n_frames, fps)
        self.bake = bake
        self.params, self.holders, self.settings = params, holders, settings
        self.fps = float(fps)
        self.max_duration_s = int(n_frames) / float(fps)
        self.settle_s = float(settle_s)
        self.evaluator = evaluator
        tr = bake.trajectory
        j = np.rint(tr.time_s * self.fps).astype(int)
        if j.size == 0 or not np.array_equal(j, np.arange(j.size)):
            raise ValueError("the bake's samples are not this clip's frames (another frame rate "
                             "since the bake?)")
        self._bake_frames = min(j.size, self.steps.size)   # (a clip shortened since: its part)
        self.setup = None          # HandbackSetup of the current edit; None: the bake's motion
        self.ended = False
        self._load_bake(0, self._bake_frames)
        self.valid = self._bake_frames
        self.ended = self.valid < self.steps.size
        self.recomputed = [0, 0]
        self._pos = None           # None: nothing to run; "start"; or the sample index reached
        self._at_step = int(self.steps[self.valid - 1])
        self._replay = None
        self._t0 = 0.0             # the sampled run's clock origin (resimulate's second run)
        # two (simulator, preview) pairs, the current run's and the next edit's (a model build
        # costs about as much as a tenth of a second of the run; a pair is restored at each use)
        self._pairs = []
        self._retired = None       # the setup an edit replaced, until the run steps on

    def _load_bake(self, a: int, b: int) -> None:
        tr = self.bake.trajectory
        for j in range(a, min(b, self._bake_frames)):
            self._put(j, tr.qpos[j], tr.qvel[j], tr.holding_hand[j], int(tr.holding_holder[j]), tr.state[j])

    # -- edits ---------------------------------------------------------------------------------
    @property
    def edited(self):
        return None if self.setup is None else self.setup.edited

    @property
    def handback_time_s(self) -> Optional[float]:
        """Where the controller takes back over (None: unedited, or the animator's curves to the end)."""
        if self.setup is None or not math.isfinite(self.setup.t_h):
            return None
        return float(self.setup.t_h)

    @property
    def resume_time_s(self) -> Optional[float]:
        return None if self.setup is None else float(self.setup.t_r)

    def set_edit(self, edited, fixed_torques=None) -> Optional[int]:
        """The animator's curves are now ``edited`` ((L, R) BezierKeys on the bake's key times;
        None or the bake's own: unedited).  ``fixed_torques(times_s) -> (n, 2)``: how the edited
        curves are read (default: evaluated as ``resimulate`` does).  Returns the first frame
        that changed (invalidated), or None when the motion stays what it was."""
        new = None
        if edited is not None and edited_keys(self.bake.curves, edited) is not None:
            busy = None if self.setup is None else self.setup.sim
            pair = next((p for p in self._pairs if p[0] is not busy), None)
            if pair is None:
                pair = (self.sim if not self._pairs else
                        Simulator(self.params, self.holders, self.settings),
                        preview_simulator(self.params, self.holders, self.settings))
                self._pairs.append(pair)
            new = handback_setup(self.bake, edited, self.params, self.holders, self.settings,
                                 max_duration_s=self.max_duration_s, sample_dt_s=1.0 / self.fps,
                                 settle_s=self.settle_s, evaluator=self.evaluator,
                                 fixed_torques=fixed_torques, simulators=pair)
        old = self.setup
        if old is None and new is None:
            return None
        if new is None:
            p = old.k_r
        elif old is None:
            p = new.k_r
        elif old.k_r != new.k_r:
            p = min(old.k_r, new.k_r)
        else:
            p = _first_difference(old, new)
            if p is None:          # the same run (e.g. an edit undone and redone)
                return None
        self.close()
        # the old run (its per-step records, snapshots and controller copies: freeing them took
        # about 2 ms of the edit) is dropped by the next step of the run, not before the pose
        self._retired = old
        keep = min(self.valid, int(np.searchsorted(self.steps, p, side="right")))
        self.error = self.error_frame = None
        self.setup = new
        if new is None:
            self._load_bake(keep, self._bake_frames)
            self.valid = self._bake_frames
            self.ended = self.valid < self.steps.size
            self._pos, self._replay = None, None
            self._at_step = int(self.steps[self.valid - 1])
            return keep if keep < self.steps.size else None
        upto = min(int(np.searchsorted(self.steps, new.k_r, side="right")), self._bake_frames)
        if keep < upto:
            self._load_bake(keep, upto)
        self.valid = max(keep, upto)
        self.ended = False
        self._pos, self._replay = "start", _Replay(new.src)
        self._at_step = new.k_r
        return keep

    def close(self) -> None:
        """Release the current run's batched-rollout threads (the run itself stays)."""
        if self.setup is not None:
            self.setup.src.close()

    # -- the open-loop preview of a frame in the animator's stretch -----------------------------
    def _run_step_of(self, frame: int) -> Optional[int]:
        """The step of the run's sample that is frame ``frame`` (``_record``'s mapping: the
        sampled run's grid from ``k_f`` can round a frame's time to the step next to
        ``steps[frame]``), None when the run samples no such frame."""
        s = self.setup
        k = s.k_f + s.sample_steps
        j = np.rint(k * self.dt * self.fps).astype(int)
        i = int(np.searchsorted(j, frame))
        return int(k[i]) if i < j.size and j[i] == frame else None

    def preview_qpos(self, frame: int) -> Optional[np.ndarray]:
        """``qpos`` of frame ``frame`` before the run reaches it, when the frame lies in the
        animator's stretch (its state depends only on the animator's torques: no step of the
        controller's planning before it); None otherwise (nothing is changed).

        Up to the hand-back the physics applies the animator's torques (``setup.fixed``) open
        loop, the controller only shadowing them, so the frame's state is the open-loop rollout
        of those torques from where the run stands (``Simulator.rollout_steps``, which steps bit
        for bit as the run's per-step loop: tests/physics/test_live_handback.py), on the setup's
        preview simulator (restored at each use).  The one thing the rollout cannot see is the
        controller's stop test (a failure, or the settle time after the last holder, ending the
        run inside the stretch): then the run's frame is the last state before the stop and
        differs from this preview, which is why the cache itself is filled by :meth:`ensure`
        only.  The cost: the stretch's MuJoCo steps (no Python per step)."""
        if frame < self.valid:
            return self.qpos[frame].copy()
        s = self.setup
        if s is None or self.error is not None or self.ended or s.sample_steps is None:
            return None
        b = self._run_step_of(frame)
        if b is None:
            return None
        last = s.k_r + len(s.fixed) - 1            # the last step with the animator's torque
        if b > (last if s.k_h is None else min(last, int(s.k_h))):
            return None
        psim, run_sim = s.src.psim, s.sim
        if run_sim.airborne:
            return None
        a = s.k_r if self._pos == "start" else self._at_step
        if b <= a:                                  # (the resume key on the frame itself)
            return run_sim.data.qpos.copy() if b == a else None
        psim.restore_state(run_sim.save_state())
        dt = self.dt
        try:
            while True:
                rec = psim.rollout_steps(s.fixed[a - s.k_r:b - s.k_r + 1], np.array([0, b - a]),
                                         end_at_grasp=True)
                if int(rec.step[rec.i - 1]) == b - a:
                    return rec.qpos[rec.i - 1].copy()
                a = int(round(psim.time_s / dt))     # (a grasp ended the rollout there)
                if psim.airborne or a >= b:
                    return None
        except (SimulationDiverged, ValueError):
            return None

    # -- stepping ------------------------------------------------------------------------------

    @property
    def frontier_step(self) -> int:
        """The step the run stands at (the frames after it need simulating)."""
        return int(self._at_step)


    def _record(self, smp: "_Samples", i: int, step: int) -> None:
        j = int(np.rint((self._t0 + (step - self.setup.k_f) * self.dt) * self.fps))
        if j >= self.steps.size:
            return
        vals = (smp.qpos[i], smp.qvel[i], smp.hand[i], int(smp.holder[i]), smp.state[i])
        if j < self.valid:
            same = (np.array_equal(self.qpos[j], vals[0]) and np.array_equal(self.qvel[j], vals[1])
                    and self.holding_hand[j] == vals[2] and self.holding_holder[j] == vals[3])
            self.recomputed[0 if same else 1] += 1
        self._put(j, *vals)
        if j >= self.valid:
            self.valid = j + 1

    def _keep(self, smp: "_Samples", i: int, first: bool) -> int:
        """The frames of a run from sample ``i`` of the setup's (its first sample too when
        ``first``); returns the samples after the first."""
        ss, k_f = self.setup.sample_steps, self.setup.k_f
        if first and smp.n:
            self._record(smp, 0, k_f + int(ss[i]))
        n = max(smp.n - 1, 0)
        for m in range(1, n + 1):
            self._record(smp, m, k_f + int(ss[i + m]))
        return n

    def _advance(self, frame: int = 0) -> None:
        """One piece of the setup's run: from the resume key to the first frame step (and that
        frame), then on toward ``frame`` (at least one frame further) in one ``Simulator.run``
        sampled at the frames' steps (a jump ahead: the missing frames in one call)."""
        s, sim, dt = self.setup, self.setup.sim, self.dt
        self._retired = None
        try:
            if self._pos == "start":
                src = self._replay
                src.resume = False
                if s.k_f > s.k_r:   # resimulate's first run (no stop test)
                    sim.run(src, (s.k_f - s.k_r) * dt, sample_dt_s=(s.k_f - s.k_r) * dt)
                self._t0 = sim.time_s
                src.resume = False  # (the sampled run calls the source at k_f again, as resimulate's)
                ss = s.sample_steps
                if ss.size < 2:     # (no frame after the first: nothing more to sample)
                    tr = sim.run(src, dt, sample_dt_s=dt, stop=s.stop, clock=(self._t0, 0))
                    self._record(tr, 0, s.k_f)
                    self.ended = True
                    return
                self._pos = 0
                self._first = True
            i = self._pos
            ss = s.sample_steps
            if i + 1 >= ss.size:
                self.ended = True
                return
            # the samples up to the one that is frame ``frame`` (_record's mapping), at least one
            frames = np.rint((self._t0 + ss * dt) * self.fps)
            last = max(i + 1, min(int(np.searchsorted(frames, frame, side="right")) - 1, ss.size - 1))
            a, b = int(ss[i]), int(ss[last])
            first = self._first
            tr = sim.run(self._replay, (b - a) * dt, stop=s.stop, clock=(self._t0, a),
                         sample_at=ss[i:last + 1] - a)
        except (SimulationDiverged, ValueError) as err:
            if self._pos != "start":
                # the frames the run reached before it failed stay
                self._keep(_samples(err), self._pos, self._first)
            self.error = str(err)
            self.error_frame = self.valid
            return
        self._replay.resume = True
        self._first = False
        self.chunks_run += 1
        n = self._keep(_Samples.of(tr), i, first)
        if n < last - i:
            self.ended = True
            if n == 0:
                return
        self._pos = i + n
        self._at_step = s.k_f + int(ss[i + n])


def _first_difference(old, new) -> Optional[int]:
    """The first step at which two hand-back setups resuming at the same key can part (their
    animator's torques differ, or one hands back to the controller there), None if never."""
    k_r = old.k_r
    inf = 1 << 62
    kh_o = inf if old.k_h is None else int(old.k_h)
    kh_n = inf if new.k_h is None else int(new.k_h)
    end = min(kh_o, kh_n)
    n = min(len(old.fixed), len(new.fixed), end - k_r)
    differ = np.flatnonzero(np.any(old.fixed[:n] != new.fixed[:n], axis=1))
    if differ.size:
        return k_r + int(differ[0])
    if kh_o != kh_n:
        return end
    if end == inf:
        return None if len(old.fixed) == len(new.fixed) else k_r + n
    # the same hand-back key: the controller plans from the same keys?
    o, e = old.edited, new.edited
    h = old.handback_key
    same = all(np.array_equal(x.values[:h + 1], y.values[:h + 1]) and
               np.array_equal(x.left_handles[:h + 1], y.left_handles[:h + 1]) and
               np.array_equal(x.right_handles[:h + 1], y.right_handles[:h + 1]) for x, y in zip(o, e))
    return None if same else end
