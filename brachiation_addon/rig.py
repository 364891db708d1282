"""The primate rig: an armature with bones ``trunk``, ``arm.L``, ``arm.R`` and simple meshes.

Layout (armature space; the paper's model lives in the x-z plane, Blender's X-Z, depth Y):

* The armature object's origin is the shoulder point; its location and its rotation about Y
  carry the shoulder position and the trunk angle phi (paper section 3; ``qpos[0:3]``).  Turned
  round (180 deg about Z) it swings toward -X: world x = -physics x (:func:`facing`).
* All three bones start at the shoulder and hang down (-Z) in the rest pose: the trunk to the
  hip, each arm to its palm.  An arm bone's pose rotation about the depth axis is the shoulder
  angle q (arm relative to the trunk; 0 along the trunk, pi overhead).
* The arms are offset in depth (left +Y, right -Y) only so that both stay visible.

Angles: an absolute link angle ``a`` (from the downward vertical, positive toward +x) is a
rotation by ``-a`` about Blender's +Y axis.  :func:`hinge_axis` finds the bone-local axis that
carries that rotation, so the baked values do not depend on Blender's bone-roll conventions.
"""
from __future__ import annotations

import contextlib
import math
from typing import List, Tuple

import bpy
import numpy as np

from ..physics.params import PrimateParams
from .errors import BrachiationError
from .holders import find_holders, holder_position_m
from .orientation import face, facing

BONE_TRUNK = "trunk"
BONE_ARM = {"L": "arm.L", "R": "arm.R"}
BONES = (BONE_TRUNK, BONE_ARM["L"], BONE_ARM["R"])
ARM_DEPTH_OFFSET_M = 0.09
TRUNK_RADIUS_M = 0.07
ARM_RADIUS_M = 0.025
RIG_COLLECTION = "Brachiation Primate"

_COLORS = {
    BONE_TRUNK: (0.45, 0.30, 0.18, 1.0),
    BONE_ARM["L"]: (0.70, 0.50, 0.30, 1.0),
    BONE_ARM["R"]: (0.55, 0.38, 0.22, 1.0),
}


def torque_data_path(hand: str) -> str:
    """The animatable torque of the ``hand`` ("L"/"R") shoulder, relative to the rig object."""
    return f'pose.bones["{BONE_ARM[hand]}"].brachiation.torque_nm'


def _link_collection(scene, name):
    coll = None
    for child in scene.collection.children_recursive:
        if child.name == name or child.get("brachiation_collection") == name:
            coll = child
            break
    if coll is None:
        coll = bpy.data.collections.new(name)
        coll["brachiation_collection"] = name
        scene.collection.children.link(coll)
    return coll


def _limb_mesh(name: str, length_m: float, radius_m: float, segments: int = 12):
    """A closed cylinder along bone-local +Y from ``-length_m`` (the head) to 0 (the tail).

    Objects parented to a bone sit at the bone's tail, in the bone's axes; building the mesh in
    that space keeps ``matrix_parent_inverse`` the identity.
    """
    ang = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring = np.stack([radius_m * np.cos(ang), np.zeros_like(ang), radius_m * np.sin(ang)], axis=1)
    bottom = ring + (0.0, -length_m, 0.0)
    top = ring.copy()
    verts = np.concatenate([bottom, top, [(0.0, -length_m, 0.0), (0.0, 0.0, 0.0)]])
    nb = segments
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces.append((i, j, nb + j, nb + i))
        faces.append((j, i, 2 * segments))
        faces.append((nb + i, nb + j, 2 * segments + 1))
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts.tolist(), [], faces)
    mesh.update()
    return mesh


def build_primate(scene, params: PrimateParams, name: str = "Brachiator",
                  location_m: Tuple[float, float] = (0.0, 0.0)) -> "bpy.types.Object":
    """Build the rig in ``scene`` and return the armature object.

    ``location_m`` is the shoulder's (x, z) in metres.  The rig's settings are filled from
    ``params``; if the scene has holders, the first one along +x becomes the start holder.
    """
    arm_data = bpy.data.armatures.new(name)
    rig = bpy.data.objects.new(name, arm_data)
    coll = _link_collection(scene, RIG_COLLECTION)
    coll.objects.link(rig)
    rig.location = (float(location_m[0]), 0.0, float(location_m[1]))
    rig.rotation_mode = 'XYZ'
    rig.show_in_front = True

    spec = {
        BONE_TRUNK: (0.0, params.trunk_length_m),
        BONE_ARM["L"]: (ARM_DEPTH_OFFSET_M, params.arm_length_m),
        BONE_ARM["R"]: (-ARM_DEPTH_OFFSET_M, params.arm_length_m),
    }
    with _edit_mode(scene, rig) as ebones:
        for bone_name, (y, length) in spec.items():
            eb = ebones.new(bone_name)
            eb.head = (0.0, y, 0.0)
            eb.tail = (0.0, y, -length)
            eb.roll = 0.0

    for pb in rig.pose.bones:
        pb.rotation_mode = 'XYZ'

    settings = rig.brachiation
    settings.is_rig = True
    write_params(rig, params)

    for bone_name, radius in ((BONE_TRUNK, TRUNK_RADIUS_M), (BONE_ARM["L"], ARM_RADIUS_M),
                              (BONE_ARM["R"], ARM_RADIUS_M)):
        length = arm_data.bones[bone_name].length
        mesh = _limb_mesh(f"{name}.{bone_name}", length, radius)
        part = bpy.data.objects.new(f"{name}.{bone_name}", mesh)
        part.parent = rig
        part.parent_type = 'BONE'
        part.parent_bone = bone_name
        part.color = _COLORS[bone_name]
        part["brachiation_part"] = bone_name
        coll.objects.link(part)

    holders = find_holders(scene)  # (built facing +X)
    if holders:
        settings.start.holder = holders[0]
    return rig


