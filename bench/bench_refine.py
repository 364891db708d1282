"""Issue 9: edit robustness of the key-synchronous mid-level bake with the controller's hand-back
(physics/handback.py), beside today's plain open-loop replay of the same edited keys, measured
in the same run.

Rows of 6 holders (spacing and slope below), each baked key-synchronously from a swinging start;
then single-key edits (+-0.5, +-1, +-3 N m, a random key of a random shoulder after the first
grasp) and whole-swing edits (the keys between two grasps scaled by 0.8 and 1.2).  Each edit is
re-simulated twice from the key before it: with the hand-back (the animator's curves up to the key
after the edit, then the controller) and open loop to the end (the plain low-level replay).
Printed per edit size: the share of edits that keep every holder either way; for the hand-back
also the edited stretch's palm-path change (median, share >= 1 cm), whether the edited keys
hold exactly and the motion before the edit is bit-identical; per row the keys per shoulder per
second, whether the unedited curves replay the bake open loop with every grasp, and the wall
time of the bake and of the re-simulations (median).

Run: ``.venv/bin/python bench/bench_refine.py [edits_per_size]`` (default 0: each row gets half
the edit sizes, one edit each, so every size is tried on two rows; BENCH_REFINE_WORKERS worker
processes, default 2; BENCH_REFINE_JACOBIAN=fd measures the first version's shooting).
"""
from __future__ import annotations

import os
import pathlib
import sys
import time
from multiprocessing import Pool

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

#: (spacing m, slope deg) of the rows
ROWS = ((0.8, 0.0), (1.0, 0.0), (0.9, 15.0), (0.9, -15.0))
SIZES = ("+0.5", "-0.5", "+1", "-1", "+3", "-3", "x0.8", "x1.2")


def _row(spacing, slope):
    from physics.traverse import row_of_holders
    return row_of_holders(6, spacing, offsets_deg=(slope,) * 5, start_xz=(0.0, 2.0))


def _edit(curves, size, rng, t_first_grasp, grasps):
    """(edited curves, description): one edit of ``size`` after the first grasp."""
    from dataclasses import replace
    kt = curves[0].times_s
    if size.startswith("x"):
        f = float(size[1:])
        # a whole swing: the keys between two consecutive grasps
        i = int(rng.integers(0, len(grasps) - 1))
        sel = np.flatnonzero((kt > grasps[i] + 1e-9) & (kt < grasps[i + 1] - 1e-9))
        out = []
        for c in curves:
            v, lh, rh = c.values.copy(), c.left_handles.copy(), c.right_handles.copy()
            v[sel] *= f; lh[sel, 1] *= f; rh[sel, 1] *= f
            out.append(replace(c, values=v, left_handles=lh, right_handles=rh))
        return tuple(out), f"keys {sel[0]}..{sel[-1]} x{f}"
    dv = float(size)
    cand = np.flatnonzero((kt > t_first_grasp + 1e-9) & (np.arange(kt.size) < kt.size - 1))
    k = int(rng.choice(cand))
    j = int(rng.integers(0, 2))
    out = list(curves)
    out[j] = curves[j].with_key_value(k, float(np.float32(curves[j].values[k] + dv)))
    return tuple(out), f"{'LR'[j]} key {k} {dv:+g}"


def _one_row(args):
    spacing, slope, per_size, seed = args
    import physics
    from physics.curve_fit import keys_to_sampled_torque
    import physics.handback as handback
    from physics.handback import resimulate, run_keyed
    # BENCH_REFINE_JACOBIAN=fd: the first version's shooting (bit for bit), to compare with
    handback.SHOOT_JACOBIAN = os.environ.get("BENCH_REFINE_JACOBIAN", handback.SHOOT_JACOBIAN)
    params = physics.PrimateParams()
    holders = _row(spacing, slope)
    start = physics.StartState(theta_h_deg=-50.0, shoulder_deg=(180.0, 120.0))
    t0 = time.perf_counter()
    bake = run_keyed(params, holders, start, max_duration_s=40.0, settle_s=0.5)
    bake_s = time.perf_counter() - t0
    tr = bake.trajectory
    print(f"   {spacing:.1f} m {slope:+.0f} deg: baked {tr.time_s[-1]:.1f} s of motion in {bake_s:.0f} s, "
          f"holders {[e.holder for e in tr.grasp_events()]}, {bake.keys_per_second():.2f} keys/s", flush=True)
    grasps = [e.time_s for e in tr.grasp_events()]
    out = {"row": f"{spacing:.1f} m {slope:+.0f} deg", "bake_s": bake_s,
           "duration_s": float(tr.time_s[-1]), "keys_per_s": bake.keys_per_second(),
           "bake_holders": [e.holder for e in tr.grasp_events()], "edits": []}
    # the unedited curves, replayed open loop from the start
    dt = 0.002
    steps = np.arange(int(round(tr.time_s[-1] / dt)) + 1) * dt
    rp = physics.Simulator(params, holders, start=start).run(
        keys_to_sampled_torque(bake.curves, steps), float(tr.time_s[-1]), sample_dt_s=1 / 24)
    out["replay_holders"] = [e.holder for e in rp.grasp_events()]
    n = min(len(rp.time_s), len(tr.time_s))
    out["replay_palm_err_m"] = float(np.abs(rp.palm_pos_m[:n] - tr.palm_pos_m[:n]).max())
    if len(grasps) < 2 or bake.failure is not None:
        out["error"] = "bake did not cross the row"
        return out
    rng = np.random.default_rng(seed)
    sizes = SIZES if per_size > 0 else SIZES[seed % 2::2]  # (0: half the sizes per row)
    for size in sizes:
        for _ in range(max(per_size, 1)):
            edited, what = _edit(bake.curves, size, rng, grasps[0], grasps)
            t1 = time.perf_counter()
            hb = resimulate(bake, edited, params, holders, max_duration_s=tr.time_s[-1] + 20.0,
                            settle_s=0.5)
            hb_s = time.perf_counter() - t1
            ol = resimulate(bake, edited, params, holders, max_duration_s=tr.time_s[-1] + 20.0,
                            settle_s=0.5, handback=False)
            t_r = hb.info["resume_time_s"]
            # edited stretch: resume .. hand-back (or the end)
            t_h = hb.handback_time_s if hb.handback_time_s is not None else hb.trajectory.time_s[-1]
            ht = hb.trajectory
            i0 = int(np.searchsorted(tr.time_s, ht.time_s[0] - 1e-9))
            m = min(len(ht.time_s), len(tr.time_s) - i0)
            sel = ht.time_s[:m] <= t_h + 1e-9
            dpalm = np.linalg.norm(ht.palm_pos_m[:m][sel] - tr.palm_pos_m[i0:i0 + m][sel], axis=2).max() \
                if sel.any() else 0.0
            # the edited keys hold exactly (every key up to the hand-back)
            lim = hb.handback_key if hb.handback_key is not None else len(edited[0]) - 1
            hold = all(np.array_equal(e.values[:lim + 1], c.values[:lim + 1]) and
                       np.array_equal(e.left_handles[:lim + 1], c.left_handles[:lim + 1])
                       for e, c in zip(edited, hb.curves))
            out["edits"].append({
                "size": size, "what": what, "handback_all": _all_held_prefix(tr, ht, t_r, holders.count),
                "openloop_all": _all_held_prefix(tr, ol.trajectory, t_r, holders.count),
                "palm_change_m": float(dpalm), "keys_hold": bool(hold),
                "resim_s": hb_s, "stepped_in": hb.handback_time_s is not None,
                "closest": float(hb.info.get("closest_to_bake", float("inf"))),
                "coincide": hb.info.get("coincide_time_s") is not None,
            })
            e = out["edits"][-1]
            print(f"   {out['row']}: {e['what']:>22}  hand-back {'keeps' if e['handback_all'] else 'LOSES'} the row, "
                  f"open loop {'keeps' if e['openloop_all'] else 'loses'}; palm change "
                  f"{100 * e['palm_change_m']:.1f} cm; keys hold {e['keys_hold']}; {hb_s:.1f} s", flush=True)
    return out


