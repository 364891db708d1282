"""The paper's single swing-and-grasp experiment scene (section 6, Table 2)."""
from __future__ import annotations

from dataclasses import dataclass

from ..params import HolderLayout, PrimateParams, StartState


@dataclass(frozen=True)
class SingleSwingSetup:
    """The paper's single swing-and-grasp experiment (section 6, Table 2), as set up here."""

    params: PrimateParams
    holders: HolderLayout
    start: StartState
    description: str


def single_swing_setup(theta_h_deg: float = -40.0, spacing_m: float = 0.9) -> SingleSwingSetup:
    """Gibbon body holding holder 0 with the left hand, at rest at the back end of a swing
    (holding arm ``theta_h_deg`` behind the vertical, overhead; free arm along the trunk), the
    target ``spacing_m`` ahead at the same height (the demo scene's start).  A free swing (zero
    torque) from here swings to about +37 degrees and back, its free palm never nearer the
    target than 0.79 m: the paper's FS ("lack of strength, grasping unsuccessful", smallest D_gt
    0.8).  Measured smallest D_gt of the free swing for other starts: -35 deg 0.90 m, -45 deg
    0.69 m, -50 deg 0.58 m."""
    return SingleSwingSetup(
        params=PrimateParams(),
        holders=HolderLayout(((0.0, 0.0), (float(spacing_m), 0.0)), start_hand="L"),
        start=StartState(theta_h_deg=float(theta_h_deg), shoulder_deg=(180.0, 0.0)),
        description=(f"hold holder 0 (L hand), at rest at theta_h = {theta_h_deg:g} deg, arm overhead, "
                     f"free arm along the trunk; target {spacing_m:g} m ahead at the same height"))
