"""SPEC.json: the JSON scene description of the headless command (README, "Command line").

``parse_spec(data)`` validates a decoded JSON object and returns a :class:`Spec`; every error is a
:class:`SpecError` whose message starts with the offending field, for example
``spec.holders[2][1]: expected a number, got "a"``.  ``build_scene(scene, spec)`` then builds the
rig, the holders and the torque channels with the extension's own builders, so that the headless
bake and the sidebar operators run the same code.

Units: lengths in metres, angles in degrees, times in seconds, torques in newton metres.  Torque
keys are ``[time_s, torque_nm]`` pairs, time measured from the first frame of the clip
(``time_s = (frame - frame_start) / fps``).

This module does not import bpy at module level; only :func:`build_scene` touches Blender data.
"""
from __future__ import annotations

import math
import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

from ..physics import HolderLayout, PrimateParams, SimSettings, StartState
from ..physics.midlevel import FLIGHT_GAITS, MidLevelParams
from ..physics.ricochet import ballistic_reach_m
from ..physics.optimise import OptimiserConfig
from ..physics.simulator import start_qpos_qvel
from . import controllers as registry
from .bounds import show_value as _show
from .bounds import spec_number as _number
from .character_spec import CharacterSpec, parse_character, resolve_blend
from .bounds import (frame_problem, int32_problem,
                     optimiser_size_problem, run_size_problem)
from .errors import SpecError, read_json_file
from .highlevel_bake import BAKE_FIELDS as HIGH_BAKE_FIELDS, CONFIG_FIELDS as HIGH_CONFIG_FIELDS
from .highlevel_bake import WARM_STARTS


# Extra fields each controller accepts in ``spec.controller`` (besides "type").  The controller
# names themselves come from the registry (:mod:`.controllers`, passed in as ``controllers``); a later
# controller (mid, mid-low, high, high-low) adds its fields here and a branch in
# ``_parse_controller`` if it needs settings from the spec.
#: The mid-level bake's own settings (not MidLevelParams): the torque keys' tolerance and the
#: settle time after the last grasp.
MID_BAKE_FIELDS = ("torque_tolerance_nm", "settle_s", "sparse_keys")
MID_FIELDS = tuple(MidLevelParams.__dataclass_fields__) + MID_BAKE_FIELDS
#: The high-level bake's settings (highlevel_bake.BAKE_FIELDS) and the OptimiserConfig fields it
#: exposes (highlevel_bake.CONFIG_FIELDS); torque keys give the "curves" warm start.
HIGH_FIELDS = HIGH_BAKE_FIELDS + HIGH_CONFIG_FIELDS + ("torque_keys", "interpolation")
CONTROLLER_FIELDS: Dict[str, Tuple[str, ...]] = {
    "free": (),
    "low": ("torque_keys", "interpolation"),
    "mid": MID_FIELDS,
    "mid-low": MID_FIELDS,
    "high": HIGH_FIELDS,
    "high-low": HIGH_FIELDS,
}
def _settings_fields(name: str) -> Tuple[dataclasses.Field, ...]:
    """The settings fields of a registered controller without a parser of its own here (its
    ``Controller.settings`` dataclasses): a controller added to the registry is configured from
    ``spec.controller`` by its settings' names, as the sidebar shows them."""
    if name in CONTROLLER_FIELDS or name not in registry.names():
        return ()
    return tuple(f for dc in registry.get(name).settings for f in dataclasses.fields(dc))


def _first_stage(name: str) -> str:
    """The controller a name bakes first (``mid`` for ``mid-low`` and ``mid-handback``)."""
    return registry.stages(name)[0] if name in registry.choices() else name


def _controller_fields(name: str) -> Tuple[str, ...]:
    own = CONTROLLER_FIELDS.get(name, CONTROLLER_FIELDS.get(_first_stage(name), ()))
    return own + tuple(f.name for f in _settings_fields(name))
