"""A stylised gibbon character generated from the primate parameters, bound to the rig.

The gibbon is an armature with deform bones ``hips``, ``spine``, ``chest`` (the trunk chain),
``neck``, ``head``, per side ``upper_arm``, ``forearm``, ``hand``, ``fingers``, ``thigh`` and
``shin``, and one mesh rigidly skinned to it (a capsule per limb bone, a ball for the head, one
vertex group per bone).  It is built in the rig's rest frame (facing +X, left +Y, arms hanging
along the trunk, legs tucked) from the rig's parameters: the trunk from the shoulders to the hips
is ``trunk_length_m``, the shoulder-to-palm distance ``arm_length_m`` with the elbow slightly
bent, so that straightening it reaches :data:`REACH_SLACK_M` further (the IK of Bake to
Character pins a palm on a bar the grip closed on up to the grasp tolerance away).  Then it is
bound (:func:`character.bind_character`, lengths and masses left as they are) with the
``GIBBON`` bone map, its fingers curling :data:`character.GRIP_CURL_DEG` round the bar while the
hand holds it and its head kept level while the trunk swings (``head_level``), and the capsule meshes of the rig are
hidden (the rig stays as the proxy:
*Show Proxy* on the gibbon brings them back).  Building again for the same rig replaces the
gibbon, so that after *Scale Primate* or new lengths the character matches again.
"""
from __future__ import annotations

import math
from typing import Dict, List, Tuple

import bpy
import numpy as np

from .character import GIBBON_MAP, apply_preset, bind_character, set_proxy_visible, unbind_character
from .errors import BrachiationError
from .problem import read_params
from .rig import RIG_COLLECTION, _edit_mode, _link_collection, is_rig

REACH_SLACK_M = 0.035
GIBBON_COLOR = (0.16, 0.12, 0.09, 1.0)
SIDES = ("L", "R")


def _bones(trunk: float, arm: float) -> Dict[str, Tuple[tuple, tuple, str, float]]:
    """name -> (head, tail, parent, capsule radius), armature space, shoulder at the origin."""
    w = 0.2 * trunk
    out = {
        "hips": ((0.0, 0.0, -trunk), (0.0, 0.0, -0.62 * trunk), "", 0.15 * trunk),
        "spine": ((0.0, 0.0, -0.62 * trunk), (0.0, 0.0, -0.28 * trunk), "hips", 0.16 * trunk),
        "chest": ((0.0, 0.0, -0.28 * trunk), (0.0, 0.0, 0.0), "spine", 0.18 * trunk),
        "neck": ((0.0, 0.0, 0.0), (0.03 * trunk, 0.0, 0.12 * trunk), "chest", 0.07 * trunk),
        "head": ((0.03 * trunk, 0.0, 0.12 * trunk), (0.06 * trunk, 0.0, 0.42 * trunk), "neck", 0.0),
    }
    reach = arm + REACH_SLACK_M
    half = 0.5 * reach
    h = math.sqrt(max(half * half - (0.5 * arm) ** 2, 0.0))  # elbow behind the shoulder-palm line
    hand = 0.16 * arm
    for s, y in (("L", w), ("R", -w)):
        J = np.array([0.0, y, 0.0])
        E = np.array([-h, y, -0.5 * arm])
        P = np.array([0.0, y, -arm])
        u = (P - E) / np.linalg.norm(P - E)
        wrist = P - u * 0.5 * hand
        tip = P + u * 0.5 * hand
        fingers = tip + u * 0.09 * arm
        out[f"upper_arm.{s}"] = (tuple(J), tuple(E), "chest", 0.045 * arm)
        out[f"forearm.{s}"] = (tuple(E), tuple(wrist), f"upper_arm.{s}", 0.036 * arm)
        out[f"hand.{s}"] = (tuple(wrist), tuple(tip), f"forearm.{s}", 0.03 * arm)
        out[f"fingers.{s}"] = (tuple(tip), tuple(fingers), f"hand.{s}", 0.02 * arm)
        hy = 0.45 * y
        knee = (0.32 * trunk, hy, -0.92 * trunk)
        out[f"thigh.{s}"] = ((0.0, hy, -trunk), knee, "hips", 0.07 * trunk)
        out[f"shin.{s}"] = (knee, (0.08 * trunk, hy, -1.22 * trunk), f"thigh.{s}", 0.055 * trunk)
    return out


