"""What a simulation run records: per-sample state outputs, events and a summary.

The state outputs are the paper's (section 4.1: angles, velocities, accelerations; section 6:
E_k, E_p, D_gt) plus the grasp-control quantities theta_h, alpha and gamma (section 4.2.2).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import body
from . import kinematics as kin
from .params import GRAVITY_M_S2, HolderLayout, PrimateParams


@dataclass(frozen=True)
class Event:
    """A grasp, release, miss or fall.  ``holder`` indexes HolderLayout.positions_m.

    A "fall" (the body airborne and its centre of mass below ``Simulator.fall_z_m``; the run
    ends there) has hand "", holder -1 and ``position_m``, the centre of mass (x, z) then."""

    time_s: float
    type: str  # "grasp" | "release" | "miss" | "fall"
    hand: str
    holder: int
    palm_speed_m_s: float = 0.0
    kinetic_energy_lost_j: float = 0.0
    position_m: Optional[Tuple[float, float]] = None

    def as_dict(self) -> Dict[str, object]:
        out = {"time_s": self.time_s, "type": self.type, "hand": self.hand, "holder": self.holder,
               "palm_speed_m_s": self.palm_speed_m_s,
               "kinetic_energy_lost_j": self.kinetic_energy_lost_j}
        if self.position_m is not None:
            out["position_m"] = [float(v) for v in self.position_m]
        return out


@dataclass(frozen=True)
class Flight:
    """One release into flight (no hand holding afterwards) and how it ended.

    ``com_m`` / ``com_vel_m_s``: the centre of mass (x, z) and its velocity at the release;
    in flight it is a parabola under gravity whatever the shoulders do.  ``ref_z_m`` is the
    height of the holder let go (the apex height is relative to it).  ``catch_*`` set when a
    hand grasps, ``fall_time_s`` when the run ended in a fall; neither while still airborne."""

    release_time_s: float
    hand: str
    holder: int
    com_m: Tuple[float, float]
    com_vel_m_s: Tuple[float, float]
    ref_z_m: float
    catch_time_s: Optional[float] = None
    catch_hand: str = ""
    catch_holder: int = -1
    fall_time_s: Optional[float] = None

    def end_time_s(self, run_end_s: float) -> float:
        """When the flight ended: the catch, the fall, or (still airborne) ``run_end_s``."""
        for t in (self.catch_time_s, self.fall_time_s):
            if t is not None:
                return t
        return max(run_end_s, self.release_time_s)

    def as_dict(self, run_end_s: float) -> Dict[str, object]:
        """Summary record: airborne duration and the apex of the COM parabola over it
        (relative to the released holder)."""
        end = self.end_time_s(run_end_s)
        airborne = end - self.release_time_s
        vz = self.com_vel_m_s[1]
        t_apex = min(max(vz / GRAVITY_M_S2, 0.0), airborne)
        apex = self.com_m[1] + vz * t_apex - 0.5 * GRAVITY_M_S2 * t_apex ** 2
        return {"release_time_s": self.release_time_s, "hand": self.hand, "holder": self.holder,
                "catch_time_s": self.catch_time_s, "catch_hand": self.catch_hand or None,
                "catch_holder": self.catch_holder if self.catch_holder >= 0 else None,
                "fall_time_s": self.fall_time_s, "airborne_s": airborne,
                "apex_com_height_m": apex - self.ref_z_m,
                "apex_time_s": self.release_time_s + t_apex}


@dataclass
class Trajectory:
    """Per-sample arrays (length n) of one run.  Angles in radians, SI units throughout.

    ``qpos``/``qvel``/``qacc`` are (n, 5): shoulder x, z, trunk angle, shoulder L, shoulder R.
    ``holding_hand`` is "L", "R" or "" (no hand holds); quantities "relative to the held holder"
    use the last held one while nothing is held.  ``d_gt_m`` and ``alpha_rad`` are NaN once no
    target remains.  ``step_time_s`` (m,) and ``step_torque_nm`` (m, 2) are the torques (L, R)
    applied over every physics step of the run (clipped to the limit), whatever the sampling: the
    one record of what a controller commanded.  ``actuator_work_j``, ``damping_work_j`` (<= 0),
    ``impact_loss_j`` and ``grip_work_j`` (the work a seating grip's moving anchor did on the body,
    ``SimSettings.grip_seat_s``; zero without seating) are cumulative from the run's start: the
    energy ledger E - E0 = actuator - impact + damping + grip.
    """

    params: PrimateParams
    holders: HolderLayout
    timestep_s: float
    time_s: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    qacc: np.ndarray
    torque_nm: np.ndarray
    total_energy_j: np.ndarray
    kinetic_energy_j: np.ndarray
    holding_hand: List[str]
    reference_hand: List[str]
    holding_holder: np.ndarray
    reference_holder: np.ndarray
    target_holder: np.ndarray
    state: List[str]
    actuator_work_j: np.ndarray
    damping_work_j: np.ndarray
    impact_loss_j: np.ndarray
    events: List[Event] = field(default_factory=list)
    step_time_s: Optional[np.ndarray] = None
    step_torque_nm: Optional[np.ndarray] = None
    flights: List[Flight] = field(default_factory=list)
    grip_work_j: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        if self.grip_work_j is None:  # (a run without grip seating: the grips do no work)
            self.grip_work_j = np.zeros(len(self.time_s))

    def __len__(self) -> int:
        return int(self.time_s.size)

    # -- derived outputs ----------------------------------------------------------------------
    @property
    def holder_xz(self) -> np.ndarray:
        return np.asarray(self.holders.positions_m, dtype=float)

    @property
    def shoulder_angles_rad(self) -> np.ndarray:
        return self.qpos[:, 3:5]

    @property
    def shoulder_rates_rad_s(self) -> np.ndarray:
        return self.qvel[:, 3:5]

    @property
    def shoulder_accels_rad_s2(self) -> np.ndarray:
        return self.qacc[:, 3:5]

    @property
    def gamma_rad(self) -> np.ndarray:
        """Trunk to vertical (paper Fig. 3)."""
        return kin.wrap_angle(self.qpos[:, 2])

    @property
    def palm_pos_m(self) -> np.ndarray:
        """(n, 2, 2): [sample, hand L/R, x/z]."""
        return np.stack([kin.palm_pos(self.qpos, self.params, h) for h in ("L", "R")], axis=1)

    @property
    def palm_vel_m_s(self) -> np.ndarray:
        return np.stack([kin.palm_vel(self.qpos, self.qvel, self.params, h) for h in ("L", "R")], axis=1)

    @property
    def com_pos_m(self) -> np.ndarray:
        return kin.com_pos(self.qpos, self.params)

    @property
    def com_height_m(self) -> np.ndarray:
        """Centre-of-mass height relative to the held (or last held) holder."""
        z_ref = self.holder_xz[self.reference_holder, 1]
        return self.com_pos_m[:, 1] - z_ref

    @property
    def potential_energy_j(self) -> np.ndarray:
        """E_P = m g (z_com - z_holder), relative to the held (or last held) holder."""
        return body.potential_energy_j(self.qpos, self.params, self.holder_xz[self.reference_holder, 1])

    @property
    def theta_h_rad(self) -> np.ndarray:
        out = np.empty(len(self))
        for hand, code in (("L", 0), ("R", 1)):
            mask = np.array([h == hand for h in self.reference_hand])
            out[mask] = kin.theta_h(self.qpos[mask], hand)
        return out

    def _per_grasping_hand(self, fn) -> np.ndarray:
        """``fn(qpos, hand, target_xz)`` over the samples, for the grasping (non-reference) hand
        and the current target; NaN where there is no target."""
        out = np.full(len(self), np.nan)
        has_target = self.target_holder >= 0
        target = self.holder_xz[np.where(has_target, self.target_holder, 0)]
        for hand in ("L", "R"):
            mask = np.array([h != hand for h in self.reference_hand], dtype=bool) & has_target
            if mask.any():
                out[mask] = fn(self.qpos[mask], hand, target[mask])
        return out

    @property
    def d_gt_m(self) -> np.ndarray:
        """Distance from the grasping palm to the target holder (NaN when there is no target)."""
        return self._per_grasping_hand(
            lambda q, hand, t: np.linalg.norm(kin.palm_pos(q, self.params, hand) - t, axis=-1))

    @property
    def alpha_rad(self) -> np.ndarray:
        """Signed angle GST at the shoulder, grasping arm to target (NaN without a target)."""
        return self._per_grasping_hand(lambda q, hand, t: kin.alpha(q, self.params, hand, t))

    def time_over_joint_speed_limit_s(self) -> float:
        """Time (s) during which a shoulder turns faster than ``params.max_joint_speed_rad_s``.

        The cap is a realism limit (a light arm must not whirl): controllers respect it; an
        animator's open-loop torque curves can exceed it, and this says by how long.
        """
        if len(self) < 2:
            return 0.0
        over = np.abs(self.shoulder_rates_rad_s).max(axis=1) > self.params.max_joint_speed_rad_s
        dt = np.diff(self.time_s, append=self.time_s[-1])
        return float(np.sum(dt[over]))

    # -- summary ------------------------------------------------------------------------------
    def grasp_events(self) -> List[Event]:
        return [e for e in self.events if e.type == "grasp"]

    def holders_reached(self) -> List[int]:
        return [e.holder for e in self.grasp_events()]

    def energy_unaccounted_j(self) -> float:
        """E(end) - E(start) - (actuator work - impact losses + damping work + the work of seating
        grips, ``grip_work_j``), J: the energy the
        bookkeeping does not count.  About 0 (1e-4 J and less) while the shoulders stay off their
        stops; a shoulder driven into a stop makes it negative (the joint limit is a soft,
        dissipative constraint), so it tells how much a bake lost there."""
        if len(self) < 2:
            return 0.0
        delta = float(self.total_energy_j[-1] - self.total_energy_j[0])
        booked = float(self.actuator_work_j[-1] - self.impact_loss_j[-1] + self.damping_work_j[-1]
                       + self.grip_work_j[-1])
        return delta - booked

    def summary(self) -> Dict[str, object]:
        d_gt = self.d_gt_m
        finite = d_gt[np.isfinite(d_gt)]
        last = self.holders.count - 1
        final_target = self.holders.target_holder if self.holders.target_holder is not None else last
        reached = self.holders_reached()
        return {
            "grasp_success": bool(reached) and (final_target in reached or last in reached),
            "holders_reached": reached,
            "grasps": len(reached),
            "misses": sum(1 for e in self.events if e.type == "miss"),
            "min_d_gt_m": float(finite.min()) if finite.size else None,
            "max_kinetic_energy_j": float(self.kinetic_energy_j.max()),
            "max_potential_energy_j": float(self.potential_energy_j.max()),
            "max_com_height_m": float(self.com_height_m.max()),
            "max_joint_speed_rad_s": float(np.abs(self.shoulder_rates_rad_s).max()),
            "joint_speed_limit_rad_s": float(self.params.max_joint_speed_rad_s),
            "time_over_joint_speed_limit_s": self.time_over_joint_speed_limit_s(),
            "max_abs_torque_nm": float(np.abs(self.torque_nm).max()),
            "actuator_work_j": float(self.actuator_work_j[-1]),
            "impact_loss_j": float(self.impact_loss_j[-1]),
            "damping_loss_j": float(-self.damping_work_j[-1]),
            "grip_work_j": float(self.grip_work_j[-1]),
            "energy_unaccounted_j": self.energy_unaccounted_j(),
            "duration_s": float(self.time_s[-1] - self.time_s[0]),
            **self._flight_summary(),
        }

    def _flight_summary(self) -> Dict[str, object]:
        """``flights`` (one :meth:`Flight.as_dict` per release into flight in this run) and
        ``fall`` (the fall event's dict or None); both keys only when the run had a flight,
        so a run that never let go summarises as before."""
        if not self.flights:
            return {}
        end = float(self.time_s[-1])
        falls = [e for e in self.events if e.type == "fall"]
        return {"flights": [f.as_dict(end) for f in self.flights],
                "fall": falls[0].as_dict() if falls else None}
