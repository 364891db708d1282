"""The warnings a finished bake gives, in words: one list for the sidebar's operators (shown as
WARNING reports) and the command line (``brachiation: warning: ...`` lines and REPORT.json's
``summary.warnings``), so that both say the same.
"""
from __future__ import annotations

from typing import List

from .bake import STOP_LOSS_WARN_J


def bake_warnings(rig, result) -> List[str]:
    """Warnings about ``result`` (a ``bake.BakeResult`` of ``rig``): keys baked over (their stash),
    the bake's notes, energy lost at the shoulder stops above ``STOP_LOSS_WARN_J``, time over the
    joint-speed cap."""
    s = result.summary
    out: List[str] = []
    if result.overwritten:
        stash = rig.brachiation.previous_action
        out.append(f"Baked over your keys on {', '.join(result.overwritten)}; "
                   f"the previous keys are in action '{stash.name if stash else '?'}'")
    out.extend(note[0].upper() + note[1:] for note in result.notes if note)
    stop_j = -(s.get("energy_unaccounted_j") or 0.0)
    if stop_j > STOP_LOSS_WARN_J:
        out.append(f"The shoulder stops took {stop_j:.2f} J: an arm was driven into the end of "
                   "its range (a soft, dissipative limit); ease its torque there")
    over_s = s.get("time_over_joint_speed_limit_s") or 0.0
    if over_s > 0.0:
        out.append(f"A shoulder turned faster than the {s['joint_speed_limit_rad_s']:.0f} rad/s "
                   f"cap for {over_s:.2f} s (peak {s['max_joint_speed_rad_s']:.1f} rad/s): "
                   "the arm whirls; soften the torque curves")
    return out