TORQUE_INTERPOLATIONS = ("BEZIER", "LINEAR", "CONSTANT")
#: Torque keys are stored as float32 F-curve keys; anything this large is a typo.
MAX_TORQUE_KEY_NM = 1e6

_TOP_FIELDS = ("description", "primate", "holders", "holder_radius_m", "start",
               "controller", "sim", "fps", "frame_start", "frame_end", "character")
_START_FIELDS = ("holding_hand", "holding_arm_angle_deg", "holding_arm_rate_deg_s",
                 "joint_angles_deg", "joint_velocities_deg_s")
_SIM_FIELDS = ("timestep_s", "integrator", "grasp_tolerance_m", "grasp_max_speed_m_s", "grip_seat_s")


@dataclass(frozen=True)
class TorqueKeys:
    """Torque keys of the low-level controller, per anatomical shoulder.

    ``keys_s_nm[hand]`` is a tuple of ``(time_s, torque_nm)`` sorted by time.
    """

    keys_s_nm: Dict[str, Tuple[Tuple[float, float], ...]]
    interpolation: str = "BEZIER"


@dataclass(frozen=True)
class Spec:
    """A validated SPEC.json."""

    primate: PrimateParams
    holders: HolderLayout
    start: StartState
    settings: SimSettings
    controller: str
    torque: Optional[TorqueKeys]
    fps: int
    frame_start: int
    frame_end: int
    description: str = ""
    raw: Dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    #: mid / mid-low: overrides of MidLevelParams and of MID_BAKE_FIELDS, by name (validated)
    mid: Dict[str, Any] = field(default_factory=dict)
    #: high / high-low: the high-level bake's settings (HIGH_BAKE_FIELDS, HIGH_CONFIG_FIELDS)
    high: Dict[str, Any] = field(default_factory=dict)
    #: another registered controller: its settings (its dataclasses' fields), by name (validated)
    controller_settings: Dict[str, Any] = field(default_factory=dict)
    #: +1.0 for holders listed along +x, -1.0 along -x (the rig is built turned round);
    #: ``holders`` is in the physics frame, x mirrored for -1 (world x = direction * x)
    direction: float = 1.0
    #: the character built (gibbon) or bound (an armature) after the rig (character_spec.py)
    character: Optional[CharacterSpec] = None

    @property
    def duration_s(self) -> float:
        return (self.frame_end - self.frame_start) / self.fps


# -- small typed readers -------------------------------------------------------------------------
def _integer(path: str, value: Any) -> int:
    """An integer that a 32-bit integer property holds (a float with an integer value counts)."""
    if isinstance(value, bool) or not isinstance(value, int):
        if not (isinstance(value, float) and value.is_integer()):
            raise SpecError(f"{path}: expected an integer, got {_show(value)}")
        value = int(value)
    problem = int32_problem(value)
    if problem:
        raise SpecError(f"{path}: {problem}")
    return value


def _frame(path: str, value: Any) -> int:
    frame = _integer(path, value)
    problem = frame_problem(frame)
    if problem:
        raise SpecError(f"{path}: {problem} (Blender would clamp it, and the keys would not follow)")
    return frame


def _object(path: str, value: Any, known: Sequence[str]) -> Dict[str, Any]:
    if not isinstance(value, dict):
        raise SpecError(f"{path}: expected an object, got {_show(value)}")
    for key in value:
        if key not in known:
            raise SpecError(f"{path}.{key}: unknown field; known fields: {', '.join(known)}")
    return value


