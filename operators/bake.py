"""Simulate and Bake, Re-simulate Curves from Here, Restore Pre-Bake Action."""
from __future__ import annotations

from typing import Set

import bpy
from bpy.types import Context, Operator

from ..brachiation_addon.bake import (first_edited_frame, has_controller_keys,
                                      restore_previous_bake, simulate_and_bake)
from ..brachiation_addon import controllers
from ..brachiation_addon.bake_warnings import bake_warnings
from ..brachiation_addon.errors import BrachiationError
from ..brachiation_addon.handback_bake import token_of
from ..brachiation_addon.highlevel_job import HighLevelJob
from ..brachiation_addon.rig import find_rig
from .torque import _rig_or_none


class BRACHIATION_OT_simulate_bake(Operator):
    bl_idname = "brachiation.simulate_bake"
    bl_label = "Simulate and Bake"
    bl_description = ("Simulate the rig over the frame range with the chosen controller and key "
                      "the motion, state outputs and grasp markers (replaces the previous bake; "
                      "Mid and High level also replace the torque keys, kept in the pre-bake "
                      "action). High level runs in the background: Esc or right-click cancels")
    bl_options = {'REGISTER', 'UNDO'}

    # -- High level: modal, the optimiser in a worker thread (brachiation_addon.highlevel_bake) --
    def invoke(self, context: Context, event) -> Set[str]:
        rig = _rig_or_none(context)
        if (rig is None or not controllers.get(rig.brachiation.controller).background
                or context.window is None or bpy.app.background):
            return self.execute(context)  # synchronous (headless: no event loop for a timer)
        try:
            job = HighLevelJob(context.scene, rig, rig.brachiation.controller)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        return modal_start(self, context, job)

    def modal(self, context: Context, event) -> Set[str]:
        return modal_step(self, context, event)

    def cancel(self, context: Context) -> None:
        # Blender ends the operator (file load, window closed): stop the worker, write nothing.
        job = getattr(self, "_job", None)
        if job is not None:
            job.request_cancel()
            job.wait(10.0)
            _modal_cleanup(self, context)

    @classmethod
    def poll(cls, context: Context) -> bool:
        # Object or Pose Mode (edit-mode data would not be read), and a rig to simulate.
        if context.mode not in {'OBJECT', 'POSE'}:
            cls.poll_message_set("Switch to Object or Pose Mode first")
            return False
        rig = _rig_or_none(context)
        if rig is None:
            cls.poll_message_set("Add or select a brachiation primate first")
            return False
        return not _poll_busy(cls, rig)

    def execute(self, context: Context) -> Set[str]:
        try:
            rig = find_rig(context.scene, prefer=context.active_object)
            result = simulate_and_bake(context.scene, rig, controller=rig.brachiation.controller)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        return report_bake(self, rig, result)


def report_bake(self, rig, result) -> Set[str]:
    """The operator's messages about a finished bake."""
    s = result.summary
    d = s.get("min_d_gt_m")
    d_text = "no target" if d is None else f"smallest D_gt {d:.3f} m"
    for warning in bake_warnings(rig, result):  # the command line prints the same
        self.report({'WARNING'}, warning)
    message = controllers.get(result.controller).message
    if message is not None:
        level = 'WARNING' if s.get("optimiser_success") is False else 'INFO'
        self.report({level}, message(s))
        return {'FINISHED'}
    since = f" from frame {s['resumed_from_frame']}" if "resumed_from_frame" in s else ""
    self.report({'INFO'}, f"Baked {len(result.frames)} frames{since} ({result.controller}): "
                f"{'grasp' if s['grasp_success'] else 'no grasp'}, {d_text}")
    return {'FINISHED'}


# -- the modal high-level bake (driven by a timer; tests call these with a stand-in operator) ----
TIMER_S = 0.1

#: High-level bakes running in the background, by the rig's ``session_uid`` (its identity, kept
#: across renames): while one runs, the operators that write that rig's keys are disabled (the
#: result would bake over them when it finishes).
RUNNING = {}


def busy(rig) -> bool:
    """True while a high-level bake of ``rig`` runs in the background."""
    job = RUNNING.get(rig.session_uid) if rig is not None else None
    return job is not None and job.thread is not None and job.thread.is_alive()


def _poll_busy(cls, rig) -> bool:
    if busy(rig):
        cls.poll_message_set(f"A high-level bake of '{rig.name}' is running: wait for it, or "
                             "press Esc to cancel it")
        return True
    return False


def _set_status(context, text) -> None:
    """Status bar and, when there is one, the area header; harmless headless (None to clear)."""
    workspace = getattr(context, "workspace", None)
    if workspace is not None:
        try:
            workspace.status_text_set(text)
        except (AttributeError, RuntimeError, TypeError):
            pass
    area = getattr(context, "area", None)
    if area is not None:
        try:
            area.header_text_set(text)
        except (AttributeError, RuntimeError, TypeError):
            pass


def modal_start(op, context, job) -> Set[str]:
    """Start ``job`` (a HighLevelJob): the worker thread, the progress indicator, the timer."""
    op._job = job
    op._timer = None
    wm = context.window_manager
    job.start()
    RUNNING[job.rig_uid] = job
    wm.progress_begin(0, 1000)
    if context.window is not None:
        op._timer = wm.event_timer_add(TIMER_S, window=context.window)
    if isinstance(op, Operator):  # (tests drive the steps with a stand-in)
        wm.modal_handler_add(op)
    _set_status(context, job.status_text())
    return {'RUNNING_MODAL'}


