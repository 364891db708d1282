"""Low level: the animator's torque F-curves, evaluated at the physics step times (paper 4.1)."""
from __future__ import annotations

from ..torque import sample_torque
from .base import Controller


def make_source(scene, rig, problem, step_times_s):
    return sample_torque(rig, step_times_s, problem.frame_start, problem.fps)


CONTROLLER = Controller(
    name="low", label="Low level", number=1, make_source=make_source, resumable=True,
    description="Shoulder torques from the animator's torque F-curves (paper section 4.1)")