@contextlib.contextmanager
def _edit_mode(scene, rig):
    """Edit mode on ``rig`` (needed for edit bones) without any editor area, then back to the
    rig's previous mode (Object or Pose)."""
    view_layer = scene.view_layers[0]
    prev_active = view_layer.objects.active
    prev_mode = rig.mode if rig.mode in ('OBJECT', 'POSE') else 'OBJECT'
    view_layer.objects.active = rig
    try:
        with bpy.context.temp_override(scene=scene, view_layer=view_layer, active_object=rig,
                                       object=rig, selected_objects=[rig]):
            bpy.ops.object.mode_set(mode='EDIT')
            try:
                yield rig.data.edit_bones
            finally:
                bpy.ops.object.mode_set(mode=prev_mode)
    finally:
        view_layer.objects.active = prev_active if prev_active is not None else rig


def sync_proportions(scene, rig, params: PrimateParams) -> bool:
    """Make the bones and meshes match ``params``' link lengths; True when anything changed.

    The bake calls this so that the keyed motion and the drawn rig agree after the animator
    edited the lengths in the settings.
    """
    want = {BONE_TRUNK: params.trunk_length_m, BONE_ARM["L"]: params.arm_length_m,
            BONE_ARM["R"]: params.arm_length_m}
    bones = rig.data.bones
    if all(abs(bones[b].length - length) < 1e-6 for b, length in want.items()):
        return False
    with _edit_mode(scene, rig) as ebones:
        for name, length in want.items():
            eb = ebones[name]
            eb.tail = (eb.head[0], eb.head[1], eb.head[2] - length)
            eb.roll = 0.0
    for part in scene.objects:
        bone = part.get("brachiation_part")
        if part.parent == rig and bone in want and part.type == 'MESH':
            radius = TRUNK_RADIUS_M if bone == BONE_TRUNK else ARM_RADIUS_M
            old = part.data
            part.data = _limb_mesh(old.name, want[bone], radius)
            if old.users == 0:
                bpy.data.meshes.remove(old)
    return True


def read_params(rig) -> PrimateParams:
    p = rig.brachiation.primate
    kw = {name: getattr(p, name) for name in (
        "trunk_mass_kg", "trunk_length_m", "arm_mass_kg", "arm_length_m", "torque_limit_nm",
        "shoulder_min_deg", "shoulder_max_deg", "joint_damping_nms", "max_joint_speed_rad_s")}
    if not p.derive_com_inertia:
        kw.update(trunk_com_m=p.trunk_com_m, trunk_inertia_kgm2=p.trunk_inertia_kgm2,
                  arm_com_m=p.arm_com_m, arm_inertia_kgm2=p.arm_inertia_kgm2)
    try:
        return PrimateParams(**kw)
    except ValueError as err:
        raise BrachiationError(f"rig '{rig.name}' primate settings: {err}") from None


def write_params(rig, params: PrimateParams) -> None:
    """Copy ``params`` into the rig's primate settings."""
    p = rig.brachiation.primate
    for name in ("trunk_mass_kg", "trunk_length_m", "arm_mass_kg", "arm_length_m",
                 "torque_limit_nm", "shoulder_min_deg", "shoulder_max_deg", "joint_damping_nms",
                 "max_joint_speed_rad_s"):
        setattr(p, name, float(getattr(params, name)))
    derived = all(getattr(params, n) is None for n in
                  ("trunk_com_m", "trunk_inertia_kgm2", "arm_com_m", "arm_inertia_kgm2"))
    p.derive_com_inertia = derived
    p.trunk_com_m = params.trunk.com_m
    p.trunk_inertia_kgm2 = params.trunk.inertia_kgm2
    p.arm_com_m = params.arm.com_m
    p.arm_inertia_kgm2 = params.arm.inertia_kgm2