def _like(path: str, value: Any, default: Any) -> Any:
    """``value`` checked as the type of the field's ``default``: true/false, an integer or a
    number."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise SpecError(f"{path}: expected true or false, got {_show(value)}")
        return value
    if isinstance(default, int):
        return _integer(path, value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise SpecError(f"{path}: expected a string, got {_show(value)}")
        return value
    return _number(path, value)


def _list(path: str, value: Any, length: Optional[int] = None) -> List[Any]:
    if not isinstance(value, list):
        raise SpecError(f"{path}: expected a list, got {_show(value)}")
    if length is not None and len(value) != length:
        raise SpecError(f"{path}: expected {length} values, got {len(value)}")
    return value


def _pair(path: str, value: Any) -> Tuple[float, float]:
    items = _list(path, value, 2)
    return _number(f"{path}[0]", items[0]), _number(f"{path}[1]", items[1])


def _wrap(path: str, error: ValueError) -> SpecError:
    return SpecError(f"{path}: {error}")


# -- sections ------------------------------------------------------------------------------------
def _parse_primate(value: Any) -> PrimateParams:
    """The primate's parameters: the defaults with the spec's overrides, by their names in
    PrimateParams, plus ``mass_kg``, the whole body's mass (trunk + two arms)."""
    names = tuple(PrimateParams.__dataclass_fields__) + ("mass_kg",)
    overrides = _object("spec.primate", value, names)
    clean: Dict[str, Any] = {}
    for key, item in overrides.items():
        clean[key] = None if item is None else _number(f"spec.primate.{key}", item)
    if clean.get("mass_kg") is not None:
        clean.update(_split_body_mass(clean))
    clean.pop("mass_kg", None)
    try:
        return PrimateParams(**clean)
    except ValueError as error:
        raise _wrap("spec.primate", error) from None


def _split_body_mass(clean: Dict[str, Any]) -> Dict[str, float]:
    """``mass_kg`` as trunk and arm masses.  Alone it scales the default masses (same
    proportions); with ``arm_mass_kg`` (or ``trunk_mass_kg``) the trunk (or each arm) takes the
    rest; with both they must add up to it."""
    total = clean["mass_kg"]
    if not total > 0:
        raise SpecError(f"spec.primate.mass_kg: the body mass must be positive, got {total!r}")
    trunk, arm = clean.get("trunk_mass_kg"), clean.get("arm_mass_kg")
    if trunk is None and arm is None:
        d = PrimateParams()
        scale = total / (d.trunk_mass_kg + 2.0 * d.arm_mass_kg)
        return {"trunk_mass_kg": d.trunk_mass_kg * scale, "arm_mass_kg": d.arm_mass_kg * scale}
    if trunk is not None and arm is not None:
        if abs(trunk + 2.0 * arm - total) > 1e-9 * max(1.0, total):
            raise SpecError(f"spec.primate.mass_kg: {total:g} kg, but trunk_mass_kg + 2 x arm_mass_kg "
                            f"= {trunk + 2.0 * arm:g} kg; give mass_kg or the link masses, not both")
        return {}
    if arm is not None:
        rest = total - 2.0 * arm
        if not rest > 0:
            raise SpecError(f"spec.primate.mass_kg: {total:g} kg leaves nothing for the trunk after two "
                            f"arms of arm_mass_kg {arm:g} kg")
        return {"trunk_mass_kg": rest}
    rest = (total - trunk) / 2.0
    if not rest > 0:
        raise SpecError(f"spec.primate.mass_kg: {total:g} kg leaves nothing for the arms after "
                        f"trunk_mass_kg {trunk:g} kg")
    return {"arm_mass_kg": rest}


def _can_fly(data: Dict[str, Any], override: Optional[str]) -> bool:
    """Whether the spec's controller flies to far holders: the mid level (first stage) with a
    gait that has flight (``physics.ricochet``: "auto" or "ricochetal").  A malformed
    controller is left to ``_parse_controller`` / ``_parse_mid`` to report."""
    value = data.get("controller", {})
    if not isinstance(value, dict):
        return False
    kind = override or value.get("type", "")
    if not isinstance(kind, str) or kind not in registry.choices() or _first_stage(kind) != "mid":
        return False
    return value.get("gait", MidLevelParams().gait) in FLIGHT_GAITS


