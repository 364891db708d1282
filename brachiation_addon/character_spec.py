"""SPEC.json's ``character`` field and the headless bake's character (issue 13).

``spec.character`` is ``"gibbon"`` (the same as ``{"kind": "gibbon"}``): *Add Gibbon Character*
after the scene is built; or an armature bound with *Bind Character*:
``{"armature": NAME, "blend": "CHAR.blend", "preset": "metarig", "bone_map": {...}}``, the
armature ``NAME`` appended from ``blend`` (a path relative to the SPEC.json's folder) with the
meshes it deforms, or, without ``blend``, the armature of that name in the ``--blend`` the spec
is built into.  :func:`parse_character` validates the field (no bpy; every error is a
:class:`errors.SpecError` naming the field); :mod:`.character_scene` builds or binds it once
the rig exists and bakes it after the rig's bake (no bpy here).

Bone map keys: ``trunk`` (a list, the hips first), ``hip``, ``head``, and per side ``upper_arm_L``,
``forearm_L``, ``hand_L``, ``finger_L`` (and ``_R``): the names of the sidebar's bone map.  The
preset (``auto`` by default: the preset whose bone names the armature has) fills the map first,
``bone_map`` then overrides entries; ``custom`` takes ``bone_map`` alone.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from typing import Any, Dict, Optional

from .bounds import number_problem, show_value as _show, spec_number
from .errors import SpecError

KINDS = ("gibbon", "armature")
PRESETS = {"auto": 'AUTO', "metarig": 'METARIG', "rigify": 'RIGIFY', "gibbon": 'GIBBON',
           "custom": 'CUSTOM'}
BONE_MAP_KEYS = ("trunk", "hip", "head") + tuple(
    f"{role}_{side}" for side in ("L", "R") for role in ("upper_arm", "forearm", "hand", "finger"))
GIBBON_FIELDS = ("kind", "head_level", "show_proxy")
ARMATURE_FIELDS = ("kind", "armature", "blend", "preset", "bone_map", "set_proportions",
                   "set_mass", "density_kg_m3", "palm_fraction", "head_level", "show_proxy")
#: spec.primate fields a bound character's proportions (set_proportions) and mass (set_mass) set
LENGTH_FIELDS = ("trunk_length_m", "arm_length_m")
MASS_FIELDS = ("mass_kg", "trunk_mass_kg", "arm_mass_kg", "torque_limit_nm")


@dataclass(frozen=True)
class CharacterSpec:
    """A validated ``spec.character``."""

    kind: str                                   # "gibbon" or "armature"
    armature: str = ""                          # the armature object's name (kind "armature")
    blend: Optional[str] = None                 # the .blend to append it from (absolute after load_spec)
    preset: str = 'AUTO'                        # 'AUTO' or a character.PRESETS key or 'CUSTOM'
    bone_map: Dict[str, Any] = field(default_factory=dict)
    set_proportions: bool = True
    set_mass: bool = True
    density_kg_m3: Optional[float] = None
    palm_fraction: Optional[float] = None
    head_level: Optional[float] = None
    show_proxy: bool = False


def _error(path: str, text: str) -> SpecError:
    return SpecError(f"{path}: {text}")


def _bool(path: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise _error(path, f"expected true or false, got {_show(value)}")
    return value


def _fraction(path: str, value: Any) -> float:
    problem = number_problem(value)
    if problem:
        raise _error(path, problem)
    if not 0.0 <= value <= 1.0:
        raise _error(path, f"expected a number from 0 to 1, got {_show(value)}")
    return float(value)


def _name(path: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _error(path, f"expected a bone or object name (a non-empty string), got {_show(value)}")
    return value.strip()


def _parse_bone_map(value: Any) -> Dict[str, Any]:
    path = "spec.character.bone_map"
    if not isinstance(value, dict):
        raise _error(path, f"expected an object, got {_show(value)}")
    out: Dict[str, Any] = {}
    for key, item in value.items():
        if key not in BONE_MAP_KEYS:
            raise _error(f"{path}.{key}", f"unknown field; known fields: {', '.join(BONE_MAP_KEYS)}")
        if key == "trunk":
            if not isinstance(item, list) or not item:
                raise _error(f"{path}.trunk", "expected a list of bone names, the hips first, "
                             f"got {_show(item)}")
            out[key] = tuple(_name(f"{path}.trunk[{i}]", n) for i, n in enumerate(item))
        else:
            out[key] = _name(f"{path}.{key}", item)
    return out


def parse_character(value: Any, primate: Optional[Dict[str, Any]] = None) -> CharacterSpec:
    """Validate ``spec.character`` (``primate``: the spec's raw ``primate`` overrides, to refuse
    lengths or masses the character would set too)."""
    path = "spec.character"
    if isinstance(value, str):
        if value != "gibbon":
            raise _error(path, f"expected \"gibbon\" or an object ({{\"armature\": NAME, ...}}), "
                         f"got {_show(value)}")
        return CharacterSpec(kind="gibbon")
    if not isinstance(value, dict):
        raise _error(path, f"expected \"gibbon\" or an object ({{\"armature\": NAME, ...}}), "
                     f"got {_show(value)}")
    kind = value.get("kind", "armature" if "armature" in value else None)
    if kind is None:
        raise _error(f"{path}.kind", "required: \"gibbon\", or \"armature\" with the armature's "
                     "name in spec.character.armature")
    if not isinstance(kind, str) or kind not in KINDS:
        raise _error(f"{path}.kind", f"expected one of {', '.join(KINDS)}, got {_show(kind)}")
    known = GIBBON_FIELDS if kind == "gibbon" else ARMATURE_FIELDS
    for key in value:
        if key not in known:
            raise _error(f"{path}.{key}", f"unknown field for kind {kind}; known fields: "
                         f"{', '.join(known)}")
    head_level = (_fraction(f"{path}.head_level", value["head_level"])
                  if "head_level" in value else None)
    show_proxy = _bool(f"{path}.show_proxy", value.get("show_proxy", False))
    if kind == "gibbon":
        return CharacterSpec(kind="gibbon", head_level=head_level, show_proxy=show_proxy)
    if "armature" not in value:
        raise _error(f"{path}.armature", "required: the name of the character's armature object")
    armature = _name(f"{path}.armature", value["armature"])
    blend = value.get("blend")
    if blend is not None:
        if not isinstance(blend, str) or not blend.strip():
            raise _error(f"{path}.blend", f"expected a path to a .blend file, got {_show(blend)}")
        if not blend.lower().endswith(".blend"):
            raise _error(f"{path}.blend", f"expected a .blend file, got {_show(blend)}")
    preset_name = value.get("preset", "custom" if "bone_map" in value else "auto")
    if not isinstance(preset_name, str) or preset_name not in PRESETS:
        raise _error(f"{path}.preset", f"expected one of {', '.join(PRESETS)}, got {_show(preset_name)}")
    bone_map = _parse_bone_map(value["bone_map"]) if "bone_map" in value else {}
    if preset_name == "custom" and not bone_map:
        raise _error(f"{path}.bone_map", "required by preset \"custom\" (trunk, upper_arm_L, "
                     "forearm_L, hand_L, upper_arm_R, forearm_R, hand_R)")
    set_proportions = _bool(f"{path}.set_proportions", value.get("set_proportions", True))
    set_mass = _bool(f"{path}.set_mass", value.get("set_mass", True))
    density = None
    if "density_kg_m3" in value:
        density = spec_number(f"{path}.density_kg_m3", value["density_kg_m3"], positive=True)
    palm = _fraction(f"{path}.palm_fraction", value["palm_fraction"]) if "palm_fraction" in value else None
    primate = primate if isinstance(primate, dict) else {}
    for flag, on, fields in (("set_proportions", set_proportions, LENGTH_FIELDS),
                             ("set_mass", set_mass, MASS_FIELDS)):
        given = [f for f in fields if primate.get(f) is not None]
        if on and given:
            raise _error(f"{path}.{flag}", f"the character sets {', '.join(given)}, and "
                         f"spec.primate gives {'it' if len(given) == 1 else 'them'} too: drop "
                         f"{'it' if len(given) == 1 else 'them'} there or give {flag} false")
    return CharacterSpec(kind="armature", armature=armature, blend=blend,
                         preset=PRESETS[preset_name], bone_map=bone_map,
                         set_proportions=set_proportions, set_mass=set_mass,
                         density_kg_m3=density, palm_fraction=palm, head_level=head_level,
                         show_proxy=show_proxy)


def resolve_blend(character: Optional[CharacterSpec], spec_path: str) -> Optional[CharacterSpec]:
    """``character.blend`` relative to the SPEC.json's folder, absolute; the file must exist."""
    if character is None or character.blend is None:
        return character
    path = character.blend
    if not os.path.isabs(path):
        path = os.path.join(os.path.dirname(os.path.abspath(spec_path)), path)
    path = os.path.normpath(path)
    if not os.path.isfile(path):
        raise _error("spec.character.blend", f"no such .blend file: {path}")
    return replace(character, blend=path)
