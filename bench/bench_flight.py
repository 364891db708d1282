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
comes on top) and the share of it spent predicting.  How flights chain: the seconds per
holder from catch to catch (from the second holder on), the energy just after each catch in
flight (relative to the holder caught), and of the releases that follow a catch in flight, how
many came within 1 and 2 forward swings of it (1: let go in the first forward swing).

The issue's acceptance is 36 of 40 rows; ``--rows`` takes fewer (the bench prints how many it
ran).  Run: ``nice .venv/bin/python bench/bench_flight.py [--rows 40] [--seed 12]
[--max-s 120] [--probe] [--chain] [--gait-rows] [--flight NAME=VALUE]`` (or ``make bench``: 4 rows, to keep the
suite's time bounded).  One process.  ``--probe`` first runs single flights from a swing over
level gaps of 1.3-1.9 m; ``--chain`` flat rows of 6 holders 1.3-1.9 m apart from a swing
(chaining without the pumping from rest, about 3 min); ``--gait-rows`` bench/bench_gait.py's
eight 1.2 m rows with ``gait="auto"`` and ``"ricochetal"`` (``--rows 0`` skips the random rows).

Why a row stops where it does: ``bench/diag_flight.py --row N`` runs the same row and prints,
per forward swing on each flight holder, the energy against the release target, the
over-the-top brake and the predictions made with the reason each was refused.

Measured (seed 12, ``--rows 4``, the ``make bench`` figure): with the fixed release target
22/44 holders, no row crossed, every row timed out (three of them on a rising holder whose
target the pump could not reach under the over-the-top brake, without a prediction); with
the target adapted to the pump's ceiling and the settle after an unfold (FlightParams
``adapt_to_ceiling``, ``settle_after_unfold``) 32/44, no row crossed, peak joint speed
13.0 rad/s (``--rows 10``: 71/110 holders and 2/10 rows crossed, against 45/110 and 0/10;
peak 13.4 rad/s, palm at the catch median 1.24, max 1.89 m/s); the rows still time out,
now on the pumping: from rest about 20-25 forward swings (40-47 s of the 120 s) to the first
release, and 10+ swings after a catch that arrives with the trunk folded.  With the flight
pump's lean against the up-swings (``FlightParams.pump_up_lean_deg``, 60 deg): 36/44 holders,
2/4 rows crossed, peak 13.0 rad/s; ``--rows 10``: 102/110 holders, 8/10 rows, palm median 1.27,
max 1.89 m/s, 0.38 m/s forward.  With the whirl brake as well (``MidLevelParams.whirl_theta_deg``;
row 3 had whirled over holder 4 for 90 s): 43/44 holders, 3/4 rows; ``--rows 10``: 109/110,
9/10 rows, palm median 1.31, max 1.89 m/s, 0.35 m/s forward, 3.1 s of wall time per holder.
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

if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import physics  # noqa: E402
from bench_gait import MAX_DURATION_S as GAIT_ROW_MAX_S, PATTERNS, TORQUE_LIMITS_NM, offsets  # noqa: E402
from physics.canopy import MAX_STEP_DEG, SPACING_M, canopy_points  # noqa: E402
from physics.midlevel import MidLevelParams  # noqa: E402
from physics.ricochet import FlightParams, RicochetController  # noqa: E402
from physics.traverse import row_of_holders, run_traverse  # noqa: E402

HOLDERS = 12
SEED = 12
BENCH_ROWS = 4  # make bench


def random_row(rng: np.random.Generator, holders: int = HOLDERS):
    pts, spacing, angles = canopy_points(rng, holders, SPACING_M, MAX_STEP_DEG)
    return physics.HolderLayout(tuple(pts)), spacing, angles


def chain_figures(ctrl, traj):
    """How flights chain: per holder flown to after a catch in flight, the forward swings from
    that catch to the release (1: let go in the first forward swing after the catch) and the
    time from the catch to the next catch; the energy (relative to the new holder) just after
    each catch in flight."""
    catches = {f.catch_holder: f.catch_time_s for f in traj.flights if f.catch_time_s is not None}
    swings, dts = [], []
    for sw in ctrl.swings:
        frm = sw["from_holder"]
        if sw.get("flight") and frm in catches and sw.get("release_s") is not None:
            swings.append(sw["forward_swings"])
            if sw.get("grasp_s") is not None:
                dts.append(sw["grasp_s"] - catches[frm])
    return {"chain_swings": swings, "catch_to_catch_s": dts,
            "energy_after_catch_j": list(ctrl.catch_energy_j)}


