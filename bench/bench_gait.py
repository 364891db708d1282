"""Sweep of the mid-level gait over rows of 10 holders (issue 11 acceptance figures).

Rows of 10 holders from rest with the mid level's defaults and the continuous gait
(``MidLevelParams(gait="continuous")``; ``--gait pumping`` for the default gait): spacing
0.8 / 0.9 / 1.0 / 1.2 m x (flat, alternating +-15 degree steps,
random +-15 degree steps (fixed seed), a staircase of +15 degree steps) x torque limit 40 and
20 N m: 32 rows.  Spacing is the distance between consecutive holders along the line joining
them.  Printed: rows crossed; the share of holders from the second on taken in one forward
swing; mean time per holder and forward speed per spacing (from the first grasp on); the palm
speed at the catches; the kinetic energy lost per catch as a share of the kinetic energy just
before it, against the siamang's collision fraction 0.20 +- 0.13 (Michilsens, D'Aout, Vereecke
& Aerts 2012, "One step beyond: different step-to-step transitions exist during continuous
contact brachiation in siamangs", Biology Open 1:411-421); shoulder range, joint-speed cap and
torque limit as held.  Then the wall time of a 20-holder row (0.9 m, flat).

Run: ``nice .venv/bin/python bench/bench_gait.py [--gait pumping] [--shoulder-max-deg 270]
[--quick] [--spacing 1.2 ...] [--set NAME=VALUE ...] [--sim NAME=VALUE ...] [--max-duration-s 80]
[--no-long-row]`` (or
``make bench``, the defaults).  ``--set``: a MidLevelParams field for every row; ``--sim``: a
SimSettings field (e.g. ``--sim grip_seat_s=0.15``, the grip seating); ``--spacing``: only the rows
of that spacing (repeatable); ``--max-duration-s``: the simulated time a row may take (80 s).
Two worker processes.
"""
from __future__ import annotations

import importlib
import math
import multiprocessing as mp
import pathlib
import sys
import time

import numpy as np
import mujoco

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics  # noqa: E402
import physics as P  # noqa: E402
from physics.midlevel import MidLevelController, MidLevelParams  # noqa: E402
from physics.traverse import row_of_holders, run_traverse  # noqa: E402

SPACINGS_M = (0.8, 0.9, 1.0, 1.2)
PATTERNS = ("flat", "alt15", "rand15", "up15")
TORQUE_LIMITS_NM = (40.0, 20.0)
HOLDERS = 10
SEED = 1
MAX_DURATION_S = 80.0
SIAMANG_COLLISION_FRACTION = 0.20  # Michilsens et al. 2012, 0.20 +- 0.13


def offsets(pattern: str, n: int = HOLDERS - 1):
    if pattern == "flat":
        return [0.0] * n
    if pattern == "alt15":
        return [15.0 if i % 2 == 0 else -15.0 for i in range(n)]
    if pattern == "rand15":
        rng = np.random.default_rng(SEED)
        return [float(x) for x in rng.choice([-15.0, 15.0], size=n)]
    if pattern == "up15":
        return [15.0] * n
    raise ValueError(pattern)


def run_case(case):
    """One row: (spacing_m, pattern, torque_limit_nm, gait, shoulder_max_deg[, overrides[,
    holders[, sim_overrides[, max_duration_s]]]]) -> a dict of figures; ``overrides`` a tuple of
    (MidLevelParams field, value), ``sim_overrides`` of (SimSettings field, value)."""
    spacing, pattern, limit, gait, shoulder_max = case[:5]
    overrides = dict(case[5]) if len(case) > 5 else {}
    count = case[6] if len(case) > 6 and case[6] else HOLDERS
    settings = P.SimSettings(**dict(case[7])) if len(case) > 7 else P.SimSettings()
    max_duration = case[8] if len(case) > 8 else MAX_DURATION_S
    params = P.PrimateParams(torque_limit_nm=limit, shoulder_max_deg=shoulder_max)
    holders = row_of_holders(count, spacing, offsets(pattern, count - 1))
    mid = MidLevelParams(gait=gait, **overrides)
    ctrl = MidLevelController(params, holders, mid, settings)
    ke_after = {}
    hook = ctrl.on_event

    def on_event(event, sim):
        if event.type == "grasp":
            # the impact has set the velocities; the mass matrix is that of the same pose
            mujoco.mj_energyVel(sim.model, sim.data)
            ke_after[event.holder] = float(sim.data.energy[1])
        hook(event, sim)

    ctrl.on_event = on_event
    t0 = time.perf_counter()
    traj, st = run_traverse(params, holders, None, mid, settings, max_duration_s=max_duration,
                            sample_dt_s=0.01, raise_on_unreachable=False, controller=ctrl)
    wall = time.perf_counter() - t0
    grasps = traj.grasp_events()
    lo, hi = params.shoulder_range_rad
    return {
        "case": case, "success": st["success"], "wall_s": wall, "duration_s": st["duration_s"],
        "swings": [p["forward_swings"] for p in st["per_holder"] if p.get("grasp_s") is not None],
        "grasp_s": [e.time_s for e in grasps],
        "grasp_x_m": [float(holders.positions_m[e.holder][0]) for e in grasps],
        "palm_m_s": [e.palm_speed_m_s for e in grasps],
        "lost_j": [e.kinetic_energy_lost_j for e in grasps],
        "lost_share": [e.kinetic_energy_lost_j / (e.kinetic_energy_lost_j + ke_after[e.holder])
                       for e in grasps if e.kinetic_energy_lost_j + ke_after[e.holder] > 0],
        "q_min_deg": float(np.degrees(traj.qpos[:, 3:5].min())),
        "q_max_deg": float(np.degrees(traj.qpos[:, 3:5].max())),
        "range_deg": (math.degrees(lo), math.degrees(hi)),
        "peak_qd_rad_s": float(st["peak_joint_speed_rad_s"]),
        "cap_rad_s": mid.max_joint_speed_rad_s,
        "peak_torque_nm": float(np.abs(traj.torque_nm).max()),
        "limit_nm": limit,
        "failure": st["failure"],
        "reached": len(grasps),
        "stop_loss_j": max(0.0, -float(st["summary"]["energy_unaccounted_j"])),
        "flow_fallbacks": getattr(ctrl, "flow_fallbacks", 0),
        "grip_work_j": float(traj.grip_work_j[-1]),
        "unaccounted_j": float(st["summary"]["energy_unaccounted_j"]),
    }


