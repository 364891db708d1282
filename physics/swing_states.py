"""Swing-phase classification of the mid-level controller (paper section 4.2.1, Fig. 2).

The paper splits one swing cycle into four states, Swing Forward-Down (SFD), Swing Forward-Up
(SFU), Swing Backward-Down (SBD) and Swing Backward-Up (SBU), and subdivides SFD into SFD-U and
SFD-L, "when the trunk of a primate is above and below the extending line of the holding arm".
The grasp state GRP (section 4.2.2) is entered on the controller's alarms (D_gt and theta_h),
not on the swing's phase; see :mod:`physics.midlevel`.

How the phase is read here (not specified by the paper; measured on a prototype of this body:
reading the phase from the holding-arm angle theta_h chatters, because theta_h jerks whenever
the trunk moves):

* **Direction** (forward / backward) is the sign of the whole body's angular momentum ``L``
  about the holding hand, counted positive when the body rotates toward +x.  With the hand a
  free pivot, no internal (shoulder) torque changes ``L``: only gravity does, ``dL/dt = -m g dx``
  where ``dx`` is the horizontal offset of the centre of mass (COM) from the hand.  ``L``
  therefore changes sign cleanly, once, at each turning point of the swing.  A dead band
  ``angular_momentum_deadband_kgm2_s`` keeps the last direction while ``|L|`` is tiny (at rest).
* **Down / up**: "down" while the COM approaches the vertical under the hand (it is behind the
  hand in the swing direction, ``dir * dx < 0``: gravity is increasing ``|L|`` and the kinetic
  energy), "up" once the COM has passed the vertical and leaves it (``dir * dx > 0``: ``|L|``
  falling).  A **latch** allows down -> up only once per half-swing (a half-swing is a run of
  one direction with one holding hand): once "up", the state stays up until the direction
  reverses, however much the posture change shifts the COM back across the vertical.  The
  down -> up switch needs ``dir * dx > com_offset_deadband_m``.
* **SFD-U / SFD-L**: the hip is above (U) or below (L) the holding arm's line extended beyond the
  shoulder.  With the holding arm at theta_h and the trunk at phi, the hip's offset from that
  line, along the line's upward normal, is ``trunk_length * sign(theta_h) * sin(phi - theta_h)``;
  positive is "above".  With theta_h = 0 the line is vertical and "above" is undefined: the
  sub-state is then decided by the hip being behind the line (``sin(phi - theta_h) < 0``, "U",
  the body folded backward).  SBD gets the same test for the controller (``substate`` "SBD-U" /
  "SBD-L"), the paper names sub-states only for SFD.

Two forms give identical results on the same samples:

* :class:`SwingClassifier`, a small stateful classifier updated every control step (used by the
  controller), and
* :func:`classify` / :func:`classify_trajectory`, pure and vectorised over the samples of a
  recorded :class:`physics.Trajectory`, and :func:`segment_trajectory` /
  :func:`state_intervals`, which turn the per-sample states into intervals.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np

from . import kinematics as kin
from .params import PrimateParams

SFD, SFU, SBD, SBU, GRP, HANG = "SFD", "SFU", "SBD", "SBU", "GRP", "HANG"
SWING_STATES = (SFD, SFU, SBD, SBU)
STATES = (SFD, SFU, SBD, SBU, GRP)
SUBSTATES = ("SFD-U", "SFD-L")
#: (direction, up) -> state
_STATE_OF = {(1, False): SFD, (1, True): SFU, (-1, False): SBD, (-1, True): SBU}
#: the next state in the cycle
NEXT_STATE = {SFD: SFU, SFU: SBD, SBD: SBU, SBU: SFD}


@dataclass(frozen=True)
class SwingStateParams:
    """Dead bands of the phase classifier (units in the names)."""

    angular_momentum_deadband_kgm2_s: float = 0.02
    com_offset_deadband_m: float = 0.005

    def __post_init__(self) -> None:
        for name in ("angular_momentum_deadband_kgm2_s", "com_offset_deadband_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {v!r}")


@dataclass(frozen=True)
class SwingPhase:
    """One classification: ``state`` in SWING_STATES, ``substate`` ("SFD-U", "SFD-L", "SBD-U",
    "SBD-L" in the down states, else the state), ``direction`` +1 forward / -1 backward, ``up``,
    the angular momentum about the hand ``L_kgm2_s`` and the COM's horizontal offset ``dx_m``."""

    state: str
    substate: str
    direction: int
    up: bool
    L_kgm2_s: float
    dx_m: float


