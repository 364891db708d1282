"""Read the simulation problem from the scene: rig settings + holder objects -> physics inputs.

:func:`read_problem` is the only place that turns Blender data into ``physics`` dataclasses; it
raises :class:`BrachiationError` naming what is wrong (no rig, a deleted or missing holder, a
zero or negative size, an empty frame range, ...).
"""
from __future__ import annotations

from typing import List, NamedTuple

from ..physics.params import HolderLayout, PrimateParams, SimSettings, StartState
from ..physics.simulator import start_qpos_qvel
from .errors import BrachiationError
from .holders import find_holders, holder_position_m
from .rig import check_rig, check_rig_transform, is_rig, read_params, set_pose


class Problem(NamedTuple):
    params: PrimateParams
    holders: HolderLayout
    settings: SimSettings
    start: StartState
    frame_start: int
    frame_end: int
    fps: float


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def frame_range(scene, rig):
    s = rig.brachiation
    if s.use_scene_range:
        return scene.frame_start, scene.frame_end
    return s.frame_start, s.frame_end


def read_problem(scene, rig) -> Problem:
    """(params, holders, settings, start, frame_start, frame_end, fps) for ``rig`` in ``scene``.

    The start holder is ``rig.brachiation.start.holder``; the target is the next holder along the
    way the rig faces, +x, or -x when it is turned round (then the positions are mirrored:
    physics x = -world x).  The target is set explicitly, so that the summary's
    ``grasp_success`` means "the target or the last holder was grasped"; after a grasp the
    simulator moves on to the following holder.
    The physics takes one radius for all holders: the largest holder radius is used.
    """
    if rig is None or not is_rig(rig):
        raise BrachiationError("no brachiation rig given: add one with Add > Brachiation Primate")
    if scene.objects.get(rig.name) != rig:
        raise BrachiationError(f"rig '{rig.name}' is not in scene '{scene.name}'")
    check_rig(rig)
    direction = check_rig_transform(rig)  # the physics runs toward its +x: world x = direction * x
    s = rig.brachiation
    params = read_params(rig)

    holder_objs = find_holders(scene, direction)
    start_obj = s.start.holder
    if start_obj is None:
        raise BrachiationError(
            f"rig '{rig.name}' has no start holder (it was deleted or never set): add holders "
            "or pick one under Brachiation > Start")
    if start_obj not in holder_objs:
        raise BrachiationError(
            f"start holder '{start_obj.name}' of rig '{rig.name}' is not a holder in scene "
            f"'{scene.name}' (deleted or unmarked?)")
    if len(holder_objs) < 2:
        raise BrachiationError(
            f"scene '{scene.name}' has {len(holder_objs)} holder(s); at least two (start and "
            "target) are needed: add holders with Add > Brachiation Holders")
    start_index = holder_objs.index(start_obj)
    if start_index == len(holder_objs) - 1:
        raise BrachiationError(
            f"start holder '{start_obj.name}' is the last one along {'+' if direction > 0 else '-'}x, "
            "the way the rig faces: there is nothing to grasp (turn the rig round, 180 deg about "
            "Z, to swing the other way)")
    for obj in holder_objs:
        r = obj.brachiation_holder.radius_m
        if not r > 0.0:
            raise BrachiationError(f"holder '{obj.name}' has radius {r!r} m; it must be positive")
    radius_m = max(o.brachiation_holder.radius_m for o in holder_objs)
    try:
        positions = tuple((direction * x, z) for x, z in map(holder_position_m, holder_objs))
        layout = HolderLayout(positions_m=positions,
                              radius_m=radius_m, start_holder=start_index,
                              start_hand=s.start.holding_hand, target_holder=start_index + 1)
    except ValueError as err:
        raise BrachiationError(f"holders: {err}") from None

    sim = s.sim
    try:
        settings = SimSettings(timestep_s=sim.timestep_s, integrator=sim.integrator,
                               grasp_tolerance_m=sim.grasp_tolerance_m,
                               grasp_max_speed_m_s=sim.grasp_max_speed_m_s,
                               grip_seat_s=sim.grip_seat_s)
    except ValueError as err:
        raise BrachiationError(f"rig '{rig.name}' simulation settings: {err}") from None
    st = s.start
    try:
        start = StartState(theta_h_deg=st.theta_h_deg,
                           shoulder_deg=(st.shoulder_L_deg, st.shoulder_R_deg),
                           theta_h_rate_deg_s=st.theta_h_rate_deg_s,
                           shoulder_rate_deg_s=(st.shoulder_L_rate_deg_s, st.shoulder_R_rate_deg_s))
    except ValueError as err:
        raise BrachiationError(f"rig '{rig.name}' start state: {err}") from None
    for hand, q in (("L", st.shoulder_L_deg), ("R", st.shoulder_R_deg)):
        if not params.shoulder_min_deg <= q <= params.shoulder_max_deg:
            raise BrachiationError(
                f"start shoulder angle {hand} = {q:.1f} deg is outside the shoulder range "
                f"{params.shoulder_min_deg:.0f}..{params.shoulder_max_deg:.0f} deg")

    frame_start, frame_end = frame_range(scene, rig)
    if frame_end <= frame_start:
        raise BrachiationError(
            f"frame range {frame_start}..{frame_end} is empty: the end frame must be after the start")
    fps = scene_fps(scene)
    if not fps > 0:
        raise BrachiationError(f"scene '{scene.name}' frame rate {fps!r} must be positive")
    if settings.timestep_s * fps > 1.0 + 1e-9:
        raise BrachiationError(
            f"timestep_s {settings.timestep_s:g} s is longer than one frame at {fps:g} fps: "
            "use a smaller timestep")
    return Problem(params, layout, settings, start, int(frame_start), int(frame_end), float(fps))


