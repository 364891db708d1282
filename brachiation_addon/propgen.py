"""Blender properties generated from the physics dataclasses: one table per kind of setting.

A settings dataclass (``physics.midlevel.MidLevelParams``, a controller's own settings) is the
one declaration of its fields: names with their units in them (``trunk_kp_1_s2``,
``grp_d_gt_m``), types and defaults.  :func:`property_group` turns it into a PropertyGroup
(labels from the names, descriptions from a table), and :func:`read_dataclass` reads the
dataclass back from the stored group.
"""
from __future__ import annotations

import dataclasses
from typing import Dict, Mapping, Optional, Sequence

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

#: Unit suffixes of field names -> label units (longest first).
_UNIT_LABELS = (("_rad_per_j", "rad/J"), ("_kgm2_s", "kg m^2/s"), ("_rad_s", "rad/s"),
                ("_1_s2", "1/s^2"), ("_1_s", "1/s"), ("_m_s", "m/s"), ("_deg", "deg"),
                ("_nm", "N m"), ("_m", "m"), ("_j", "J"), ("_s", "s"))
_LABEL_WORDS = {"kp": "Kp", "kd": "Kd", "grp": "GRP", "com": "COM", "at": "at"}


def field_label(name: str) -> str:
    """'trunk_kp_1_s2' -> 'Trunk Kp (1/s^2)', 'grp_d_gt_m' -> 'GRP D_gt (m)': the field's
    words, its unit in brackets."""
    unit = ""
    for suffix, text in _UNIT_LABELS:
        if name.endswith(suffix):
            name, unit = name[: -len(suffix)], text
            break
    name = name.replace("d_gt", "D~gt").replace("theta_h", "theta~h")  # symbols stay whole
    words = [_LABEL_WORDS.get(w, w if w.startswith(("theta", "D~")) else w.capitalize())
             for w in name.split("_")]
    return " ".join(words).replace("~", "_") + (f" ({unit})" if unit else "")


def field_property(f: dataclasses.Field, description: str, choices: Sequence[str] = (), **limits):
    """The bpy property for one dataclass field (bool, int, float or str default; a str with
    ``choices`` becomes an EnumProperty of them)."""
    label = field_label(f.name)
    if isinstance(f.default, str) and choices:
        return EnumProperty(name=label, description=description, default=f.default,
                            items=[(c, c.capitalize(), description) for c in choices])
    if isinstance(f.default, bool):
        return BoolProperty(name=label, description=description, default=f.default)
    if isinstance(f.default, int):
        return IntProperty(name=label, description=description, default=f.default,
                           **({"min": 1} | limits))
    if isinstance(f.default, str):
        return StringProperty(name=label, description=description, default=f.default)
    return FloatProperty(name=label, description=description, default=float(f.default),
                         **({"precision": 3} | limits))


def property_group(name: str, doc: str, settings: Sequence[type],
                   descriptions: Optional[Mapping[str, str]] = None,
                   limits: Optional[Mapping[str, Dict[str, float]]] = None,
                   choices: Optional[Mapping[str, Sequence[str]]] = None):
    """A PropertyGroup class named ``name`` with one property per field of each dataclass in
    ``settings`` (same names, same units), in their declaration order; ``choices``: the names a
    string field may take (an EnumProperty)."""
    descriptions = descriptions or {}
    limits = limits or {}
    choices = choices or {}
    ann = {}
    for dc in settings:
        for f in dataclasses.fields(dc):
            ann[f.name] = field_property(f, descriptions.get(f.name, f"{dc.__name__}.{f.name}"),
                                         choices.get(f.name, ()), **limits.get(f.name, {}))
    return type(name, (bpy.types.PropertyGroup,), {"__doc__": doc, "__annotations__": ann})


def stored_value(f: dataclasses.Field, value):
    """A stored property value as the dataclass field's type; floats as typed (Blender stores
    them in single precision: the shortest decimal that rounds to the stored value, 0.2 and not
    0.20000000298...)."""
    if isinstance(f.default, bool):
        return bool(value)
    if isinstance(f.default, int):
        return int(value)
    if isinstance(f.default, str):
        return str(value)
    return float(str(np.float32(value)))


def read_dataclass(dc: type, group):
    """The dataclass ``dc`` with the values stored in ``group``; ValueError names the field."""
    return dc(**{f.name: stored_value(f, getattr(group, f.name)) for f in dataclasses.fields(dc)})