def _capsule(p0, p1, r, segments=10, cap_rings=3):
    """Vertices and quad/tri faces of a closed capsule round the segment p0 -> p1."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    axis /= length
    side = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    up = np.cross(axis, side)
    rings = []  # (offset along the axis from p0, ring radius)
    for k in range(1, cap_rings + 1):
        a = math.pi / 2 * (1 - k / (cap_rings + 1))
        rings.append((-r * math.sin(a), r * math.cos(a)))
    rings.append((0.0, r))
    rings.append((length, r))
    for k in range(1, cap_rings + 1):
        a = math.pi / 2 * k / (cap_rings + 1)
        rings.append((length + r * math.sin(a), r * math.cos(a)))
    ang = np.linspace(0, 2 * math.pi, segments, endpoint=False)
    verts = [p0 - axis * r]
    for t, rho in rings:
        c = p0 + axis * t
        for a in ang:
            verts.append(c + rho * (math.cos(a) * side + math.sin(a) * up))
    verts.append(p1 + axis * r)
    faces = []
    n = len(rings)
    for i in range(segments):
        j = (i + 1) % segments
        faces.append((0, 1 + j, 1 + i))
        for k in range(n - 1):
            a0, b0 = 1 + k * segments, 1 + (k + 1) * segments
            faces.append((a0 + i, a0 + j, b0 + j, b0 + i))
        last = 1 + (n - 1) * segments
        faces.append((last + i, last + j, len(verts) - 1))
    return [tuple(v) for v in verts], faces


def _ball(center, r, segments=12, rings=7):
    c = np.asarray(center, float)
    verts = [tuple(c + (0, 0, -r))]
    for k in range(1, rings):
        phi = -math.pi / 2 + math.pi * k / rings
        for i in range(segments):
            a = 2 * math.pi * i / segments
            verts.append(tuple(c + r * np.array([math.cos(phi) * math.cos(a),
                                                 math.cos(phi) * math.sin(a), math.sin(phi)])))
    verts.append(tuple(c + (0, 0, r)))
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces.append((0, 1 + j, 1 + i))
        for k in range(rings - 2):
            a0, b0 = 1 + k * segments, 1 + (k + 1) * segments
            faces.append((a0 + i, a0 + j, b0 + j, b0 + i))
        last = 1 + (rings - 2) * segments
        faces.append((last + i, last + j, len(verts) - 1))
    return verts, faces


def gibbons_of(rig) -> List["bpy.types.Object"]:
    return [o for o in bpy.data.objects if o.type == 'ARMATURE' and o.get("brachiation_gibbon")
            and o.brachiation_character.sim_rig == rig]


def remove_gibbon(gibbon) -> None:
    rig = gibbon.brachiation_character.sim_rig
    if gibbon.brachiation_character.is_bound:
        unbind_character(gibbon)
    for obj in list(bpy.data.objects):
        if obj.parent == gibbon:
            mesh = obj.data
            bpy.data.objects.remove(obj)
            if mesh.users == 0:
                bpy.data.meshes.remove(mesh)
    data = gibbon.data
    bpy.data.objects.remove(gibbon)
    if data.users == 0:
        bpy.data.armatures.remove(data)
    if rig is not None and not gibbons_of(rig):
        set_proxy_visible(rig, True)


def build_gibbon(scene, rig, name: str = "Gibbon") -> "bpy.types.Object":
    """Build the gibbon for ``rig`` from its parameters (replacing one built before), bind it and
    hide the rig's capsule meshes.  Returns the gibbon armature."""
    if not is_rig(rig):
        raise BrachiationError("gibbon: pick the brachiation rig to build the character for")
    for old in gibbons_of(rig):
        remove_gibbon(old)
    params = read_params(rig)
    spec = _bones(params.trunk_length_m, params.arm_length_m)
    arm_data = bpy.data.armatures.new(name)
    gibbon = bpy.data.objects.new(name, arm_data)
    gibbon["brachiation_gibbon"] = True
    coll = _link_collection(scene, RIG_COLLECTION)
    coll.objects.link(gibbon)
    gibbon.location = rig.matrix_world.translation
    with _edit_mode(scene, gibbon) as ebones:
        for bone, (head, tail, parent, _r) in spec.items():
            eb = ebones.new(bone)
            eb.head, eb.tail = head, tail
            eb.roll = 0.0
        for bone, (_h, _t, parent, _r) in spec.items():
            if parent:
                eb = ebones[bone]
                eb.parent = ebones[parent]
                eb.use_connect = tuple(eb.head) == tuple(ebones[parent].tail)
    for pb in gibbon.pose.bones:
        pb.rotation_mode = 'QUATERNION'

    verts, faces, groups = [], [], []
    for bone, (head, tail, _p, r) in spec.items():
        if bone == "head":
            v, f = _ball((np.array(head) + np.array(tail)) / 2, 0.17 * params.trunk_length_m)
        else:
            v, f = _capsule(head, tail, r)
        base = len(verts)
        verts += v
        faces += [tuple(base + i for i in face) for face in f]
        groups.append((bone, range(base, base + len(v))))
    mesh = bpy.data.meshes.new(f"{name}.body")
    mesh.from_pydata(verts, [], faces)
    mesh.update()
    for poly in mesh.polygons:
        poly.use_smooth = True
    body = bpy.data.objects.new(f"{name}.body", mesh)
    body.parent = gibbon
    body.color = GIBBON_COLOR
    coll.objects.link(body)
    for bone, idx in groups:
        body.vertex_groups.new(name=bone).add(list(idx), 1.0, 'REPLACE')
    body.modifiers.new("Armature", 'ARMATURE').object = gibbon

    apply_preset(gibbon, 'GIBBON')
    bind_character(scene, gibbon, rig, set_proportions=False, set_mass=False)
    set_proxy_visible(rig, False)
    return gibbon


__all__ = ["build_gibbon", "remove_gibbon", "gibbons_of", "set_proxy_visible", "GIBBON_MAP"]
