"""Bind your own character: map an armature's bones to the simulation, drive it, bake onto it.

The mapping (``Object.brachiation_character`` on the character armature, saved in the .blend):
a trunk chain (root first: the root carries the motion, the rest follow rigidly) and per side
an upper arm, a forearm and a hand.  Presets fill it for Blender's human meta-rig (the Rigify
add-on's *Human (Meta-Rig)*); :data:`PRESETS`.

Geometry (all from the character's REST pose, in world units, so a scaled armature works):

* shoulder S = the middle of the two upper-arm heads; hip = the head of the trunk root;
  the character's up is hip -> S, its left is right -> left upper-arm head, its front left x up.
* The alignment A maps the character into the simulation rig's armature space: S to the rig's
  origin (the shoulder), front to +X (the travel direction), left to +Y (arm.L's side), up to +Z.
  The sim rig's trunk hangs from S to the hip, so its length is |S - hip|.
* Each arm is turned at its shoulder joint by the smallest rotation B that takes its rest
  shoulder -> palm direction to the sim arm's rest direction (-Z, hanging along the trunk).
  The palm is the point ``palm_fraction`` along the hand bone.
* A trunk-chain bone then sits at ``W(t) @ A @ rest`` and an arm bone at ``W(t) @ R(t) @ B @ A
  @ rest``, W the sim rig's world matrix and R the sim arm's hinge rotation about the
  character's shoulder joint.

While editing, constraints drive the character: every mapped bone has a Copy Transforms
constraint (named :data:`CONSTRAINT_NAME`) to an empty that follows the sim rig's bone through
a Child Of constraint (the empties live in a hidden collection; the arms are rigid there).
*Bake to Character* (:func:`bake_to_character`) computes the pose per baked frame instead,
with a two-bone IK per arm: the elbow bends (never past straight, never further than
:data:`ELBOW_MIN_DEG` interior) so that the palm is on the sim rig's palm, and at every frame a
hand holds a holder (from the bake's events) on the holder's axis; the pin eases in over
:data:`PIN_RAMP_FRAMES` frames before a grasp and out after a release.  It writes keys for the
mapped bones only (rotation, and location for the bones not connected to their parent) into
the character's own action; every other F-curve and the NLA stay as they were, and the bind
constraints are muted so that the action plays.  Unmapped bones between mapped ones (the
clavicles) are taken as posed at the time of the bake.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import bpy
import numpy as np
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, PointerProperty,
                       StringProperty)
from mathutils import Euler, Matrix, Quaternion

from ..physics.params import PrimateParams
from . import compat
from .errors import BrachiationError
from .fcurve_io import read_keys, sample_fcurve, write_keys
from .holders import find_holders, holder_position_m
from .rig import BONE_ARM, BONE_TRUNK, facing, find_rig, is_rig, motion_map, write_params

SIDES = ("L", "R")
ROLES = ("upper_arm", "forearm", "hand")
CONSTRAINT_NAME = "Brachiation Bind"
TARGET_COLLECTION = "Brachiation Character Targets"
PIN_RAMP_FRAMES = 3
ELBOW_MIN_DEG = 25.0
DEFAULT_DENSITY = 1000.0
_DEFAULTS = PrimateParams()
#: The default primate's arm share of the body mass (per arm) and its torque limit per
#: (body weight x arm length): a bound character keeps both (see :func:`bind_character`).
ARM_MASS_SHARE = _DEFAULTS.arm_mass_kg / _DEFAULTS.total_mass_kg
TORQUE_PER_WEIGHT_LENGTH = _DEFAULTS.torque_limit_nm / (
    _DEFAULTS.total_mass_kg * 9.81 * _DEFAULTS.arm_length_m)

#: Bone maps: trunk chain (root first) and per side upper arm, forearm, hand.
PRESETS: Dict[str, Dict[str, object]] = {
    'METARIG': {
        "trunk": ("spine", "spine.001", "spine.002", "spine.003"),
        **{f"{role}_{s}": f"{role}.{s}" for role in ROLES for s in SIDES},
    },
}
PRESET_ITEMS = [
    ('METARIG', "Human Meta-Rig", "Blender's human meta-rig (Add > Armature > Human (Meta-Rig), "
     "the Rigify add-on): spine..spine.003, upper_arm/forearm/hand.L/.R"),
    ('CUSTOM', "Custom", "The bone names set below (saved with the character in the .blend)"),
]


# -- settings (saved in the .blend, on the character armature) ---------------------------------
def _is_rig_poll(_self, obj):
    return is_rig(obj)


def _live_update(self, _context):
    obj = self.id_data
    if isinstance(obj, bpy.types.Object) and obj.type == 'ARMATURE':
        _set_constraints_live(obj, self.live)


class BrachiationCharacterSettings(bpy.types.PropertyGroup):
    is_bound: BoolProperty(name="Bound", default=False,
                           description="This armature is driven by a brachiation rig")
    sim_rig: PointerProperty(name="Simulation Rig", type=bpy.types.Object, poll=_is_rig_poll,
                             description="The brachiation rig that drives this character")
    preset: EnumProperty(name="Bone Map", items=PRESET_ITEMS, default='CUSTOM')
    trunk_bones: StringProperty(
        name="Trunk Chain", description="Comma-separated trunk bones, the root (hips) first; "
        "the first one carries the motion")
    upper_arm_L: StringProperty(name="Upper Arm L")
    forearm_L: StringProperty(name="Forearm L")
    hand_L: StringProperty(name="Hand L")
    upper_arm_R: StringProperty(name="Upper Arm R")
    forearm_R: StringProperty(name="Forearm R")
    hand_R: StringProperty(name="Hand R")
    palm_fraction: FloatProperty(name="Palm Along Hand", default=0.5, min=0.0, max=1.0,
                                 description="Where the palm is along the hand bone (0 wrist, "
                                 "1 the bone's tip): the point pinned on the holder")
    density_kg_m3: FloatProperty(name="Density (kg/m^3)", default=DEFAULT_DENSITY, min=1.0,
                                 soft_min=500.0, soft_max=1500.0,
                                 description="Body density for the mass estimate from the "
                                 "character's mesh volume")
    volume_m3: FloatProperty(name="Mesh Volume (m^3)", default=0.0, precision=4,
                             description="The character's mesh volume when it was bound")
    mass_kg: FloatProperty(name="Estimated Mass (kg)", default=0.0,
                           description="Mesh volume x density when it was bound (0: no mesh)")
    live: BoolProperty(name="Drive Live", default=True, update=_live_update,
                       description="The simulation rig drives the character through constraints "
                       "(off after Bake to Character, so that the baked action plays)")
    palm_holder_error_m: FloatProperty(
        name="Palm-Holder Error (m)", default=-1.0, precision=5,
        description="The last Bake to Character: the largest distance of a palm from the "
        "holder's axis at a frame that hand holds it (-1: not baked)")


# -- mapping -----------------------------------------------------------------------------------
@dataclass
class BoneMap:
    trunk: Tuple[str, ...]
    arms: Dict[str, Tuple[str, str, str]]  # side -> (upper arm, forearm, hand)

    def bones(self) -> List[str]:
        return list(self.trunk) + [b for s in SIDES for b in self.arms[s]]


def detect_preset(character) -> str:
    for name, preset in PRESETS.items():
        names = list(preset["trunk"]) + [preset[f"{r}_{s}"] for r in ROLES for s in SIDES]
        if all(character.data.bones.get(n) is not None for n in names):
            return name
    return 'CUSTOM'


def apply_preset(character, preset: str) -> None:
    """Fill the character's saved bone map from ``preset`` ('CUSTOM' leaves it as it is)."""
    s = character.brachiation_character
    s.preset = preset
    if preset == 'CUSTOM':
        return
    p = PRESETS[preset]
    s.trunk_bones = ", ".join(p["trunk"])
    for role in ROLES:
        for side in SIDES:
            setattr(s, f"{role}_{side}", p[f"{role}_{side}"])


