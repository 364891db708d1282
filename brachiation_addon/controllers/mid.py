"""Mid level: the paper's swing-state controller traverses the holders (paper section 4.2) and
bakes its torques as editable Bezier keys (:class:`..midlevel_bake.MidLevelRun`).

Its settings are every ``physics.midlevel.MidLevelParams`` field plus the bake's own
(:class:`MidBakeSettings`), one PropertyGroup at ``rig.brachiation.mid``.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Dict, List

from ...physics.gait import PACE_BAND_S
from ...physics.ricochet import GAITS
from ...physics.midlevel import MidLevelParams
from ..errors import BrachiationError
from ..midlevel_bake import MidLevelRun, torque_keys_section
from ..propgen import property_group, read_dataclass
from .base import Controller


@dataclass(frozen=True)
class MidBakeSettings:
    """The mid-level bake's settings that are not controller parameters."""

    #: the baked torque keys stay within this of the controller's torque at every physics step
    torque_tolerance_nm: float = 0.5
    #: the traverse stops this long after the last holder is grasped
    settle_s: float = 1.0
    #: the key-synchronous bake (physics/handback.py): at most 4 keys per shoulder per second
    #: that the physics itself applies, so that an edit can hand back to the controller.  Off by
    #: default for now: it costs about 1.6x the dense bake, lets the free arm pass the joint-speed
    #: cap on the demo row (0.46 s, peak 22 rad/s) and does not hold the continuous gait's flow.
    sparse_keys: bool = False


#: One-line descriptions (the physics/midlevel.py docstring has the full story).
DESCRIPTIONS = {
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
    "whirl_theta_deg": "A swing past this angle whirls over the holder: the brake then reverses "
                       "the pump's postures until the swing turns back (0 = off)",
    "miss_energy_step_j": "Energy-target step after a forward swing short of the target",
    "max_energy_raise_j": "Largest total raise of the energy target",
    "grasp_palm_speed_goal_m_s": "A grasp faster than this lowers the next energy targets",
    "stop_pump_at_target": "In SFU, stop pumping as soon as the energy target is reached",
    "torque_filter_s": "Time constant of a low-pass on the output torques (smoother curves, "
                       "fewer keys; 0 = off)",
    "pump_gain_rad_per_j": "Pumping lean of the trunk per joule of energy deficit",
    "pump_lean_max_deg": "Largest pumping lean",
    "pump_up_lean_deg": "0: the pump leans toward the swing in every quarter swing; above 0: "
                        "against the swing in the up-swings only, up to this (the flight gaits' "
                        "pump on flight holders; worse for contact)",
    "brake_lean_max_deg": "Largest braking lean",
    "max_joint_speed_rad_s": "Commanded joint-speed cap (at most the primate's Max Joint Speed)",
    "joint_margin_deg": "Posture targets stay this far inside the shoulder range",
    "hang_brake": "At the last holder, brake the swing while hanging",
    "reach_tolerance_m": "A holder farther than two arm lengths plus this is unreachable",
    "swing_budget": "A holder not grasped within this many forward swings is unreachable",
    "angular_momentum_deadband_kgm2_s": "Swing-phase classifier: dead band of the angular momentum",
    "com_offset_deadband_m": "Swing-phase classifier: dead band of the COM offset (down -> up)",
    "gait": "Continuous: one forward swing per holder once moving (physics/gait.py); Pumping: "
            "a fresh pumped swing for every holder (the paper's state machine alone); "
            "Ricochetal: flight to every holder (physics/ricochet.py); Auto: flight to the "
            "holders beyond two arm lengths, the pumping gait to the others",
    "flow_turn_back_deg": "Continuous gait: a catch flows on unless the body swings back this far",
    "flow_energy_slack_j": "Continuous gait: from rest, a forward swing flows once the energy is "
                           "within this of the grasp pose's",
    "flow_resume_tolerance_deg": "Continuous gait: a run started mid-swing flows if both shoulders "
                                 "are within this of the profile's targets",
    "flow_energy_gain_rad_per_j": "Continuous gait, per-holder adaptation: the trunk leans back "
                                  "(a pump) by this per joule a swing starts short of the energy "
                                  "the next holder's geometry asks (0 = off)",
    "flow_lean_max_deg": "Continuous gait: largest lean of that adaptation",
    "flow_lean_fade_progress": "Continuous gait: the lean fades out from this share of the swing's "
                               "progress to the catch",
    "flow_pace_s_per_holder": "Continuous gait: seconds per holder, catch to catch (0 = the gait's "
                              "own, about 0.8 s; otherwise 0.60-0.87 s, the band measured; a pace "
                              "faster than a spacing allows is approached as far as it goes)",
    "flow_pace_gain_j_per_s": "Continuous gait pace: energy-goal change per second a holder took "
                              "longer (or shorter) than the pace",
    "flow_pace_max_energy_j": "Continuous gait pace: largest extra energy goal",
    "flow_max_shortfall_j": "Continuous gait: after a catch, pump (the paper's states) instead of "
                            "flowing when the next holder's energy goal is more than this out of "
                            "reach (0 = always flow on)",
    "torque_tolerance_nm": "The baked torque keys stay within this of the controller's torque at "
                           "every physics step (fewer keys with a larger tolerance)",
    "settle_s": "The traverse stops this long after the last holder is grasped (or at the end of "
                "the frame range, whichever comes first)",
    "sparse_keys": "Bake at most 4 torque keys per shoulder per second that the physics itself "
                   "applies, so that Re-simulate from First Edit can hand back to the controller "
                   "after your edit (slower; the dense fit otherwise)",
}