def _parse_holders(data: Dict[str, Any], params: PrimateParams, hand: str,
                   can_fly: bool = False) -> Tuple[HolderLayout, float]:
    """The holders in the physics frame and the direction they are listed in (+1 along +x,
    -1 along -x: then the x are mirrored).  ``can_fly``: a holder beyond two arm lengths is
    accepted up to the flight's ballistic reach (``physics.ricochet.ballistic_reach_m``)."""
    if "holders" not in data:
        raise SpecError("spec.holders: required field is missing (a list of [x_m, z_m])")
    items = _list("spec.holders", data["holders"])
    if len(items) < 2:
        raise SpecError(f"spec.holders: expected at least 2 holders (holder 0 is held at the "
                        f"start), got {len(items)}")
    positions = [_pair(f"spec.holders[{i}]", item) for i, item in enumerate(items)]
    radius_m = _number("spec.holder_radius_m", data.get("holder_radius_m", 0.02), positive=True)
    reach_m = params.reach_m
    direction = -1.0 if positions[1][0] < positions[0][0] else 1.0
    sign = "+" if direction > 0 else "-"
    for i in range(1, len(positions)):
        (x0, z0), (x1, z1) = positions[i - 1], positions[i]
        if not direction * (x1 - x0) > 0:
            # The scene orders holders the way the rig faces and targets the next one.
            raise SpecError(f"spec.holders[{i}][0]: holders must be listed in one direction, along "
                            f"{sign}x as holders[0] -> holders[1]; x = {x1:g} m is not "
                            f"{'beyond' if direction > 0 else 'before'} holders[{i - 1}] x = {x0:g} m")
        gap_m = math.hypot(x1 - x0, z1 - z0)
        flight_m = ballistic_reach_m(params, rise_m=z1 - z0)
        if gap_m > reach_m and can_fly and gap_m > flight_m:
            raise SpecError(f"spec.holders[{i}]: {gap_m:.3f} m from holders[{i - 1}], beyond the "
                            f"primate's ballistic reach of {flight_m:.3f} m (2 x arm_length_m plus "
                            f"the flight's throw; physics/ricochet.py ballistic_reach_m)")
        if gap_m > reach_m and not can_fly:
            fly = (f"; a mid-level gait with flight (gait \"auto\" or \"ricochetal\") reaches "
                   f"{flight_m:.3f} m" if gap_m <= flight_m else "")
            raise SpecError(f"spec.holders[{i}]: {gap_m:.3f} m from holders[{i - 1}], beyond the "
                            f"primate's reach of {reach_m:.3f} m (2 x arm_length_m){fly}")
        if gap_m < 2 * radius_m:
            raise SpecError(f"spec.holders[{i}]: overlaps holders[{i - 1}] ({gap_m:.3f} m apart)")
    try:
        return HolderLayout(positions_m=tuple((direction * x, z) for x, z in positions),
                            radius_m=radius_m, start_holder=0, start_hand=hand), direction
    except ValueError as error:
        raise _wrap("spec.holders", error) from None


def _parse_start(value: Any) -> Tuple[str, StartState]:
    start = _object("spec.start", value, _START_FIELDS)
    hand = start.get("holding_hand", "L")
    if hand not in ("L", "R"):
        raise SpecError(f"spec.start.holding_hand: expected \"L\" or \"R\", got {_show(hand)}")
    theta_h_deg = _number("spec.start.holding_arm_angle_deg", start.get("holding_arm_angle_deg", 0.0))
    theta_rate = _number("spec.start.holding_arm_rate_deg_s", start.get("holding_arm_rate_deg_s", 0.0))
    default_angles = [180.0, 0.0] if hand == "L" else [0.0, 180.0]
    angles = _pair("spec.start.joint_angles_deg", start.get("joint_angles_deg", default_angles))
    rates = _pair("spec.start.joint_velocities_deg_s", start.get("joint_velocities_deg_s", [0.0, 0.0]))
    try:
        state = StartState(theta_h_deg=theta_h_deg, shoulder_deg=angles,
                           theta_h_rate_deg_s=theta_rate, shoulder_rate_deg_s=rates)
    except ValueError as error:
        raise _wrap("spec.start", error) from None
    return hand, state


