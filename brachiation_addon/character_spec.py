"""SPEC.json's ``character`` field and the headless bake's character (issue 13).

``spec.character`` is ``"gibbon"`` (the same as ``{"kind": "gibbon"}``): *Add Gibbon Character*
after the scene is built; or an armature bound with *Bind Character*:
``{"armature": NAME, "blend": "CHAR.blend", "preset": "metarig", "bone_map": {...}}``, the
armature ``NAME`` appended from ``blend`` (a path relative to the SPEC.json's folder) with the
meshes it deforms, or, without ``blend``, the armature of that name in the ``--blend`` the spec
is built into.  :func:`parse_character` validates the field (no bpy; every error is a
:class:`spec.SpecError` naming the field); :func:`build_character` builds or binds the
character once the rig exists (``spec.build_scene``), and :func:`bake_characters` (the headless
bake, after the rig's bake) runs *Bake to Character* on every character bound to the rig and
returns REPORT.json's ``character`` section.

Bone map keys: ``trunk`` (a list, the hips first), ``hip``, ``head``, and per side ``upper_arm_L``,
``forearm_L``, ``hand_L``, ``finger_L`` (and ``_R``): the names of the sidebar's bone map.  The
preset (``auto`` by default: the preset whose bone names the armature has) fills the map first,
``bone_map`` then overrides entries; ``custom`` takes ``bone_map`` alone.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from typing import Any, Dict, Optional, Tuple

from .bounds import show_value as _show
from .errors import BrachiationError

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


def _error(path: str, text: str):
    from .spec import SpecError  # lazy: spec imports this module
    return SpecError(f"{path}: {text}")


def _bool(path: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise _error(path, f"expected true or false, got {_show(value)}")
    return value


def _fraction(path: str, value: Any) -> float:
    from .bounds import number_problem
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
        from .spec import _number
        density = _number(f"{path}.density_kg_m3", value["density_kg_m3"], positive=True)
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


# -- building (bpy) ------------------------------------------------------------------------------
def _scene_armature(scene, name: str):
    from .rig import is_rig
    obj = scene.objects.get(name)
    if obj is None:
        names = sorted(o.name for o in scene.objects if o.type == 'ARMATURE' and not is_rig(o))
        raise _error("spec.character.armature", f"no object '{name}' in the scene (armatures "
                     f"there: {', '.join(names) or 'none'}; give spec.character.blend to append "
                     "one from another file)")
    return obj


def _append_armature(scene, path: str, name: str):
    """Append the object ``name`` from ``path`` with the meshes it deforms (parented to it or
    with an Armature modifier on it); the file's other objects are not kept, but for those the
    kept ones use (bone shapes, constraint targets: not linked to the scene)."""
    import bpy
    from .character import character_meshes
    try:
        with bpy.data.libraries.load(path, link=False) as (src, dst):
            names = list(src.objects)
            if name in names:
                dst.objects = list(names)
    except (OSError, RuntimeError) as err:
        raise _error("spec.character.blend", f"cannot read {path}: "
                     f"{str(err).strip().splitlines()[-1] if str(err).strip() else err}") from None
    if name not in names:
        raise _error("spec.character.armature", f"no object '{name}' in {path} (objects there: "
                     f"{', '.join(sorted(names)) or 'none'})")
    loaded = [o for o in dst.objects if o is not None]
    obj = dst.objects[names.index(name)]
    keep = [obj]
    if obj is not None and obj.type == 'ARMATURE':
        keep += [m for m in character_meshes(obj) if m in loaded]
    for o in keep:
        scene.collection.objects.link(o)
    for o in loaded:
        if o not in keep and o.users == 0:
            bpy.data.objects.remove(o)
    if obj is not None:
        obj["brachiation_appended_from"] = path
    return obj


def build_character(scene, rig, spec) -> object:
    """Build (``"gibbon"``) or append and bind the spec's character to ``rig``; returns the
    character armature.  SpecError names the field at fault."""
    from . import character as ch
    from .gibbon import build_gibbon
    from .problem import pose_at_start, read_params
    from .rig import is_rig
    c: CharacterSpec = spec.character
    if c.kind == "gibbon":
        obj = build_gibbon(scene, rig)
        s = obj.brachiation_character
        if c.head_level is not None:
            s.head_level = c.head_level
    else:
        obj = _append_armature(scene, c.blend, c.armature) if c.blend else \
            _scene_armature(scene, c.armature)
        scene.view_layers[0].update()  # matrix_world as the file's transforms make it
        where = c.blend or "the scene"
        if obj is None or obj.type != 'ARMATURE':
            raise _error("spec.character.armature", f"'{c.armature}' in {where} is "
                         f"{'missing' if obj is None else 'a ' + obj.type.lower()}, not an armature")
        if is_rig(obj):
            raise _error("spec.character.armature", f"'{c.armature}' is a brachiation rig, not a "
                         "character")
        s = obj.brachiation_character
        if s.is_bound:
            if c.blend is None and s.sim_rig is not None:
                raise _error("spec.character.armature", f"'{obj.name}' is already bound to "
                             f"'{s.sim_rig.name}' (in another scene of the file): unbind it "
                             "there first")
            ch.unbind_character(obj)  # bound to a rig that is gone (or not appended)
        preset = c.preset
        if preset == 'AUTO':
            preset = ch.detect_preset(obj)
        ch.apply_preset(obj, preset)
        for key, item in c.bone_map.items():
            if key == "trunk":
                s.trunk_bones = ", ".join(item)
            else:
                setattr(s, {"hip": "hip_bone", "head": "head_bone"}.get(key, key), item)
        for prop, item in (("density_kg_m3", c.density_kg_m3), ("palm_fraction", c.palm_fraction),
                           ("head_level", c.head_level)):
            if item is not None:
                setattr(s, prop, item)
        before = read_params(rig)
        try:
            ch.bind_character(scene, obj, rig, set_proportions=c.set_proportions,
                              set_mass=c.set_mass)
        except BrachiationError as err:
            text = str(err)
            if "bone" in text or "mapped" in text:  # the bone map's fault
                field_ = ".bone_map" if c.bone_map or c.preset == 'CUSTOM' else ".preset"
            else:
                field_ = ""
            raise _error(f"spec.character{field_}", text) from None
        after = read_params(rig)
        if after != before:
            _check_fits(spec, after)
            pose_at_start(scene, rig)
    ch.set_proxy_visible(rig, c.show_proxy)
    s.show_proxy = c.show_proxy
    return obj


def _check_fits(spec, params) -> None:
    """The spec's holders (and mid-level settings) checked again with the primate the
    character's proportions made (the same checks as parse_spec, with spec.character named)."""
    from .spec import SpecError, _first_stage, _parse_holders, _parse_mid
    try:
        _parse_holders(spec.raw, params, spec.holders.start_hand)
        if _first_stage(spec.controller) == "mid":
            _parse_mid(spec.raw.get("controller", {}), params)
    except SpecError as err:
        raise _error("spec.character", f"with the character's proportions (trunk_length_m "
                     f"{params.trunk_length_m:.3f}, arm_length_m {params.arm_length_m:.3f}): {err}"
                     ) from None


