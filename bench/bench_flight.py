"""Ricochetal brachiation over wide gaps (issue 12 acceptance figures).

Seeded random rows of 12 holders: consecutive holders 1.2-2.0 m apart (uniform, distance along
the line joining them), each step rising or falling at an angle uniform within +-15 degrees;
default body and torque limit, the mid level's defaults with ``gait="auto"`` (flight to every
holder beyond contact reach), from hanging at rest.  Printed: rows crossed (every holder
grasped); the median forward speed (horizontal distance from the first catch to the last over
the time between them); the share of that time in flight; the palm speed and the kinetic
energy lost per catch (median, max); the peak joint speed against the model's cap and the
shoulder angles against the range; the wall time of the traverse per holder reached (the
physics of the bake: the controller, its predictions and the simulator; the Blender keying
comes on top) and the share of it spent predicting.

The issue's acceptance is 36 of 40 rows; ``--rows`` takes fewer (the bench prints how many it
ran).  Run: ``nice .venv/bin/python bench/bench_flight.py [--rows 40] [--seed 12]
[--max-s 120] [--probe]`` (or ``make bench``: 4 rows, to keep the suite's time bounded).  One
process.  ``--probe`` first runs single flights from a swing over level gaps of 1.3-1.9 m.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics  # noqa: E402
from physics.canopy import MAX_STEP_DEG, SPACING_M, canopy_points  # noqa: E402
from physics.midlevel import MidLevelParams  # noqa: E402
from physics.ricochet import RicochetController  # noqa: E402
from physics.traverse import run_traverse  # noqa: E402

HOLDERS = 12
SEED = 12
BENCH_ROWS = 4  # make bench


def random_row(rng: np.random.Generator, holders: int = HOLDERS):
    pts, spacing, angles = canopy_points(rng, holders, SPACING_M, MAX_STEP_DEG)
    return physics.HolderLayout(tuple(pts)), spacing, angles


def run_row(holders, max_s: float):
    params = physics.PrimateParams()
    mid = MidLevelParams(gait="auto")
    ctrl = RicochetController(params, holders, mid)
    t0 = time.perf_counter()
    traj, st = run_traverse(params, holders, None, mid, max_duration_s=max_s, controller=ctrl,
                            raise_on_unreachable=False, settle_s=0.2)
    wall = time.perf_counter() - t0
    grasps = traj.grasp_events()
    out = {"success": st["success"], "reached": len(st["holders_reached"]), "wall_s": wall,
           "predict_s": ctrl.prediction_s, "fall": st["fall"], "failure": st["failure"],
           "palm": [g.palm_speed_m_s for g in grasps], "loss": [g.kinetic_energy_lost_j for g in grasps],
           "peak_speed": float(np.abs(traj.qvel[:, 3:5]).max()),
           "q_min": float(np.degrees(traj.qpos[:, 3:5].min())), "q_max": float(np.degrees(traj.qpos[:, 3:5].max())),
           "sim_s": float(traj.time_s[-1])}
    if len(grasps) >= 2:
        t_a, t_b = grasps[0].time_s, grasps[-1].time_s
        x_a = holders.positions_m[grasps[0].holder][0]
        x_b = holders.positions_m[grasps[-1].holder][0]
        out["speed"] = (x_b - x_a) / (t_b - t_a)
        airborne = 0.0
        for f in traj.flights:
            a, b = max(f.release_time_s, t_a), min(f.end_time_s(traj.time_s[-1]), t_b)
            airborne += max(b - a, 0.0)
        out["flight_share"] = airborne / (t_b - t_a)
    return out


PROBE_GAPS_M = (1.3, 1.45, 1.6, 1.75, 1.9)
PROBE_RATES_DEG_S = (280.0, 300.0, 320.0, 340.0)


def probe():
    """Single flights: from a forward swing on holder 0 (holding arm at -30 deg, turning at
    280-340 deg/s, about 7-24 J relative to the holder; shoulders 180 / 90 deg) with
    ``gait="ricochetal"``, is the level holder 1.3-1.9 m away caught within 3 s?  Prints the
    count, the palm speeds, the flight times and the wall time per case."""
    params = physics.PrimateParams()
    caught, palm, air, wall, preds = 0, [], [], 0.0, 0
    for gap in PROBE_GAPS_M:
        for rate in PROBE_RATES_DEG_S:
            holders = physics.HolderLayout(((0.0, 0.0), (gap, 0.0), (gap + 1.0, 0.0)))
            ctrl = RicochetController(params, holders, MidLevelParams(gait="ricochetal"))
            sim = physics.Simulator(params, holders, start=physics.StartState(
                theta_h_deg=-30.0, shoulder_deg=(180.0, 90.0), theta_h_rate_deg_s=rate))
            t0 = time.perf_counter()
            traj = sim.run(ctrl, 3.0, sample_dt_s=0.01,
                           stop=lambda s: any(e.type == "grasp" for e in s.events))
            wall += time.perf_counter() - t0
            preds += ctrl.predictions
            g = traj.grasp_events()
            if g:
                caught += 1
                palm.append(g[0].palm_speed_m_s)
                air.append(g[0].time_s - traj.flights[0].release_time_s)
    n = len(PROBE_GAPS_M) * len(PROBE_RATES_DEG_S)
    print(f"probe: {caught}/{n} single flights caught within 3 s (gaps {PROBE_GAPS_M[0]}-{PROBE_GAPS_M[-1]} m, "
          f"start rates {PROBE_RATES_DEG_S[0]:.0f}-{PROBE_RATES_DEG_S[-1]:.0f} deg/s); palm {_stat(palm)} m/s; "
          f"airborne {min(air, default=float('nan')):.2f}-{max(air, default=float('nan')):.2f} s; "
          f"{preds} predictions, wall {wall / n:.1f} s per case", flush=True)


def _stat(v):
    return (f"median {np.median(v):.2f}, max {np.max(v):.2f}") if len(v) else "none"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=BENCH_ROWS)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--holders", type=int, default=HOLDERS)
    ap.add_argument("--max-s", type=float, default=120.0, help="simulated time per row at most")
    ap.add_argument("--probe", action="store_true", help="also the single-flight probe (about 1.5 min)")
    args = ap.parse_args(argv if argv is not None else [])
    if args.probe:
        probe()
    rng = np.random.default_rng(args.seed)
    params = physics.PrimateParams()
    rows = []
    for i in range(args.rows):
        holders, spacing, angles = random_row(rng, args.holders)
        r = run_row(holders, args.max_s)
        rows.append(r)
        end = ("crossed" if r["success"] else
               "fell" if r["fall"] else
               f"stopped: {r['failure']['reason']}" if r["failure"] else "timed out")
        print(f"row {i:2d}: spacing {spacing.min():.2f}-{spacing.max():.2f} m, steps "
              f"{angles.min():+.0f}..{angles.max():+.0f} deg: {r['reached']}/{args.holders - 1} holders, "
              f"{end} at {r['sim_s']:.1f} s; speed {r.get('speed', float('nan')):.2f} m/s, "
              f"flight {100 * r.get('flight_share', float('nan')):.0f} %, wall {r['wall_s']:.1f} s "
              f"({100 * r['predict_s'] / max(r['wall_s'], 1e-9):.0f} % predicting)", flush=True)
    crossed = sum(r["success"] for r in rows)
    speeds = [r["speed"] for r in rows if "speed" in r]
    shares = [r["flight_share"] for r in rows if "flight_share" in r]
    palm = [v for r in rows for v in r["palm"]]
    loss = [v for r in rows for v in r["loss"]]
    reached = sum(r["reached"] for r in rows)
    wall = sum(r["wall_s"] for r in rows)
    print(f"rows crossed: {crossed}/{len(rows)} (acceptance 36/40; seed {args.seed}, {args.holders} holders); "
          f"holders reached {reached}/{len(rows) * (args.holders - 1)}; falls {sum(bool(r['fall']) for r in rows)}")
    print(f"forward speed (first to last catch): median {np.median(speeds) if speeds else float('nan'):.2f} m/s "
          f"(target 1.5-2.5); time in flight: median {100 * np.median(shares) if shares else float('nan'):.0f} %")
    print(f"palm speed per catch: {_stat(palm)} m/s; energy lost per catch: {_stat(loss)} J")
    peak = max(r["peak_speed"] for r in rows)
    q_lo, q_hi = min(r["q_min"] for r in rows), max(r["q_max"] for r in rows)
    print(f"peak joint speed {peak:.1f} rad/s (cap {params.max_joint_speed_rad_s:g}: "
          f"{'held' if peak <= params.max_joint_speed_rad_s else 'EXCEEDED'}); shoulders {q_lo:.1f}..{q_hi:.1f} deg "
          f"(range {params.shoulder_min_deg:g}..{params.shoulder_max_deg:g})")
    print(f"traverse wall time per holder reached: {wall / max(reached, 1):.2f} s (target <= 1 s); "
          f"{100 * sum(r['predict_s'] for r in rows) / max(wall, 1e-9):.0f} % of it predicting")
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
