"""Simulate and Bake, Restore Pre-Bake Action."""
from __future__ import annotations

from typing import Set

import bpy
from bpy.types import Context, Operator

from ..brachiation_addon.bake import restore_previous_bake, simulate_and_bake
from ..brachiation_addon.errors import BrachiationError
from ..brachiation_addon.rig import find_rig
from .torque import _rig_or_none


class BRACHIATION_OT_simulate_bake(Operator):
    bl_idname = "brachiation.simulate_bake"
    bl_label = "Simulate and Bake"
    bl_description = ("Simulate the rig over the frame range with the chosen controller and key "
                      "the motion, state outputs and grasp markers (replaces the previous bake; "
                      "Mid level also replaces the torque keys, kept in the pre-bake action)")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        # Object or Pose Mode (edit-mode data would not be read), and a rig to simulate.
        if context.mode not in {'OBJECT', 'POSE'}:
            cls.poll_message_set("Switch to Object or Pose Mode first")
            return False
        if _rig_or_none(context) is None:
            cls.poll_message_set("Add or select a brachiation primate first")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        try:
            rig = find_rig(context.scene, prefer=context.active_object)
            result = simulate_and_bake(context.scene, rig, controller=rig.brachiation.controller)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        s = result.summary
        d = s.get("min_d_gt_m")
        d_text = "no target" if d is None else f"smallest D_gt {d:.3f} m"
        if result.overwritten:
            stash = rig.brachiation.previous_action
            self.report({'WARNING'}, f"Baked over your keys on {', '.join(result.overwritten)}; "
                        f"the previous keys are in action '{stash.name if stash else '?'}'")
        over_s = s.get("time_over_joint_speed_limit_s") or 0.0
        if over_s > 0.0:
            self.report({'WARNING'}, f"A shoulder turned faster than the {s['joint_speed_limit_rad_s']:.0f} rad/s "
                        f"cap for {over_s:.2f} s (peak {s['max_joint_speed_rad_s']:.1f} rad/s): "
                        "the arm whirls; soften the torque curves")
        if result.mid is not None:
            reached = ", ".join(str(h) for h in s["holders_reached"]) or "none"
            self.report({'INFO'}, f"Mid level: holders {reached} grasped, stopped at frame "
                        f"{s['frame_end']} ({s['stop_reason']}); {s['torque_keys']} torque keys "
                        f"within {s['torque_fit_error_nm']:.2f} N m")
            return {'FINISHED'}
        self.report({'INFO'}, f"Baked {len(result.frames)} frames ({result.controller}): "
                    f"{'grasp' if s['grasp_success'] else 'no grasp'}, {d_text}")
        return {'FINISHED'}


class BRACHIATION_OT_restore_bake(Operator):
    bl_idname = "brachiation.restore_bake"
    bl_label = "Restore Pre-Bake Action"
    bl_description = "Swap the rig's action with the copy stashed just before the last bake"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        rig = _rig_or_none(context)
        if rig is None or rig.brachiation.previous_action is None:
            cls.poll_message_set("No action was stashed before a bake")
            return False
        return True

    def execute(self, context: Context) -> Set[str]:
        try:
            rig = find_rig(context.scene, prefer=context.active_object)
            restore_previous_bake(rig)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Restored '{rig.animation_data.action.name}' on '{rig.name}'")
        return {'FINISHED'}


CLASSES = (BRACHIATION_OT_simulate_bake, BRACHIATION_OT_restore_bake)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