def _parse_sim(value: Any) -> SimSettings:
    sim = _object("spec.sim", value, _SIM_FIELDS)
    clean: Dict[str, Any] = {}
    for key, item in sim.items():
        if key == "integrator":
            if item not in SimSettings.INTEGRATORS:
                raise SpecError(f"spec.sim.integrator: expected one of "
                                f"{', '.join(SimSettings.INTEGRATORS)}, got {_show(item)}")
            clean[key] = item
        else:  # (grip_seat_s may be 0: no seating; SimSettings refuses a negative one by name)
            clean[key] = _number(f"spec.sim.{key}", item, positive=key != "grip_seat_s")
    try:
        return SimSettings(**clean)
    except ValueError as error:
        raise _wrap("spec.sim", error) from None


def _parse_torque_keys(value: Any, interpolation: str) -> TorqueKeys:
    """Keys after the clip's end are kept (they shape the curve's last stretch) but unused."""
    keys = _object("spec.controller.torque_keys", value, ("L", "R"))
    out: Dict[str, Tuple[Tuple[float, float], ...]] = {}
    for hand in ("L", "R"):
        path = f"spec.controller.torque_keys.{hand}"
        items = _list(path, keys.get(hand, []))
        pairs = [_pair(f"{path}[{i}]", item) for i, item in enumerate(items)]
        for i, (time_s, torque_nm) in enumerate(pairs):
            if abs(torque_nm) > MAX_TORQUE_KEY_NM:
                raise SpecError(f"{path}[{i}][1]: {torque_nm:g} N m is beyond any shoulder torque "
                                f"(at most {MAX_TORQUE_KEY_NM:g}; the physics clips to "
                                "primate.torque_limit_nm anyway)")
            if time_s < 0:
                raise SpecError(f"{path}[{i}][0]: time {time_s:g} s is before the clip's start "
                                "(times count from frame_start)")
            if i and time_s <= pairs[i - 1][0]:
                raise SpecError(f"{path}[{i}][0]: times must increase, {time_s:g} s follows "
                                f"{pairs[i - 1][0]:g} s")
        out[hand] = tuple(pairs)
    if not out["L"] and not out["R"]:
        raise SpecError("spec.controller.torque_keys: the low controller needs keys for L or R")
    return TorqueKeys(keys_s_nm=out, interpolation=interpolation)


def _parse_controller(value: Any, override: Optional[str], controllers: Sequence[str]
                      ) -> Tuple[str, Optional[TorqueKeys]]:
    if not isinstance(value, dict):
        raise SpecError(f"spec.controller: expected an object, got {_show(value)}")
    kind = value.get("type", "low" if "torque_keys" in value else "free")
    declared = kind
    if kind not in controllers:
        raise SpecError(f"spec.controller.type: expected one of {', '.join(controllers)}, "
                        f"got {_show(kind)}")
    if override is not None:
        if override not in controllers:
            raise SpecError(f"--controller: expected one of {', '.join(controllers)}, "
                            f"got {_show(override)}")
        kind = override
    known = ("type",) + _controller_fields(declared) + (
        _controller_fields(kind) if kind != declared else ())
    _object("spec.controller", value, known)
    if _first_stage(kind) == "high":
        if "torque_keys" not in value:
            return kind, None  # optional there: the "curves" warm start
    elif kind != "low":
        return kind, None
    interpolation = value.get("interpolation", "BEZIER")
    if interpolation not in TORQUE_INTERPOLATIONS:
        raise SpecError(f"spec.controller.interpolation: expected one of "
                        f"{', '.join(TORQUE_INTERPOLATIONS)}, got {_show(interpolation)}")
    if "torque_keys" not in value:
        raise SpecError("spec.controller.torque_keys: required by the low controller "
                        "({\"L\": [[time_s, torque_nm], ...], \"R\": [...]})")
    return kind, _parse_torque_keys(value["torque_keys"], interpolation)