def cases(gait: str, shoulder_max_deg: float, quick: bool = False, overrides=(), spacings=None,
          sim_overrides=(), max_duration_s=MAX_DURATION_S):
    spacings = spacings or ((0.9,) if quick else SPACINGS_M)
    return [(s, p, lim, gait, shoulder_max_deg, tuple(overrides), None, tuple(sim_overrides), max_duration_s)
            for lim in TORQUE_LIMITS_NM for s in spacings for p in PATTERNS]


def sweep(case_list, workers: int = 2):
    if workers <= 1:
        return [run_case(c) for c in case_list]
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    worker = importlib.import_module("bench_gait").run_case
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        return pool.map(worker, case_list, chunksize=1)


def _later(r):
    """(swings, intervals) from the second holder on: forward swings per holder and the time
    from one catch to the next."""
    return r["swings"][1:], list(np.diff(r["grasp_s"])), list(np.diff(r["grasp_x_m"]))


def report(results):
    print(f"{'spacing':>7} {'pattern':>7} {'N m':>4} {'ok':>3} {'held':>5} {'swings from the 2nd':>22} "
          f"{'s/holder':>8} {'palm max':>8} {'loss med':>8} {'q range deg':>13} {'qd max':>6} "
          f"{'tau max':>7} {'stop J':>6} {'wall s':>6}")
    for r in results:
        s, p, lim = r["case"][:3]
        sw, dt, _ = _later(r)
        print(f"{s:7.2f} {p:>7} {lim:4.0f} {('yes' if r['success'] else 'NO'):>3} "
              f"{r['reached']:>2}/{HOLDERS - 1:<2} {' '.join(str(x) for x in sw):>22} "
              f"{(np.mean(dt) if dt else float('nan')):8.2f} "
              f"{(max(r['palm_m_s']) if r['palm_m_s'] else float('nan')):8.2f} "
              f"{(np.median(r['lost_share']) if r['lost_share'] else float('nan')):8.2f} "
              f"{r['q_min_deg']:6.1f}..{r['q_max_deg']:5.1f} {r['peak_qd_rad_s']:6.2f} "
              f"{r['peak_torque_nm']:7.2f} {r['stop_loss_j']:6.2f} {r['wall_s']:6.1f}")
        if not r["success"] and r["failure"]:
            print(f"        stopped at holder {r['failure']['holder']}: {r['failure']['reason']}")


