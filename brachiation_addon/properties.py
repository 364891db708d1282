"""Settings and outputs stored in the .blend (PropertyGroups: saved with the file, undo-able).

* ``Object.brachiation`` (:class:`BrachiationRigSettings`) on the rig: the primate parameters,
  the simulation settings, the start state, the controller, the frame range, the last results
  and the bake bookkeeping.  ``is_rig`` marks the rig (found by this, never by name).
* ``Object.brachiation.out`` (:class:`BrachiationOutputs`): the state outputs a bake keys as
  F-curves (``brachiation.out.kinetic_energy_j`` ...) so that they show in the Graph Editor.
* ``Object.brachiation_holder`` (:class:`BrachiationHolderSettings`): ``is_holder`` marks a holder.
* ``PoseBone.brachiation`` (:class:`BrachiationBoneSettings`): the animatable shoulder torque
  ``pose.bones["arm.L"].brachiation.torque_nm`` that the animator edits as an F-curve.
"""
from __future__ import annotations

from dataclasses import fields

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from ..physics.params import PrimateParams, SimSettings, StartState
from . import controllers
from .channels import OUTPUT_CHANNELS, STATE_LEGEND
from .problem import pose_at_start

_PRIMATE_DEFAULTS = {f.name: f.default for f in fields(PrimateParams)}
_SIM_DEFAULTS = {f.name: f.default for f in fields(SimSettings)}
_START_DEFAULTS = {f.name: f.default for f in fields(StartState)}

def _d(name, table=_PRIMATE_DEFAULTS):
    return float(table[name])


def _is_holder_poll(_self, obj):
    return obj.brachiation_holder.is_holder


class BrachiationBoneSettings(bpy.types.PropertyGroup):
    torque_nm: FloatProperty(
        name="Shoulder Torque (N m)", description="Torque at this shoulder, positive flexes the "
        "arm toward +x; animate it and edit its F-curve in the Graph Editor",
        default=0.0, soft_min=-40.0, soft_max=40.0, options={'ANIMATABLE'})


class BrachiationHolderSettings(bpy.types.PropertyGroup):
    is_holder: BoolProperty(name="Is Holder", description="This object is a holder (bar or branch)",
                            default=False)
    radius_m: FloatProperty(name="Radius (m)", description="Holder radius", default=0.02,
                            min=0.0, soft_min=0.005, soft_max=0.1, precision=3)


class BrachiationPrimateSettings(bpy.types.PropertyGroup):
    """Mirrors physics.PrimateParams (same names, same units)."""

    trunk_mass_kg: FloatProperty(name="Trunk Mass (kg)", default=_d("trunk_mass_kg"), min=0.0,
                                 soft_min=0.1, soft_max=50.0)
    trunk_length_m: FloatProperty(name="Trunk Length (m)", default=_d("trunk_length_m"), min=0.0,
                                  soft_min=0.05, soft_max=2.0, precision=3)
    arm_mass_kg: FloatProperty(name="Arm Mass (kg)", default=_d("arm_mass_kg"), min=0.0,
                               soft_min=0.05, soft_max=10.0)
    arm_length_m: FloatProperty(name="Arm Length (m)", default=_d("arm_length_m"), min=0.0,
                                soft_min=0.05, soft_max=2.0, precision=3)
    derive_com_inertia: BoolProperty(
        name="Derive COM and Inertia", default=True,
        description="Centre of mass at the link middle and slender-rod inertia m L^2 / 12")
    trunk_com_m: FloatProperty(name="Trunk COM (m)", description="Distance of the trunk's centre "
                               "of mass from the shoulder", default=_d("trunk_length_m") / 2, min=0.0,
                               precision=3)
    trunk_inertia_kgm2: FloatProperty(name="Trunk Inertia (kg m^2)", default=0.0743, min=0.0,
                                      precision=4)
    arm_com_m: FloatProperty(name="Arm COM (m)", description="Distance of the arm's centre of mass "
                             "from the shoulder", default=_d("arm_length_m") / 2, min=0.0, precision=3)
    arm_inertia_kgm2: FloatProperty(name="Arm Inertia (kg m^2)", default=0.024, min=0.0, precision=4)
    torque_limit_nm: FloatProperty(name="Torque Limit (N m)", default=_d("torque_limit_nm"), min=0.0,
                                   soft_max=200.0)
    shoulder_min_deg: FloatProperty(name="Shoulder Min (deg)", default=_d("shoulder_min_deg"),
                                    soft_min=-180.0, soft_max=180.0)
    shoulder_max_deg: FloatProperty(name="Shoulder Max (deg)", default=_d("shoulder_max_deg"),
                                    soft_min=0.0, soft_max=360.0)
    joint_damping_nms: FloatProperty(name="Joint Damping (N m s)", default=_d("joint_damping_nms"),
                                     min=0.0, soft_max=5.0)
    max_joint_speed_rad_s: FloatProperty(name="Max Joint Speed (rad/s)",
                                         default=_d("max_joint_speed_rad_s"), min=0.0, soft_max=50.0)


