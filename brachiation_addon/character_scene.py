"""The character of a SPEC.json in the scene, and the headless bake's character (issue 13).

:func:`build_character` builds (``"gibbon"``) or appends and binds (an armature) the character
that :mod:`.character_spec` parsed, once the rig exists (``spec.build_scene``);
:func:`bake_characters` (the headless bake, after the rig's bake) runs *Bake to Character* on
every character bound to the rig and returns REPORT.json's ``character`` section;
:func:`character_warnings` and :func:`describe` are its lines for the command's output.
"""
from __future__ import annotations

import math
import time
from typing import Dict, Tuple

import bpy
import numpy as np

from . import character as ch
from .character import _point, character_meshes
from .character_spec import CharacterSpec, _error
from .errors import BrachiationError
from .gibbon import build_gibbon
from .problem import pose_at_start, read_params
from .rig import is_rig


# -- building ------------------------------------------------------------------------------
def _scene_armature(scene, name: str):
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


def build_character(scene, rig, spec, check_fits=None) -> object:
    """Build (``"gibbon"``) or append and bind the spec's character to ``rig``; returns the
    character armature.  SpecError names the field at fault.  ``check_fits(spec, params)``
    (spec.py's) checks the spec's holders again when binding changed the primate."""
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
            if check_fits is not None:
                check_fits(spec, after)
            pose_at_start(scene, rig)
    ch.set_proxy_visible(rig, c.show_proxy)
    s.show_proxy = c.show_proxy
    return obj


# -- the headless bake: Bake to Character and REPORT.json's section ------------------------------
def bake_characters(scene, rig) -> Dict[str, object]:
    """*Bake to Character* for every character bound to ``rig`` (after the rig's bake); returns
    ``{"character": section}`` (empty without a character).  With several characters the
    section is the first's (by name) and ``others`` lists the rest."""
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