def _all_held_prefix(bake_traj, resim_traj, t_r, n_holders):
    # (a catch at the resume time itself happened before the resume)
    got = {e.holder for e in bake_traj.events if e.type == "grasp" and e.time_s <= t_r + 1e-9}
    got |= {e.holder for e in resim_traj.events if e.type == "grasp"}
    return all(h in got for h in range(1, n_holders))


def main(per_size: int = 0):
    t0 = time.perf_counter()
    jobs = [(s, a, per_size, 1000 + i) for i, (s, a) in enumerate(ROWS)]
    workers = int(os.environ.get("BENCH_REFINE_WORKERS", "2"))
    with Pool(workers) as pool:
        rows = pool.map(_one_row, jobs)
    print(f"{'row':>14} {'bake s':>7} {'motion s':>8} {'keys/s':>6} {'bake holders':>14} "
          f"{'unedited replay':>16}")
    for r in rows:
        print(f"{r['row']:>14} {r['bake_s']:7.1f} {r['duration_s']:8.1f} {r['keys_per_s']:6.2f} "
              f"{str(r['bake_holders']):>14} {str(r['replay_holders']):>16} "
              f"(palm {100 * r['replay_palm_err_m']:.1e} cm) {r.get('error', '')}")
    edits = [e for r in rows for e in r["edits"]]
    print(f"{'edit':>6} {'n':>3} {'hand-back keeps all':>20} {'open loop keeps all':>20} "
          f"{'palm change med cm':>18} {'>=1 cm':>7} {'keys hold':>9} {'resim s med':>11}")
    for size in SIZES:
        es = [e for e in edits if e["size"] == size]
        if not es:
            continue
        hb = np.mean([e["handback_all"] for e in es])
        ol = np.mean([e["openloop_all"] for e in es])
        pc = np.median([e["palm_change_m"] for e in es]) * 100
        big = np.mean([e["palm_change_m"] >= 0.01 for e in es])
        hold = np.mean([e["keys_hold"] for e in es])
        rs = np.median([e["resim_s"] for e in es])
        print(f"{size:>6} {len(es):3d} {100 * hb:19.0f}% {100 * ol:19.0f}% {pc:18.2f} "
              f"{100 * big:6.0f}% {100 * hold:8.0f}% {rs:11.2f}")
    if edits:
        print(f"all edits: hand-back keeps every holder in "
              f"{100 * np.mean([e['handback_all'] for e in edits]):.0f}%, open loop in "
              f"{100 * np.mean([e['openloop_all'] for e in edits]):.0f}% ({len(edits)} edits); "
              f"re-simulation median {np.median([e['resim_s'] for e in edits]):.2f} s")
        # could the rest be the bake's?  after the hand-back, the re-simulated state at a key
        # against the bake's at the same step (qpos, qvel; the controller's memory besides)
        cl = np.array([e["closest"] for e in edits])
        print(f"after the hand-back the state coincided with the bake's (<= 1e-9, same memory) in "
              f"{sum(e['coincide'] for e in edits)} of {len(edits)} edits; closest approach at a key "
              f"median {np.median(cl):.1e}, min {cl.min():.1e} (rad, rad/s, m)")
    print(f"({time.perf_counter() - t0:.0f} s wall, {workers} processes)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 0)
