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

from ..physics.gait import GAITS
from ..physics.midlevel import MidLevelParams
from ..physics.params import PrimateParams, SimSettings, StartState

_PRIMATE_DEFAULTS = {f.name: f.default for f in fields(PrimateParams)}
_SIM_DEFAULTS = {f.name: f.default for f in fields(SimSettings)}
_START_DEFAULTS = {f.name: f.default for f in fields(StartState)}

#: Controller choices; the dispatch lives in ``bake.CONTROLLERS``.  The M-L combination is
#: "mid" (bakes editable torque curves) then "low" (re-simulates the edited curves).
CONTROLLER_ITEMS = [
    ('free', "Free swing", "Zero shoulder torque: the primate just swings (paper Table 2, FS)"),
    ('low', "Low level", "Shoulder torques from the animator's torque F-curves (paper section 4.1)"),
    ('mid', "Mid level", "The mid-level controller traverses the holders (paper section 4.2) and "
     "bakes its torques as editable torque F-curves (they REPLACE the torque keys; the old ones "
     "stay in the pre-bake action)"),
    ('high', "High level", "The high-level optimiser (paper section 4.3) finds torque curves that "
     "grasp holder after holder (per-state objectives of the paper's Table 1, within every "
     "constraint) and bakes them as editable torque F-curves (they REPLACE the torque keys; the "
     "old ones stay in the pre-bake action). Runs in the background: Esc cancels"),
]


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


def _repose(self, context):
    """Show an edited start state: re-pose the rig at it unless a bake animates the rig."""
    rig = self.id_data
    if context is None or context.scene is None or rig.animation_data is not None:
        return
    from .problem import pose_at_start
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


# -- mid-level controller settings (mirror physics.midlevel.MidLevelParams) -------------------
#: Unit suffixes of the MidLevelParams field names -> label units (longest first).
_UNIT_LABELS = (("_rad_per_j", "rad/J"), ("_kgm2_s", "kg m^2/s"), ("_rad_s", "rad/s"),
                ("_1_s2", "1/s^2"), ("_1_s", "1/s"), ("_m_s", "m/s"), ("_deg", "deg"),
                ("_m", "m"), ("_j", "J"), ("_s", "s"))
_LABEL_WORDS = {"kp": "Kp", "kd": "Kd", "grp": "GRP", "com": "COM", "at": "at"}
#: One-line descriptions (the physics/midlevel.py docstring has the full story).
MID_DESCRIPTIONS = {
    "trunk_kp_1_s2": "Holding-shoulder (trunk posture) PD stiffness, acceleration form",
    "trunk_kd_1_s": "Holding-shoulder (trunk posture) PD damping, acceleration form",
    "free_arm_kp_1_s2": "Free-arm PD stiffness, acceleration form",
    "free_arm_kd_1_s": "Free-arm PD damping, acceleration form",
    "extended_shoulder_deg": "Holding-shoulder angle of the extended body (Table 1: trunk parallel "
                             "to the holding arm = 180)",
    "upright_max_theta_deg": "The trunk is held vertical (SFU, SBU) only within this swing angle",
    "free_arm_down_deg": "Free arm 'down' (along the trunk)",
    "free_arm_up_deg": "Free arm 'up' (overhead; braking and the backward swing)",
    "grp_d_gt_m": "GRP fires when the palm-to-target distance D_gt is at most this",
    "grp_theta_h_deg": "... and the holding-arm angle theta_h is at least this",
    "grp_kp_1_s2": "Grasp-control PD stiffness (alpha and gamma to zero)",
    "grp_kd_1_s": "Grasp-control PD damping",
    "energy_margin_j": "Energy target above the grasp pose's potential energy",
    "energy_band_j": "Pump while the energy is below target minus this band",
    "brake_band_j": "Brake while the energy is above target plus this band; neutral in between",
    "over_top_theta_deg": "Brake at once beyond this swing angle",
    "over_top_energy_j": "Brake at once above this energy (relative to the held holder)",
    "miss_energy_step_j": "Energy-target step after a forward swing short of the target",
    "max_energy_raise_j": "Largest total raise of the energy target",
    "grasp_palm_speed_goal_m_s": "A grasp faster than this lowers the next energy targets",
    "stop_pump_at_target": "In SFU, stop pumping as soon as the energy target is reached",
    "torque_filter_s": "Time constant of a low-pass on the output torques (smoother curves, "
                       "fewer keys; 0 = off)",
    "pump_gain_rad_per_j": "Pumping lean of the trunk per joule of energy deficit",
    "pump_lean_max_deg": "Largest pumping lean",
    "brake_lean_max_deg": "Largest braking lean",
    "max_joint_speed_rad_s": "Commanded joint-speed cap (at most the primate's Max Joint Speed)",
    "joint_margin_deg": "Posture targets stay this far inside the shoulder range",
    "hang_brake": "At the last holder, brake the swing while hanging",
    "reach_tolerance_m": "A holder farther than two arm lengths plus this is unreachable",
    "swing_budget": "A holder not grasped within this many forward swings is unreachable",
    "gait": "Continuous: one forward swing per holder once moving (physics/gait.py); Pumping: "
            "a fresh pumped swing for every holder (the paper's state machine alone)",
    "flow_turn_back_deg": "Continuous gait: a catch flows on unless the body swings back this far",
    "flow_energy_slack_j": "Continuous gait: from rest, a forward swing flows once the energy is "
                           "within this of the grasp pose's",
    "flow_resume_tolerance_deg": "Continuous gait: a run started mid-swing flows if both shoulders "
                                 "are within this of the profile's targets",
    "angular_momentum_deadband_kgm2_s": "Swing-phase classifier: dead band of the angular momentum",
    "com_offset_deadband_m": "Swing-phase classifier: dead band of the COM offset (down -> up)",
}