def bone_map(character) -> BoneMap:
    """The character's saved bone map, checked: BrachiationError names a missing or wrong bone."""
    if character is None or character.type != 'ARMATURE':
        raise BrachiationError("bind: pick an armature (the character) first")
    s = character.brachiation_character
    trunk = tuple(n.strip() for n in s.trunk_bones.split(",") if n.strip())
    if not trunk:
        raise BrachiationError(f"character '{character.name}': no trunk bones mapped (choose a "
                               "bone map preset or name the trunk chain)")
    arms = {side: tuple(getattr(s, f"{role}_{side}").strip() for role in ROLES) for side in SIDES}
    bones = character.data.bones
    for name in list(trunk) + [b for side in SIDES for b in arms[side]]:
        if not name:
            raise BrachiationError(f"character '{character.name}': an arm bone is not mapped "
                                   "(upper arm, forearm and hand, both sides)")
        if bones.get(name) is None:
            raise BrachiationError(f"character '{character.name}' has no bone '{name}' "
                                   "(check the bone map)")
    names = list(trunk) + [b for side in SIDES for b in arms[side]]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise BrachiationError(f"character '{character.name}': bone(s) {', '.join(dup)} mapped "
                               "twice")
    for side in SIDES:
        up, fore, hand = (bones[n] for n in arms[side])
        if fore.parent != up or hand.parent != fore:
            raise BrachiationError(
                f"character '{character.name}': the {side} arm bones must be a chain (forearm "
                f"'{fore.name}' a child of '{up.name}', hand '{hand.name}' a child of "
                f"'{fore.name}')")
    return BoneMap(trunk, arms)


