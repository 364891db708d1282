"""The continuous gait's pace setting (issue 11 item 2): asked against done.

Flat rows of 8 holders from rest (the default body, 40 N m, the mid level's defaults with the
continuous gait), at 0.8 and 0.9 m, each run without a pace (the gait's own) and with
``flow_pace_s_per_holder`` set to each pace of PACES_S that lies in the band the setting accepts
(``gait.PACE_BAND_S``).  Printed per run: the forward swings per holder, the catch-to-catch time
from the third holder on (mean and range; the first two include the pumping from rest and the
pace's settling), the largest palm speed at a catch, the energy the shoulder stops took and the
peak joint speed.  A pace is "held" when every later holder took one forward swing and the mean
is within 0.03 s of the pace asked.

Run: ``nice .venv/bin/python bench/bench_pace.py [--shoulder-max-deg 270] [--spacing 1.0 ...]``
(or ``make bench``: the default 240 deg at 0.8 and 0.9 m).  One process.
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
from physics.midlevel import MidLevelParams  # noqa: E402
from physics.traverse import row_of_holders, run_traverse  # noqa: E402

SPACINGS_M = (0.8, 0.9)
PACES_S = (0.60, 0.70, 0.75, 0.80, 0.87)
HOLDERS = 8


def run_row(spacing_m: float, pace_s: float, shoulder_max_deg: float) -> dict:
    params = P.PrimateParams(shoulder_max_deg=shoulder_max_deg)
    mid = MidLevelParams(gait=gait.CONTINUOUS, flow_pace_s_per_holder=pace_s)
    traj, st = run_traverse(params, row_of_holders(HOLDERS, spacing_m), None, mid, P.SimSettings(),
                            max_duration_s=40.0, sample_dt_s=0.01, raise_on_unreachable=False)
    grasps = traj.grasp_events()
    gaps = np.asarray(st["seconds_per_holder"][2:])  # (physics.traverse.pace_stats)
    return {"swings": [p["forward_swings"] for p in st["per_holder"]],
            "success": bool(st["success"]), "later": st["forward_swings_later"], "gaps": gaps,
            "palm_max": max((e.palm_speed_m_s for e in grasps), default=float("nan")),
            "stop_j": max(0.0, -float(st["summary"]["energy_unaccounted_j"] or 0.0)),
            "qd": float(st["peak_joint_speed_rad_s"])}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    smax = (float(argv[argv.index("--shoulder-max-deg") + 1]) if "--shoulder-max-deg" in argv
            else P.PrimateParams().shoulder_max_deg)
    spacings = tuple(float(argv[i + 1]) for i, a in enumerate(argv) if a == "--spacing") or SPACINGS_M
    lo, hi = gait.PACE_BAND_S
    print(f"pace of the continuous gait, flat rows of {HOLDERS}, shoulder range up to {smax:.0f} deg "
          f"(band accepted {lo:.2f}-{hi:.2f} s)")
    print(f"{'spacing':>7} {'pace s':>6} {'swings':>16} {'s/holder (3rd on)':>22} {'held':>4} "
          f"{'palm max':>8} {'stop J':>6} {'qd max':>6}")
    for sp in spacings:
        for pace in (0.0,) + tuple(p for p in PACES_S if lo <= p <= hi):
            r = run_row(sp, pace, smax)
            g = r["gaps"]
            mean = float(np.mean(g)) if g.size else float("nan")
            held = (pace > 0.0 and r["success"] and all(x == 1 for x in r["later"])
                    and abs(mean - pace) <= 0.03)
            span = f"{mean:.3f} [{g.min():.2f}-{g.max():.2f}]" if g.size else "nan"
            print(f"{sp:7.2f} {(f'{pace:.2f}' if pace else 'own'):>6} "
                  f"{' '.join(str(x) for x in r['swings']):>16} {span:>22} "
                  f"{('yes' if held else '-' if not pace else 'no'):>4} {r['palm_max']:8.2f} "
                  f"{r['stop_j']:6.2f} {r['qd']:6.1f}", flush=True)


if __name__ == "__main__":
    main()
