"""Live: Bake to Keys (the live cache becomes the bake's keys; Live then turns off)."""
from __future__ import annotations

from typing import Set

import bpy
from bpy.types import Context, Operator

from ..brachiation_addon.errors import BrachiationError
from ..brachiation_addon.live import bake_to_keys
from ..brachiation_addon.rig import find_rig


class BRACHIATION_OT_live_bake_to_keys(Operator):
    bl_idname = "brachiation.live_bake_to_keys"
    bl_label = "Bake Live to Keys"
    bl_description = ("Key the live simulation on the rig (the same keys, outputs and markers as "
                      "Simulate and Bake), then turn Live off")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        try:
            rig = find_rig(context.scene, prefer=context.active_object)
        except BrachiationError:
            cls.poll_message_set("Add or select a brachiation primate first")
            return False
        if not rig.brachiation.live:
            cls.poll_message_set("Turn Live on first")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        rig = find_rig(context.scene, prefer=context.active_object)
        try:
            result, diff = bake_to_keys(context.scene, rig)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        level = {'INFO'} if diff <= 1e-9 else {'WARNING'}
        self.report(level, f"Baked the live {result.controller} run of '{rig.name}' "
                    f"(frames {result.problem.frame_start}..{int(result.frames[-1])}; largest "
                    f"difference from the live cache {diff:.1e}); Live is off")
        return {'FINISHED'}


CLASSES = (BRACHIATION_OT_live_bake_to_keys,)

register, unregister = bpy.utils.register_classes_factory(CLASSES)