# -- rest geometry ---------------------------------------------------------------------------
def _np(m) -> np.ndarray:
    return np.array(m, dtype=np.float64)


def _rest_world(character, name: str) -> np.ndarray:
    return _np(character.matrix_world) @ _np(character.data.bones[name].matrix_local)


def _point(m: np.ndarray, local) -> np.ndarray:
    return m[:3, :3] @ np.asarray(local, dtype=np.float64) + m[:3, 3]


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3x3) turning unit vector ``a`` onto unit vector ``b``."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        return _axis_angle(axis / np.linalg.norm(axis), math.pi)
    return _axis_angle(v / s, math.atan2(s, c))


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def _about(R: np.ndarray, point: np.ndarray) -> np.ndarray:
    """4x4: rotation R about ``point``."""
    m = np.eye(4)
    m[:3, :3] = R
    m[:3, 3] = point - R @ point
    return m


@dataclass
class Geometry:
    """The character's rest geometry in the sim rig's armature space (see the module doc)."""

    A: np.ndarray                                  # 4x4 world -> sim armature space
    B: Dict[str, np.ndarray]                       # side -> 4x4 arm turn at the joint
    ref: Dict[str, np.ndarray]                     # bone -> 4x4 reference matrix (sim space)
    joint: Dict[str, np.ndarray]                   # side -> shoulder joint (sim space)
    palm_local: Dict[str, np.ndarray]              # side -> palm in the hand bone's space
    hinge: Dict[str, np.ndarray]                   # side -> elbow hinge axis (sim space, ref)
    trunk_length_m: float
    arm_rest_m: float                              # shoulder -> palm at rest
    arm_reach_m: float                             # shoulder -> elbow + elbow -> palm
    upper_m: Dict[str, float] = field(default_factory=dict)
    lower_m: Dict[str, float] = field(default_factory=dict)


def read_geometry(character, bmap: BoneMap) -> Geometry:
    s = character.brachiation_character
    rest = {n: _rest_world(character, n) for n in bmap.bones()}
    heads = {side: rest[bmap.arms[side][0]][:3, 3] for side in SIDES}
    S = 0.5 * (heads["L"] + heads["R"])
    hip = rest[bmap.trunk[0]][:3, 3]
    up = S - hip
    trunk_length = float(np.linalg.norm(up))
    if trunk_length < 1e-4:
        raise BrachiationError(f"character '{character.name}': the trunk root '{bmap.trunk[0]}' "
                               "starts at the shoulders; map the hips as the trunk root")
    up /= trunk_length
    left = heads["L"] - heads["R"]
    left -= up * float(np.dot(left, up))
    if np.linalg.norm(left) < 1e-6:
        raise BrachiationError(f"character '{character.name}': the left and right upper arms "
                               "start at the same place (check the bone map)")
    left /= np.linalg.norm(left)
    front = np.cross(left, up)
    A = np.eye(4)
    A[:3, :3] = np.stack([front, left, up])
    A[:3, 3] = -A[:3, :3] @ S
    ref, B, joint, palm_local, hinge, upper, lower = {}, {}, {}, {}, {}, {}, {}
    for name in bmap.trunk:
        ref[name] = A @ rest[name]
    rests, reaches = [], []
    for side in SIDES:
        up_b, fore_b, hand_b = bmap.arms[side]
        hand_len = character.data.bones[hand_b].length
        palm_local[side] = np.array([0.0, s.palm_fraction * hand_len, 0.0])
        J = _point(A @ rest[up_b], (0, 0, 0))
        E = _point(A @ rest[fore_b], (0, 0, 0))
        P = _point(A @ rest[hand_b], palm_local[side])
        d = P - J
        rests.append(float(np.linalg.norm(d)))
        upper[side] = float(np.linalg.norm(E - J))
        lower[side] = float(np.linalg.norm(P - E))
        reaches.append(upper[side] + lower[side])
        Rb = _rotation_between(d / np.linalg.norm(d), np.array([0.0, 0.0, -1.0]))
        B[side] = _about(Rb, J)
        joint[side] = J
        for name in (up_b, fore_b, hand_b):
            ref[name] = B[side] @ A @ rest[name]
        # the elbow hinge: the rest bend's plane when it bends (> 1 deg), else the swing plane's
        # normal with the forearm flexing forward (+X) from the hanging arm
        n = np.cross(Rb @ (E - J), Rb @ (P - E))
        if np.linalg.norm(n) > math.sin(math.radians(1.0)) * upper[side] * lower[side]:
            hinge[side] = n / np.linalg.norm(n)
        else:
            hinge[side] = np.array([0.0, -1.0, 0.0])
    return Geometry(A=A, B=B, ref=ref, joint=joint, palm_local=palm_local, hinge=hinge,
                    trunk_length_m=trunk_length, arm_rest_m=min(rests), arm_reach_m=min(reaches),
                    upper_m=upper, lower_m=lower)