def _parse_mid(value: Any, params: PrimateParams) -> Dict[str, Any]:
    """The mid-level overrides of ``spec.controller`` (MidLevelParams fields by name, plus
    ``torque_tolerance_nm`` and ``settle_s``), each checked on its own so that an error names
    its field."""
    if not isinstance(value, dict):
        return {}
    defaults = {f: MidLevelParams.__dataclass_fields__[f].default
                for f in MidLevelParams.__dataclass_fields__}
    clean: Dict[str, Any] = {}
    for name in MID_FIELDS:
        if name not in value:
            continue
        path, item = f"spec.controller.{name}", value[name]
        if name == "sparse_keys":
            clean[name] = _like(path, item, False)
            continue
        if name in MID_BAKE_FIELDS:
            clean[name] = _number(path, item, positive=(name == "torque_tolerance_nm"))
            if name == "settle_s" and clean[name] < 0:
                raise SpecError(f"{path}: expected a number >= 0, got {_show(item)}")
            continue
        clean[name] = _like(path, item, defaults[name])
        try:
            MidLevelParams(**{name: clean[name]})
        except ValueError as error:
            raise SpecError(f"{path}: {error}") from None
    overrides = {k: v for k, v in clean.items() if k not in MID_BAKE_FIELDS}
    try:
        MidLevelParams(**overrides).check_against(params)
    except ValueError as error:
        raise SpecError(f"spec.controller: {error}") from None
    return clean


def _parse_high(value: Any) -> Dict[str, Any]:
    """The high-level settings of ``spec.controller``, each checked on its own (the error names
    its field): seed, warm_start, threads, max_grasps and the OptimiserConfig fields."""
    if not isinstance(value, dict):
        return {}
    defaults = {f: OptimiserConfig.__dataclass_fields__[f].default for f in HIGH_CONFIG_FIELDS}
    clean: Dict[str, Any] = {}
    for name in HIGH_BAKE_FIELDS + HIGH_CONFIG_FIELDS:
        if name not in value:
            continue
        path, item = f"spec.controller.{name}", value[name]
        if name == "warm_start":
            if item not in WARM_STARTS:
                raise SpecError(f"{path}: expected one of {', '.join(WARM_STARTS)}, got {_show(item)}")
            clean[name] = item
            continue
        if name in ("seed", "threads", "max_grasps"):
            n = _integer(path, item)
            if n < 0:
                raise SpecError(f"{path}: expected an integer >= 0, got {_show(item)}")
            if optimiser_size_problem(name, n):
                raise SpecError(f"{path}: {optimiser_size_problem(name, n)}")
            clean[name] = n
            continue
        clean[name] = _like(path, item, defaults[name])
        if not isinstance(clean[name], bool) and clean[name] < 0:
            kind = "an integer" if isinstance(clean[name], int) else "a number"
            raise SpecError(f"{path}: expected {kind} >= 0, got {_show(item)}")
        if isinstance(clean[name], int) and optimiser_size_problem(name, clean[name]):
            raise SpecError(f"{path}: {optimiser_size_problem(name, clean[name])}")
        try:
            OptimiserConfig(**{name: clean[name]})
        except ValueError as error:
            raise SpecError(f"{path}: {error}") from None
    if clean.get("warm_start") == "curves" and "torque_keys" not in value:
        raise SpecError("spec.controller.torque_keys: required by warm_start \"curves\" (the curves "
                        "the optimiser starts from: {\"L\": [[time_s, torque_nm], ...], \"R\": [...]})")
    return clean