class BrachiationSimSettings(bpy.types.PropertyGroup):
    """Mirrors physics.SimSettings."""

    timestep_s: FloatProperty(name="Timestep (s)", default=_d("timestep_s", _SIM_DEFAULTS),
                              min=0.0, soft_min=0.0005, max=0.02, precision=4, step=0.01)
    integrator: EnumProperty(name="Integrator", default=_SIM_DEFAULTS["integrator"], items=[
        (name, name, f"MuJoCo {name} integrator") for name in SimSettings.INTEGRATORS])
    grasp_tolerance_m: FloatProperty(
        name="Grasp Tolerance (m)", description="Largest palm-to-holder distance D_gt for a grasp",
        default=_d("grasp_tolerance_m", _SIM_DEFAULTS), min=0.0, max=0.03, precision=3)
    grasp_max_speed_m_s: FloatProperty(
        name="Grasp Max Speed (m/s)", description="Fastest palm speed at which a grasp still holds",
        default=_d("grasp_max_speed_m_s", _SIM_DEFAULTS), min=0.0, soft_max=10.0)
    grip_seat_s: FloatProperty(
        name="Grip Seating (s)",
        description="After a catch the hand slides from where it closed (up to Grasp Tolerance "
                    "off the bar) onto the holder's centre over this time; the grip's work is "
                    "in the energy bookkeeping. 0: the grip stays where the hand closed (the paper's model)",
        default=_d("grip_seat_s", _SIM_DEFAULTS), min=0.0, max=1.0, soft_max=0.3, precision=3)


def _repose(self, context):
    """Show an edited start state: re-pose the rig at it unless a bake animates the rig."""
    rig = self.id_data
    if context is None or context.scene is None or rig.animation_data is not None:
        return
    pose_at_start(context.scene, rig)


def _swap_shoulders(self, context):
    """Changing the holding hand mirrors the start pose: the holding arm stays overhead.

    Blender calls this on every assignment, also of the same hand, so the hand the angles were
    last mirrored for is remembered in ``pose_hand``.
    """
    if self.holding_hand == self.pose_hand:
        return
    self.pose_hand = self.holding_hand
    self.shoulder_L_deg, self.shoulder_R_deg = self.shoulder_R_deg, self.shoulder_L_deg
    self.shoulder_L_rate_deg_s, self.shoulder_R_rate_deg_s = (self.shoulder_R_rate_deg_s,
                                                              self.shoulder_L_rate_deg_s)
    _repose(self, context)


#: The extension's default start: already swinging back (see torque.DEFAULT_KEYS).
DEFAULT_START_THETA_H_DEG = -40.0


class BrachiationStartSettings(bpy.types.PropertyGroup):
    """The start state (physics.StartState) plus which hand holds which holder."""

    holding_hand: EnumProperty(name="Holding Hand", default='L', update=_swap_shoulders, items=[
        ('L', "Left", "The left hand holds the start holder"),
        ('R', "Right", "The right hand holds the start holder")])
    pose_hand: StringProperty(name="Start Pose Hand", default='L', options={'HIDDEN'},
                              description="The holding hand the start shoulder angles were set for")
    holder: PointerProperty(update=_repose, name="Start Holder", type=bpy.types.Object, poll=_is_holder_poll,
                            description="The holder held at the start; the target is the next "
                            "holder along +x")
    theta_h_deg: FloatProperty(update=_repose, name="Holding Arm Angle (deg)", default=DEFAULT_START_THETA_H_DEG,
                               description="theta_h: holding arm (hand to shoulder) from the "
                               "downward vertical, positive with the shoulder ahead (+x)",
                               soft_min=-180.0, soft_max=180.0)
    theta_h_rate_deg_s: FloatProperty(name="Holding Arm Rate (deg/s)",
                                      default=_d("theta_h_rate_deg_s", _START_DEFAULTS))
    shoulder_L_deg: FloatProperty(update=_repose, name="Left Shoulder (deg)", default=180.0,
                                  description="Left arm relative to the trunk: 0 along the trunk, "
                                  "180 overhead")
    shoulder_R_deg: FloatProperty(update=_repose, name="Right Shoulder (deg)", default=0.0,
                                  description="Right arm relative to the trunk: 0 along the trunk, "
                                  "180 overhead")
    shoulder_L_rate_deg_s: FloatProperty(name="Left Shoulder Rate (deg/s)", default=0.0)
    shoulder_R_rate_deg_s: FloatProperty(name="Right Shoulder Rate (deg/s)", default=0.0)