def character_meshes(character) -> list:
    """The mesh objects the character deforms (an Armature modifier on it, or a child)."""
    out = []
    for obj in bpy.data.objects:
        if obj.type != 'MESH':
            continue
        if obj.parent == character or any(m.type == 'ARMATURE' and m.object == character
                                           for m in obj.modifiers):
            out.append(obj)
    return sorted(out, key=lambda o: o.name)


def mesh_volume_m3(character) -> float:
    """The rest volume (world units, m^3) of the character's meshes (closed meshes assumed)."""
    import bmesh
    total = 0.0
    for obj in character_meshes(character):
        bm = bmesh.new()
        try:
            bm.from_mesh(obj.data)
            bm.transform(obj.matrix_world)
            total += abs(bm.calc_volume(signed=True))
        finally:
            bm.free()
    return float(total)


# -- bind / unbind ------------------------------------------------------------------------------
@dataclass
class BindResult:
    rig: object
    trunk_length_m: float
    arm_length_m: float
    volume_m3: float
    mass_kg: float
    built_rig: bool


def _targets_collection(scene, create=True):
    for coll in bpy.data.collections:
        if coll.get("brachiation_collection") == TARGET_COLLECTION:
            if coll.name not in scene.collection.children and create:
                scene.collection.children.link(coll)
            return coll
    if not create:
        return None
    coll = bpy.data.collections.new(TARGET_COLLECTION)
    coll["brachiation_collection"] = TARGET_COLLECTION
    coll.hide_viewport = True
    coll.hide_render = True
    scene.collection.children.link(coll)
    return coll


def _bind_targets(character) -> list:
    return [o for o in bpy.data.objects if o.get("brachiation_bind_of") == character.name_full]


def bind_character(scene, character, rig=None, set_proportions: bool = True,
                   set_mass: bool = True) -> BindResult:
    """Bind ``character`` (an armature with a complete bone map, :func:`bone_map`) to ``rig``
    (default: the scene's brachiation rig; one is built at the character's shoulders when the
    scene has none).  ``set_proportions``: the rig's trunk length := |shoulders - hips| and arm
    length := the shoulder -> palm distance the arm reaches, less the grasp tolerance (so that
    the IK can pin a palm on a holder it grasped that far off), at most the rest distance.
    ``set_mass``: when the character has meshes, the rig's masses := mesh volume x density
    (each arm :data:`ARM_MASS_SHARE` of it, as the default primate) and the torque limit keeps
    the default primate's ratio to weight x arm length.  Every value stays editable on the rig.
    Raises BrachiationError naming the problem; then nothing is changed."""
    from .problem import pose_at_start, read_params
    from .rig import build_primate, sync_proportions
    if is_rig(character):
        raise BrachiationError(f"'{character.name}' is a brachiation rig: pick the character "
                               "armature to bind")
    s = character.brachiation_character
    if s.is_bound:
        raise BrachiationError(f"character '{character.name}' is already bound to "
                               f"'{s.sim_rig.name if s.sim_rig else '?'}': unbind it first")
    if character.mode == 'EDIT':
        raise BrachiationError(f"character '{character.name}' is in Edit Mode: leave it first")
    if s.preset == 'CUSTOM' and not s.trunk_bones.strip():
        apply_preset(character, detect_preset(character))
    bmap = bone_map(character)
    geo = read_geometry(character, bmap)
    built = False
    if rig is None:
        try:
            rig = find_rig(scene)
        except BrachiationError:
            shoulder = np.linalg.inv(geo.A)[:3, 3]
            rig = build_primate(scene, PrimateParams(), location_m=(shoulder[0], shoulder[2]))
            built = True
    params = read_params(rig)
    kw = {}
    if set_proportions:
        tol = rig.brachiation.sim.grasp_tolerance_m
        kw.update(trunk_length_m=geo.trunk_length_m,
                  arm_length_m=min(geo.arm_rest_m, geo.arm_reach_m - tol))
    volume = mesh_volume_m3(character)
    mass = volume * s.density_kg_m3
    if set_mass and mass > 0.0:
        arm_len = kw.get("arm_length_m", params.arm_length_m)
        kw.update(arm_mass_kg=mass * ARM_MASS_SHARE, trunk_mass_kg=mass * (1 - 2 * ARM_MASS_SHARE),
                  torque_limit_nm=TORQUE_PER_WEIGHT_LENGTH * mass * 9.81 * arm_len)
    if kw:
        from dataclasses import replace
        try:
            new = replace(params, **kw)
        except ValueError as err:
            raise BrachiationError(f"bind: the character's proportions do not fit: {err}") from None
        write_params(rig, new)
        sync_proportions(scene, rig, new)
    s.sim_rig = rig
    s.volume_m3 = volume
    s.mass_kg = mass
    s.is_bound = True
    s.palm_holder_error_m = -1.0
    _add_constraints(scene, character, rig, bmap, geo)
    if rig.animation_data is None or rig.animation_data.action is None:
        pose_at_start(scene, rig)
    s.live = True
    new_params = read_params(rig)
    return BindResult(rig, new_params.trunk_length_m, new_params.arm_length_m, volume, mass, built)


