"""Scene building: Add Brachiation Primate, Add Holders (sidebar and Add menu)."""
from __future__ import annotations

from typing import Set

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty
from bpy.types import Context, Operator

from ..brachiation_addon.errors import BrachiationError
from ..brachiation_addon.gibbon import build_gibbon
from ..brachiation_addon.holders import add_canopy_row, add_holder_row
from ..brachiation_addon.problem import pose_at_start
from ..brachiation_addon.rig import build_primate, facing, find_rig, is_rig, scale_primate
from ..physics.params import PrimateParams

_D = PrimateParams()


class BRACHIATION_OT_add_primate(Operator):
    bl_idname = "brachiation.add_primate"
    bl_label = "Add Brachiation Primate"
    bl_description = "Add a three-link primate rig (trunk, arm.L, arm.R) with its physics settings"
    bl_options = {'REGISTER', 'UNDO'}

    trunk_length_m: FloatProperty(name="Trunk Length (m)", default=_D.trunk_length_m, min=0.05, max=5.0)
    arm_length_m: FloatProperty(name="Arm Length (m)", default=_D.arm_length_m, min=0.05, max=5.0)
    trunk_mass_kg: FloatProperty(name="Trunk Mass (kg)", default=_D.trunk_mass_kg, min=0.01, max=500.0)
    arm_mass_kg: FloatProperty(name="Arm Mass (kg)", default=_D.arm_mass_kg, min=0.01, max=100.0)
    gibbon: BoolProperty(name="Gibbon Character", default=False,
                         description="Also build a stylised gibbon driven by the rig (the rig's "
                         "capsules become the hidden proxy)")

    @classmethod
    def poll(cls, context: Context) -> bool:
        if context.scene is None:
            cls.poll_message_set("No scene")
            return False
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode first")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        params = PrimateParams(trunk_length_m=self.trunk_length_m, arm_length_m=self.arm_length_m,
                               trunk_mass_kg=self.trunk_mass_kg, arm_mass_kg=self.arm_mass_kg)
        cursor = context.scene.cursor.location
        rig = build_primate(context.scene, params, location_m=(cursor.x, cursor.z))
        pose_at_start(context.scene, rig)  # hang it from its start holder when there is one
        if self.gibbon:
            build_gibbon(context.scene, rig)
        for obj in context.view_layer.objects:
            obj.select_set(False)
        context.view_layer.objects.active = rig
        rig.select_set(True)
        self.report({'INFO'}, f"Added brachiation primate '{rig.name}'")
        return {'FINISHED'}


class BRACHIATION_OT_scale_primate(Operator):
    bl_idname = "brachiation.scale_primate"
    bl_label = "Scale Primate"
    bl_description = ("Make the primate bigger or smaller, isometrically: lengths x factor, masses "
                      "x factor^3, inertias x factor^5, torque limit x factor^3; optionally the "
                      "holders' spacing from the start holder too")
    bl_options = {'REGISTER', 'UNDO'}

    factor: FloatProperty(name="Factor", default=1.2, min=0.1, max=10.0, soft_min=0.5, soft_max=3.0)
    scale_holders: BoolProperty(name="Scale Holder Spacing", default=True,
                                description="Move the holders so that their offsets from the start "
                                            "holder scale with the body")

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
            params = scale_primate(context.scene, rig, self.factor, self.scale_holders)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        if rig.animation_data is None or rig.animation_data.action is None:
            pose_at_start(context.scene, rig)
        self.report({'INFO'}, f"Scaled '{rig.name}' x{self.factor:g}: {params.total_mass_kg:.1f} kg, "
                    f"arms {params.arm_length_m:.2f} m, torque limit {params.torque_limit_nm:.0f} N m"
                    + ("; holder spacing scaled" if self.scale_holders else "")
                    + " (bake again to see it move)")
        return {'FINISHED'}


