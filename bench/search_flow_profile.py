"""Search for continuous-gait trunk profiles (physics/gait.py FLOW_TABLES) at one shoulder range.

For a spacing ``--spacing`` (m) a seeded CMA-ES (``physics.optimise.cmaes.CMAES``) over the
five trunk angles phi_d (deg) at ``gait.FLOW_PROGRESS``.  Each candidate is put into
``gait.FLOW_TABLES`` as the only profile of its shoulder range (at that spacing's ratio to the arm
length) and scored on flat rows of ``--holders`` holders (``--spacing`` and, with
``--second-spacing``, a second row of a slightly different spacing so the profile generalises):
the mid level's continuous gait (``MidLevelParams(gait="continuous")``, the per-holder lean
off, ``flow_energy_gain_rad_per_j=0``, and the fallback to pumping off,
``flow_max_shortfall_j=0``, so the score is the profile's alone and does not depend on
FLOW_START_OFFSETS); with ``--alt-row SPACING`` also a row of alternating +-15 deg steps run
with the mid level's defaults (lean and fallback on, so it depends on the shipped
FLOW_START_OFFSETS and FLOW_RISE_SHARES).  The default body, ``--shoulder-max-deg`` (240),
40 N m, from ``--start``:

* ``mirror`` (default): at rest in the mirror image of the grasp pose for holder 1 (the holding
  arm at ``-theta_c``, its energy the grasp pose's; measured, the first holder still takes two
  forward swings, so it counts little in the score);
* ``rest``: hanging at rest (the first holder is pumped for, as on the bench's rows).

Score (minimised), per row and summed: ``-10`` per holder from the 2nd on caught in one forward
swing (``-3`` for the first), ``+5`` per holder not reached, ``+5`` per m/s of palm speed above 2
m/s at a catch, the energy the shoulder stops take (as bench/bench_gait.py computes it: minus the
trajectory's unaccounted energy) ``+1`` per J plus ``+20`` per J above ``--stop-target-j`` (1 J),
``+5`` per rad/s of peak joint speed above the body's cap (``PrimateParams.max_joint_speed_rad_s``,
15 rad/s).  About 1 s per row on one core.

The CMA-ES works on the angles over ``--unit-deg`` (1 deg by default).  ``physics.optimise``'s
CMAES caps its step size at 2.0 after the first generation (its variables are normalised key
values), so ``--sigma-deg`` sets the spread of the first generation only and from the second on
the step is at most ``2 * --unit-deg`` degrees: with the default a local search around
``--init``; ``--unit-deg 5`` for a wider one.

Run: ``nice .venv/bin/python bench/search_flow_profile.py --spacing 0.9 [--second-spacing 0.85]
[--seed 1] [--generations 12] [--popsize 8] [--sigma-deg 8] [--init -7.7,5.5,-19.9,1.7,-27.6]
[--holders 6] [--max-duration-s 10] [--start mirror|rest] [--shoulder-max-deg 240]
[--alt-row 0.9]`` (one process; write negative lists as ``--init=-7.7,...``).  Prints every
generation's best, and at the end the best profile with its figures per row.
``--eval=K1,K2,K3,K4,K5``: score that one profile and stop.  The 240 deg profile of 2026-12-17
(physics/gait.py FLOW_TABLES) is ``--spacing 0.9 --second-spacing 0.85 --seed 1 --generations 16
--popsize 10 --sigma-deg 8 --init=-7.7,5.5,-19.9,1.7,-10``.
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics as P  # noqa: E402
from physics import gait  # noqa: E402
from physics.midlevel import MidLevelController, MidLevelParams  # noqa: E402
from physics.optimise.cmaes import CMAES  # noqa: E402
from physics.traverse import row_of_holders, run_traverse  # noqa: E402

TORQUE_LIMIT_NM = 40.0
PALM_MAX_M_S = 2.0


def mirror_start(params, holders):
    """At rest in the mirror image (about the vertical through holder 0) of the grasp pose by
    which holder 1 is caught from holder 0: left hand on holder 0."""
    pose = gait.grasp_pose(params, holders.positions_m[0], holders.positions_m[1])
    theta_c, phi, _pe = pose
    la = params.arm_length_m
    d = np.subtract(holders.positions_m[1], holders.positions_m[0])
    sx, sz = la * math.sin(theta_c), -la * math.cos(theta_c)
    a_free = math.atan2(d[0] - sx, -(d[1] - sz))
    # mirrored: angles change sign; the shoulder q = arm angle + pi - trunk angle
    th, ph, af = -theta_c, -phi, -a_free
    q_hold = th + math.pi - ph
    q_free = af + math.pi - ph
    lo, hi = params.shoulder_range_rad

    def clamp(q):
        q = (q + math.pi - lo) % (2 * math.pi) + lo - math.pi  # into [lo - pi, lo + pi)
        while q < lo:
            q += 2 * math.pi
        return min(max(q, lo), hi)

    return P.StartState(theta_h_deg=math.degrees(th),
                        shoulder_deg=(math.degrees(clamp(q_hold)), math.degrees(clamp(q_free))))


def run_row(knots_deg, spacing_m, args, steps_deg=None):
    """One row (flat, or with the rises ``steps_deg`` and the mid level's defaults: the per-holder
    lean and the fallback on) with ``knots_deg`` as the only profile of the shoulder range:
    figures."""
    params = P.PrimateParams(torque_limit_nm=TORQUE_LIMIT_NM, shoulder_max_deg=args.shoulder_max_deg)
    ratio = args.spacing / params.arm_length_m  # the profile's entry: at the searched spacing
    saved = gait.FLOW_TABLES
    others = tuple(t for t in saved if abs(t[0] - args.shoulder_max_deg) > 1e-9)
    gait.FLOW_TABLES = tuple(sorted(others + ((args.shoulder_max_deg,
                                               ((ratio, tuple(float(k) for k in knots_deg)),)),)))
    try:
        holders = row_of_holders(args.holders, spacing_m, steps_deg or ())
        start = mirror_start(params, holders) if args.start == "mirror" else None
        mid = (MidLevelParams(gait=gait.CONTINUOUS) if steps_deg else
               MidLevelParams(gait=gait.CONTINUOUS, flow_energy_gain_rad_per_j=0.0,
                              flow_max_shortfall_j=0.0))
        ctrl = MidLevelController(params, holders, mid)
        traj, st = run_traverse(params, holders, start, mid, max_duration_s=args.max_duration_s,
                                sample_dt_s=0.05, raise_on_unreachable=False, controller=ctrl)
    finally:
        gait.FLOW_TABLES = saved
    grasps = traj.grasp_events()
    swings = [p.get("forward_swings") for p in st["per_holder"]]
    return {
        "success": bool(st["success"]),
        "reached": len(grasps),
        "swings": swings,
        "palm_m_s": [e.palm_speed_m_s for e in grasps],
        "stop_j": max(0.0, -float(st["summary"]["energy_unaccounted_j"])),
        "peak_qd": float(st["peak_joint_speed_rad_s"]),
        "cap": params.max_joint_speed_rad_s,
        "grasp_s": [e.time_s for e in grasps],
    }


def row_score(r, holders: int, stop_target_j: float) -> float:
    sw = r["swings"]
    one_first = 1 if sw and sw[0] == 1 else 0
    one_later = sum(1 for x in sw[1:] if x == 1)
    f = -3.0 * one_first - 10.0 * one_later
    f += 5.0 * (holders - 1 - r["reached"])
    f += 5.0 * sum(max(0.0, v - PALM_MAX_M_S) for v in r["palm_m_s"])
    f += r["stop_j"] + 20.0 * max(0.0, r["stop_j"] - stop_target_j)
    f += 5.0 * max(0.0, r["peak_qd"] - r["cap"])
    return f


def evaluate(knots_deg, args):
    rows = [run_row(knots_deg, s, args) for s in args.spacings]
    alt = [15.0 if i % 2 == 0 else -15.0 for i in range(args.holders - 1)]
    rows += [run_row(knots_deg, s, args, alt) for s in args.alt_rows]
    return sum(row_score(r, args.holders, args.stop_target_j) for r in rows), rows


def describe(rows, spacings):
    out = []
    for s, r in zip(spacings, rows):  # the alternating rows' spacings marked "alt"
        dt = np.diff(r["grasp_s"])
        out.append(f"{s} m: reached {r['reached']}, swings {r['swings']}, stop {r['stop_j']:.2f} J, "
                   f"palm max {max(r['palm_m_s'], default=float('nan')):.2f} m/s, qd {r['peak_qd']:.1f}, "
                   f"s/holder {np.mean(dt[1:]) if dt.size > 1 else float('nan'):.2f}")
    return "; ".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spacing", type=float, required=True)
    ap.add_argument("--second-spacing", type=float, default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--generations", type=int, default=12)
    ap.add_argument("--popsize", type=int, default=8)
    ap.add_argument("--sigma-deg", type=float, default=8.0)
    ap.add_argument("--init", type=str, default="-7.7,5.5,-19.9,1.7,-27.6")
    ap.add_argument("--holders", type=int, default=6)
    ap.add_argument("--max-duration-s", type=float, default=10.0)
    ap.add_argument("--start", choices=("mirror", "rest"), default="mirror")
    ap.add_argument("--shoulder-max-deg", type=float, default=240.0)
    ap.add_argument("--stop-target-j", type=float, default=1.0)
    ap.add_argument("--unit-deg", type=float, default=1.0)
    ap.add_argument("--alt-row", type=float, action="append", default=[],
                    help="also score a row of alternating +-15 deg steps at this spacing "
                         "(the mid level's defaults: lean and fallback on; repeatable)")
    ap.add_argument("--eval", type=str, default=None)
    args = ap.parse_args(argv)
    args.spacings = [args.spacing] + ([args.second_spacing] if args.second_spacing else [])
    args.alt_rows = list(args.alt_row)
    shown = args.spacings + [f"alt {s}" for s in args.alt_rows]
    print(f"search: {vars(args)}", flush=True)
    if args.eval:
        k = [float(v) for v in args.eval.split(",")]
        t0 = time.perf_counter()
        f, rows = evaluate(k, args)
        print(f"profile {k}: score {f:.2f} ({time.perf_counter() - t0:.1f} s) {describe(rows, shown)}")
        return
    unit = args.unit_deg
    es = CMAES(np.array([float(v) for v in args.init.split(",")]) / unit, args.sigma_deg / unit,
               args.popsize, np.random.default_rng(args.seed))
    best = (math.inf, None, None)
    t0 = time.perf_counter()
    for g in range(args.generations):
        xs = es.ask()
        fs = []
        for x in xs * unit:
            f, rows = evaluate(x, args)
            fs.append(f)
            if f < best[0]:
                best = (f, x.copy(), rows)
        es.tell(xs, np.array(fs))
        print(f"gen {g:2d} ({time.perf_counter() - t0:6.0f} s): best of gen {min(fs):7.2f}, best "
              f"{best[0]:7.2f} at ({', '.join(f'{v:.1f}' for v in best[1])}), sigma {es.sigma * unit:.2f} deg",
              flush=True)
    f, x, rows = best
    print(f"best: score {f:.2f}, profile ({', '.join(f'{v:.1f}' for v in x)}) deg at ratio "
          f"{args.spacing / P.PrimateParams().arm_length_m:.4f}; {describe(rows, shown)}")


if __name__ == "__main__":
    main()