def _add_constraints(scene, character, rig, bmap: BoneMap, geo: Geometry) -> None:
    coll = _targets_collection(scene)
    parent_of = {n: BONE_TRUNK for n in bmap.trunk}
    for side in SIDES:
        for n in bmap.arms[side]:
            parent_of[n] = BONE_ARM[side]
    for name in bmap.bones():
        sim_bone = parent_of[name]
        empty = bpy.data.objects.new(f"{character.name}.{name}.target", None)
        empty.empty_display_size = 0.05
        empty["brachiation_bind_of"] = character.name_full
        empty["brachiation_bind_bone"] = name
        coll.objects.link(empty)
        empty.matrix_basis = Matrix(geo.ref[name].tolist())
        child = empty.constraints.new('CHILD_OF')
        child.name = CONSTRAINT_NAME
        child.target = rig
        child.subtarget = sim_bone
        child.inverse_matrix = Matrix(np.linalg.inv(_np(rig.data.bones[sim_bone].matrix_local)).tolist())
        con = character.pose.bones[name].constraints.new('COPY_TRANSFORMS')
        con.name = CONSTRAINT_NAME
        con.target = empty


def _bind_constraints(character):
    for pb in character.pose.bones:
        for con in pb.constraints:
            if con.name.startswith(CONSTRAINT_NAME) and con.type == 'COPY_TRANSFORMS':
                yield pb, con


def _set_constraints_live(character, live: bool) -> None:
    for _pb, con in _bind_constraints(character):
        con.mute = not live


def unbind_character(character) -> None:
    """Remove what :func:`bind_character` added (constraints, target empties); the bone map
    stays saved.  The rig's settings and any baked keys stay."""
    s = character.brachiation_character
    if not s.is_bound:
        raise BrachiationError(f"character '{character.name}' is not bound")
    for pb, con in list(_bind_constraints(character)):
        pb.constraints.remove(con)
    for obj in _bind_targets(character):
        bpy.data.objects.remove(obj)
    coll = next((c for c in bpy.data.collections
                 if c.get("brachiation_collection") == TARGET_COLLECTION), None)
    if coll is not None and not coll.objects:
        bpy.data.collections.remove(coll)
    s.is_bound = False
    s.sim_rig = None
    s.palm_holder_error_m = -1.0


def bound_characters(scene, rig=None) -> list:
    return [o for o in scene.objects if o.type == 'ARMATURE' and o.brachiation_character.is_bound
            and (rig is None or o.brachiation_character.sim_rig == rig)]


