"""View3D > Sidebar > Brachiation: build, parameters, torque tools, simulate and bake, results."""
from __future__ import annotations

import bpy
from bpy.types import Context, Panel, UIList

from ..brachiation_addon import controllers
from ..brachiation_addon.bake import STOP_LOSS_WARN_J
from ..brachiation_addon.errors import BrachiationError
from ..brachiation_addon.live import driven_by as live_driven_by, status as live_status
from ..brachiation_addon.rig import find_rig
from ..brachiation_addon.torque import torque_fcurve


def _rig(context: Context):
    try:
        return find_rig(context.scene, prefer=context.active_object)
    except BrachiationError:
        return None


class _Base:
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "Brachiation"


class _RigPanel(_Base):
    @classmethod
    def poll(cls, context: Context) -> bool:
        return _rig(context) is not None


class BRACHIATION_PT_main(_Base, Panel):
    bl_label = "Brachiation"
    bl_idname = "BRACHIATION_PT_main"

    def draw(self, context: Context) -> None:
        layout = self.layout
        col = layout.column(align=True)
        col.operator("brachiation.add_primate", icon='ARMATURE_DATA')
        col.operator("brachiation.add_holders", icon='MESH_CYLINDER')
        try:
            rig = find_rig(context.scene, prefer=context.active_object)
        except BrachiationError as err:
            layout.label(text=str(err), icon='INFO')
            return
        layout.label(text=f"Rig: {rig.name}", icon='OUTLINER_OB_ARMATURE')


class BRACHIATION_PT_parameters(_RigPanel, Panel):
    bl_label = "Parameters"
    bl_parent_id = "BRACHIATION_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context: Context) -> None:
        s = _rig(context).brachiation
        layout = self.layout
        layout.use_property_split = True
        p = s.primate
        layout.operator("brachiation.scale_primate", icon='FULLSCREEN_ENTER')
        col = layout.column(heading="Primate")
        for name in ("trunk_mass_kg", "trunk_length_m", "arm_mass_kg", "arm_length_m",
                     "derive_com_inertia"):
            col.prop(p, name)
        sub = col.column()
        sub.enabled = not p.derive_com_inertia
        for name in ("trunk_com_m", "trunk_inertia_kgm2", "arm_com_m", "arm_inertia_kgm2"):
            sub.prop(p, name)
        for name in ("torque_limit_nm", "shoulder_min_deg", "shoulder_max_deg",
                     "joint_damping_nms", "max_joint_speed_rad_s"):
            col.prop(p, name)
        col = layout.column(heading="Simulation")
        for name in ("timestep_s", "integrator", "grasp_tolerance_m", "grasp_max_speed_m_s", "grip_seat_s"):
            col.prop(s.sim, name)
        col = layout.column(heading="Start")
        for name in ("holding_hand", "holder", "theta_h_deg", "theta_h_rate_deg_s",
                     "shoulder_L_deg", "shoulder_R_deg", "shoulder_L_rate_deg_s",
                     "shoulder_R_rate_deg_s"):
            col.prop(s.start, name)


class BRACHIATION_PT_controller(_RigPanel, Panel):
    """The chosen controller's settings (rig.brachiation.<controller>), as its module lists them."""

    bl_label = "Controller Settings"
    bl_parent_id = "BRACHIATION_PT_main"
    bl_options = {'DEFAULT_CLOSED'}

    def draw(self, context: Context) -> None:
        s = _rig(context).brachiation
        ctrl = controllers.get(s.controller)
        layout = self.layout
        layout.use_property_split = True
        sections = controllers.settings_sections(ctrl)
        if not sections:
            layout.label(text=f"{ctrl.label}: no settings", icon='INFO')
            return
        group = getattr(s, ctrl.name)
        for heading, names in sections:
            col = layout.column(heading=heading)
            for name in names:
                col.prop(group, name)
        if ctrl.background:
            layout.label(text="Simulate and Bake runs it in the background; Esc cancels", icon='INFO')


class BRACHIATION_PT_torque(_RigPanel, Panel):
    bl_label = "Torque Curves"
    bl_parent_id = "BRACHIATION_PT_main"

    def draw(self, context: Context) -> None:
        rig = _rig(context)
        layout = self.layout
        layout.operator("brachiation.add_default_torque", icon='GRAPH')
        for hand, bone in (("L", "arm.L"), ("R", "arm.R")):
            row = layout.row()
            row.prop(rig.pose.bones[bone].brachiation, "torque_nm", text=f"{bone} Torque (N m)")
            fc = torque_fcurve(rig, hand)
            row.label(text=f"{len(fc.keyframe_points)} keys" if fc else "not animated")
        layout.label(text="Edit the curves in the Graph Editor", icon='INFO')