#: FlightParams overrides for every run (``--flight NAME=VALUE``)
FLIGHT_OVERRIDES = {}


def overrides(items, defaults) -> dict:
    """``NAME=VALUE`` items (``--flight``, ``--mid``) as the fields of the dataclass instance
    ``defaults`` they override: a bool from 1 / true, an int or a float by the default's type,
    ``None`` as None."""
    out = {}
    for item in items:
        name, value = item.split("=", 1)
        default = getattr(defaults, name)
        out[name] = (None if value in ("None", "none") else value in ("1", "true", "True")
                     if isinstance(default, bool) else int(value) if isinstance(default, int)
                     else float(value))
    return out


def run_row(holders, max_s: float, gait: str = "auto", params=None, start=None):
    params = params or physics.PrimateParams()
    mid = MidLevelParams(gait=gait)
    ctrl = RicochetController(params, holders, mid, flight=FlightParams(**FLIGHT_OVERRIDES))
    t0 = time.perf_counter()
    traj, st = run_traverse(params, holders, start, mid, max_duration_s=max_s, controller=ctrl,
                            raise_on_unreachable=False, settle_s=0.2)
    wall = time.perf_counter() - t0
    grasps = traj.grasp_events()
    out = {"success": st["success"], "reached": len(st["holders_reached"]), "wall_s": wall,
           "predict_s": ctrl.prediction_s, "fall": st["fall"], "failure": st["failure"],
           "later_s": st["seconds_per_holder"], **chain_figures(ctrl, traj),
           "grasp_s": [g.time_s for g in grasps], "flights": len(traj.flights),
           "palm": [g.palm_speed_m_s for g in grasps], "loss": [g.kinetic_energy_lost_j for g in grasps],
           "peak_speed": float(np.abs(traj.qvel[:, 3:5]).max()),
           "q_min": float(np.degrees(traj.qpos[:, 3:5].min())), "q_max": float(np.degrees(traj.qpos[:, 3:5].max())),
           "sim_s": float(traj.time_s[-1])}
    if len(grasps) >= 2:
        t_a, t_b = grasps[0].time_s, grasps[-1].time_s
        out["speed"] = st["forward_speed_m_s"]  # (physics.traverse.pace_stats)
        airborne = 0.0
        for f in traj.flights:
            a, b = max(f.release_time_s, t_a), min(f.end_time_s(traj.time_s[-1]), t_b)
            airborne += max(b - a, 0.0)
        out["flight_share"] = airborne / (t_b - t_a)
    return out


CHAIN_GAPS_M = (1.3, 1.45, 1.6, 1.75, 1.9)
CHAIN_RATES_DEG_S = (290.0, 320.0)
CHAIN_HOLDERS = 6
CHAIN_S = 20.0


def chain_probe():
    """Chaining from a swing: flat rows of 6 holders 1.3-1.9 m apart, from a forward swing on
    holder 0 (holding arm at -30 deg, turning at 290 / 320 deg/s; shoulders 180 / 90 deg),
    ``gait="ricochetal"``, 20 s of simulated time each: holders reached, the releases after a
    catch in flight within 1 / 2 forward swings of it, catch-to-catch times."""
    rows = []
    for gap in CHAIN_GAPS_M:
        for rate in CHAIN_RATES_DEG_S:
            holders = physics.HolderLayout(tuple((i * gap, 0.0) for i in range(CHAIN_HOLDERS)))
            start = physics.StartState(theta_h_deg=-30.0, shoulder_deg=(180.0, 90.0), theta_h_rate_deg_s=rate)
            r = run_row(holders, CHAIN_S, gait="ricochetal", start=start)
            rows.append(r)
            print(f"chain {gap:.2f} m, {rate:.0f} deg/s: {r['reached']}/{CHAIN_HOLDERS - 1} holders in "
                  f"{r['sim_s']:.1f} s, catches at {', '.join(f'{t:.2f}' for t in r['grasp_s'])} s; "
                  f"peak joint speed {r['peak_speed']:.1f} rad/s; {_chain_line([r])}", flush=True)
    later = [v for r in rows for v in r["later_s"]]
    print(f"chain probe: holders reached {sum(r['reached'] for r in rows)}/{len(rows) * (CHAIN_HOLDERS - 1)}; "
          f"catch to catch {_stat(later)} s; peak joint speed {max(r['peak_speed'] for r in rows):.1f} rad/s; "
          f"{_chain_line(rows)}", flush=True)
    return rows


