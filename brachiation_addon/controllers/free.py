"""Free swing: zero shoulder torque, the primate just swings (paper Table 2, FS)."""
from __future__ import annotations

from .base import Controller


def make_source(scene, rig, problem, step_times_s):
    return None


CONTROLLER = Controller(
    name="free", label="Free swing", number=0, make_source=make_source, resumable=True,
    description="Zero shoulder torque: the primate just swings (paper Table 2, FS)")