#: The names a string field of MidLevelParams may take (an EnumProperty).
MID_CHOICES = {"gait": GAITS}


def mid_label(name: str) -> str:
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


def _mid_property(f):
    label = mid_label(f.name)
    desc = MID_DESCRIPTIONS.get(f.name, f"physics.midlevel.MidLevelParams.{f.name}")
    if isinstance(f.default, bool):
        return BoolProperty(name=label, description=desc, default=f.default)
    if isinstance(f.default, str):  # a choice: the physics module's tuple of names
        choices = MID_CHOICES[f.name]
        return EnumProperty(name=label, description=desc, default=f.default,
                            items=[(c, c.capitalize(), desc) for c in choices])
    if isinstance(f.default, int):
        return IntProperty(name=label, description=desc, default=f.default, min=1)
    return FloatProperty(name=label, description=desc, default=float(f.default), precision=3)


#: The MidLevelParams field names, in their dataclass order (the sidebar's order).
MID_FIELDS = tuple(f.name for f in fields(MidLevelParams))

#: Bake settings of the mid-level controller that are not controller parameters.
DEFAULT_TORQUE_TOLERANCE_NM = 0.5
DEFAULT_SETTLE_S = 1.0

BrachiationMidLevelSettings = type("BrachiationMidLevelSettings", (bpy.types.PropertyGroup,), {
    "__doc__": "Mirrors physics.midlevel.MidLevelParams (same names, same units), plus the "
               "bake's torque tolerance and settle time.",
    "__annotations__": {
        **{f.name: _mid_property(f) for f in fields(MidLevelParams)},
        "torque_tolerance_nm": FloatProperty(
            name="Torque Tolerance (N m)", default=DEFAULT_TORQUE_TOLERANCE_NM, min=0.001,
            soft_max=5.0, precision=3,
            description="The baked torque keys stay within this of the controller's torque at "
                        "every physics step (fewer keys with a larger tolerance)"),
        "settle_s": FloatProperty(
            name="Settle Time (s)", default=DEFAULT_SETTLE_S, min=0.0, soft_max=10.0,
            description="The traverse stops this long after the last holder is grasped (or at "
                        "the end of the frame range, whichever comes first)"),
    },
})


def read_mid_params(settings) -> MidLevelParams:
    """The MidLevelParams stored in ``settings`` (a BrachiationMidLevelSettings); ValueError
    names the field."""
    import numpy as np
    kw = {}
    for f in fields(MidLevelParams):
        value = getattr(settings, f.name)
        if isinstance(f.default, float):
            # Blender stores floats in single precision: take the shortest decimal that rounds
            # to the stored value (0.2, not 0.20000000298...), as the animator typed it
            value = float(str(np.float32(value)))
        kw[f.name] = type(f.default)(value)
    return MidLevelParams(**kw)


