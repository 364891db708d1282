"""Parallel evaluation of many open-loop torque candidates from one state (paper section 4.3).

The high-level controller (:mod:`physics.optimise`) scores dozens of torque curves per
generation.  They all start from the same simulator state and hold the same grip, so they run
as one call of MuJoCo's native multi-threaded ``mujoco.rollout`` (one ``MjData`` per thread,
a persistent thread pool), and everything the objectives need is computed afterwards from the
returned states with vectorised numpy over (candidate, step), with the whole-body quantities of
:mod:`physics.body` (palm distance and speed, energies).  No per-step Python.

Grip pitfall: ``rollout`` "is designed to be computationally stateless, so all inputs of the
stepping pipeline are set and any values already present in the given MjData instance will have
no effect on the output" (MuJoCo documentation, Python bindings, "rollout"); inputs outside the
control spec take the model's defaults (``eq_active0``, the mocap bodies' model positions).  So
the control spec is ``mjSTATE_CTRL | mjSTATE_EQ_ACTIVE | mjSTATE_MOCAP_POS`` with the grip
columns held at the snapshot's values on every step.

Shapes: K candidates, n steps.  ``torques_nm`` (K, n, 2) is the torque applied over step k
(from t0 + k dt to t0 + (k+1) dt), exactly as :meth:`physics.Simulator.run` applies a
:class:`physics.SampledTorque`; the returned ``qpos``/``qvel`` (K, n, 5) are the states after
steps 1 .. n (time t0 + (k+1) dt for index k).
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from . import body
from . import kinematics as kin
from .params import HANDS, PrimateParams

STATE_SPEC = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
CONTROL_SPEC = (int(mujoco.mjtState.mjSTATE_CTRL) | int(mujoco.mjtState.mjSTATE_EQ_ACTIVE)
                | int(mujoco.mjtState.mjSTATE_MOCAP_POS))
QPOS_ADR = 1  # FULLPHYSICS layout: time, qpos (nq), qvel (nv), ...


@dataclass(frozen=True)
class Snapshot:
    """A simulator state to start candidates from.

    ``state`` (FULLPHYSICS vector), ``control`` (CTRL | EQ_ACTIVE | MOCAP_POS vector, the ctrl
    part is overwritten per step), ``time_s``, the holding hand and holder, the target holder
    (-1 none) and the grip anchor ``pivot_xz`` (where the holding palm is pinned).
    """

    state: np.ndarray
    control: np.ndarray
    time_s: float
    holding_hand: str
    holding_holder: int
    target_holder: int
    pivot_xz: np.ndarray

    @property
    def qpos(self) -> np.ndarray:
        return self.state[QPOS_ADR:QPOS_ADR + 5]

    @property
    def qvel(self) -> np.ndarray:
        return self.state[QPOS_ADR + 5:QPOS_ADR + 10]

    @property
    def free_hand(self) -> str:
        return kin.other_hand(self.holding_hand)

    def with_state(self, state: np.ndarray, time_s: float) -> "Snapshot":
        """The same grip with another physics state (e.g. a rollout's state at some step)."""
        return Snapshot(np.array(state, dtype=float), self.control, float(time_s), self.holding_hand,
                        self.holding_holder, self.target_holder, self.pivot_xz)


def snapshot(sim) -> Snapshot:
    """Snapshot of a :class:`physics.Simulator` holding with exactly one hand."""
    m, d = sim.model, sim.data
    hands = sim.holding_hands()
    if len(hands) != 1:
        raise ValueError(f"the optimiser starts from a state holding with one hand, got {hands!r}")
    hand = hands[0]
    state = np.empty(mujoco.mj_stateSize(m, STATE_SPEC))
    control = np.empty(mujoco.mj_stateSize(m, CONTROL_SPEC))
    mujoco.mj_getState(m, d, state, STATE_SPEC)
    mujoco.mj_getState(m, d, control, CONTROL_SPEC)
    pivot = np.array(d.mocap_pos[sim.index.grip_mocap[hand]][[0, 2]], dtype=float)
    return Snapshot(state, control, float(sim.time_s), hand, int(sim.holding[hand]),
                    -1 if sim.target is None else int(sim.target), pivot)


class BatchEvaluator:
    """Runs K open-loop torque candidates from one :class:`Snapshot` on ``nthread`` threads.

    ``nthread`` 1 runs on the calling thread (no pool); more uses ``mujoco.rollout.Rollout`` with
    one MjData per thread.  Results do not depend on the thread count (each rollout starts from
    the full physics state with a cold solver warm start).  Use as a context manager or call
    :meth:`close`.
    """

    def __init__(self, model: mujoco.MjModel, nthread: int = 2):
        if not (isinstance(nthread, int) and nthread >= 1):
            raise ValueError(f"nthread must be a positive integer, got {nthread!r}")
        self.model = model
        self.nthread = nthread
        self._datas = [mujoco.MjData(model) for _ in range(nthread)]
        self._roller = mj_rollout.Rollout(nthread=0 if nthread == 1 else nthread)
        self.nstate = mujoco.mj_stateSize(model, STATE_SPEC)
        self.ncontrol = mujoco.mj_stateSize(model, CONTROL_SPEC)
        self.steps_run = 0
        self.candidates_run = 0

    def __enter__(self) -> "BatchEvaluator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._roller is not None:
            self._roller.close()
            self._roller = None

    def run(self, snap: Snapshot, torques_nm: np.ndarray):
        """Roll out ``torques_nm`` (K, n, 2) from ``snap``.

        Returns ``(qpos, qvel, states)``: (K, n, 5), (K, n, 5) and the full physics states
        (K, n, nstate) after each step.
        """
        u = np.asarray(torques_nm, dtype=float)
        if u.ndim != 3 or u.shape[2] != 2:
            raise ValueError(f"torques_nm must have shape (K, n, 2), got {u.shape}")
        K, n = u.shape[:2]
        control = np.empty((K, n, self.ncontrol))
        control[:] = snap.control
        control[:, :, :2] = u
        x0 = np.broadcast_to(snap.state, (K, self.nstate)).copy()
        states = np.empty((K, n, self.nstate))
        sens = np.empty((K, n, 0))
        chunk = max(1, -(-K // (4 * self.nthread))) if self.nthread > 1 else None
        self._roller.rollout([self.model] * K, self._datas, x0, control, control_spec=CONTROL_SPEC,
                             skip_checks=True, nstep=n, initial_warmstart=None, state=states,
                             sensordata=sens, chunk_size=chunk)
        self.steps_run += K * n
        self.candidates_run += K
        qpos = states[:, :, QPOS_ADR:QPOS_ADR + 5]
        qvel = states[:, :, QPOS_ADR + 5:QPOS_ADR + 10]
        return qpos, qvel, states


def grasp_scan(qpos, qvel, params: PrimateParams, hand: str, target_xz, tol_m: float, vmax_m_s: float):
    """The simulator's grasp rule (:func:`physics.body.grasp_test`) over (K, n) states: the first
    step with the ``hand`` palm within ``tol_m`` of ``target_xz`` and slower than ``vmax_m_s``.

    Returns ``(d_gt (K, n), palm_speed (K, n), first_index (K,) or -1)``.
    """
    d, speed, ok = body.grasp_test(qpos, qvel, params, hand, target_xz, tol_m, vmax_m_s)
    first = np.where(ok.any(axis=-1), np.argmax(ok, axis=-1), -1)
    return d, speed, first


__all__ = ["Snapshot", "snapshot", "BatchEvaluator", "grasp_scan", "STATE_SPEC", "CONTROL_SPEC", "QPOS_ADR",
           "HANDS"]