def summarise(results):
    crossed = sum(r["success"] for r in results)
    sw = [x for r in results for x in _later(r)[0]]
    one = sum(1 for x in sw if x == 1)
    print(f"rows crossed {crossed}/{len(results)}; holders from the 2nd on in one forward swing "
          f"{one}/{len(sw)} ({100.0 * one / max(len(sw), 1):.0f} %, issue 11 asks >= 95 %)")
    for s in sorted({r["case"][0] for r in results}):
        rows = [r for r in results if r["case"][0] == s]
        dts = [x for r in rows for x in _later(r)[1]]
        dxs = [x for r in rows for x in _later(r)[2]]
        one_s = [x for r in rows for x in _later(r)[0]]
        print(f"  {s:.1f} m: crossed {sum(r['success'] for r in rows)}/{len(rows)}, one swing "
              f"{sum(1 for x in one_s if x == 1)}/{len(one_s)}, mean time per holder "
              f"{np.mean(dts) if dts else float('nan'):.2f} s, forward speed "
              f"{(np.sum(dxs) / np.sum(dts)) if dts else float('nan'):.2f} m/s")
    palm = [x for r in results for x in r["palm_m_s"]]
    share = [x for r in results for x in r["lost_share"]]
    lost = [x for r in results for x in r["lost_j"]]
    print(f"catches: palm speed median {np.median(palm):.2f} max {max(palm):.2f} m/s (issue 11: at most 2); "
          f"energy lost median {np.median(lost):.2f} max {max(lost):.2f} J, as a share of the KE "
          f"before the catch median {np.median(share):.2f} max {max(share):.2f} "
          f"(siamang collision fraction {SIAMANG_COLLISION_FRACTION:.2f} +- 0.13, Michilsens et al. 2012)")
    lo = min(r["q_min_deg"] for r in results)
    hi = max(r["q_max_deg"] for r in results)
    rng = results[0]["range_deg"]
    over_cap = max(r["peak_qd_rad_s"] - r["cap_rad_s"] for r in results)
    over_tau = max(r["peak_torque_nm"] - r["limit_nm"] for r in results)
    print(f"held: shoulders {lo:.1f}..{hi:.1f} deg (range {rng[0]:.0f}..{rng[1]:.0f}; the stop is a "
          f"soft constraint); peak joint speed minus the commanded cap {over_cap:+.2f} rad/s "
          f"(cap {results[0]['cap_rad_s']:.0f}); peak torque minus the limit {over_tau:+.2f} N m")
    stop = [r["stop_loss_j"] for r in results]
    grip = [r["grip_work_j"] for r in results]
    if any(grip):
        print(f"grip seating: work of the moving grip anchors per row median {np.median(grip):.3f} J "
              f"(max {max(grip):.3f}; booked in the ledger, so the stops' figure below stays theirs)")
    print(f"energy taken by the shoulder stops per row median {np.median(stop):.2f} max {max(stop):.2f} J "
          f"(a bake warns above 0.05 J); rows with any: {sum(1 for x in stop if x > 0.05)}/{len(stop)}; "
          f"catches after which the flow was out of reach (pumped instead): "
          f"{sum(r['flow_fallbacks'] for r in results)}")


def time_long_row(gait: str, shoulder_max_deg: float, count: int = 20, overrides=()):
    """Wall time of a ``count``-holder mid-level row (0.9 m, flat), as the bake runs it
    (samples at 24 fps, every step's torque recorded for the curve fit)."""
    params = P.PrimateParams(shoulder_max_deg=shoulder_max_deg)
    c0 = time.process_time()
    t0 = time.perf_counter()
    traj, st = run_traverse(params, row_of_holders(count, 0.9), None,
                            MidLevelParams(gait=gait, **dict(overrides)),
                            max_duration_s=120.0, sample_dt_s=1.0 / 24.0, record_torques=True,
                            raise_on_unreachable=False)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    print(f"{count}-holder row (0.9 m flat, {gait}): {'crossed' if st['success'] else 'NOT crossed'}, "
          f"forward swings per later holder {st['forward_swings_later']}, {st['duration_s']:.1f} s "
          f"simulated in {wall:.2f} s wall, {cpu:.2f} s CPU (issue 11: at most 5 s; the wall time "
          f"grows with the machine's load)")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    gait = argv[argv.index("--gait") + 1] if "--gait" in argv else "continuous"
    smax = (float(argv[argv.index("--shoulder-max-deg") + 1]) if "--shoulder-max-deg" in argv
            else physics.PrimateParams().shoulder_max_deg)
    overrides = []
    for i, a in enumerate(argv):
        if a == "--set":  # --set NAME=VALUE: a MidLevelParams field for every row
            name, value = argv[i + 1].split("=", 1)
            kind = type(getattr(MidLevelParams(), name))
            overrides.append((name, kind(value) if kind is not bool else value in ("1", "true", "True")))
    sim_overrides = []
    for i, a in enumerate(argv):
        if a == "--sim":  # --sim NAME=VALUE: a SimSettings field for every row
            name, value = argv[i + 1].split("=", 1)
            kind = type(getattr(P.SimSettings(), name))
            sim_overrides.append((name, kind(value) if kind is not bool else value in ("1", "true", "True")))
    spacings = tuple(float(argv[i + 1]) for i, a in enumerate(argv) if a == "--spacing") or None
    max_duration = (float(argv[argv.index("--max-duration-s") + 1]) if "--max-duration-s" in argv
                    else MAX_DURATION_S)
    print(f"gait {gait}, shoulder range up to {smax:.0f} deg"
          + (f", {', '.join(f'{k}={v}' for k, v in overrides + sim_overrides)}"
             if overrides or sim_overrides else ""))
    t0 = time.perf_counter()
    results = sweep(cases(gait, smax, quick="--quick" in argv, overrides=overrides, spacings=spacings,
                          sim_overrides=sim_overrides, max_duration_s=max_duration), workers=2)
    report(results)
    summarise(results)
    print(f"sweep wall time {time.perf_counter() - t0:.1f} s")
    if "--no-long-row" not in argv:
        time_long_row(gait, smax, overrides=overrides)


if __name__ == "__main__":
    main()
