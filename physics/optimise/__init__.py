"""High-level control: per-state optimisation of the shoulder torque curves (paper section 4.3).

The paper adjusts "the position of the control points of the curves representing the rotary
torque values" by observing a performance metric per swing state (its Table 1).  This package
does that, state by state along the swing, with the local objectives of Table 1:

=====  ==================================  ==========================================
state  energy term (over the state)        posture term (penalty at the state's end)
=====  ==================================  ==========================================
SFD    maximise E_K at the end             trunk parallel to the holding arm (q_h ~ pi)
SFU    maximise E_P at the end             trunk perpendicular to the ground (gamma ~ 0)
SBD    maximise E_K at the end             trunk parallel to the holding arm (q_h ~ pi)
SBU    maximise E_P at the end             trunk perpendicular to the ground (gamma ~ 0)
GRP    minimise D_gt (grasp)               trunk perpendicular to the ground (gamma ~ 0)
=====  ==================================  ==========================================

A whole-window "smallest D_gt" objective was tried first, on a prototype in development
(cubic B-spline torques, CMA-ES): it is easy to cheat (with joint stops its best solutions leaned
on the stops at 48 rad/s and spent 331 J of actuator work for a 30 J gain) and, with palm-speed,
joint-range and joint-speed bounds, solved 0 of 4 runs from rest in 6,000 evaluations; the
per-state local objectives are what make this work.

**Variables.**  Each state owns ``keys_per_state`` keys per shoulder, evenly spaced over its
(estimated) interval, the last one on the state's end.  Between keys the torque follows a
cubic Hermite segment with zero slope at both keys ("smoothstep", C1-smooth, no overshoot, so
keys within the torque limit keep the whole curve within it, and each segment depends only on
its two keys, so committing a state never changes the curve before it).  A Blender F-curve
reproduces it exactly with Bezier keys whose handles are flat and placed a third of the way to
the neighbouring keys (:meth:`TorqueKeys.fcurve_keys`).

**Constraints** (a violating candidate ranks below every feasible one, however good its
objective; infeasible ones rank by the size of the violation):

* torque limit ``params.torque_limit_nm`` (by construction: key values are clipped to it and
  the excursion of the search variable beyond it is penalised);
* joint range: time with a shoulder within ``joint_limit_margin_deg`` of its stop (no leaning
  on the stops);
* joint-speed cap ``params.max_joint_speed_rad_s`` on both shoulders;
* the grasp rule of :class:`physics.Simulator` (palm within ``SimSettings.grasp_tolerance_m``
  and slower than ``SimSettings.grasp_max_speed_m_s``), applied with safety margins
  (``grasp_tolerance_margin``, ``grasp_speed_margin``) so that the simulator's own rule fires;
* smooth curves: the representation above plus a small penalty on key-to-key jumps.

**Search.**  A seeded CMA-ES (numpy, :class:`CMAES`) per state; each generation's candidates
run as one multi-threaded ``mujoco.rollout`` call (:class:`physics.batch_eval.BatchEvaluator`)
and are scored with vectorised numpy.  The swing phase of every candidate comes from
:func:`physics.swing_states.classify`.

**Sequencing.**  SFD -> SFU -> (alarm) GRP within a forward swing; if GRP cannot grasp, GRP is
retried over the whole up-swing, then the swing continues SBD -> SBU -> SFD ... (at most
``max_forward_swings`` per holder).  The end state of one state is the start of the next.  Each
grasp is verified with the real :class:`physics.Simulator` (its grasp rule must fire), which also
supplies the post-grasp state for the next holder.  After the last grasp the released arm is
brought under control, not left limp: a few keys (``hang_key_times_s``) track the mid-level
controller's hang (:mod:`.hang`).  The final curves are re-simulated from the start for the
returned trajectory.

Entry point: :func:`optimise`.  The package, by concept:

* :mod:`.config`: :class:`OptimiserConfig`, :class:`OptimisationCancelled`;
* :mod:`.keys`: the curve representation, :func:`eval_keys` and :class:`TorqueKeys`;
* :mod:`.cmaes`: :class:`CMAES`;
* :mod:`.results`: :class:`StateRecord`, :class:`OptimiseResult`;
* :mod:`.constraints`: :func:`constraint_report` on a simulated trajectory;
* :mod:`.hang`: the ending after the last grasp, :func:`hang_keys`, and :func:`hang_report`;
* :mod:`.problem`: the per-run context ``_Problem`` (rollouts, violations, the per-state objectives);
* :mod:`.search`: :func:`optimise`, the per-swing search, warm starts, :func:`midlevel_curve`;
* :mod:`.scenes`: the experiment scene, :func:`single_swing_setup`.
"""
from .cmaes import CMAES
from .config import OptimisationCancelled, OptimiserConfig, ProgressFn
from .constraints import _constraint_failures as _constraint_failures  # (tests reach these two)
from .constraints import constraint_report
from .hang import hang_keys, hang_report
from .keys import TorqueKeys, eval_keys
from .problem import GRP
from .problem import _Problem as _Problem
from .results import OptimiseResult, StateRecord
from .scenes import SingleSwingSetup, single_swing_setup
from .search import WarmStart, midlevel_curve, optimise

__all__ = ["midlevel_curve", "SingleSwingSetup", "single_swing_setup", "constraint_report",
           "OptimiserConfig", "OptimiseResult", "StateRecord", "TorqueKeys", "CMAES", "eval_keys", "optimise",
           "OptimisationCancelled", "ProgressFn", "WarmStart", "GRP", "hang_keys", "hang_report"]