class BRACHIATION_PT_bake(_RigPanel, Panel):
    bl_label = "Simulate and Bake"
    bl_parent_id = "BRACHIATION_PT_main"

    def draw(self, context: Context) -> None:
        s = _rig(context).brachiation
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "controller")
        layout.prop(s, "use_scene_range")
        col = layout.column(align=True)
        col.enabled = not s.use_scene_range
        col.prop(s, "frame_start")
        col.prop(s, "frame_end")
        row = layout.row(heading="COM Path")
        row.prop(s, "show_com_path", text="Show")
        sub = row.row()
        sub.enabled = s.show_com_path
        sub.prop(s, "show_previous_com_path", text="Previous")
        layout.operator("brachiation.simulate_bake", icon='PHYSICS')
        layout.operator("brachiation.resimulate_from_frame", icon='PLAY')
        layout.operator("brachiation.resimulate_from_edit", icon='FORWARD')
        layout.operator("brachiation.restore_bake", icon='LOOP_BACK')
        box = layout.box()
        box.prop(s, "live", icon='PLAY' if not s.live else 'PAUSE')
        if s.live:
            line, error = live_status(_rig(context))
            box.label(text=line, icon='TIME')
            source = live_driven_by(_rig(context))
            if source:
                box.label(text=source, icon='DRIVER')
            if error:
                box.label(text=error, icon='ERROR')
            box.operator("brachiation.live_bake_to_keys", icon='KEYINGSET')


class BRACHIATION_PT_results(_RigPanel, Panel):
    bl_label = "Results"
    bl_parent_id = "BRACHIATION_PT_main"

    def draw(self, context: Context) -> None:
        rig = _rig(context)
        r = rig.brachiation.results
        layout = self.layout
        if not r.has_results:
            layout.label(text="Not baked yet")
            return
        col = layout.column(align=True)
        col.label(text=f"Controller: {r.controller}")
        col.label(text=f"Grasp success: {'yes' if r.grasp_success else 'no'}",
                  icon='CHECKMARK' if r.grasp_success else 'X')
        col.label(text=f"Holders reached: {r.holders_reached}")
        col.label(text=f"Smallest D_gt: {r.min_d_gt_m:.3f} m")
        col.label(text=f"Largest E_K: {r.max_kinetic_energy_j:.2f} J")
        col.label(text=f"Largest E_P: {r.max_potential_energy_j:.2f} J")
        if r.stop_loss_j > STOP_LOSS_WARN_J:
            col.label(text=f"Lost at shoulder stops: {r.stop_loss_j:.2f} J", icon='ERROR')
        col.label(text=f"Events: {r.event_count} (timeline markers; select one to jump to it)")
        if len(r.events):
            layout.template_list("BRACHIATION_UL_events", "", r, "events", r, "active_event",
                                 rows=3, maxrows=8)
        ctrl = controllers.get(r.controller) if r.controller in controllers.names() else None
        for line in ctrl.results_lines(r) if ctrl is not None else ():
            col.label(text=line)
        box = layout.box()
        box.label(text="At the current frame")
        out = rig.brachiation.out
        for name in ("kinetic_energy_j", "potential_energy_j", "d_gt_m", "theta_h_deg",
                     "alpha_deg", "gamma_deg"):
            box.prop(out, name)
        if ctrl is not None and ctrl.writes_torque_keys:
            box.prop(out, "state")


_EVENT_ICONS = {"grasp": 'CHECKMARK', "release": 'UNLINKED', "miss": 'X'}


class BRACHIATION_UL_events(UIList):
    """The last bake's events: frame, what happened, and for a grasp its palm speed and cost."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        row = layout.row(align=True)
        row.label(text=f"{item.frame}", icon=_EVENT_ICONS.get(item.kind, 'DOT'))
        row.label(text=f"{item.kind} {item.hand}->{item.holder}")
        if item.kind == "grasp":
            row.label(text=f"{item.palm_speed_m_s:.2f} m/s, {item.kinetic_energy_lost_j:.2f} J")
        elif item.kind == "miss":
            row.label(text=f"{item.palm_speed_m_s:.2f} m/s")
        else:
            row.label(text="")


CLASSES = (BRACHIATION_UL_events, BRACHIATION_PT_main, BRACHIATION_PT_parameters,
           BRACHIATION_PT_controller, BRACHIATION_PT_torque,
           BRACHIATION_PT_bake, BRACHIATION_PT_results)

register, unregister = bpy.utils.register_classes_factory(CLASSES)
