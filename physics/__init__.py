"""Physics core of Brachiation for Blender: the simplified primate of Zhang & Wong,
"Animating Brachiation" (section 3), simulated with MuJoCo.  No bpy here: this package imports
and tests without Blender (numpy, scipy and mujoco only).  Only relative imports inside.
"""
from .params import (GRAVITY_M_S2, HANDS, HolderLayout, Link, PrimateParams, SimSettings,
                     StartState)
from .model import BrachiatorModel, build_model, mjcf
from .torque import SampledTorque
from .trajectory import Event, Flight, Trajectory
from .simulator import SimulationDiverged, Simulator, hanging_start, start_qpos_qvel
from .midlevel import MidLevelController, MidLevelParams, UnreachableHolder
from .traverse import row_of_holders, run_traverse
from .curve_fit import BezierKeys, fit_bezier, fit_torques
from . import kinematics, swing_states

__all__ = [
    "GRAVITY_M_S2", "HANDS", "HolderLayout", "Link", "PrimateParams", "SimSettings", "StartState",
    "BrachiatorModel", "build_model", "mjcf", "SampledTorque", "Event", "Flight", "Trajectory",
    "SimulationDiverged", "Simulator", "hanging_start", "start_qpos_qvel", "kinematics",
    "swing_states", "MidLevelController", "MidLevelParams", "UnreachableHolder", "row_of_holders",
    "run_traverse", "BezierKeys", "fit_bezier", "fit_torques",
]
