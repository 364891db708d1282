"""Fits the continuous gait's per-holder energy tables (physics/gait.py FLOW_START_OFFSETS,
FLOW_RISE_SHARES and FLOW_DROP_SHARES).

Offsets: for each shoulder range and each spacing with a one-swing profile, a flat row of
``HOLDERS`` holders from rest with the continuous gait and the per-holder lean off
(``flow_energy_gain_rad_per_j=0``): at the start of every flowing swing from the third holder on
(the steady flow, one-swing holders only) the grasp pose's potential energy minus the body's
energy, both relative to the held holder; the median per spacing is the value the table ships.

Rise shares (``--rise``): rows not in bench/bench_gait.py's sweep, ``HOLDERS`` holders with
alternating +-15 deg steps at ``RISE_SPACINGS_M``, 40 N m, from rest, with the shipped offsets
and one share for every spacing, shares 0-0.5 in steps of 0.1: per spacing the holders from the
second on taken in one forward swing, and the middle of the shares that took the most.

Drop shares (``--drop``, FLOW_DROP_SHARES, 240 deg only): the same rows and shares as the rise
shares, the share added for the lower holders' goal instead.

Run: ``nice .venv/bin/python bench/fit_flow_energy.py [--rise | --drop]`` (one process, about a
minute each).
"""
from __future__ import annotations

import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics as P  # noqa: E402
from physics import gait  # noqa: E402
from physics.midlevel import MidLevelController, MidLevelParams  # noqa: E402
from physics.traverse import row_of_holders, run_traverse  # noqa: E402

HOLDERS = 8


def start_offsets(shoulder_max_deg: float, spacing_m: float, torque_limit_nm: float = 40.0):
    """(grasp pose PE - energy) at the start of each steady flowing swing of a flat row."""
    params = P.PrimateParams(shoulder_max_deg=shoulder_max_deg, torque_limit_nm=torque_limit_nm)
    holders = row_of_holders(HOLDERS, spacing_m)
    mid = MidLevelParams(gait=gait.CONTINUOUS, flow_energy_gain_rad_per_j=0.0)
    ctrl = MidLevelController(params, holders, mid)
    seen = []
    start = ctrl._start_flow

    def on_start(s):
        start(s)
        seen.append((ctrl._target, ctrl._grasp_pe - ctrl.energy_j))

    ctrl._start_flow = on_start
    _traj, st = run_traverse(params, holders, None, mid, max_duration_s=40.0, sample_dt_s=0.05,
                             raise_on_unreachable=False, controller=ctrl)
    one = {p["holder"] for p in st["per_holder"] if p.get("forward_swings") == 1}
    return [d for h, d in seen if h >= 3 and h in one], st["forward_swings_later"]


#: The spacings measured per shoulder range: those with a one-swing profile (physics/gait.py).
SPACINGS_M = {240.0: (0.8, 0.9), 270.0: (0.8, 0.9, 1.0, 1.1)}


RISE_SPACINGS_M = {240.0: (0.85,), 270.0: (0.85, 0.95, 1.05)}
RISE_SHARES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)


def rise_fit(shoulder_max_deg: float, spacing_m: float, table: str = "FLOW_RISE_SHARES"):
    """{share: forward swings per later holder} on the alternating fit row, the share put in
    ``gait.<table>`` (FLOW_RISE_SHARES, or FLOW_DROP_SHARES with ``--drop``) for every spacing
    of that shoulder range."""
    params = P.PrimateParams(shoulder_max_deg=shoulder_max_deg)
    steps = [15.0 if i % 2 == 0 else -15.0 for i in range(HOLDERS - 1)]
    holders = row_of_holders(HOLDERS, spacing_m, steps)
    saved = getattr(gait, table)
    out = {}
    try:
        for share in RISE_SHARES:
            others = tuple(t for t in saved if abs(t[0] - shoulder_max_deg) > 1e-9)
            setattr(gait, table, tuple(sorted(others + ((shoulder_max_deg, ((1.0, share),)),))))
            _traj, st = run_traverse(params, holders, None, MidLevelParams(gait=gait.CONTINUOUS),
                                     max_duration_s=40.0, sample_dt_s=0.05, raise_on_unreachable=False)
            out[share] = st["forward_swings_later"] if st["success"] else None
    finally:
        setattr(gait, table, saved)
    return out


#: The drop shares are fitted at 240 deg only (at 270 deg the table keeps 0: not re-fitted).
DROP_SPACINGS_M = {240.0: (0.85,)}


def main_rise(drop: bool = False):
    la = P.PrimateParams().arm_length_m
    rows = []
    table = "FLOW_DROP_SHARES" if drop else "FLOW_RISE_SHARES"
    for smax, spacings in (DROP_SPACINGS_M if drop else RISE_SPACINGS_M).items():
        entries = []
        for spacing in spacings:
            res = rise_fit(smax, spacing, table)
            score = {k: (sum(1 for x in v if x == 1) if v else -1) for k, v in res.items()}
            best = max(score.values())
            tops = [k for k in RISE_SHARES if score[k] == best]
            pick = float(np.median(tops))
            print(f"shoulder max {smax:.0f} deg, spacing {spacing:.2f} m: "
                  + "; ".join(f"share {k:.1f}: {res[k]}" for k in RISE_SHARES) + f" -> {pick:.2f}")
            entries.append(f"({spacing / la:.4f}, {pick:.2f})")
        rows.append(f"    ({smax:.1f}, ({', '.join(entries)},)),")
    print(f"{table} = (\n" + "\n".join(rows) + "\n)")


def main():
    if "--rise" in sys.argv[1:] or "--drop" in sys.argv[1:]:
        main_rise(drop="--drop" in sys.argv[1:])
        return
    la = P.PrimateParams().arm_length_m
    rows = []
    for smax, spacings in SPACINGS_M.items():
        entries = []
        for spacing in spacings:
            d, swings = start_offsets(smax, spacing)
            med = f"{np.median(d):+.2f} ({min(d):+.2f}..{max(d):+.2f})" if d else "none"
            print(f"shoulder max {smax:.0f} deg, spacing {spacing:.2f} m: PE - E at the flow start "
                  f"{med}; forward swings per later holder {swings}")
            if d:
                entries.append(f"({spacing / la:.4f}, {np.median(d):.2f})")
        rows.append(f"    ({smax:.1f}, ({', '.join(entries)},)),")
    print("FLOW_START_OFFSETS = (\n" + "\n".join(rows) + "\n)")


if __name__ == "__main__":
    main()