def scale_primate(scene, rig, factor: float, scale_holders: bool = True) -> PrimateParams:
    """Scale the rig's primate isometrically (:meth:`PrimateParams.scaled`: lengths x factor,
    masses x factor^3, inertias x factor^5, torque limit x factor^3) and, with
    ``scale_holders``, the holders' offsets from the start holder by ``factor`` too (the same
    course for the bigger body).  The bones and meshes follow at the next bake or start pose.
    Returns the new parameters; BrachiationError names a bad factor."""
    try:
        params = read_params(rig).scaled(factor)
    except ValueError as err:
        raise BrachiationError(f"scale: {err}") from None
    write_params(rig, params)
    start = rig.brachiation.start.holder
    if scale_holders and start is not None:
        x0, z0 = holder_position_m(start)
        for obj in find_holders(scene):
            if obj is not start and obj.parent is None:
                obj.location.x = x0 + factor * (obj.location.x - x0)
                obj.location.z = z0 + factor * (obj.location.z - z0)
    sync_proportions(scene, rig, params)
    return params


def is_rig(obj) -> bool:
    return obj is not None and obj.type == 'ARMATURE' and obj.brachiation.is_rig


def find_rig(scene, prefer=None) -> "bpy.types.Object":
    """The brachiation rig of ``scene`` (marked by ``brachiation.is_rig``, not by name).

    ``prefer`` (e.g. the active object) wins when it is a rig.  Raises BrachiationError when the
    scene has no rig, or several and none is preferred.
    """
    if is_rig(prefer) and scene.objects.get(prefer.name) == prefer:
        return prefer
    rigs = sorted((o for o in scene.objects if is_rig(o)), key=lambda o: o.name)
    if not rigs:
        raise BrachiationError(
            f"scene '{scene.name}' has no brachiation rig: add one with Add > Brachiation Primate")
    if len(rigs) > 1:
        names = ", ".join(o.name for o in rigs)
        raise BrachiationError(
            f"scene '{scene.name}' has {len(rigs)} brachiation rigs ({names}): make one active")
    check_rig(rigs[0])
    return rigs[0]


def check_rig(rig) -> None:
    """Raise BrachiationError when the rig lost a bone it needs."""
    missing = [b for b in BONES if rig.pose.bones.get(b) is None]
    if missing:
        raise BrachiationError(f"rig '{rig.name}' is missing bone(s) {', '.join(missing)}")


def check_rig_transform(rig) -> float:
    """Raise BrachiationError when the rig's object transform would not show the physics: the
    bake keys its world X/Z location and Y rotation, so it must have no parent, unit scale (the
    sizes are the primate's parameters) and no rotation out of the X-Z plane.  Returns
    :func:`facing`."""
    if rig.parent is not None:
        raise BrachiationError(f"rig '{rig.name}' is parented to '{rig.parent.name}': the bake keys "
                               "its world position; clear the parent (Alt+P, Keep Transform) first")
    scale = tuple(float(v) for v in rig.scale)
    if any(abs(v - 1.0) > 1e-6 for v in scale):
        raise BrachiationError(
            f"rig '{rig.name}' is scaled ({', '.join(f'{v:g}' for v in scale)}): set the trunk and "
            "arm lengths under Brachiation > Parameters instead, and reset the scale to 1")
    return facing(rig)


def hinge_axis(rig, bone_name: str) -> Tuple[int, float]:
    """(euler index, sign) of the bone-local axis that points along armature +/-Y.

    A pose rotation ``theta`` about that axis turns the bone by ``sign * theta`` about +Y.
    """
    m = np.array(rig.data.bones[bone_name].matrix_local, dtype=np.float64)[:3, :3]
    k = int(np.argmax(np.abs(m[1, :])))
    return k, float(np.sign(m[1, k]))


def motion_map(rig) -> List[Tuple[str, int, int, float]]:
    """How the baked motion channels hold the generalised position ``qpos`` = [x_m, z_m, phi,
    q_L, q_R]: ``(data_path, index, qpos column, sign)`` with channel value = sign * qpos[col].
    The one place for the mapping (the bake writes it, a resume and the COM path read it back)."""
    out = [("location", 0, 0, facing(rig)), ("location", 2, 1, 1.0), ("rotation_euler", 1, 2, -1.0)]
    for col, hand in ((3, "L"), (4, "R")):
        bone = BONE_ARM[hand]
        k, sign = hinge_axis(rig, bone)
        out.append((f'pose.bones["{bone}"].rotation_euler', k, col, -sign))
    return out


def set_pose(rig, qpos) -> None:
    """Pose ``rig`` (unkeyed) at generalised position ``qpos`` = [x_m, z_m, phi, q_L, q_R],
    through :func:`motion_map` (the channels a bake keys)."""
    face(rig, facing(rig))
    for bone in BONE_ARM.values():
        pb = rig.pose.bones[bone]
        pb.rotation_mode = 'XYZ'
        pb.rotation_euler = (0.0, 0.0, 0.0)
    for path, index, col, sign in motion_map(rig):
        rig.path_resolve(path)[index] = sign * float(qpos[col])


def pose_qpos(rig) -> np.ndarray:
    """The generalised position ``qpos`` (5,) the rig's pose shows now: the inverse of
    :func:`set_pose`, read through the same channels."""
    q = np.zeros(5)
    for path, index, col, sign in motion_map(rig):
        q[col] = sign * rig.path_resolve(path)[index]
    return q
