"""Parameters of the simplified primate (paper section 3) and of the holders.

Angle conventions (used everywhere in ``physics``):

* The model moves in the vertical x-z plane; +x is the direction of travel, +z is up.
* Every absolute link angle is measured from the downward vertical, positive when the link's
  far end swings toward +x.  A link of length ``L`` at absolute angle ``a`` spans the vector
  ``L * (sin a, -cos a)``.
* ``trunk_angle`` (phi) is the trunk's absolute angle, shoulder to hip.  gamma = phi.
* A shoulder angle ``q`` is the arm's angle relative to the trunk: 0 hangs the arm along the
  trunk (at the side), +pi/2 holds it forward, pi raises it straight overhead, where the arm is
  collinear with the trunk ("trunk parallel to holding arm", paper Table 1).  Positive is
  flexion.  The arm's absolute angle is ``phi + q``.
* theta_h is the angle of the holding arm to the vertical, seen as a pendulum hanging from the
  hand: the direction hand -> shoulder, from the downward vertical, positive when the shoulder is
  ahead of (+x of) the held holder.

Default body: a gibbon-sized (Hylobates lar, about 6 kg) body.
Sources:

* Body mass 6.0 kg and the forelimb share of it (each forelimb about 13 % of body mass, the arm
  plus forearm plus hand about 0.6 m long) follow the segment data of
  Michilsens F., Vereecke E. E., D'Aout K., Aerts P. (2009), "Functional anatomy of the gibbon
  forelimb: adaptations to a brachiating lifestyle", Journal of Anatomy 215(3):335-354, and the
  body proportions in Preuschoft H., Demes B. (1984), "Biomechanics of brachiation", in
  The Lesser Apes (the paper's reference 8).
* The trunk link lumps head, trunk and the flexed hind limbs (4.4 kg, 0.45 m shoulder to hip).
* Segment inertias use the slender-rod model m L^2 / 12 about the centre of mass, as the
  segment-inertia methods of Crompton R. H., Li Y., Alexander R. McN., Wang W., Gunther M. M.
  (1996), "Segment inertial properties of primates", American Journal of Physical Anthropology
  99:547-570, do for limb segments when no scan is available.  These are approximations.
* The shoulder range of motion: gibbon shoulders allow full overhead flexion and hyperflexion
  well past the vertical (Michilsens et al. 2009); we allow -60 .. 240 degrees of flexion in the
  plane, i.e. 60 degrees past overhead.
* The torque limit (40 N m) and the joint-speed cap (15 rad/s) are animation choices, not
  measurements: in development, a prototype of the mid-level controller crossed 27 of 27 test
  rows (6 holders at 0.8 / 1.0 / 1.2 m, flat and +-15 deg) at 20, 40 and 80 N m, 26 of 27 at
  15 N m and no 1.2 m row at 10 N m; and without a cap the light free arm whirled at
  20-56 rad/s, which reads as unnatural.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, fields, replace
from typing import Dict, Optional, Tuple

HANDS = ("L", "R")
GRAVITY_M_S2 = 9.81


def _is_number(value) -> bool:
    """A real number (numpy scalars included), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _is_index(value) -> bool:
    """An integer (numpy integers included), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _check_positive(name: str, value: float) -> None:
    if not _is_number(value) or not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _check_non_negative(name: str, value: float) -> None:
    if not _is_number(value) or not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")


def _check_finite(name: str, value: float) -> None:
    if not _is_number(value) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class Link:
    """One rigid link: mass, length, centre of mass (distance from the shoulder) and inertia."""

    mass_kg: float
    length_m: float
    com_m: float
    inertia_kgm2: float

    def as_dict(self) -> Dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class PrimateParams:
    """The three-link primate.  See the module docstring for sources and conventions.

    ``*_com_m`` is the distance of the link's centre of mass from the shoulder along the link;
    ``*_inertia_kgm2`` is the moment of inertia about that centre of mass, about the plane's
    normal.  ``None`` means "derive": the link midpoint and the slender-rod inertia.
    """

    trunk_mass_kg: float = 4.4
    trunk_length_m: float = 0.45
    trunk_com_m: Optional[float] = None
    trunk_inertia_kgm2: Optional[float] = None
    arm_mass_kg: float = 0.8
    arm_length_m: float = 0.6
    arm_com_m: Optional[float] = None
    arm_inertia_kgm2: Optional[float] = None
    torque_limit_nm: float = 40.0
    shoulder_min_deg: float = -60.0
    shoulder_max_deg: float = 240.0
    joint_damping_nms: float = 0.0
    max_joint_speed_rad_s: float = 15.0

    def __post_init__(self) -> None:
        self.validate()

    # -- validation ---------------------------------------------------------------------------
    def validate(self) -> None:
        for name in ("trunk_mass_kg", "trunk_length_m", "arm_mass_kg", "arm_length_m",
                     "torque_limit_nm", "max_joint_speed_rad_s"):
            _check_positive(name, getattr(self, name))
        for name in ("trunk_inertia_kgm2", "arm_inertia_kgm2"):
            value = getattr(self, name)
            if value is not None:
                _check_positive(name, value)
        for name, length in (("trunk_com_m", self.trunk_length_m), ("arm_com_m", self.arm_length_m)):
            value = getattr(self, name)
            if value is None:
                continue
            _check_finite(name, value)
            if not 0.0 <= value <= length:
                raise ValueError(
                    f"{name} must lie on the link, between 0 and its length {length!r} m, got {value!r}")
        _check_non_negative("joint_damping_nms", self.joint_damping_nms)
        _check_finite("shoulder_min_deg", self.shoulder_min_deg)
        _check_finite("shoulder_max_deg", self.shoulder_max_deg)
        if not self.shoulder_min_deg < self.shoulder_max_deg:
            raise ValueError(
                f"shoulder_min_deg ({self.shoulder_min_deg!r}) must be less than "
                f"shoulder_max_deg ({self.shoulder_max_deg!r})")
        if self.shoulder_max_deg - self.shoulder_min_deg > 360.0:
            raise ValueError(
                f"shoulder range {self.shoulder_min_deg!r}..{self.shoulder_max_deg!r} deg is wider "
                "than a full turn")

    # -- derived ------------------------------------------------------------------------------
    @property
    def trunk(self) -> Link:
        return _links(self)[1]

    @property
    def arm(self) -> Link:
        return _links(self)[2]

    def _make_links(self) -> Tuple[Link, Link]:
        com = self.trunk_length_m / 2 if self.trunk_com_m is None else self.trunk_com_m
        inertia = (self.trunk_mass_kg * self.trunk_length_m ** 2 / 12.0
                   if self.trunk_inertia_kgm2 is None else self.trunk_inertia_kgm2)
        trunk = Link(self.trunk_mass_kg, self.trunk_length_m, com, inertia)
        com = self.arm_length_m / 2 if self.arm_com_m is None else self.arm_com_m
        inertia = (self.arm_mass_kg * self.arm_length_m ** 2 / 12.0
                   if self.arm_inertia_kgm2 is None else self.arm_inertia_kgm2)
        return trunk, Link(self.arm_mass_kg, self.arm_length_m, com, inertia)

    @property
    def total_mass_kg(self) -> float:
        return self.trunk_mass_kg + 2.0 * self.arm_mass_kg

    @property
    def shoulder_range_rad(self) -> Tuple[float, float]:
        return math.radians(self.shoulder_min_deg), math.radians(self.shoulder_max_deg)

    @property
    def reach_m(self) -> float:
        """Largest palm-to-palm distance: both arms straight, 2 * arm length."""
        return 2.0 * self.arm_length_m

    def links(self) -> Dict[str, Dict[str, float]]:
        """Per-link parameters as actually simulated (for reports)."""
        return {"trunk": self.trunk.as_dict(), "arm.L": self.arm.as_dict(), "arm.R": self.arm.as_dict()}

    def with_overrides(self, **overrides) -> "PrimateParams":
        names = {f.name for f in fields(self)}
        for key in overrides:
            if key not in names:
                raise ValueError(f"unknown primate parameter {key!r}; known: {sorted(names)}")
        return replace(self, **overrides)

    def scaled(self, factor: float) -> "PrimateParams":
        """The same body ``factor`` times as long (isometric scaling, geometric similarity):
        lengths and centres of mass x factor, masses x factor^3, inertias x factor^5, the torque
        limit x factor^3 (muscle force goes with cross-section, factor^2, times the moment arm,
        factor: a bigger primate is relatively weaker, as in nature) and joint damping x
        factor^3.5 (that torque at the angular speed of a dynamically similar swing, which goes
        as factor^-1/2).  Shoulder range and joint-speed cap (animation choices) stay."""
        _check_positive("factor", factor)
        f = float(factor)
        opt = lambda v, k: None if v is None else v * f ** k
        return replace(self, trunk_mass_kg=self.trunk_mass_kg * f ** 3,
                       trunk_length_m=self.trunk_length_m * f, trunk_com_m=opt(self.trunk_com_m, 1),
                       trunk_inertia_kgm2=opt(self.trunk_inertia_kgm2, 5),
                       arm_mass_kg=self.arm_mass_kg * f ** 3, arm_length_m=self.arm_length_m * f,
                       arm_com_m=opt(self.arm_com_m, 1), arm_inertia_kgm2=opt(self.arm_inertia_kgm2, 5),
                       torque_limit_nm=self.torque_limit_nm * f ** 3,
                       joint_damping_nms=self.joint_damping_nms * f ** 3.5)

    def as_dict(self) -> Dict[str, Optional[float]]:
        return asdict(self)



#: ``id(params) -> (params, trunk Link, arm Link)``: the derived links of a PrimateParams, made
#: once per object (the per-step controller code reads them thousands of times per run).  Kept
#: outside the instance, so that its attributes (``vars``) stay its fields; the entry holds the
#: params object itself, so its id is not reused while cached.
_LINK_CACHE: Dict[int, tuple] = {}


def _links(params: "PrimateParams") -> tuple:
    entry = _LINK_CACHE.get(id(params))
    if entry is None or entry[0] is not params:
        if len(_LINK_CACHE) >= 256:
            _LINK_CACHE.clear()
        entry = (params, *params._make_links())
        _LINK_CACHE[id(params)] = entry
    return entry

@dataclass(frozen=True)
class HolderLayout:
    """Holders (bars or branches) in the x-z plane.

    ``positions_m`` lists holder centres (x, z).  ``start_holder`` is held by ``start_hand`` at
    the start; ``target_holder`` is the first one to grasp (default: the next in the list).
    """

    positions_m: Tuple[Tuple[float, float], ...]
    radius_m: float = 0.02
    start_holder: int = 0
    start_hand: str = "L"
    target_holder: Optional[int] = None

    def __post_init__(self) -> None:
        points = []
        for i, p in enumerate(self.positions_m):
            if not hasattr(p, "__len__") or len(p) != 2:
                raise ValueError(f"holders[{i}] must be one (x, z) pair, got {p!r}")
            for axis, v in zip("xz", p):
                _check_finite(f"holders[{i}].{axis}_m", v)
            points.append((float(p[0]), float(p[1])))
        object.__setattr__(self, "positions_m", tuple(points))
        self.validate()

    def validate(self) -> None:
        if len(self.positions_m) == 0:
            raise ValueError("holders: at least one holder is needed")
        for i, (x, z) in enumerate(self.positions_m):
            _check_finite(f"holders[{i}].x_m", x)
            _check_finite(f"holders[{i}].z_m", z)
        _check_positive("holder radius_m", self.radius_m)
        if self.start_hand not in HANDS:
            raise ValueError(f"start_hand must be 'L' or 'R', got {self.start_hand!r}")
        n = len(self.positions_m)
        if not (_is_index(self.start_holder) and 0 <= self.start_holder < n):
            raise ValueError(f"start_holder must index one of the {n} holders, got {self.start_holder!r}")
        t = self.target
        if t is not None and not (_is_index(t) and 0 <= t < n):
            raise ValueError(f"target_holder must index one of the {n} holders, got {t!r}")
        if t is not None and t == self.start_holder:
            raise ValueError(f"target_holder ({t}) is the start holder")

    @property
    def target(self) -> Optional[int]:
        if self.target_holder is not None:
            return self.target_holder
        nxt = self.start_holder + 1
        return nxt if nxt < len(self.positions_m) else None

    @property
    def count(self) -> int:
        return len(self.positions_m)


@dataclass(frozen=True)
class SimSettings:
    """Simulation settings: integrator, timestep and the grasp rule.

    ``grip_seat_s``: the grip's seating time.  0 (the default): the grip stays anchored where the
    palm closed, up to ``grasp_tolerance_m`` short of the holder.  Above 0: after a catch the grip
    anchor moves from there to the holder's centre over this time (a quintic smoothstep, zero
    velocity and acceleration at both ends), as fingers closing on a bar pull the hand onto it;
    the work the moving anchor does on the body is booked as ``Trajectory.grip_work_j``.
    """

    timestep_s: float = 0.002
    integrator: str = "RK4"
    grasp_tolerance_m: float = 0.03
    grasp_max_speed_m_s: float = 2.0
    release_on_grasp: bool = True
    advance_target_on_grasp: bool = True
    max_speed_rad_s: float = 1000.0  # divergence guard, far above any real motion
    grip_seat_s: float = 0.0  # after a catch the grip anchor slides from the palm to the holder's centre

    INTEGRATORS = ("RK4", "Euler", "implicit", "implicitfast")

    def __post_init__(self) -> None:
        _check_positive("timestep_s", self.timestep_s)
        if self.timestep_s > 0.02:
            raise ValueError(f"timestep_s must be at most 0.02 s for a stable swing, got {self.timestep_s!r}")
        if self.integrator not in self.INTEGRATORS:
            raise ValueError(f"integrator must be one of {self.INTEGRATORS}, got {self.integrator!r}")
        _check_positive("grasp_tolerance_m", self.grasp_tolerance_m)
        if self.grasp_tolerance_m > 0.03:
            raise ValueError(
                f"grasp_tolerance_m must be at most 0.03 m (a looser grip snaps the hand), got "
                f"{self.grasp_tolerance_m!r}")
        _check_positive("grasp_max_speed_m_s", self.grasp_max_speed_m_s)
        _check_positive("max_speed_rad_s", self.max_speed_rad_s)
        _check_non_negative("grip_seat_s", self.grip_seat_s)
        if self.grip_seat_s > 1.0:
            raise ValueError(f"grip_seat_s must be at most 1 s (a hand hooks onto a bar quickly), got "
                             f"{self.grip_seat_s!r}")
        for name in ("release_on_grasp", "advance_target_on_grasp"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")

    def as_dict(self) -> Dict[str, object]:
        return asdict(self)


@dataclass(frozen=True)
class StartState:
    """The start: which hand holds, the holding arm's angle theta_h, shoulder angles and rates.

    ``shoulder_deg`` and ``shoulder_rate_deg_s`` are (left, right).  ``theta_h_rate_deg_s`` is the
    holding arm's angular velocity about the held holder.
    """

    theta_h_deg: float = 0.0
    shoulder_deg: Tuple[float, float] = (180.0, 0.0)
    theta_h_rate_deg_s: float = 0.0
    shoulder_rate_deg_s: Tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        _check_finite("theta_h_deg", self.theta_h_deg)
        _check_finite("theta_h_rate_deg_s", self.theta_h_rate_deg_s)
        for name in ("shoulder_deg", "shoulder_rate_deg_s"):
            value = getattr(self, name)
            if not hasattr(value, "__len__") or len(value) != 2:
                raise ValueError(f"{name} must have two values (left, right), got {value!r}")
            for i, v in enumerate(value):
                _check_finite(f"{name}[{i}]", v)
            object.__setattr__(self, name, (float(value[0]), float(value[1])))