# -- the sim rig's baked motion ------------------------------------------------------------
def _rig_motion(rig):
    """(frames (n,), W (n,4,4) the rig's world matrices, D {side: (n,3,3) arm hinge rotation in
    rig space}) from the rig's baked motion F-curves (one key per frame)."""
    chans = motion_map(rig)
    fcs = [compat.find_fcurve(rig, path, index) for path, index, _col, _sign in chans]
    if any(fc is None or not len(fc.keyframe_points) for fc in fcs):
        raise BrachiationError(f"rig '{rig.name}' has no baked motion: Simulate and Bake first")
    frames = np.round(read_keys(fcs[0])[0]).astype(int)
    frames = np.arange(int(frames.min()), int(frames.max()) + 1)
    vals = {(path, index): sample_fcurve(fc, frames) for (path, index, _c, _s), fc in zip(chans, fcs)}
    n = frames.size
    loc0 = np.array(rig.location, dtype=float)
    rot0 = np.array(rig.rotation_euler, dtype=float)
    W = np.empty((n, 4, 4))
    for i in range(n):
        loc = loc0.copy()
        rot = rot0.copy()
        loc[0] = vals[("location", 0)][i]
        loc[2] = vals[("location", 2)][i]
        rot[1] = vals[("rotation_euler", 1)][i]
        W[i] = _np(Matrix.LocRotScale(loc, Euler(rot, 'XYZ'), None))
    D = {}
    for side in SIDES:
        bone = BONE_ARM[side]
        path = f'pose.bones["{bone}"].rotation_euler'
        index = next(i for p, i, _c, _s in chans if p == path)
        rest = _np(rig.data.bones[bone].matrix_local)[:3, :3]
        rots = np.empty((n, 3, 3))
        for i, v in enumerate(vals[(path, index)]):
            e = [0.0, 0.0, 0.0]
            e[index] = v
            rots[i] = rest @ _np(Euler(e, 'XYZ').to_matrix()) @ rest.T
        D[side] = rots
    return frames, W, D


def hold_weights(scene, rig, frames: np.ndarray) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """Per hand: (weight (n,) of the pin on a holder, holder (x, z) world (n, 2)) from the rig's
    last bake (its events and start holder).  Weight 1 from a grasp's frame to the release's,
    easing in and out linearly over :data:`PIN_RAMP_FRAMES` frames."""
    s = rig.brachiation
    objs = find_holders(scene, facing(rig))
    positions = [holder_position_m(o) for o in objs]
    intervals = {side: [] for side in SIDES}   # (first frame, last frame, holder index)
    open_ = {side: None for side in SIDES}
    start = s.start.holder
    if start in objs:
        open_[s.start.holding_hand] = (int(frames[0]), objs.index(start))
    for e in sorted(s.results.events, key=lambda e: (e.frame, e.kind != "release")):
        if e.kind == "grasp" and e.hand in SIDES and 0 <= e.holder < len(objs):
            open_[e.hand] = (int(e.frame), int(e.holder))
        elif e.kind == "release" and e.hand in SIDES and open_[e.hand] is not None:
            f0, h = open_[e.hand]
            intervals[e.hand].append((f0, int(e.frame), h))
            open_[e.hand] = None
    for side in SIDES:
        if open_[side] is not None:
            f0, h = open_[side]
            intervals[side].append((f0, int(frames[-1]), h))
    out = {}
    for side in SIDES:
        w = np.zeros(frames.size)
        xz = np.zeros((frames.size, 2))
        for f0, f1, h in intervals[side]:
            dist = np.where(frames < f0, f0 - frames, np.where(frames > f1, frames - f1, 0))
            wi = np.clip(1.0 - dist / (PIN_RAMP_FRAMES + 1.0), 0.0, 1.0)
            take = wi > w
            w[take] = wi[take]
            xz[take] = positions[h]
        out[side] = (w, xz)
    return out


# -- pose solving --------------------------------------------------------------------------
def _solve_arm(Mu, Mf, Mh, palm_local, hinge_w, target, upper_m, lower_m):
    """Two-bone IK: bend the elbow about ``hinge_w`` (through the elbow, world) and swing the
    arm about the shoulder so that the palm reaches ``target``.  Returns the new matrices and
    the elbow flexion from the rest shape (rad, >= -rest extension slack)."""
    J = Mu[:3, 3]
    E = Mf[:3, 3]
    P = _point(Mh, palm_local)
    a, b = upper_m, lower_m
    g0 = math.acos(np.clip(np.dot(J - E, P - E) / (a * b), -1.0, 1.0))  # rest interior angle
    d_min = math.sqrt(a * a + b * b - 2 * a * b * math.cos(math.radians(ELBOW_MIN_DEG)))
    d = float(np.clip(np.linalg.norm(target - J), d_min, a + b - 1e-9))
    g = math.acos(np.clip((a * a + b * b - d * d) / (2 * a * b), -1.0, 1.0))
    bend = _about(_axis_angle(hinge_w, g0 - g), E)
    Mf2, Mh2 = bend @ Mf, bend @ Mh
    P2 = _point(Mh2, palm_local)
    u, v = P2 - J, target - J
    swing = _about(_rotation_between(u / np.linalg.norm(u), v / np.linalg.norm(v)), J)
    return swing @ Mu, swing @ Mf2, swing @ Mh2, g0 - g


