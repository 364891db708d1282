"""The ONE place that hides the animation-API differences between Blender 4.2, 4.5 and 5.0.

* 4.2 / 4.3: an Action holds its F-curves directly (``action.fcurves``), there are no slots.
* 4.4 / 4.5: layered Actions with slots; ``action.fcurves`` still proxies the first slot, and
  ``ActionChannelbag.fcurves.new`` takes no ``group_name`` (we set ``fc.group`` instead).
* 5.0: ``action.fcurves`` is gone: F-curves live in a channelbag per (layer strip, slot).

Everything else in the extension goes through the functions here, gated on ``bpy.app.version``.
Verified with the whole tests/blender suite on bpy 4.2.23 and 5.0.1 (``make test``) and, by
hand, on bpy 4.5.15 (the slot/channelbag path with groups assigned through ``fc.group``).
"""
from __future__ import annotations

from typing import List, Optional

import bpy

#: True when Actions are layered and have slots (Blender 4.4 and later).
HAS_SLOTS = bpy.app.version >= (4, 4, 0)


def _ensure_channelbag(action, slot):
    try:
        layer = action.layers[0]
    except IndexError:
        layer = action.layers.new("Layer")
    try:
        strip = layer.strips[0]
    except IndexError:
        strip = layer.strips.new(type='KEYFRAME')
    return strip.channelbag(slot, ensure=True)


def _find_channelbag(action, slot):
    if action is None or slot is None:
        return None
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    return None


def ensure_action(id_data, name: Optional[str] = None):
    """Return the Action assigned to ``id_data``, creating and assigning one (and a slot)."""
    anim = id_data.animation_data or id_data.animation_data_create()
    action = anim.action
    if action is None:
        action = bpy.data.actions.new(name or f"{id_data.name}Action")
        anim.action = action
    if HAS_SLOTS and anim.action_slot is None:
        slot = None
        for candidate in action.slots:
            if candidate.target_id_type in ('UNSPECIFIED', id_data.id_type):
                slot = candidate
                break
        if slot is None:
            slot = action.slots.new(id_data.id_type, id_data.name)
        anim.action_slot = slot
    return action


def _fcurve_collection(id_data, create: bool):
    """The collection that holds ``id_data``'s F-curves (or None when it has none)."""
    anim = id_data.animation_data
    if create:
        ensure_action(id_data)
        anim = id_data.animation_data
    if anim is None or anim.action is None:
        return None
    if not HAS_SLOTS:
        return anim.action.fcurves
    if create:
        return _ensure_channelbag(anim.action, anim.action_slot).fcurves
    bag = _find_channelbag(anim.action, anim.action_slot)
    return None if bag is None else bag.fcurves


def _channel_groups(id_data):
    anim = id_data.animation_data
    if not HAS_SLOTS:
        return anim.action.groups
    return _ensure_channelbag(anim.action, anim.action_slot).groups


def fcurves_of(id_data) -> List["bpy.types.FCurve"]:
    """All F-curves animating ``id_data`` through its assigned action (slot) ([] when none)."""
    coll = _fcurve_collection(id_data, create=False)
    return [] if coll is None else list(coll)


def find_fcurve(id_data, data_path: str, index: int = 0):
    """The F-curve for ``data_path[index]`` of ``id_data``, or None."""
    coll = _fcurve_collection(id_data, create=False)
    if coll is None:
        return None
    return coll.find(data_path, index=index)


def ensure_fcurve(id_data, data_path: str, index: int = 0, group: str = ""):
    """Return the F-curve for ``data_path[index]``, creating action/slot/F-curve as needed.

    ``group`` names the channel group (Graph Editor folder) a new F-curve goes into.
    """
    coll = _fcurve_collection(id_data, create=True)
    fc = coll.find(data_path, index=index)
    if fc is not None:
        return fc
    if not HAS_SLOTS:
        return coll.new(data_path, index=index, action_group=group)
    fc = coll.new(data_path, index=index)
    if group:
        groups = _channel_groups(id_data)
        grp = next((g for g in groups if g.name == group), None)
        if grp is None:
            grp = groups.new(group)
        fc.group = grp
    return fc


def remove_fcurve(id_data, fc) -> None:
    """Remove one F-curve of ``id_data``'s action."""
    coll = _fcurve_collection(id_data, create=False)
    if coll is not None:
        coll.remove(fc)


def action_of(id_data):
    """The Action assigned to ``id_data`` or None."""
    anim = id_data.animation_data
    return None if anim is None else anim.action


def assign_action(id_data, action) -> None:
    """Assign ``action`` (or None) to ``id_data`` and, on layered actions, a suitable slot."""
    anim = id_data.animation_data or id_data.animation_data_create()
    anim.action = action
    if action is not None and HAS_SLOTS and anim.action_slot is None:
        for slot in action.slots:
            if slot.target_id_type in ('UNSPECIFIED', id_data.id_type):
                anim.action_slot = slot
                break