def _state_from_code(self):
    return int(round(self.state_code)) if 0 <= round(self.state_code) < len(STATE_LEGEND) else 0


class BrachiationEvent(bpy.types.PropertyGroup):
    """One event of the last bake (grasp, release, miss), as listed in the Results panel."""

    frame: IntProperty(name="Frame", description="The (nearest) frame of the event")
    time_s: FloatProperty(name="Time (s)", precision=3, description="Simulation time from the start frame")
    kind: StringProperty(name="Type", description="grasp, release or miss")
    hand: StringProperty(name="Hand", description="L or R")
    holder: IntProperty(name="Holder", description="Holder index along +x")
    palm_speed_m_s: FloatProperty(name="Palm Speed (m/s)", precision=2,
                                  description="The palm's speed relative to the holder")
    kinetic_energy_lost_j: FloatProperty(name="E_K Lost (J)", precision=2,
                                         description="Kinetic energy the grasp's impact took")


#: The fields of a stored event, in BrachiationEvent's order.
EVENT_FIELDS = tuple(BrachiationEvent.__annotations__)


def _jump_to_event(self, context) -> None:
    """Selecting an event in the Results list moves the timeline to its frame."""
    if 0 <= self.active_event < len(self.events) and context.scene is not None:
        context.scene.frame_current = self.events[self.active_event].frame


class BrachiationResults(bpy.types.PropertyGroup):
    has_results: BoolProperty(name="Has Results", default=False)
    events: CollectionProperty(type=BrachiationEvent, name="Events",
                               description="The last bake's grasp, release and miss events")
    active_event: IntProperty(name="Event", default=-1, update=_jump_to_event,
                              description="Select an event to jump to its frame")
    controller: StringProperty(name="Controller", default="")
    grasp_success: BoolProperty(name="Grasp Success", default=False)
    holders_reached: IntProperty(name="Holders Reached", default=0)
    min_d_gt_m: FloatProperty(name="Smallest D_gt (m)", default=0.0, precision=3)
    max_kinetic_energy_j: FloatProperty(name="Largest E_K (J)", default=0.0, precision=2)
    max_potential_energy_j: FloatProperty(name="Largest E_P (J)", default=0.0, precision=2)
    event_count: IntProperty(name="Events", get=lambda self: len(self.events),
                             description="How many events the last bake had (the list's length)")
    stop_loss_j: FloatProperty(name="Lost at Shoulder Stops (J)", default=0.0, precision=2,
                               description="Energy the shoulder stops took (an arm driven into the "
                                           "end of its range): the bake's energy_unaccounted_j")
    message: StringProperty(name="Message", default="")
    # mid-level bakes
    baked_frame_end: IntProperty(name="Last Baked Frame", default=0,
                                 description="The frame the last bake's simulation stopped at")
    stop_reason: StringProperty(name="Stopped", default="")
    torque_key_count: IntProperty(name="Torque Keys", default=0,
                                  description="Torque keys the mid-level bake wrote (L + R)")
    torque_fit_error_nm: FloatProperty(name="Torque Fit Error (N m)", default=0.0, precision=3,
                                       description="Largest gap between the baked torque keys' "
                                       "curves and the controller's torque at a physics step")
    seconds_per_holder: FloatProperty(name="Seconds per Holder", default=-1.0, precision=2,
                                      description="The mid-level bake's mean time from one catch "
                                                  "to the next (-1: fewer than two catches)")
    forward_speed_m_s: FloatProperty(name="Forward Speed (m/s)", default=-1.0, precision=2,
                                     description="The mid-level bake's horizontal speed from the "
                                                 "first caught holder to the last (-1: fewer than "
                                                 "two catches)")
    # high-level bakes
    optimiser_message: StringProperty(name="Optimiser", default="")
    optimiser_wall_time_s: FloatProperty(name="Optimiser Time (s)", default=0.0, precision=1)
    optimiser_evaluations: IntProperty(name="Evaluations", default=0)