def _quat_from_matrix(m: np.ndarray) -> np.ndarray:
    return np.array(Matrix(m[:3, :3].tolist()).to_quaternion(), dtype=np.float64)


@dataclass
class CharacterBake:
    frames: np.ndarray
    keys: int
    palm_holder_error_m: float
    held_frames: Dict[str, np.ndarray]
    palm_world: Dict[str, np.ndarray]
    sim_palm_world: Dict[str, np.ndarray]
    elbow_flexion_rad: Dict[str, np.ndarray]
    channels: List[Tuple[str, int]]


def _channels(pb) -> List[Tuple[str, int]]:
    mode = pb.rotation_mode
    path = f'pose.bones["{pb.name}"]'
    if mode == 'QUATERNION':
        rot = [(f"{path}.rotation_quaternion", i) for i in range(4)]
    elif mode == 'AXIS_ANGLE':
        rot = [(f"{path}.rotation_axis_angle", i) for i in range(4)]
    else:
        rot = [(f"{path}.rotation_euler", i) for i in range(3)]
    loc = [] if pb.bone.use_connect else [(f"{path}.location", i) for i in range(3)]
    return loc + rot


def solve_character(scene, character) -> Tuple[CharacterBake, Dict[str, np.ndarray]]:
    """The character's pose at every baked frame of its rig: (bake info, {bone: (n, 4, 4)
    local pose matrices (matrix_basis)})."""
    s = character.brachiation_character
    rig = s.sim_rig
    if not s.is_bound or rig is None:
        raise BrachiationError(f"character '{character.name}' is not bound: Bind Character first")
    if scene.objects.get(rig.name) != rig:
        raise BrachiationError(f"rig '{rig.name}' of character '{character.name}' is not in "
                               f"scene '{scene.name}'")
    bmap = bone_map(character)
    geo = read_geometry(character, bmap)
    frames, W, D = _rig_motion(rig)
    holds = hold_weights(scene, rig, frames)
    params_arm = rig.brachiation.primate.arm_length_m
    C = _np(character.matrix_world)
    Cinv = np.linalg.inv(C)
    bones = character.data.bones
    mapped = set(bmap.bones())
    order = []  # mapped bones and their ancestors, parents first

    def visit(b):
        if b.name in order:
            return
        if b.parent is not None:
            visit(b.parent)
        order.append(b.name)
    for name in bmap.bones():
        visit(bones[name])
    rest = {n: _np(bones[n].matrix_local) for n in order}
    rel = {n: (np.linalg.inv(rest[bones[n].parent.name]) @ rest[n]) if bones[n].parent else rest[n]
           for n in order}
    static = {n: _np(character.pose.bones[n].matrix_basis) for n in order}
    arm_of = {b: side for side in SIDES for b in bmap.arms[side]}
    n = frames.size
    basis = {name: np.empty((n, 4, 4)) for name in bmap.bones()}
    palm_w = {side: np.empty((n, 3)) for side in SIDES}
    sim_palm = {side: np.empty((n, 3)) for side in SIDES}
    flex = {side: np.empty(n) for side in SIDES}
    err = 0.0
    for i in range(n):
        pose: Dict[str, np.ndarray] = {}   # armature-space pose matrices
        arm_targets: Dict[str, np.ndarray] = {}
        for side in SIDES:
            R = _about(D[side][i], geo.joint[side])
            up_b, fore_b, hand_b = bmap.arms[side]
            Ms = [W[i] @ R @ geo.ref[b] for b in (up_b, fore_b, hand_b)]
            # the sim palm: the sim arm's end in the swing plane, at the character palm's depth
            sp = W[i] @ R @ np.append(geo.joint[side] + np.array([0.0, 0.0, -params_arm]), 1.0)
            sim_palm[side][i] = sp[:3]
            w, xz = holds[side]
            target = sp[:3].copy()
            target[0] += w[i] * (xz[i, 0] - target[0])
            target[2] += w[i] * (xz[i, 1] - target[2])
            arm_targets[side] = (Ms, target)
        for name in order:
            b = bones[name]
            parent = pose.get(b.parent.name) if b.parent else None
            base = rel[name] if parent is None else parent @ rel[name]
            if name in mapped and name not in arm_of:
                want = Cinv @ W[i] @ geo.ref[name]
            elif name in arm_of:
                side = arm_of[name]
                if name == bmap.arms[side][0]:  # solve the whole arm at its upper bone
                    Ms, target = arm_targets[side]
                    J_actual = C @ (base @ (np.linalg.inv(rel[name]) @ rel[name]))  # head if connected
                    shift = np.eye(4)
                    if b.use_connect:
                        shift[:3, 3] = J_actual[:3, 3] - Ms[0][:3, 3]
                    Ms = [shift @ m for m in Ms]
                    hinge_w = (W[i] @ _about(D[side][i], geo.joint[side]))[:3, :3] @ geo.hinge[side]
                    Mu, Mf, Mh, fl = _solve_arm(*Ms, geo.palm_local[side], hinge_w, target,
                                                geo.upper_m[side], geo.lower_m[side])
                    flex[side][i] = fl
                    arm_targets[side] = {bmap.arms[side][0]: Mu, bmap.arms[side][1]: Mf,
                                         bmap.arms[side][2]: Mh, "target": target}
                want = Cinv @ arm_targets[side][name]
            else:
                pose[name] = base @ static[name]
                continue
            local = np.linalg.inv(base) @ want
            if b.use_connect:
                local[:3, 3] = 0.0
            local[:3, :3] = _orthonormal(local[:3, :3])
            basis[name][i] = local
            pose[name] = base @ local
        for side in SIDES:
            hand_b = bmap.arms[side][2]
            pw = _point(C @ pose[hand_b], geo.palm_local[side])
            palm_w[side][i] = pw
            if holds[side][0][i] >= 1.0:
                xz = holds[side][1][i]
                err = max(err, float(math.hypot(pw[0] - xz[0], pw[2] - xz[1])))
    held = {side: frames[holds[side][0] >= 1.0] for side in SIDES}
    info = CharacterBake(frames=frames, keys=0, palm_holder_error_m=err, held_frames=held,
                         palm_world=palm_w, sim_palm_world=sim_palm, elbow_flexion_rad=flex,
                         channels=[])
    return info, basis


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _s, vt = np.linalg.svd(R)
    return u @ vt