# -- high-level optimiser settings (a curated part of physics.optimise.OptimiserConfig) --------
def _high_settings_class():
    from ..physics.optimise import OptimiserConfig
    from .highlevel_bake import WARM_START_ITEMS
    d = {f.name: f.default for f in fields(OptimiserConfig)}
    ann = {
        "seed": IntProperty(name="Seed", default=0, min=0,
                            description="The optimiser's random seed: the same seed gives the same curves"),
        "warm_start": EnumProperty(name="Warm Start", items=WARM_START_ITEMS, default='PREVIOUS',
                                   description="The torque curve the search starts from"),
        "threads": IntProperty(name="Threads", default=2, min=0, soft_max=64,
                               description="Threads for the candidate rollouts (0 = every core)"),
        "max_grasps": IntProperty(name="Grasps", default=0, min=0,
                                  description="Stop after this many grasps (0 = every holder of "
                                  "the row)"),
        "time_budget_s": FloatProperty(name="Budget (s)", default=float(d["time_budget_s"]),
                                       min=1.0, soft_max=1800.0,
                                       description="Wall-time budget of the whole optimisation; "
                                       "when exceeded it stops and bakes what it found"),
        "keys_per_state": IntProperty(name="Keys per State", default=d["keys_per_state"], min=1,
                                      soft_max=8, description="Torque keys per shoulder in each "
                                      "swing state's interval (the search variables)"),
        "population": IntProperty(name="Population", default=d["population"], min=4, soft_max=64,
                                  description="Candidate curves per generation (CMA-ES)"),
        "max_generations": IntProperty(name="Generations per State", default=d["max_generations"],
                                       min=1, soft_max=200,
                                       description="Most generations for SFD, SFU, SBD, SBU"),
        "grp_max_generations": IntProperty(name="GRP Generations", default=d["grp_max_generations"],
                                           min=1, soft_max=400,
                                           description="Most generations per grasp attempt"),
        "max_forward_swings": IntProperty(name="Forward Swings", default=d["max_forward_swings"],
                                          min=1, soft_max=10,
                                          description="Forward swings per holder before it gives up"),
        "swing_retries": IntProperty(name="Swing Retries", default=d["swing_retries"], min=0,
                                     soft_max=10, description="A failed swing is retried this often "
                                     "(fresh samples)"),
        "max_backtracks": IntProperty(name="Backtracks", default=d["max_backtracks"], min=0,
                                      soft_max=10, description="When every try of a swing fails, "
                                      "redo the swing before it (the grasp may be what doomed it); "
                                      "at most this many times per bake"),
        "midlevel_fallback": BoolProperty(name="Mid-level Fallback", default=d["midlevel_fallback"],
                                          description="When a swing fails, retry it warm-started from "
                                          "the mid-level controller's curve"),
    }
    return type("BrachiationHighLevelSettings", (bpy.types.PropertyGroup,), {
        "__doc__": "The high-level bake's settings: seed, warm start, threads, grasps, and the "
                   "OptimiserConfig fields an animator tunes (same names, same units).",
        "__annotations__": ann})


BrachiationHighLevelSettings = _high_settings_class()


#: Controller states of the per-frame state output ``brachiation.out.state_code`` (code, label).
STATE_LEGEND = [(0, "none"), (1, "SFD"), (2, "SFD-U"), (3, "SFD-L"), (4, "SFU"), (5, "SBD"),
                (6, "SBU"), (7, "GRP"), (8, "HANG")]
STATE_CODES = {label: code for code, label in STATE_LEGEND}
STATE_CODES[""] = 0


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
    # high-level bakes
    optimiser_message: StringProperty(name="Optimiser", default="")
    optimiser_wall_time_s: FloatProperty(name="Optimiser Time (s)", default=0.0, precision=1)
    optimiser_evaluations: IntProperty(name="Evaluations", default=0)


#: The output channels a bake keys: (property name, label).  Angles in degrees.
OUTPUT_CHANNELS = [
    ("kinetic_energy_j", "E_K (J)"),
    ("potential_energy_j", "E_P (J, relative to the held holder)"),
    ("total_energy_j", "Total Energy (J)"),
    ("com_height_m", "COM Height (m, relative to the held holder)"),
    ("d_gt_m", "D_gt (m)"),
    ("theta_h_deg", "theta_h (deg)"),
    ("alpha_deg", "alpha (deg)"),
    ("gamma_deg", "gamma (deg)"),
    ("shoulder_L_deg", "Left Shoulder (deg)"),
    ("shoulder_R_deg", "Right Shoulder (deg)"),
    ("trunk_rate_deg_s", "Trunk Angular Velocity (deg/s)"),
    ("shoulder_L_rate_deg_s", "Left Shoulder Velocity (deg/s)"),
    ("shoulder_R_rate_deg_s", "Right Shoulder Velocity (deg/s)"),
    ("trunk_acc_deg_s2", "Trunk Angular Acceleration (deg/s^2)"),
    ("shoulder_L_acc_deg_s2", "Left Shoulder Acceleration (deg/s^2)"),
    ("shoulder_R_acc_deg_s2", "Right Shoulder Acceleration (deg/s^2)"),
    ("torque_L_nm", "Applied Left Torque (N m)"),
    ("torque_R_nm", "Applied Right Torque (N m)"),
    ("actuator_work_j", "Actuator Work (J, cumulative)"),
    ("holding_holder", "Held Holder (index, -1 none)"),
    ("state_code", "Controller State (code, see State)"),
]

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
    controller: EnumProperty(name="Controller", items=CONTROLLER_ITEMS, default='low')
    mid: PointerProperty(type=BrachiationMidLevelSettings)
    high: PointerProperty(type=BrachiationHighLevelSettings)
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
    BrachiationMidLevelSettings,
    BrachiationHighLevelSettings,
    BrachiationEvent,
    BrachiationResults,
    BrachiationOutputs,
    BrachiationRigSettings,
)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.brachiation = PointerProperty(type=BrachiationRigSettings)
    bpy.types.Object.brachiation_holder = PointerProperty(type=BrachiationHolderSettings)
    bpy.types.PoseBone.brachiation = PointerProperty(type=BrachiationBoneSettings)


def unregister() -> None:
    del bpy.types.PoseBone.brachiation
    del bpy.types.Object.brachiation_holder
    del bpy.types.Object.brachiation
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
