"""View3D > Sidebar > Brachiation > Character: bind an armature, its bone map, bake onto it."""
from __future__ import annotations

import bpy
from bpy.types import Context, Panel

from ..brachiation_addon.rig import is_rig

_MAP_FIELDS = ("trunk_bones", "hip_bone", "upper_arm_L", "forearm_L", "hand_L", "finger_L",
               "upper_arm_R", "forearm_R", "hand_R", "finger_R", "head_bone", "palm_fraction")


class BRACHIATION_PT_character(Panel):
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Brachiation"
    bl_label = "Character"
    bl_parent_id = "BRACHIATION_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        obj = context.active_object
        return obj is not None and obj.type == 'ARMATURE'

    def draw(self, context: Context) -> None:
        obj = context.active_object
        s = obj.brachiation_character
        layout = self.layout
        if is_rig(obj):
            layout.operator("brachiation.add_gibbon", icon='OUTLINER_OB_ARMATURE')
            layout.label(text="Select a character armature to bind it", icon='INFO')
            return
        if not s.is_bound:
            layout.operator("brachiation.bind_character", icon='LINKED')
            col = layout.column()
            col.use_property_split = True
            col.prop(s, "preset")
            col.prop(s, "density_kg_m3")
            sub = col.column()
            sub.enabled = s.preset == 'CUSTOM'
            for name in _MAP_FIELDS:
                sub.prop(s, name)
            return
        layout.label(text=f"Driven by: {s.sim_rig.name if s.sim_rig else '?'}",
                     icon='OUTLINER_OB_ARMATURE')
        layout.prop(s, "live")
        layout.prop(s, "show_proxy")
        if s.head_bone:
            layout.prop(s, "head_level")
        layout.operator("brachiation.bake_to_character", icon='ACTION')
        layout.operator("brachiation.unbind_character", icon='UNLINKED')
        layout.operator("brachiation.export_character", icon='EXPORT')
        if s.mass_kg > 0:
            layout.label(text=f"Mesh: {s.volume_m3 * 1000:.1f} L, {s.mass_kg:.1f} kg")
        if s.palm_holder_error_m >= 0:
            layout.label(text=f"Palm on holder within {s.palm_holder_error_m * 1000:.2f} mm",
                         icon='CHECKMARK')


CLASSES = (BRACHIATION_PT_character,)

register, unregister = bpy.utils.register_classes_factory(CLASSES)