def bake_to_character(scene, character) -> CharacterBake:
    """Key the character's mapped bones at every frame its rig's bake covers (one key per frame,
    LINEAR), in the character's own action; the keys of those channels are replaced, every
    other F-curve, the NLA and the other bones stay.  Mutes the bind constraints (``live``
    off) so that the action plays.  BrachiationError names the problem (nothing is written)."""
    info, basis = solve_character(scene, character)
    frames = info.frames.astype(float)
    compat.ensure_action(character, f"{character.name}Action")
    written = []
    for name, mats in basis.items():
        pb = character.pose.bones[name]
        chans = _channels(pb)
        mode = pb.rotation_mode
        n = mats.shape[0]
        loc = mats[:, :3, 3]
        if mode in ('QUATERNION', 'AXIS_ANGLE'):
            q = np.array([_quat_from_matrix(m) for m in mats])
            for i in range(1, n):  # the shorter way round from key to key
                if np.dot(q[i], q[i - 1]) < 0.0:
                    q[i] = -q[i]
            if mode == 'AXIS_ANGLE':
                rot = np.array([[*_axis_angle_of(qq)] for qq in q])
            else:
                rot = q
        else:
            rot = np.empty((n, 3))
            prev = None
            for i, m in enumerate(mats):
                e = Matrix(m[:3, :3].tolist()).to_euler(mode, prev) if prev is not None else \
                    Matrix(m[:3, :3].tolist()).to_euler(mode)
                rot[i] = tuple(e)
                prev = e
        for path, index in chans:
            values = loc[:, index] if path.endswith(".location") else rot[:, index]
            fc = compat.ensure_fcurve(character, path, index, group=name)
            write_keys(fc, frames, values, interpolation='LINEAR')
            written.append((path, index))
    s = character.brachiation_character
    s.live = False
    s.palm_holder_error_m = info.palm_holder_error_m
    info.keys = len(written) * len(frames)
    info.channels = written
    return info


def _axis_angle_of(q: np.ndarray):
    axis, angle = Quaternion(q.tolist()).to_axis_angle()
    return (angle, axis[0], axis[1], axis[2])


def register() -> None:
    bpy.utils.register_class(BrachiationCharacterSettings)
    bpy.types.Object.brachiation_character = PointerProperty(type=BrachiationCharacterSettings)


def unregister() -> None:
    del bpy.types.Object.brachiation_character
    bpy.utils.unregister_class(BrachiationCharacterSettings)