def _parse_settings(kind: str, value: Any) -> Dict[str, Any]:
    """A registered controller's settings from ``spec.controller`` (:func:`_settings_fields`),
    each checked as its field's type and by its dataclass (the error names the field)."""
    clean: Dict[str, Any] = {}
    if not isinstance(value, dict) or not _settings_fields(kind):
        return clean
    for f in _settings_fields(kind):
        if f.name not in value:
            continue
        path = f"spec.controller.{f.name}"
        clean[f.name] = _like(path, value[f.name], f.default)
    for dc in registry.get(kind).settings:
        names = {f.name for f in dataclasses.fields(dc)}
        try:
            dc(**{k: v for k, v in clean.items() if k in names})
        except (TypeError, ValueError) as error:
            raise SpecError(f"spec.controller: {error}") from None
    return clean


def parse_spec(data: Any, controller: Optional[str] = None,
               controllers: Optional[Sequence[str]] = None) -> Spec:
    """Validate a decoded SPEC.json object.

    ``controller`` (the ``--controller`` option) overrides ``spec.controller.type``;
    ``controllers`` lists the controller names the bake knows (default: the registry's
    :func:`.controllers.choices`).
    """
    controllers = registry.choices() if controllers is None else controllers
    top = _object("spec", data, _TOP_FIELDS)
    description = top.get("description", "")
    if not isinstance(description, str):
        raise SpecError(f"spec.description: expected a string, got {_show(description)}")
    fps = _integer("spec.fps", top.get("fps", 24))
    if not 1 <= fps <= 1000:
        raise SpecError(f"spec.fps: expected 1..1000, got {fps}")
    frame_start = _frame("spec.frame_start", top.get("frame_start", 1))
    frame_end = _frame("spec.frame_end", top.get("frame_end", frame_start + 10 * fps))  # 10 s
    if frame_end <= frame_start:
        raise SpecError(f"spec.frame_end: must be after frame_start ({frame_start}), got {frame_end}")
    params = _parse_primate(top.get("primate", {}))
    hand, start = _parse_start(top.get("start", {}))
    for i, angle_deg in enumerate(start.shoulder_deg):
        if not params.shoulder_min_deg <= angle_deg <= params.shoulder_max_deg:
            raise SpecError(f"spec.start.joint_angles_deg[{i}]: {angle_deg:g} deg is outside the "
                            f"shoulder range {params.shoulder_min_deg:g}..{params.shoulder_max_deg:g} deg")
    holders, direction = _parse_holders(top, params, hand, _can_fly(top, controller))
    settings = _parse_sim(top.get("sim", {}))
    too_large = run_size_problem(frame_start, frame_end, fps, settings.timestep_s)
    if too_large:
        raise SpecError(f"spec (frame_start, frame_end, fps, sim.timestep_s): {too_large}")
    kind, torque = _parse_controller(top.get("controller", {}), controller, tuple(controllers))
    mid = _parse_mid(top.get("controller", {}), params) if _first_stage(kind) == "mid" else {}
    high = _parse_high(top.get("controller", {})) if _first_stage(kind) == "high" else {}
    others = _parse_settings(kind, top.get("controller", {}))
    character = (parse_character(top["character"], top.get("primate"))
                 if "character" in top else None)
    return Spec(primate=params, holders=holders, start=start, settings=settings,
                controller=kind, torque=torque, fps=fps, frame_start=frame_start,
                frame_end=frame_end, description=description, raw=dict(top), mid=mid,
                high=high, controller_settings=others, direction=direction, character=character)


def load_spec(path: str, controller: Optional[str] = None,
              controllers: Optional[Sequence[str]] = None) -> Spec:
    """Read and validate SPEC.json at ``path`` (``character.blend`` relative to its folder)."""
    spec = parse_spec(read_json_file(path, "spec", SpecError), controller, controllers)
    if spec.character is not None:
        spec = dataclasses.replace(spec, character=resolve_blend(spec.character, path))
    return spec