#: The MidLevelParams field names, in their dataclass order (the sidebar's order).
MID_FIELDS = tuple(f.name for f in fields(MidLevelParams))
BAKE_FIELDS = tuple(f.name for f in fields(MidBakeSettings))

SettingsGroup = property_group(
    "BrachiationMidLevelSettings",
    "Mirrors physics.midlevel.MidLevelParams (same names, same units), plus the bake's torque "
    "tolerance and settle time.",
    (MidLevelParams, MidBakeSettings), DESCRIPTIONS,
    limits={"torque_tolerance_nm": {"min": 0.001, "soft_max": 5.0},
            "settle_s": {"min": 0.0, "soft_max": 10.0}},
    choices={"gait": GAITS})


def read_mid_params(settings) -> MidLevelParams:
    """The MidLevelParams stored in ``settings`` (``rig.brachiation.mid``); ValueError names
    the field."""
    return read_dataclass(MidLevelParams, settings)


def make_source(scene, rig, problem, step_times_s) -> MidLevelRun:
    m = rig.brachiation.mid
    try:
        mid = read_mid_params(m)
    except ValueError as err:
        raise BrachiationError(f"rig '{rig.name}' mid-level settings: {err}") from None
    bake = read_dataclass(MidBakeSettings, m)
    return MidLevelRun(mid, bake.torque_tolerance_nm, bake.settle_s, sparse=bake.sparse_keys)


def summary(run: MidLevelRun) -> Dict[str, object]:
    return dict(stop_reason=run.stop_reason, torque_keys=run.torque_key_count(),
                torque_tolerance_nm=run.torque_tolerance_nm,
                torque_fit_error_nm=run.fit_error_nm(),
                all_holders_reached=bool(run.stats.get("success")),
                mean_seconds_per_holder=run.stats.get("mean_seconds_per_holder"),
                forward_speed_m_s=run.stats.get("forward_speed_m_s"))


def report(rig, result) -> Dict[str, object]:
    """REPORT.json sections of a mid-level bake: ``midlevel`` (how the traverse went and
    stopped, its pace against the band the continuous gait was measured to do, the torque keys'
    count and fit) and ``torque_keys`` (the baked keys, as
    REFINE.json indexes them)."""
    mid, s, p = result.source, result.summary, result.problem
    st = mid.stats
    return {
        "midlevel": {
            "all_holders_reached": bool(st.get("success")),
            "holders_reached": list(st.get("holders_reached", [])),
            "stop_reason": mid.stop_reason, "frame_end": int(s["frame_end"]),
            "clip_frame_end": int(p.frame_end),
            "torque_tolerance_nm": mid.torque_tolerance_nm,
            "torque_fit_error_nm": mid.fit_error_nm(),
            "torque_keys": {h: len(c) for h, c in mid.curves.items()},
            "physics_steps": int(mid.step_times_s.size),
            "frames": int(len(result.frames)),
            "per_holder": st.get("per_holder", []),
            "forward_swings_first": st.get("forward_swings_first"),
            "forward_swings_later": st.get("forward_swings_later", []),
            "peak_joint_speed_rad_s": st.get("peak_joint_speed_rad_s"),
            "pace": {"seconds_per_holder": st.get("seconds_per_holder", []),
                     "mean_seconds_per_holder": st.get("mean_seconds_per_holder"),
                     "forward_speed_m_s": st.get("forward_speed_m_s"),
                     "asked_seconds_per_holder": mid.mid.flow_pace_s_per_holder or None,
                     "band_seconds_per_holder": list(PACE_BAND_S)},
            "mid_level_params": mid.mid.as_dict(),
            "_substates": list(mid.sample_labels),
        },
        "torque_keys": torque_keys_section(rig, p.frame_start, p.fps),
    }


def results_lines(r) -> List[str]:
    lines = [f"Stopped at frame {r.baked_frame_end}: {r.stop_reason}",
             f"Torque keys: {r.torque_key_count} (within {r.torque_fit_error_nm:.3f} N m)"]
    if r.seconds_per_holder >= 0.0:
        lo, hi = PACE_BAND_S
        lines.append(f"Pace: {r.seconds_per_holder:.2f} s per holder, {r.forward_speed_m_s:.2f} m/s "
                     f"(the continuous gait's band: {lo:.2f}-{hi:.2f} s)")
    return lines


def message(s) -> str:
    reached = ", ".join(str(h) for h in s["holders_reached"]) or "none"
    return (f"Mid level: holders {reached} grasped, stopped at frame {s['frame_end']} "
            f"({s['stop_reason']}); {s['torque_keys']} torque keys within "
            f"{s['torque_fit_error_nm']:.2f} N m")


CONTROLLER = Controller(
    name="mid", label="Mid level", number=2, make_source=make_source,
    property_group=SettingsGroup, settings_sections=(("Bake", BAKE_FIELDS), ("Controller", MID_FIELDS)),
    writes_torque_keys=True, summary=summary, report=report,
    results_lines=results_lines, message=message,
    description="The mid-level controller traverses the holders (paper section 4.2) and bakes "
                "its torques as editable torque F-curves (they REPLACE the torque keys; the old "
                "ones stay in the pre-bake action)")
