"""The high-level bake split for the sidebar's modal operator: the optimiser runs in a worker
thread (it touches no Blender data), the bake happens on the main thread when it is done."""
from __future__ import annotations

import threading
import time
from typing import Optional, Tuple

import numpy as np

from ..physics.optimise import OptimisationCancelled
from . import controllers
from .bake import simulate_and_bake
from .bounds import check_run_size
from .errors import BrachiationError
from .highlevel_bake import HighLevelRun
from .problem import problem_changes, read_problem


class HighLevelJob:
    """A high-level bake split for a modal operator: :meth:`start` reads the scene and starts
    the optimiser in a worker thread (nothing is written); :meth:`poll` (from the timer) returns
    "RUNNING", "DONE" (then :meth:`finish` bakes on the main thread), "CANCELLED" or "ERROR"
    (``error`` holds the message).  :meth:`request_cancel` sets the optimiser's cancel flag (it
    is checked once per generation); :meth:`wait` joins the thread.  ``status_text()`` is the
    progress line (state, generation, best objective, elapsed time)."""

    def __init__(self, scene, rig, controller: str = "high"):
        # The rig is tracked by identity, not by name: the animator may rename it meanwhile,
        # and another object may take the old name (ID.session_uid is kept across renames and
        # undo steps within a session).
        self.rig_uid = int(rig.session_uid)
        self.rig_name = rig.name
        self.problem = read_problem(scene, rig)
        self.cancel_flag = threading.Event()
        self._lock = threading.Lock()
        self.latest: Tuple[str, int, float] = ("", -1, float("nan"))
        self.generations = 0
        dt = self.problem.settings.timestep_s
        check_run_size(self.problem.frame_start, self.problem.frame_end, self.problem.fps, dt,
                       f"rig '{rig.name}'")  # before any work, as a bake (bounds.py)
        duration_s = (self.problem.frame_end - self.problem.frame_start) / self.problem.fps
        steps = np.arange(int(round(duration_s / dt)) + 1) * dt
        # a background controller's source optimises in the worker thread (``optimise(problem)``,
        # ``progress``, ``cancel``) and bakes on the main thread (``run_bake``)
        self.controller = controllers.get(controller).name
        self.run: HighLevelRun = controllers.get(controller).make_source(scene, rig, self.problem, steps)
        self.run.progress = self._on_progress
        self.run.cancel = self.cancel_flag
        self.thread: Optional[threading.Thread] = None
        self.error: Optional[str] = None
        self.cancelled = False
        self.t0 = time.perf_counter()
        self.budget_s = float(self.run.config.time_budget_s)

    def _on_progress(self, state: str, generation: int, best: float) -> None:
        with self._lock:
            self.latest = (state, int(generation), float(best))
            self.generations += 1

    def _work(self) -> None:
        try:
            self.run.optimise(self.problem)
        except OptimisationCancelled:
            self.cancelled = True
        except BrachiationError as err:
            self.error = str(err)
        except Exception as err:  # a bug: report it rather than lose it in the thread
            self.error = f"internal error: {type(err).__name__}: {err}"

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self.thread = threading.Thread(target=self._work, name="brachiation-high-level", daemon=True)
        self.thread.start()

    def request_cancel(self) -> None:
        self.cancel_flag.set()

    def wait(self, timeout: Optional[float] = None) -> bool:
        if self.thread is not None:
            self.thread.join(timeout)
            return not self.thread.is_alive()
        return True

    def poll(self) -> str:
        if self.thread is not None and self.thread.is_alive():
            return "RUNNING"
        if self.cancelled or (self.cancel_flag.is_set() and self.run.result is None):
            return "CANCELLED"
        if self.error is not None:
            return "ERROR"
        return "DONE"

    def rig_in(self, scene):
        """The rig this job optimises for, found by identity in ``scene`` (None: deleted)."""
        return next((o for o in scene.objects if o.session_uid == self.rig_uid), None)

    @property
    def elapsed_s(self) -> float:
        return time.perf_counter() - self.t0

    def fraction(self) -> float:
        """Progress for the indicator: the elapsed share of the time budget (an upper bound)."""
        return min(1.0, self.elapsed_s / self.budget_s) if self.budget_s > 0 else 0.0

    def status_text(self) -> str:
        with self._lock:
            state, gen, best = self.latest
            count = self.generations
        if gen < 0:
            return f"High-level: starting the optimiser... {self.elapsed_s:.0f} s (Esc to cancel)"
        return (f"High-level: {state} generation {gen + 1}, best objective {best:.4g} "
                f"({count} generations, {self.elapsed_s:.0f} s of at most {self.budget_s:.0f} s; "
                f"Esc to cancel)")

    def finish(self, scene, rig):
        """Bake the optimised result (main thread); returns the BakeResult.  The animator may
        have gone on working while the optimiser ran: if the scene's problem is no longer the
        one optimised (a holder moved, a parameter or the frame range changed), nothing is
        baked and BrachiationError says what changed (the curves would not fit the scene)."""
        changed = problem_changes(self.problem, read_problem(scene, rig))
        if changed:
            raise BrachiationError(f"the scene changed while the high-level bake ran "
                                   f"({'; '.join(changed)}); nothing was baked: bake again")
        return simulate_and_bake(scene, rig, self.controller, source=self.run)