def _check_character_fits(spec: "Spec", params: PrimateParams) -> None:
    """The spec's holders (and mid-level settings) checked again with the primate that the
    character's proportions made (the same checks as parse_spec, with spec.character named)."""
    try:
        _parse_holders(spec.raw, params, spec.holders.start_hand)
        if _first_stage(spec.controller) == "mid":
            _parse_mid(spec.raw.get("controller", {}), params)
    except SpecError as err:
        raise SpecError(f"spec.character: with the character's proportions (trunk_length_m "
                        f"{params.trunk_length_m:.3f}, arm_length_m {params.arm_length_m:.3f}): "
                        f"{err}") from None


def build_scene(scene, spec: Spec):
    """Build ``spec`` into ``scene`` with the extension's builders; return the rig object.

    Sets the frame rate and range, adds the holders (holder 0 becomes the start holder), the
    primate (placed at its start pose's shoulder point), its start state, simulation settings and
    controller, and, for the low controller, the torque F-curves from ``spec.torque`` (keys at
    ``frame_start + time_s * fps``); then the character of ``spec.character`` (the gibbon
    built, or an armature bound: character_scene.build_character).
    """
    # lazy: the builders need bpy, and this module imports without it (see the module docstring)
    from . import character_scene as _character, holders as _holders, rig as _rig, torque as _torque

    scene.render.fps = spec.fps
    scene.render.fps_base = 1.0
    scene.frame_start = spec.frame_start
    scene.frame_end = spec.frame_end
    scene.frame_current = spec.frame_start

    d = spec.direction  # world x = d * physics x
    holder_objs = [_holders.add_holder(scene, d * x_m, z_m, spec.holders.radius_m)
                   for x_m, z_m in spec.holders.positions_m]
    hand = spec.holders.start_hand
    qpos, _qvel = start_qpos_qvel(spec.primate, spec.holders.positions_m[0], hand, spec.start)
    rig = _rig.build_primate(scene, spec.primate, location_m=(d * float(qpos[0]), float(qpos[1])))
    _rig.face(rig, d)
    s = rig.brachiation
    st = s.start
    st.holder = holder_objs[0]
    st.holding_hand = hand
    st.theta_h_deg = spec.start.theta_h_deg
    st.theta_h_rate_deg_s = spec.start.theta_h_rate_deg_s
    st.shoulder_L_deg, st.shoulder_R_deg = spec.start.shoulder_deg
    st.shoulder_L_rate_deg_s, st.shoulder_R_rate_deg_s = spec.start.shoulder_rate_deg_s
    sim = s.sim
    sim.timestep_s = spec.settings.timestep_s
    sim.integrator = spec.settings.integrator
    sim.grasp_tolerance_m = spec.settings.grasp_tolerance_m
    sim.grasp_max_speed_m_s = spec.settings.grasp_max_speed_m_s
    sim.grip_seat_s = spec.settings.grip_seat_s
    s.use_scene_range = True
    try:
        s.controller = spec.controller
    except TypeError:
        pass  # a controller the panel does not list yet; the bake is told it explicitly
    if _first_stage(spec.controller) == "mid":
        s.controller = 'mid'
        for name, value in spec.mid.items():
            setattr(s.mid, name, value)
    if _first_stage(spec.controller) == "high":
        s.controller = 'high'
        for name, value in spec.high.items():
            setattr(s.high, name, value.upper() if name == "warm_start" else value)
    if spec.controller_settings:
        group = getattr(s, spec.controller)
        for name, value in spec.controller_settings.items():
            setattr(group, name, value)
    if spec.torque is not None:
        for key_hand, keys in spec.torque.keys_s_nm.items():
            if not keys:
                continue
            frames = [spec.frame_start + time_s * spec.fps for time_s, _ in keys]
            _torque.write_torque_keys(rig, key_hand, frames, [torque for _, torque in keys],
                                      interpolation=spec.torque.interpolation)
    if spec.character is not None:
        _character.build_character(scene, rig, spec, check_fits=_check_character_fits)
    return rig
