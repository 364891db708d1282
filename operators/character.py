"""Bind Character, Bake to Character, Unbind Character, Export Character (thin operators over
``brachiation_addon.character``)."""
from __future__ import annotations

from typing import Set

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, StringProperty
from bpy.types import Context, Operator
from bpy_extras.io_utils import ExportHelper

from ..brachiation_addon import character as ch
from ..brachiation_addon.character_export import EXTENSIONS, export_character
from ..brachiation_addon.errors import BrachiationError
from ..brachiation_addon.gibbon import build_gibbon
from ..brachiation_addon.rig import find_rig, is_rig


def _character(context: Context):
    obj = context.active_object
    if obj is None or obj.type != 'ARMATURE' or is_rig(obj):
        return None
    return obj


class BRACHIATION_OT_bind_character(Operator):
    bl_idname = "brachiation.bind_character"
    bl_label = "Bind Character"
    bl_description = ("Map the active armature's bones to the brachiation rig (trunk chain, upper "
                      "arm, forearm, hand per side), set the rig's lengths (and masses, from the "
                      "mesh volume) from the character, and drive it with constraints")
    bl_options = {'REGISTER', 'UNDO'}

    preset: EnumProperty(name="Bone Map", default='AUTO', items=[
        ('AUTO', "Automatic", "A preset when the bone names match one, else the saved bone map"),
        *ch.PRESET_ITEMS])
    set_proportions: BoolProperty(name="Set Rig Lengths", default=True,
                                  description="Trunk and arm lengths of the rig from the character")
    set_mass: BoolProperty(name="Set Rig Masses", default=True,
                           description="Masses from the character's mesh volume x density")
    density_kg_m3: FloatProperty(name="Density (kg/m^3)", default=ch.DEFAULT_DENSITY, min=1.0,
                                 soft_min=500.0, soft_max=1500.0)

    @classmethod
    def poll(cls, context: Context) -> bool:
        if context.mode not in {'OBJECT', 'POSE'}:
            cls.poll_message_set("Switch to Object or Pose Mode first")
            return False
        obj = _character(context)
        if obj is None:
            cls.poll_message_set("Select the character's armature (not the brachiation rig)")
            return False
        if obj.brachiation_character.is_bound:
            cls.poll_message_set(f"'{obj.name}' is already bound")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        obj = _character(context)
        s = obj.brachiation_character
        preset = ch.detect_preset(obj) if self.preset == 'AUTO' else self.preset
        if preset != 'CUSTOM':
            ch.apply_preset(obj, preset)
        s.density_kg_m3 = self.density_kg_m3
        try:
            r = ch.bind_character(context.scene, obj, set_proportions=self.set_proportions,
                                  set_mass=self.set_mass)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        mass = (f"{r.mass_kg:.1f} kg from {r.volume_m3 * 1000:.1f} L of mesh" if r.mass_kg > 0
                else "no mesh, masses unchanged")
        self.report({'INFO'}, f"Bound '{obj.name}' to {'new ' if r.built_rig else ''}rig "
                    f"'{r.rig.name}': trunk {r.trunk_length_m:.3f} m, arms {r.arm_length_m:.3f} m, "
                    f"{mass}")
        return {'FINISHED'}


class BRACHIATION_OT_bake_to_character(Operator):
    bl_idname = "brachiation.bake_to_character"
    bl_label = "Bake to Character"
    bl_description = ("Key the character's mapped bones from its rig's baked motion, hands pinned "
                      "on the holders by IK at grasps (the character's other keys and NLA stay)")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        if context.mode not in {'OBJECT', 'POSE'}:
            cls.poll_message_set("Switch to Object or Pose Mode first")
            return False
        obj = _character(context)
        if obj is None or not obj.brachiation_character.is_bound:
            cls.poll_message_set("Select a bound character (Bind Character first)")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        obj = _character(context)
        try:
            info = ch.bake_to_character(context.scene, obj)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Baked '{obj.name}': {len(info.channels)} channels x "
                    f"{info.frames.size} frames; palms within {info.palm_holder_error_m * 1000:.2f} "
                    "mm of the holders at grasps")
        return {'FINISHED'}


class BRACHIATION_OT_unbind_character(Operator):
    bl_idname = "brachiation.unbind_character"
    bl_label = "Unbind Character"
    bl_description = ("Remove the bind constraints and target empties (the bone map, the rig and "
                      "any baked keys stay)")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        obj = _character(context)
        if obj is None or not obj.brachiation_character.is_bound:
            cls.poll_message_set("Select a bound character")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        obj = _character(context)
        try:
            ch.unbind_character(obj)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Unbound '{obj.name}'")
        return {'FINISHED'}


class BRACHIATION_OT_export_character(Operator, ExportHelper):
    bl_idname = "brachiation.export_character"
    bl_label = "Export Character"
    bl_description = ("Write the baked character (armature, its meshes and the baked action) with "
                      "Blender's glTF or FBX exporter")
    bl_options = {'REGISTER'}

    filename_ext = ".glb"
    filter_glob: StringProperty(default="*.glb;*.gltf;*.fbx", options={'HIDDEN'})
    file_format: EnumProperty(name="Format", default='GLB', items=[
        ('GLB', "glTF Binary (.glb)", "glTF 2.0, one binary file (game engines)"),
        ('GLTF_SEPARATE', "glTF Separate (.gltf)", "glTF 2.0 with separate binary data"),
        ('FBX', "FBX (.fbx)", "FBX (film and game pipelines); Blender's FBX importer offsets the "
         "animation by one frame unless Animation Offset is 0")])

    def check(self, context: Context) -> bool:
        self.filename_ext = EXTENSIONS[self.file_format]
        return super().check(context)

    @classmethod
    def poll(cls, context: Context) -> bool:
        if _character(context) is None:
            cls.poll_message_set("Select the character's armature")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        obj = _character(context)
        try:
            path = export_character(context.scene, obj, self.filepath, self.file_format)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported '{obj.name}' to {path}")
        return {'FINISHED'}


class BRACHIATION_OT_add_gibbon(Operator):
    bl_idname = "brachiation.add_gibbon"
    bl_label = "Add Gibbon Character"
    bl_description = ("Build a stylised gibbon from the rig's parameters (replacing the one built "
                      "before), bind it to the rig and hide the rig's capsules (the proxy)")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode first")
            return False
        try:
            find_rig(context.scene, prefer=context.active_object)
        except BrachiationError as err:
            cls.poll_message_set(str(err))
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        try:
            rig = find_rig(context.scene, prefer=context.active_object)
            gibbon = build_gibbon(context.scene, rig)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Added gibbon '{gibbon.name}' driven by '{rig.name}' (Bake to "
                    "Character after a bake keys it)")
        return {'FINISHED'}


CLASSES = (BRACHIATION_OT_add_gibbon, BRACHIATION_OT_bind_character, BRACHIATION_OT_bake_to_character,
           BRACHIATION_OT_unbind_character, BRACHIATION_OT_export_character)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