def gait_rows():
    """bench/bench_gait.py's rows of 10 holders 1.2 m apart (flat, alternating +-15 deg, random
    +-15 deg, +15 deg staircase; torque limit 40 and 20 N m; the contact gaits cross none of
    them) with ``gait="auto"`` and ``"ricochetal"``, from hanging at rest, 80 s each."""
    for gait in ("auto", "ricochetal"):
        rows = []
        for lim in TORQUE_LIMITS_NM:
            for pat in PATTERNS:
                holders = row_of_holders(10, 1.2, offsets(pat, 9))
                r = run_row(holders, GAIT_ROW_MAX_S, gait=gait, params=physics.PrimateParams(torque_limit_nm=lim))
                rows.append(r)
                print(f"1.2 m {pat:>6} {lim:.0f} N m {gait}: {r['reached']}/9 holders, "
                      f"{'crossed' if r['success'] else 'not crossed'} at {r['sim_s']:.1f} s; "
                      f"flights {r['flights']}; peak joint speed {r['peak_speed']:.1f} rad/s; "
                      f"wall {r['wall_s']:.1f} s", flush=True)
        later = [v for r in rows for v in r["later_s"]]
        print(f"1.2 m rows, {gait}: crossed {sum(r['success'] for r in rows)}/{len(rows)}, holders "
              f"{sum(r['reached'] for r in rows)}/{9 * len(rows)}; catch to catch {_stat(later)} s", flush=True)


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
            ctrl = RicochetController(params, holders, MidLevelParams(gait="ricochetal"),
                                      flight=FlightParams(**FLIGHT_OVERRIDES))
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


def _chain_line(rows):
    """Flights after a catch in flight released within 1 / 2 forward swings of the catch, and
    the median catch-to-catch time of those flights."""
    sw = [x for r in rows for x in r["chain_swings"]]
    dt = [x for r in rows for x in r["catch_to_catch_s"]]
    return (f"releases after a catch in flight {len(sw)}: within 1 forward swing {sum(x <= 1 for x in sw)}, "
            f"within 2 {sum(x <= 2 for x in sw)}; catch to catch median "
            f"{np.median(dt) if dt else float('nan'):.2f} s")


def _stat(v):
    return (f"median {np.median(v):.2f}, max {np.max(v):.2f}") if len(v) else "none"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=BENCH_ROWS)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--holders", type=int, default=HOLDERS)
    ap.add_argument("--max-s", type=float, default=120.0, help="simulated time per row at most")
    ap.add_argument("--probe", action="store_true", help="also the single-flight probe (about 1.5 min)")
    ap.add_argument("--chain", action="store_true", help="also the chaining probe (flat rows from a swing)")
    ap.add_argument("--gait-rows", action="store_true", help="also bench_gait's 1.2 m rows with flight")
    ap.add_argument("--flight", action="append", default=[], metavar="NAME=VALUE",
                    help="a FlightParams field for every run (repeatable)")
    args = ap.parse_args(argv if argv is not None else [])
    FLIGHT_OVERRIDES.update(overrides(args.flight, FlightParams()))
    if args.probe:
        probe()
    if args.chain:
        chain_probe()
    if args.gait_rows:
        gait_rows()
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
              f"({100 * r['predict_s'] / max(r['wall_s'], 1e-9):.0f} % predicting); {_chain_line([r])}",
              flush=True)
    if not rows:
        return rows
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
    later = [v for r in rows for v in r["later_s"]]
    after = [v for r in rows for v in r["energy_after_catch_j"]]
    print(f"seconds per holder (catch to catch, from the 2nd holder): {_stat(later)}; energy just after a "
          f"catch in flight (relative to the holder caught): {_stat(after)} J")
    print(f"chaining: {_chain_line(rows)}")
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