def start_qpos(problem: Problem):
    """The generalised position [x_m, z_m, phi, q_L, q_R] at the start of ``problem``."""
    h = problem.holders
    qpos, _qvel = start_qpos_qvel(problem.params, h.positions_m[h.start_holder], h.start_hand,
                                  problem.start)
    return qpos


def pose_at_start(scene, rig) -> bool:
    """Pose the rig (unkeyed) hanging from its start holder; False when the scene is incomplete."""
    try:
        problem = read_problem(scene, rig)
    except BrachiationError:
        return False
    set_pose(rig, start_qpos(problem))
    return True


def problem_changes(before: Problem, after: Problem) -> List[str]:
    """What differs between two readings of the scene, in words for a message (empty: the same
    problem).  Holders are named by index: ``holder 2 moved``, ``holders added or removed``."""
    out = []
    hb, ha = before.holders, after.holders
    if len(hb.positions_m) != len(ha.positions_m):
        out.append(f"holders added or removed ({len(hb.positions_m)} -> {len(ha.positions_m)})")
    else:
        moved = [i for i, (a, b) in enumerate(zip(hb.positions_m, ha.positions_m)) if a != b]
        if moved:
            out.append(f"holder{'s' if len(moved) > 1 else ''} {', '.join(map(str, moved))} moved")
        if (hb.radius_m, hb.start_holder, hb.start_hand, hb.target_holder) != \
                (ha.radius_m, ha.start_holder, ha.start_hand, ha.target_holder):
            out.append("the holder radius or the start holder / hand")
    for field, words in (("params", "the primate's parameters"), ("settings", "the simulation settings"),
                         ("start", "the start state")):
        if getattr(before, field) != getattr(after, field):
            out.append(words)
    if (before.frame_start, before.frame_end, before.fps) != (after.frame_start, after.frame_end, after.fps):
        out.append(f"the frame range or rate ({before.frame_start}..{before.frame_end} at "
                   f"{before.fps:g} fps -> {after.frame_start}..{after.frame_end} at {after.fps:g} fps)")
    return out
