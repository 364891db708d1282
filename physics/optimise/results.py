"""What the optimiser returns: per-state records (:class:`StateRecord`) and the run's result
(:class:`OptimiseResult`)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Dict, List, Optional

from ..torque import SampledTorque
from ..trajectory import Event, Trajectory
from .keys import TorqueKeys


@dataclass
class StateRecord:
    """One optimised state: its interval, keys, objective history (best per generation)."""

    state: str
    holder: int                  # the target holder of this swing
    attempt: str                 # "", "alarm" or "whole-up-swing" (GRP), "commit" ...
    start_s: float
    end_s: float
    key_times_s: List[float]
    key_values_nm: List[List[float]]
    best_objective: float
    metric_name: str             # "E_K_j" | "E_P_j" | "D_gt_m"
    metric_value: float
    feasible: bool
    violation: float             # constraint violation of the best candidate (0 = feasible)
    grasped: bool
    generations: int
    evaluations: int
    history: List[float]         # best objective after each generation
    wall_time_s: float

    def as_dict(self) -> Dict[str, object]:
        return asdict(self)


@dataclass
class OptimiseResult:
    """The high-level controller's output.

    ``torque`` (a :class:`SampledTorque` over the whole run, one sample per step, usable as
    ``Simulator.run``'s torque), ``keys`` (the F-curve keys, :class:`TorqueKeys`), ``trajectory``
    (the verifying simulation from the start), ``grasps`` (its grasp events), ``states`` (per-state
    records with the objective history), ``success`` (every requested holder grasped, verified),
    ``evaluations`` (candidate rollouts), ``wall_time_s``, ``first_grasp_wall_time_s`` (wall time
    when the first verified grasp was found), ``seed``, ``nthread``, ``message``, ``constraints`` (:func:`constraint_report` of the
    verifying trajectory up to the last grasp; ``success`` requires ``feasible``), ``hang``
    (:func:`physics.optimise.hang.hang_report` of it after the last grasp: the released arm's
    peak speed, the energy the shoulder stops took, ...).
    """

    success: bool
    torque: SampledTorque
    keys: TorqueKeys
    trajectory: Optional[Trajectory]
    grasps: List[Event]
    states: List[StateRecord]
    evaluations: int
    wall_time_s: float
    first_grasp_wall_time_s: Optional[float]
    seed: int
    nthread: int
    message: str = ""
    constraints: Dict[str, object] = field(default_factory=dict)
    backtracks: int = 0   # swings redone because the swing after them found no feasible curve
    hang: Dict[str, object] = field(default_factory=dict)  # hang_report after the last grasp

    def objective_history(self) -> List[Dict[str, object]]:
        """Per-state objective history for REPORT.json."""
        return [{"state": r.state, "holder": r.holder, "attempt": r.attempt, "start_s": r.start_s,
                 "end_s": r.end_s, "metric": r.metric_name, "metric_value": r.metric_value,
                 "best_objective": r.best_objective, "feasible": r.feasible, "grasped": r.grasped,
                 "generations": r.generations, "evaluations": r.evaluations, "history": r.history,
                 "wall_time_s": r.wall_time_s} for r in self.states]

    def report(self) -> Dict[str, object]:
        """JSON-ready summary: grasps, objective history per state, wall time."""
        return {"controller": "high", "success": self.success, "seed": self.seed, "nthread": self.nthread,
                "wall_time_s": self.wall_time_s, "first_grasp_wall_time_s": self.first_grasp_wall_time_s,
                "evaluations": self.evaluations, "message": self.message, "constraints": self.constraints,
                "backtracks": self.backtracks, "hang": self.hang,
                "grasps": [e.as_dict() for e in self.grasps],
                "objective_history": self.objective_history(), "keys": self.keys.as_dict()}
