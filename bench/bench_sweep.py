"""Sweep of the mid-level controller over rows of holders (issue 4 acceptance figures).

Rows of 6 holders from rest, spacing 0.8 / 0.9 / 1.0 m (1.2 m as a stretch), flat, alternating
+-15 degree offsets between consecutive holders, random +-15 degree offsets (fixed seed: -15 +15
+15 +15 -15) and a staircase of +15 degree steps (not for the stretch),
at the default torque limit (40 N m) and at 20 N m.  Spacing is the distance between
consecutive holders along the line joining them.  The paper's mid level: the pumping gait (the
default gait is the continuous one since 2026-12-17; bench/bench_gait.py sweeps it).

Run: ``.venv/bin/python bench/bench_sweep.py`` (or ``make bench``).  Two worker processes.
"""
from __future__ import annotations

import importlib
import multiprocessing as mp
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics as P  # noqa: E402
from physics.midlevel import MidLevelParams  # noqa: E402
from physics.traverse import row_of_holders, run_traverse  # noqa: E402

SPACINGS_M = (0.8, 0.9, 1.0)
STRETCH_SPACINGS_M = (1.2,)
TORQUE_LIMITS_NM = (40.0, 20.0)
PATTERNS = ("flat", "alt15", "rand15", "up15")
STRETCH_PATTERNS = ("flat", "alt15", "rand15")
SEED = 1  # random signs -15 +15 +15 +15 -15
HOLDERS = 6
MAX_DURATION_S = 150.0

# acceptance targets (issue 4)
MAX_FIRST_SWINGS = 20
MAX_LATER_SWINGS = 7
MAX_PALM_M_S = 2.0
MAX_KE_LOST_J = 5.0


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
    spacing, pattern, limit = case[:3]
    overrides = case[3] if len(case) > 3 else {}
    params = P.PrimateParams(torque_limit_nm=limit)
    holders = row_of_holders(HOLDERS, spacing, offsets(pattern))
    t0 = time.perf_counter()
    mid = MidLevelParams(**{"gait": "pumping", **overrides})
    traj, st = run_traverse(params, holders, None, mid, max_duration_s=MAX_DURATION_S,
                            sample_dt_s=0.01, raise_on_unreachable=False)
    st = {k: v for k, v in st.items() if k not in ("intervals",)}
    st["wall_s"] = time.perf_counter() - t0
    st["case"] = case
    st["joint_speed_limit_rad_s"] = params.max_joint_speed_rad_s
    return st


def cases(stretch: bool = True):
    out = [(s, p, lim) for lim in TORQUE_LIMITS_NM for s in SPACINGS_M for p in PATTERNS]
    if stretch:
        out += [(s, p, lim) for lim in TORQUE_LIMITS_NM for s in STRETCH_SPACINGS_M for p in STRETCH_PATTERNS]
    return out


def sweep(case_list, workers: int = 2):
    if workers <= 1:
        return [run_case(c) for c in case_list]
    # the workers need run_case importable by name (bench/run.py loads this file without
    # registering it as a module)
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    worker = importlib.import_module("bench_sweep").run_case
    ctx = mp.get_context("spawn")
    with ctx.Pool(workers) as pool:
        return pool.map(worker, case_list, chunksize=1)


def _fmt_list(values, fmt="{:.2f}"):
    return "[" + " ".join(fmt.format(v) for v in values) + "]"


def report(results):
    print(f"{'spacing':>7} {'pattern':>7} {'N m':>4} {'ok':>3} {'first':>5} {'later':>14} "
          f"{'palm max':>8} {'KE lost max':>11} {'peak qd':>7} {'sim s':>6} {'wall s':>6}")
    rows = []
    for st in results:
        s, p, lim = st["case"][:3]
        later = st["forward_swings_later"]
        palm = st["palm_speeds_m_s"]
        ke = st["kinetic_energy_lost_j"]
        meets = (st["success"] and (st["forward_swings_first"] or 99) <= MAX_FIRST_SWINGS
                 and all(x <= MAX_LATER_SWINGS for x in later)
                 and all(v < MAX_PALM_M_S for v in palm) and all(v < MAX_KE_LOST_J for v in ke)
                 and st["peak_joint_speed_rad_s"] <= st["joint_speed_limit_rad_s"])
        rows.append((st, meets))
        print(f"{s:7.2f} {p:>7} {lim:4.0f} {('yes' if st['success'] else 'NO'):>3} "
              f"{str(st['forward_swings_first']):>5} {_fmt_list(later, '{:d}'):>14} "
              f"{(max(palm) if palm else float('nan')):8.2f} {(max(ke) if ke else float('nan')):11.2f} "
              f"{st['peak_joint_speed_rad_s']:7.2f} {st['duration_s']:6.1f} {st['wall_s']:6.1f}"
              f"{'' if meets else '  (misses a target)'}")
        if not st["success"]:
            for ph in st["per_holder"]:
                if ph.get("grasp_s") is None:
                    md = ph.get("min_d_gt_m")
                    print(f"        failed at holder {ph['holder']}: smallest D_gt "
                          f"{md if md is None else round(md, 3)} m; "
                          f"{ph.get('failure') or 'time limit'}")
                    break
    return rows


def summarise(rows, label):
    sel = [(st, m) for st, m in rows]
    if not sel:
        return
    ok = sum(1 for st, _ in sel if st["success"])
    meets = sum(1 for _, m in sel if m)
    first = [st["forward_swings_first"] for st, _ in sel if st["forward_swings_first"] is not None]
    later = [x for st, _ in sel for x in st["forward_swings_later"]]
    palm = [x for st, _ in sel for x in st["palm_speeds_m_s"]]
    ke = [x for st, _ in sel for x in st["kinetic_energy_lost_j"]]
    peak = max(st["peak_joint_speed_rad_s"] for st, _ in sel)
    print(f"{label}: crossed {ok}/{len(sel)}, all targets met {meets}/{len(sel)}; "
          f"forward swings to first grasp {min(first) if first else '-'}-{max(first) if first else '-'}; "
          f"per later holder mean {np.mean(later) if later else float('nan'):.2f} max {max(later) if later else '-'}; "
          f"palm speed median {np.median(palm) if palm else float('nan'):.2f} max {max(palm) if palm else float('nan'):.2f} m/s; "
          f"KE lost median {np.median(ke) if ke else float('nan'):.2f} max {max(ke) if ke else float('nan'):.2f} J; "
          f"peak joint speed {peak:.2f} rad/s")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    stretch = "--no-stretch" not in argv
    t0 = time.perf_counter()
    results = sweep(cases(stretch), workers=2)
    rows = report(results)
    main_rows = [(st, m) for st, m in rows if st["case"][0] in SPACINGS_M]
    summarise(main_rows, "0.8-1.0 m, 40 and 20 N m")
    for lim in TORQUE_LIMITS_NM:
        summarise([(st, m) for st, m in main_rows if st["case"][2] == lim], f"  {lim:.0f} N m")
    stretch_rows = [(st, m) for st, m in rows if st["case"][0] in STRETCH_SPACINGS_M]
    if stretch_rows:
        summarise(stretch_rows, "stretch 1.2 m")
    print(f"sweep wall time {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