BrachiationOutputs = type("BrachiationOutputs", (bpy.types.PropertyGroup,), {
    "__doc__": "Baked state outputs, one animatable float per channel (see OUTPUT_CHANNELS); "
               "``state`` shows ``state_code`` by name (the legend, STATE_LEGEND).",
    "__annotations__": {
        **{name: FloatProperty(name=label, default=0.0, options={'ANIMATABLE'})
           for name, label in OUTPUT_CHANNELS},
        "state": EnumProperty(
            name="State", get=_state_from_code,
            description="The controller's state at this frame (from the baked state_code)",
            items=[(label, label, f"state_code {code}", code) for code, label in STATE_LEGEND]),
    },
})


class BrachiationRigSettings(bpy.types.PropertyGroup):
    is_rig: BoolProperty(name="Is Brachiation Rig", default=False,
                         description="This armature is a brachiation primate")
    primate: PointerProperty(type=BrachiationPrimateSettings)
    sim: PointerProperty(type=BrachiationSimSettings)
    start: PointerProperty(type=BrachiationStartSettings)
    # One item per registered controller (controllers/); each one's settings are at
    # rig.brachiation.<name> (added by controllers.bind). Default: low (number 1).
    controller: EnumProperty(name="Controller", items=controllers.enum_items, default=1,
                             description="What drives the shoulders in Simulate and Bake")
    use_scene_range: BoolProperty(name="Use Scene Frame Range", default=True)
    frame_start: IntProperty(name="Start Frame", default=1, min=0)
    frame_end: IntProperty(name="End Frame", default=96, min=0)
    results: PointerProperty(type=BrachiationResults)
    out: PointerProperty(type=BrachiationOutputs)
    # Bake bookkeeping (see bake.py): markers the last bake wrote, and the stash of what was there
    # (the written channels are listed on the action itself).
    baked_markers: StringProperty(name="Baked Markers", default="[]",
                                  description="JSON list of [name, frame] markers written by the last bake")
    previous_action: PointerProperty(
        name="Before Last Bake", type=bpy.types.Action,
        description="A copy of the rig's action taken just before the last bake overwrote it")
    show_com_path: BoolProperty(
        name="Show COM Path", default=True,
        description="Draw the baked centre of mass as a curve beside the rig (redrawn by each bake)")
    com_path: PointerProperty(
        name="COM Path", type=bpy.types.Object,
        description="The curve object the last bake drew through the baked centre of mass")
    show_previous_com_path: BoolProperty(
        name="Show Previous COM Path", default=True,
        description="Keep the previous bake's COM path beside the new one (thinner, grey), to see "
                    "what an edit changed")
    com_path_previous: PointerProperty(
        name="Previous COM Path", type=bpy.types.Object,
        description="The COM path of the bake before the last one")
    torque_backup: PointerProperty(
        name="Torque Keys Before Mid Level", type=bpy.types.Action,
        description="A copy of the rig's action taken when a mid-level bake last replaced torque "
                    "keys it had not written itself (your keys or edits); later bakes keep it")


CLASSES = (
    BrachiationBoneSettings,
    BrachiationHolderSettings,
    BrachiationPrimateSettings,
    BrachiationSimSettings,
    BrachiationStartSettings,
    BrachiationEvent,
    BrachiationResults,
    BrachiationOutputs,
    BrachiationRigSettings,
)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    controllers.bind(BrachiationRigSettings)
    bpy.types.Object.brachiation = PointerProperty(type=BrachiationRigSettings)
    bpy.types.Object.brachiation_holder = PointerProperty(type=BrachiationHolderSettings)
    bpy.types.PoseBone.brachiation = PointerProperty(type=BrachiationBoneSettings)


def unregister() -> None:
    del bpy.types.PoseBone.brachiation
    del bpy.types.Object.brachiation_holder
    del bpy.types.Object.brachiation
    controllers.unbind()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