def _modal_cleanup(op, context) -> None:
    wm = context.window_manager
    timer = getattr(op, "_timer", None)
    if timer is not None:
        wm.event_timer_remove(timer)
        op._timer = None
    wm.progress_end()
    _set_status(context, None)
    job = getattr(op, "_job", None)
    if job is not None and RUNNING.get(job.rig_uid) is job:
        del RUNNING[job.rig_uid]
    op._job = None


def modal_step(op, context, event) -> Set[str]:
    """One modal event: Esc / right-click cancel (the scene stays as it was: nothing is written
    before the optimiser finishes); on the timer, show progress or, once the optimiser is done,
    bake its result (one undo step)."""
    job = op._job
    if event.type in {'ESC', 'RIGHTMOUSE'} and event.value == 'PRESS':
        job.request_cancel()
        job.wait()
        _modal_cleanup(op, context)
        op.report({'INFO'}, "High-level bake cancelled; nothing was written")
        return {'CANCELLED'}
    if event.type != 'TIMER':
        return {'PASS_THROUGH'}
    status = job.poll()
    if status == "RUNNING":
        context.window_manager.progress_update(int(1000 * job.fraction()))
        _set_status(context, job.status_text())
        return {'RUNNING_MODAL'}
    _modal_cleanup(op, context)
    if status == "CANCELLED":
        op.report({'INFO'}, "High-level bake cancelled; nothing was written")
        return {'CANCELLED'}
    if status == "ERROR":
        op.report({'ERROR'}, job.error)
        return {'CANCELLED'}
    try:
        rig = job.rig_in(context.scene)
        if rig is None:
            raise BrachiationError(f"rig '{job.rig_name}' was deleted while the high-level bake "
                                   "ran; nothing was baked")
        result = job.finish(context.scene, rig)
    except BrachiationError as err:
        op.report({'ERROR'}, str(err))
        return {'CANCELLED'}
    return report_bake(op, rig, result)


def _resimulate(op, context, frame_of, go_to_frame: bool = False,
                controller: str = "low") -> Set[str]:
    """The low-level re-simulation (or ``controller``'s, the hand-back) from
    ``frame_of(scene, rig)`` (None: nothing to do)."""
    scene = context.scene
    try:
        rig = find_rig(scene, prefer=context.active_object)
        frame = frame_of(scene, rig)
        if frame is None:
            op.report({'INFO'}, "The torque keys are as the last Mid/High-level bake wrote "
                      "them: nothing to re-simulate")
            return {'CANCELLED'}
        if callable(controller):
            controller = controller(rig)
        result = simulate_and_bake(scene, rig, controller=controller, resume_frame=frame)
    except BrachiationError as err:
        op.report({'ERROR'}, str(err))
        return {'CANCELLED'}
    if go_to_frame:
        scene.frame_current = frame
    return report_bake(op, rig, result)


class BRACHIATION_OT_resimulate_from_frame(Operator):
    bl_idname = "brachiation.resimulate_from_frame"
    bl_label = "Re-simulate Curves from Here"
    bl_description = ("Re-simulate the torque curves (low level) from the current frame, starting "
                      "from the state the last bake recorded there: the bake's keys and markers "
                      "before the frame stay, the rest is replaced. After editing the torque keys "
                      "of a swing, re-simulate from shortly before it")
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context: Context) -> bool:
        rig = _rig_or_none(context)
        if rig is None or not rig.brachiation.results.has_results:
            cls.poll_message_set("Bake first: it re-simulates from a frame of the last bake")
            return False
        return not _poll_busy(cls, rig)

    def execute(self, context: Context) -> Set[str]:
        return _resimulate(self, context, lambda scene, rig: int(scene.frame_current))


class BRACHIATION_OT_resimulate_from_edit(Operator):
    bl_idname = "brachiation.resimulate_from_edit"
    bl_label = "Re-simulate from First Edit"
    bl_description = ("After editing the torque keys a Mid- or High-level bake wrote: re-simulate "
                      "from the key before the first edited one (everything before stays the "
                      "controller's motion), the edited curves through the edited stretch, then "
                      "(Hand Back, mid-level bakes) the controller takes back over and re-bakes "
                      "the keys after it. Undo-able")
    bl_options = {'REGISTER', 'UNDO'}

    hand_back: bpy.props.BoolProperty(
        name="Hand Back to the Controller", default=True,
        description="After the key following the last edited key, the mid-level controller "
                    "takes over again from the re-simulated state (the rest of the row is still "
                    "crossed) and re-bakes the keys after it; off: the edited curves open loop "
                    "to the end (the low level)")

    @classmethod
    def poll(cls, context: Context) -> bool:
        rig = _rig_or_none(context)
        if rig is None or not has_controller_keys(rig):
            cls.poll_message_set("Bake with the Mid or High level first, then edit its torque keys")
            return False
        return not _poll_busy(cls, rig)

    def execute(self, context: Context) -> Set[str]:
        hand_back = self.hand_back
        return _resimulate(self, context, first_edited_frame, go_to_frame=True,
                           controller=lambda rig: "handback" if hand_back and token_of(rig)
                           else "low")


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
        return not _poll_busy(cls, rig)

    def execute(self, context: Context) -> Set[str]:
        try:
            rig = find_rig(context.scene, prefer=context.active_object)
            restore_previous_bake(rig)
        except BrachiationError as err:
            self.report({'ERROR'}, str(err))
            return {'CANCELLED'}
        self.report({'INFO'}, f"Restored '{rig.animation_data.action.name}' on '{rig.name}'")
        return {'FINISHED'}


CLASSES = (BRACHIATION_OT_simulate_bake, BRACHIATION_OT_resimulate_from_frame,
           BRACHIATION_OT_resimulate_from_edit,
           BRACHIATION_OT_restore_bake)

register, unregister = bpy.utils.register_classes_factory(CLASSES)