# -- the headless bake: Bake to Character and REPORT.json's section ------------------------------
def bake_characters(scene, rig) -> Dict[str, object]:
    """*Bake to Character* for every character bound to ``rig`` (after the rig's bake); returns
    ``{"character": section}`` (empty without a character).  With several characters the
    section is the first's (by name) and ``others`` lists the rest."""
    from . import character as ch
    chars = sorted(ch.bound_characters(scene, rig), key=lambda o: o.name)
    sections = []
    for obj in chars:
        t0 = time.perf_counter()
        info = ch.bake_to_character(scene, obj)
        sections.append(character_section(scene, rig, obj, info, time.perf_counter() - t0))
    if not sections:
        return {}
    out = dict(sections[0])
    if len(sections) > 1:
        out["others"] = sections[1:]
    return {"character": out}


def character_section(scene, rig, obj, info, bake_time_s: float) -> Dict[str, object]:
    """REPORT.json's ``character``: which character, its bone map, what was keyed, the
    proportions and mass read from it, and how well the palms sat on the holders."""
    import numpy as np
    from . import character as ch
    from .problem import read_params
    s = obj.brachiation_character
    bmap = ch.bone_map(obj)
    geo = ch.read_geometry(obj, bmap)
    params = read_params(rig)
    holds = ch.hold_weights(scene, rig, info.frames)
    free_err = 0.0
    for side in ch.SIDES:
        free = holds[side][0] <= 0.0
        if free.any():
            d = np.linalg.norm(info.palm_world[side][free] - info.sim_palm_world[side][free], axis=1)
            free_err = max(free_err, float(d.max()))
    held = {side: int(info.held_frames[side].size) for side in ch.SIDES}
    keyed = sorted({path.split('"')[1] for path, _index in info.channels})
    parts = [o for o in rig.children if o.type == 'MESH' and o.get("brachiation_part")]
    return {
        "name": obj.name,
        "kind": "gibbon" if obj.get("brachiation_gibbon") else "armature",
        "blend": obj.get("brachiation_appended_from"),
        "preset": s.preset,
        "bone_map": {"trunk": list(bmap.trunk), "hip": bmap.hip, "head": bmap.head or None,
                     "arms": {side: dict(zip(ch.ROLES, bmap.arms[side])) for side in ch.SIDES},
                     "fingers": dict(bmap.fingers)},
        "bones_keyed": keyed,
        "channels": len(info.channels),
        "keys_written": int(info.keys),
        "frame_start": int(info.frames[0]),
        "frame_end": int(info.frames[-1]),
        "proportions": {"trunk_length_m": geo.trunk_length_m, "arm_rest_m": geo.arm_rest_m,
                        "arm_reach_m": geo.arm_reach_m, "upper_arm_m": dict(geo.upper_m),
                        "forearm_palm_m": dict(geo.lower_m)},
        "rig": {"trunk_length_m": params.trunk_length_m, "arm_length_m": params.arm_length_m,
                "trunk_mass_kg": params.trunk_mass_kg, "arm_mass_kg": params.arm_mass_kg,
                "torque_limit_nm": params.torque_limit_nm},
        "mass": {"volume_m3": s.volume_m3, "density_kg_m3": s.density_kg_m3,
                 "mass_kg": s.mass_kg if s.mass_kg > 0 else None},
        "palm_holder_error_m": info.palm_holder_error_m if any(held.values()) else None,
        "held_frames": held,
        "palm_rig_error_m": free_err,
        "elbow_angle_deg": _elbow_angles(geo, bmap, info),
        "proxy_visible": any(not o.hide_render for o in parts),
        "bake_time_s": bake_time_s,
    }