class BRACHIATION_OT_add_holders(Operator):
    bl_idname = "brachiation.add_holders"
    bl_label = "Add Brachiation Holders"
    bl_description = ("Add a row of holders (bars) from the 3D cursor along +X (or -X) for the "
                      "primate to swing between")
    bl_options = {'REGISTER', 'UNDO'}

    direction: EnumProperty(
        name="Direction", default='POS_X', options={'SKIP_SAVE'},
        items=[('POS_X', "+X", "The row runs along +X (the rig as built swings that way)"),
               ('NEG_X', "-X", "The row runs along -X: for a rig turned round (180 deg about Z)")])
    preset: EnumProperty(
        name="Preset", default='ROW',
        items=[('ROW', "Row", "Holders evenly spaced, heights varied at random within Height "
                "Variation"),
               ('CANOPY', "Canopy", "Random gaps between Spacing and Spacing Max, each step rising "
                "or falling at up to Max Step Angle (seeded): the ricochetal bench's terrain "
                "with 1.2-2.0 m and 15 deg")])
    count: IntProperty(name="Count", default=4, min=1, max=100)
    spacing_m: FloatProperty(name="Spacing (m)", default=0.9, min=0.05, max=10.0)
    spacing_max_m: FloatProperty(name="Spacing Max (m)", default=2.0, min=0.05, max=10.0,
                                 description="Canopy: the largest gap")
    max_step_deg: FloatProperty(name="Max Step Angle (deg)", default=15.0, min=0.0, max=80.0,
                                description="Canopy: the steepest rise or fall from one holder "
                                "to the next")
    height_m: FloatProperty(name="Height (m)", default=0.0, soft_min=-10.0, soft_max=10.0)
    height_variation_m: FloatProperty(name="Height Variation (m)", default=0.0, min=0.0, max=5.0)
    radius_m: FloatProperty(name="Radius (m)", default=0.02, min=0.002, max=0.5, precision=3)
    seed: IntProperty(name="Seed", default=0, min=0)

    @classmethod
    def poll(cls, context: Context) -> bool:
        if context.mode != 'OBJECT':
            cls.poll_message_set("Switch to Object Mode first")
            return False
        return context.scene is not None

    def execute(self, context: Context) -> Set[str]:
        if not self.properties.is_property_set("direction"):
            # not asked for (nor remembered: SKIP_SAVE): the row runs the way the rig faces
            try:
                rig = find_rig(context.scene, prefer=context.active_object)
                self.direction = 'NEG_X' if facing(rig) < 0 else 'POS_X'
            except BrachiationError:
                pass
        where = dict(start_x_m=context.scene.cursor.location.x,
                     direction=-1.0 if self.direction == 'NEG_X' else 1.0)
        try:
            if self.preset == 'CANOPY':
                objs = add_canopy_row(context.scene, self.count, self.spacing_m, self.spacing_max_m,
                                      self.max_step_deg, self.height_m, self.radius_m, self.seed,
                                      **where)
            else:
                objs = add_holder_row(context.scene, self.count, self.spacing_m, self.height_m,
                                      self.height_variation_m, self.radius_m, self.seed, **where)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        for obj in context.scene.objects:
            if is_rig(obj) and obj.animation_data is None:
                pose_at_start(context.scene, obj)
        self.report({'INFO'}, f"Added {len(objs)} holders"
                    + (" (canopy)" if self.preset == 'CANOPY' else ""))
        return {'FINISHED'}

    def draw(self, context: Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.prop(self, "preset")
        layout.prop(self, "direction")
        layout.prop(self, "count")
        canopy = self.preset == 'CANOPY'
        if canopy:
            layout.prop(self, "spacing_m", text="Spacing Min (m)")
            layout.prop(self, "spacing_max_m")
        else:
            layout.prop(self, "spacing_m")
        if canopy:
            layout.prop(self, "max_step_deg")
        layout.prop(self, "height_m")
        if not canopy:
            layout.prop(self, "height_variation_m")
        layout.prop(self, "radius_m")
        layout.prop(self, "seed")


def menu_add(self, context: Context) -> None:
    layout = self.layout
    layout.separator()
    layout.operator(BRACHIATION_OT_add_primate.bl_idname, icon='ARMATURE_DATA')
    layout.operator(BRACHIATION_OT_add_holders.bl_idname, icon='MESH_CYLINDER')


CLASSES = (BRACHIATION_OT_add_primate, BRACHIATION_OT_add_holders, BRACHIATION_OT_scale_primate)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_add.append(menu_add)


def unregister() -> None:
    bpy.types.VIEW3D_MT_add.remove(menu_add)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
