"""Torque tools: Add Default Torque Curve."""
from __future__ import annotations

from typing import Set

import bpy
from bpy.props import BoolProperty
from bpy.types import Context, Operator

from ..brachiation_addon.errors import BrachiationError
from ..brachiation_addon.problem import frame_range, scene_fps
from ..brachiation_addon.rig import find_rig
from ..brachiation_addon.torque import add_default_torque_curve


def _rig_or_none(context: Context):
    try:
        return find_rig(context.scene, prefer=context.active_object)
    except BrachiationError:
        return None


class BRACHIATION_OT_add_default_torque(Operator):
    bl_idname = "brachiation.add_default_torque"
    bl_label = "Add Default Torque Curve"
    bl_description = "Key a few editable Bezier torque keys on each shoulder of the rig"
    bl_options = {'REGISTER', 'UNDO'}

    replace: BoolProperty(name="Replace Existing", default=False,
                          description="Replace the keys of torque curves that already exist")

    @classmethod
    def poll(cls, context: Context) -> bool:
        # The scene has exactly one rig, or the active object is one.
        if context.scene is None or _rig_or_none(context) is None:
            cls.poll_message_set("Add or select a brachiation primate first")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        rig = find_rig(context.scene, prefer=context.active_object)
        start, _end = frame_range(context.scene, rig)
        curves = add_default_torque_curve(rig, start, scene_fps(context.scene), replace=self.replace)
        self.report({'INFO'}, f"Torque curves on '{rig.name}': "
                    + ", ".join(f"{fc.data_path} ({len(fc.keyframe_points)} keys)" for fc in curves))
        return {'FINISHED'}


CLASSES = (BRACHIATION_OT_add_default_torque,)

register, unregister = bpy.utils.register_classes_factory(CLASSES)
