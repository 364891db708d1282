"""The high level's ending after its last grasp: the limp ending (torques eased to zero over
0.3 s) against the controlled one (keys tracking the mid-level controller's hang,
physics/optimise/hang.py), on the same committed keys.

    PYTHONPATH=. python bench/bench_hang.py [--scene single|row3|demo] [--save keys.npz | --load keys.npz]
        [--extra-s 2.0]

Solves the scene once (``single``: the paper's single swing, the test suite's solve settings;
``row3``: two holders ahead, warm start "previous"; ``demo``: bench_optimise's demo row, six
holders 0.9 m apart) unless ``--load`` gives saved committed keys;
then, for each ending, verifies from the start as :func:`physics.optimise.optimise` does and prints
:func:`physics.optimise.hang_report` after the last grasp (the released arm's peak speed, the
energy the shoulder stops took, the time near a stop, the peak torque) over ``hang_s`` and, with
``--extra-s``, over that much longer (the last key held).

Measured (2026-12-17, seed 0; over hang_s = 0.6 s after the last grasp; the keys' peak torque
after it; ``--load`` of the saved committed keys, a second each):

=======  ==========  ===============  ===============  ================  =========
scene    ending      free arm peak    stop energy      near stop (3 deg)  peak torque
=======  ==========  ===============  ===============  ================  =========
single   limp (old)  15.53 rad/s      0.90 J           0.164 s           2.3 N m
single   controlled  12.40 rad/s      0.00 J           0                 25.5 N m
row3     limp (old)  19.50 rad/s      12.56 J          0.072 s           7.4 N m
row3     controlled  12.53 rad/s      0.00 J           0                 40.0 N m
demo     limp (old)  15.95 rad/s      2.61 J           0.252 s           4.9 N m
demo     controlled  12.04 rad/s      0.00 J           0                 27.6 N m
=======  ==========  ===============  ===============  ================  =========

(cap 15 rad/s, limit 40 N m; the controlled ending adds 8 keys per shoulder).  Beyond hang_s
the curve holds its last key: 2 s further, single 0.84 J at the stops (limp 5.7 J), row3
0.07 J (limp 14.4 J), demo 0.00 J (limp 7.9 J).  (demo: all five holders, solved in 455 s at
load 3-4.)
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

import physics
from physics import optimise as op
from physics.optimise.search import _ending


def scene(name: str):
    s = op.single_swing_setup()
    if name == "single":
        return s.params, s.holders, s.start, op.OptimiserConfig(max_forward_swings=1, time_budget_s=80.0), None
    if name == "demo":  # bench_optimise's demo row
        holders = physics.HolderLayout(tuple((0.9 * i, 0.0) for i in range(6)))
        return s.params, holders, s.start, op.OptimiserConfig(time_budget_s=1500.0), "previous"
    holders = physics.HolderLayout(((0.0, 0.0), (0.9, 0.0), (1.8, 0.0)), start_hand="L")
    return s.params, holders, s.start, op.OptimiserConfig(time_budget_s=400.0), "previous"


def committed_of(keys: op.TorqueKeys) -> op.TorqueKeys:
    """The keys up to the last grasp (the HANG keys of the ending dropped)."""
    n = len(keys.states)
    while n > 1 and keys.states[n - 1] == "HANG":
        n -= 1
    return op.TorqueKeys(keys.times_s[:n].copy(), keys.values_nm[:n].copy(), list(keys.states[:n]))


def main(argv=None) -> None:
    """``argv``: the options (None, as ``make bench``'s bench/run.py calls it: the defaults)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", choices=("single", "row3", "demo"), default="single")
    ap.add_argument("--save")
    ap.add_argument("--load")
    ap.add_argument("--extra-s", type=float, default=0.0)
    a = ap.parse_args(argv if argv is not None else [])
    params, holders, start, cfg, warm = scene(a.scene)
    settings = physics.SimSettings()
    if a.load:
        z = np.load(a.load)
        committed = op.TorqueKeys(z["times_s"], z["values_nm"], [str(x) for x in z["states"]])
    else:
        t0 = time.perf_counter()
        r = op.optimise(params, holders, start=start, config=cfg, warm_start=warm, seed=0, nthread=2)
        print(f"solve {time.perf_counter() - t0:.1f} s, success {r.success} {r.message}")
        committed = committed_of(r.keys)
        if a.save:
            np.savez(a.save, times_s=committed.times_s, values_nm=committed.values_nm,
                     states=np.array(committed.states))
    t_last = float(committed.times_s[-1])
    for label, hc in (("limp (old)", False), ("controlled", True)):
        final = _ending(params, holders, settings, start, committed, op.OptimiserConfig(hang_control=hc))
        for extra in sorted({0.0, a.extra_s}):
            dur = t_last + cfg.hang_s + extra
            traj = physics.Simulator(params, holders, settings, start).run(
                final.sampled(0.0, dur, settings.timestep_s), dur)
            rep = op.hang_report(traj, cfg.joint_limit_margin_deg)
            n_tail = int(np.sum(final.times_s > t_last + 1e-9))
            print(f"{label:>12} +{cfg.hang_s + extra:.1f} s  grasps {traj.holders_reached()}  tail keys {n_tail}  "
                  + json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rep.items()}))


if __name__ == "__main__":
    main(sys.argv[1:])