# -- whole-body quantities (vectorised) ---------------------------------------------------------
def _link_terms(qpos, qvel, params: PrimateParams):
    """(mass, com position, com velocity, inertia, angular rate) of the trunk and both arms."""
    qpos = np.asarray(qpos, dtype=float)
    qvel = np.asarray(qvel, dtype=float)
    s = qpos[..., 0:2]
    s_dot = qvel[..., 0:2]
    phi, phi_dot = qpos[..., 2], qvel[..., 2]
    out = []
    trunk, arm = params.trunk, params.arm
    for angle, rate, link in ((phi, phi_dot, trunk),
                              (phi + qpos[..., 3], phi_dot + qvel[..., 3], arm),
                              (phi + qpos[..., 4], phi_dot + qvel[..., 4], arm)):
        r = s + link.com_m * kin.direction(angle)
        v = s_dot + link.com_m * rate[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        out.append((link.mass_kg, r, v, link.inertia_kgm2, rate))
    return out


def angular_momentum(qpos, qvel, params: PrimateParams, pivot_xz):
    """Whole-body angular momentum about ``pivot_xz`` (kg m^2/s), + when rotating toward +x.

    For a point mass at ``r`` (relative to the pivot) with velocity ``v`` the contribution is
    ``m (r_x v_z - r_z v_x)``; a link rotating with rate ``a_dot`` adds ``I a_dot``.  A body
    hanging below the pivot and moving toward +x has positive ``L``.
    """
    pivot = np.asarray(pivot_xz, dtype=float)
    total = 0.0
    for m, r, v, inertia, rate in _link_terms(qpos, qvel, params):
        rel = r - pivot
        total = total + m * (rel[..., 0] * v[..., 1] - rel[..., 1] * v[..., 0]) + inertia * rate
    return total


def com_offset(qpos, params: PrimateParams, pivot_xz):
    """Horizontal offset (m) of the whole-body centre of mass from ``pivot_xz`` (+ ahead, +x)."""
    return kin.com_pos(qpos, params)[..., 0] - np.asarray(pivot_xz, dtype=float)[..., 0]


def trunk_line_offset(qpos, hand):
    """``sign(theta_h) * sin(phi - theta_h)`` (see the module docstring): > 0 means the hip is
    above the extended line of the holding arm (SFD-U), < 0 below (SFD-L).  ``hand`` is a hand
    name or an array of them (one per sample)."""
    qpos = np.asarray(qpos, dtype=float)
    if isinstance(hand, str):
        th = kin.theta_h(qpos, hand)
    else:
        hand = np.asarray(hand)
        th = np.where(hand == "R", kin.theta_h(qpos, "R"), kin.theta_h(qpos, "L"))
    s = np.sin(qpos[..., 2] - th)
    sign = np.where(th > 0, 1.0, np.where(th < 0, -1.0, 0.0))
    # theta_h == 0: vertical line; folded backward (sin < 0) counts as above
    return np.where(sign != 0, sign * s, -s)


_SUBSTATE_OF = {(SFD, True): "SFD-U", (SFD, False): "SFD-L", (SBD, True): "SBD-U", (SBD, False): "SBD-L"}


def _substate(state: str, offset: float) -> str:
    if state in (SFD, SBD):
        return _SUBSTATE_OF[(state, offset > 0)]
    return state


# -- stateful classifier ----------------------------------------------------------------------
class SwingClassifier:
    """Per-step swing-phase classifier with the latch (see the module docstring).

    ``update(qpos, qvel, hand, pivot_xz)`` returns a :class:`SwingPhase`; ``phase`` is the last
    one (None after :meth:`reset`).  A caller that already has the step's state as floats and
    the links' sines and cosines (the controller, which shares them with its own quantities)
    calls :meth:`update_links` instead.  Call :meth:`reset` when the holding hand changes (a
    grasp): the next sample starts a new half-swing.
    """

    def __init__(self, params: PrimateParams, sp: Optional[SwingStateParams] = None):
        self.params = params
        self.sp = sp or SwingStateParams()
        t, a = params.trunk, params.arm
        self._consts = (t.mass_kg, t.com_m, t.inertia_kgm2, a.mass_kg, a.com_m, a.inertia_kgm2,
                        params.total_mass_kg)
        self.reset()

    def reset(self) -> None:
        self.direction: Optional[int] = None
        self.up = False
        self.hand: Optional[str] = None
        self._last: Optional[tuple] = None

    @property
    def phase(self) -> Optional[SwingPhase]:
        """The last classification (None after :meth:`reset`)."""
        return None if self._last is None else _new_phase(*self._last)

    def update(self, qpos, qvel, hand: str, pivot_xz) -> SwingPhase:
        phi = float(qpos[2])
        a_l, a_r = phi + float(qpos[3]), phi + float(qpos[4])
        th = phi + float(qpos[3 if hand == "L" else 4]) + math.pi
        th = math.pi - (math.pi - th) % (2.0 * math.pi)
        sin, cos = math.sin, math.cos
        self.update_links(hand, float(qpos[0]) - float(pivot_xz[0]), float(qpos[1]) - float(pivot_xz[1]),
                          float(qvel[0]), float(qvel[1]), float(qvel[2]), float(qvel[3]), float(qvel[4]),
                          (sin(phi), cos(phi), sin(a_l), cos(a_l), sin(a_r), cos(a_r)), phi, th)
        return self.phase

    def update_links(self, hand: str, sx: float, sz: float, vx: float, vz: float, wphi: float,
                     w_l: float, w_r: float, trig: tuple, phi: float, theta_h: float):
        """:meth:`update` from the step's floats: the shoulder's offset ``(sx, sz)`` from the
        pivot, the root's velocities ``(vx, vz, wphi)``, the shoulders' rates ``w_l, w_r``,
        ``trig`` (the sines and cosines of the trunk's and the arms' absolute angles, ``(sin phi,
        cos phi, sin a_L, cos a_L, sin a_R, cos a_R)`` with ``a = phi + q_shoulder``), the
        trunk angle ``phi`` and the holding arm's angle ``theta_h`` (wrapped to +-pi).  Returns
        ``(state, substate, direction, L)``; the whole classification is ``phase``."""
        mt, ct, it, ma, ca, ia, mtot = self._consts
        sa, ca_, s_l, c_l, s_r, c_r = trig
        # L and dx (angular_momentum, com_offset) for the three links (trunk, arm L, arm R)
        # written out, each term as the loop over them summed it
        rx, rz = sx + ct * sa, sz - ct * ca_
        ux, uz = vx + ct * wphi * ca_, vz + ct * wphi * sa
        L = 0.0 + (mt * (rx * uz - rz * ux) + it * wphi)
        mx = 0.0 + mt * rx
        rate = wphi + w_l
        rx, rz = sx + ca * s_l, sz - ca * c_l
        ux, uz = vx + ca * rate * c_l, vz + ca * rate * s_l
        L += ma * (rx * uz - rz * ux) + ia * rate
        mx += ma * rx
        rate = wphi + w_r
        rx, rz = sx + ca * s_r, sz - ca * c_r
        ux, uz = vx + ca * rate * c_r, vz + ca * rate * s_r
        L += ma * (rx * uz - rz * ux) + ia * rate
        dx = (mx + ma * rx) / mtot
        # the direction (dead band), the latched down -> up switch and the sub-state
        if hand != self.hand:
            self.direction = None
            self.up = False
            self.hand = hand
        eps_l, eps_x = self.sp.angular_momentum_deadband_kgm2_s, self.sp.com_offset_deadband_m
        direction = self.direction
        if L > eps_l:
            d = 1
        elif L < -eps_l:
            d = -1
        elif direction is not None:
            d = direction
        else:
            d = _initial_direction(dx, eps_x)
        up = self.up
        if d != direction:
            self.direction = d
            up = False
        if not up and d * dx > eps_x:
            up = True
        self.up = up
        if up:
            state = sub = SFU if d > 0 else SBU
        else:
            state = SFD if d > 0 else SBD
            sn = math.sin(phi - theta_h)
            off = (sn if theta_h > 0 else -sn) if theta_h != 0 else -sn
            if d > 0:
                sub = "SFD-U" if off > 0 else "SFD-L"  # _SUBSTATE_OF[(state, off > 0)]
            else:
                sub = "SBD-U" if off > 0 else "SBD-L"
        self._last = (state, sub, d, up, L, dx)
        return state, sub, d, L


def _new_phase(state, substate, direction, up, L, dx) -> SwingPhase:
    """``SwingPhase(state, substate, direction, up, L, dx)``, made without the frozen
    dataclass's per-field ``object.__setattr__`` calls: the same instance dict, so equality,
    hashing, ``repr`` and ``dataclasses`` see the same object."""
    phase = _object_new(SwingPhase)
    _object_setattr(phase, "__dict__", {"state": state, "substate": substate, "direction": direction,
                                        "up": up, "L_kgm2_s": L, "dx_m": dx})
    return phase


_object_new = object.__new__
_object_setattr = object.__setattr__


def _initial_direction(dx: float, eps_x: float) -> int:
    """Direction while |L| is in the dead band from the start: the way gravity will swing the
    body (toward the vertical), forward when the COM is (near) under the hand."""
    return -1 if dx > eps_x else 1


# -- vectorised classification ----------------------------------------------------------------
def classify(qpos, qvel, params: PrimateParams, hands: Sequence[str], pivots_xz,
             sp: Optional[SwingStateParams] = None):
    """Classify samples (n, 5) held by ``hands`` (n,) at ``pivots_xz`` (n, 2).

    Returns a dict of arrays: ``state`` (n,) str, ``substate`` (n,) str, ``direction`` (n,) int,
    ``up`` (n,) bool, ``L_kgm2_s``, ``dx_m``.  A change of hand starts a new half-swing, exactly as
    :meth:`SwingClassifier.reset` does; the result equals running the classifier sample by sample.
    """
    sp = sp or SwingStateParams()
    qpos = np.atleast_2d(np.asarray(qpos, dtype=float))
    qvel = np.atleast_2d(np.asarray(qvel, dtype=float))
    n = qpos.shape[0]
    hands = np.asarray(list(hands))
    pivots = np.broadcast_to(np.asarray(pivots_xz, dtype=float), (n, 2))
    L = angular_momentum(qpos, qvel, params, pivots)
    dx = com_offset(qpos, params, pivots)
    eps_l, eps_x = sp.angular_momentum_deadband_kgm2_s, sp.com_offset_deadband_m
    idx = np.arange(n)
    seg_start = np.ones(n, dtype=bool)
    seg_start[1:] = hands[1:] != hands[:-1]
    seg_first = np.maximum.accumulate(np.where(seg_start, idx, 0))
    raw = np.where(L > eps_l, 1, np.where(L < -eps_l, -1, 0))
    # forward fill the last decided direction within each hand segment
    decided = (raw != 0) | seg_start
    last = np.maximum.accumulate(np.where(decided, idx, 0))
    init = np.where(dx > eps_x, -1, 1)  # used where a segment starts inside the dead band
    first_val = np.where(raw != 0, raw, init)
    direction = first_val[last]
    # half-swing ids: a new one at every segment start or direction change
    hs_start = seg_start.copy()
    hs_start[1:] |= direction[1:] != direction[:-1]
    hs_first = np.maximum.accumulate(np.where(hs_start, idx, 0))
    cond = direction * dx > eps_x
    last_true = np.maximum.accumulate(np.where(cond, idx, -1))
    up = last_true >= hs_first
    state = np.where(direction > 0, np.where(up, SFU, SFD), np.where(up, SBU, SBD)).astype(object)
    off = trunk_line_offset(qpos, hands)
    sub = state.copy()
    down = ~up
    sub[down] = np.char.add(state[down].astype(str), np.where(off[down] > 0, "-U", "-L")).astype(object)
    del seg_first
    return {"state": state.astype(str), "substate": sub.astype(str), "direction": direction.astype(int),
            "up": up, "L_kgm2_s": np.asarray(L, dtype=float), "dx_m": np.asarray(dx, dtype=float)}


def classify_trajectory(traj, sp: Optional[SwingStateParams] = None, grp_from_recorded: bool = True):
    """Classify a recorded :class:`physics.Trajectory`.

    The pivot is the holding (or last holding) hand's palm.  With ``grp_from_recorded`` the
    samples whose recorded controller state is "GRP" (or "HANG", after the last grasp) keep that
    state: GRP is the controller's decision (its alarms), not a swing phase.  Returns the dict of
    :func:`classify`.
    """
    hands = list(traj.reference_hand)
    qpos = traj.qpos
    pivots = np.empty((len(traj), 2))
    hands_arr = np.asarray(hands)
    for h in ("L", "R"):
        mask = hands_arr == h
        if mask.any():
            pivots[mask] = kin.palm_pos(qpos[mask], traj.params, h)
    out = classify(qpos, traj.qvel, traj.params, hands, pivots, sp)
    if grp_from_recorded and traj.state:
        rec = np.asarray(traj.state).astype(str)
        for special in (GRP, HANG):
            mask = rec == special
            out["state"] = np.where(mask, special, out["state"])
            out["substate"] = np.where(mask, special, out["substate"])
    return out


@dataclass(frozen=True)
class StateInterval:
    """A run of one state: samples ``start_index`` .. ``end_index`` (inclusive), times in s."""

    state: str
    start_index: int
    end_index: int
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def as_dict(self):
        return {"state": self.state, "start_index": self.start_index, "end_index": self.end_index,
                "start_s": self.start_s, "end_s": self.end_s}


def state_intervals(time_s, states) -> List[StateInterval]:
    """Runs of equal consecutive states.  An interval ends where the next begins (``end_s`` is
    the next interval's ``start_s``; the last ends at the last sample)."""
    time_s = np.asarray(time_s, dtype=float)
    states = np.asarray(states).astype(str)
    n = states.size
    if n == 0:
        return []
    change = np.flatnonzero(states[1:] != states[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change - 1, [n - 1]])
    out = []
    for s, e in zip(starts, ends):
        t_end = time_s[e + 1] if e + 1 < n else time_s[e]
        out.append(StateInterval(str(states[s]), int(s), int(e), float(time_s[s]), float(t_end)))
    return out


def segment_trajectory(traj, sp: Optional[SwingStateParams] = None, substates: bool = False,
                       grp_from_recorded: bool = True) -> List[StateInterval]:
    """State intervals of a recorded Trajectory (``substates`` splits SFD into SFD-U/SFD-L)."""
    cls = classify_trajectory(traj, sp, grp_from_recorded=grp_from_recorded)
    return state_intervals(traj.time_s, cls["substate"] if substates else cls["state"])


def count_forward_swings(states) -> int:
    """Number of forward half-swings (runs that enter SFD) in a per-sample state sequence."""
    states = np.asarray(states).astype(str)
    if states.size == 0:
        return 0
    sfd = states == SFD
    starts = sfd.copy()
    starts[1:] &= ~sfd[:-1]
    return int(starts.sum())