def _elbow_angles(geo, bmap, info) -> Dict[str, Dict[str, float]]:
    """Per side the smallest and largest interior elbow angle baked (180: straight; the IK keeps
    it within character.ELBOW_MIN_DEG..180): the rest angle less the baked flexion."""
    import numpy as np
    from .character import _point
    out = {}
    for side, (_up, fore, hand) in bmap.arms.items():
        J, E = geo.joint[side], geo.ref[fore][:3, 3]
        P = _point(geo.ref[hand], geo.palm_local[side])
        a, b = J - E, P - E
        rest = math.acos(float(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)),
                                       -1.0, 1.0)))
        angles = np.degrees(rest - np.asarray(info.elbow_flexion_rad[side]))
        out[side] = {"min": float(angles.min()), "max": float(angles.max())}
    return out


#: A palm farther than this from the holder at a grasp is a warning (issue 13: within 1 cm).
PALM_WARNING_M = 0.01


def character_warnings(extra: Dict[str, object]) -> Tuple[str, ...]:
    """The bake's warnings about the characters of ``extra["character"]``: a palm that could
    not be put on the holder (the character's arms reach less than the rig's)."""
    section = extra.get("character")
    if not section:
        return ()
    out = []
    for c in [section] + list(section.get("others", [])):
        err = c.get("palm_holder_error_m")
        if err is not None and err > PALM_WARNING_M:
            out.append(f"Character '{c['name']}': a palm stays {100 * err:.1f} cm from the holder "
                       f"at a grasp (its arms reach {c['proportions']['arm_reach_m']:.3f} m, the "
                       f"rig's are {c['rig']['arm_length_m']:.3f} m): bind it with "
                       "set_proportions, or lengthen its arms")
    return tuple(out)


def describe(section: Dict[str, object]) -> Tuple[str, ...]:
    """The summary lines the command prints for a ``character`` section."""
    err = section.get("palm_holder_error_m")
    held = section["held_frames"]
    return (f"brachiation: character '{section['name']}' ({section['kind']}, bone map "
            f"{section['preset'].lower()}): {len(section['bones_keyed'])} bones keyed, "
            f"{section['keys_written']} keys over frames {section['frame_start']}-"
            f"{section['frame_end']}; palms on the holders within "
            f"{'n/a' if err is None else f'{err * 1000:.3f} mm'} at {held['L'] + held['R']} "
            f"held hand-frames",)
