"""Settings of the high-level optimiser (:class:`OptimiserConfig`), its progress callback type
and the exception a cancelled run raises."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Tuple

ProgressFn = Callable[[str, int, float], None]


class OptimisationCancelled(RuntimeError):
    """Raised by :func:`optimise` when its cancel flag is set (checked once per generation)."""


@dataclass(frozen=True)
class OptimiserConfig:
    """Settings of the high-level controller.  Units in the names; weights documented inline."""

    keys_per_state: int = 3
    grp_keys: int = 3                 # GRP's keys per shoulder (one more over the whole up-swing)
    # a state starting just after a grasp gets this many extra keys, min_key_gap_s apart from its start:
    # the released arm is left overhead and must be lowered under control at once
    early_keys: int = 3
    early_window_s: float = 0.3           # ... as does every state starting this soon after it
    min_key_gap_s: float = 0.05
    population: int = 16              # candidates per generation (a multiple of the threads)
    max_generations: int = 25         # per swing state (SFD, SFU, SBD, SBU)
    grp_max_generations: int = 60     # per GRP attempt
    grp_extra_generations: int = 6    # generations kept after GRP's first feasible grasp
    stall_generations: int = 6        # stop a state after this many generations without gain
    grp_stall_generations: int = 15   # the same for GRP (the last centimetres need patience)
    sigma0: float = 0.3               # initial CMA-ES step, as a fraction of the torque limit
    # posture penalties (Table 1's "targeted posture"), at the end of the state:
    posture_weight_j_per_rad2: float = 20.0     # E_K / E_P states: J per rad^2 of posture error
    # ... and the posture is held, not flown through: J per (rad/s)^2 of shoulder rates at the end
    # (without it E_K is maximised by whirling the free arm toward its stop)
    end_rate_weight_j_s2_per_rad2: float = 0.3
    grp_posture_weight_m_per_rad2: float = 0.02  # GRP: metres of D_gt per rad^2 of gamma
    # smoothness: objective units per (key jump / torque limit)^2, summed over the state's keys
    smooth_weight: float = 0.2
    # E_K / E_P states: J per unit of constraint violation in the lookahead_s after the state's
    # end (torque held at its last key)
    lookahead_s: float = 0.12
    lookahead_weight: float = 10.0
    grp_smooth_weight: float = 0.002
    # GRP objective: min over the window of D_gt + this * (palm speed above the limit), m per m/s
    grp_speed_weight_s: float = 0.2
    grasp_tolerance_margin: float = 0.95  # the optimiser grasps within 0.95 * tolerance ...
    grasp_speed_margin: float = 0.95      # ... and below 0.95 * the palm-speed limit (its rollouts
    # match the Simulator to 1e-12 m, so the Simulator then grasps at the same step or before)
    joint_limit_margin_deg: float = 3.0   # "at the stop": within this of a shoulder limit
    # at the grasp both shoulders must be this far from their stops: the released arm keeps
    # moving after the impact and would otherwise end on its stop in the next swing
    grasp_stop_clearance_deg: float = 15.0
    # GRP's alarm (paper 4.2.2): D_gt below this during the forward up-swing starts GRP
    grp_alarm_d_gt_m: float = 0.45
    grp_min_window_s: float = 0.3         # GRP starts at least this long before the swing's top
    grp_after_top_s: float = 0.25         # GRP's window runs this long past the top
    max_forward_swings: int = 3           # per holder
    max_state_s: float = 1.6              # longest state interval considered
    horizon_factor: float = 1.5           # rollout horizon / estimated state duration
    # simulated after the last committed key (the last grasp).  The released arm is brought under
    # control, not left limp: the torques there are keys at hang_key_times_s after that key
    # tracking the mid-level controller's HANG behaviour (it brakes the swing; the free arm's PD
    # holds the arm off its stops), planned from the open-loop state at each key (hang.py)
    hang_s: float = 0.6
    # (0.05 s apart through the catch's transient, then 0.1 s; sparser keys measured worse: with
    # 0.15-0.2 s gaps late the holding shoulder drifted to 2-3 deg of its stop in hang_s)
    hang_key_times_s: Tuple[float, ...] = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6)  # those up to hang_s
    # False: the old limp ending, torques eased to zero over 0.3 s (the free arm flails into its
    # stops: measured 0.9 J in 0.6 s after the single swing's grasp, 15.5 rad/s)
    hang_control: bool = True
    time_budget_s: float = 300.0          # whole optimisation; exceeded -> stops, success False
    # when a swing fails, retry it warm-started from the mid-level controller's curve from there
    midlevel_fallback: bool = False
    swing_retries: int = 2                # a failed swing is retried (fresh CMA-ES samples)
    # when every try of a swing fails, the previous grasp may be what doomed it (the released arm
    # left heading for its stop): go back to the previous swing's start and redo that swing, up
    # to this many times per run
    max_backtracks: int = 3
    midlevel_max_s: float = 8.0

    def __post_init__(self) -> None:
        if self.keys_per_state < 1:
            raise ValueError("keys_per_state must be at least 1")
        if self.population < 4:
            raise ValueError("population must be at least 4")
        for name in ("min_key_gap_s", "sigma0", "max_state_s", "horizon_factor", "time_budget_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        ht = tuple(float(t) for t in self.hang_key_times_s)
        if any(t <= 0 for t in ht) or any(b <= a for a, b in zip(ht, ht[1:])):
            raise ValueError(f"hang_key_times_s must be positive and increasing, got {self.hang_key_times_s!r}")
        for name in ("swing_retries", "max_backtracks"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, got {getattr(self, name)!r}")
