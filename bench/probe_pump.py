"""How fast the pump brings the body from rest to the release energy on one flight holder.

Hangs at rest under holder 0 of a two-holder row (gap ``--gap`` m, rising ``--rise`` m; the
ricochetal gait flies to holder 1) and prints, per forward swing, the highest energy reached
(relative to the held holder) against the release target, until the first forward swing whose
energy reaches the release window's gate (target - energy_slack_j), or ``--max-s``.
Predictions are off (``release_max_theta_deg`` below the minimum), so only the pump is measured.
Run: ``nice .venv/bin/python bench/probe_pump.py [--gap 1.8] [--rise 0.3] [--flight NAME=VALUE]
[--mid NAME=VALUE]``.

Measured (1.9 m flat gap, target 12.5 J): the mid level's lean toward the swing in every quarter
swing 23 forward swings (43.7 s, 2.2 J per swing); against the swing in the up-swings only
(``FlightParams.pump_up_lean_deg``) 11 / 9 / 8 / 7 swings with 30 / 45 / 60 / 90 degrees (8:
13.4 s, 7.7 J per swing), peak joint speed 12.5 rad/s; 1.8 m rising 0.3 m (target 29 J) 8
swings with the default 60 degrees.
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
if str(HERE.parent) not in sys.path:
    sys.path.insert(0, str(HERE.parent))

import physics  # noqa: E402
from bench_flight import overrides  # noqa: E402
from physics.midlevel import MidLevelParams  # noqa: E402
from physics.ricochet import FlightParams, RicochetController  # noqa: E402


def probe(gap_m=1.8, rise_m=0.3, max_s=60.0, flight_over=None, mid_over=None, verbose=False):
    """Returns (forward swings to the gate or None, time s, per-swing peak energies, target, peak
    joint speed)."""
    params = physics.PrimateParams()
    holders = physics.HolderLayout(((0.0, 0.0), (gap_m, rise_m), (gap_m + 1.0, rise_m)))
    flight = FlightParams(**{"release_min_theta_deg": 170.0, "release_max_theta_deg": 171.0,
                             **(flight_over or {})})
    mid = MidLevelParams(gait="ricochetal", **(mid_over or {}))
    ctrl = RicochetController(params, holders, mid, flight=flight)
    sim = physics.Simulator(params, holders)
    peaks, cur = [], {"n": 0, "e": -math.inf, "fwd": False}
    out = {}

    def stop(s):
        if ctrl._cur is None:
            return False
        fwd = s.holding_hand and ctrl._prev_state in ("SFD", "SFU")
        if fwd:
            cur["e"] = max(cur["e"], ctrl.energy_j)
        if cur["fwd"] and not fwd and math.isfinite(cur["e"]):
            peaks.append(cur["e"])
            if verbose:
                print(f"  swing {len(peaks):2d} t={s.time_s:5.1f} s peak E {cur['e']:5.1f} J "
                      f"(target {ctrl.energy_target_j:5.1f})", flush=True)
            if cur["e"] >= ctrl.energy_target_j - flight.energy_slack_j:
                out["t"] = s.time_s
                return True
            cur["e"] = -math.inf
        cur["fwd"] = bool(fwd)
        return False

    traj = sim.run(ctrl, max_s, sample_dt_s=0.01, stop=stop)
    n = len(peaks) if "t" in out else None
    return n, out.get("t", float(traj.time_s[-1])), peaks, ctrl.energy_target_j, \
        float(np.abs(traj.qvel[:, 3:5]).max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gap", type=float, default=1.8)
    ap.add_argument("--rise", type=float, default=0.3)
    ap.add_argument("--max-s", type=float, default=60.0)
    ap.add_argument("--flight", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--mid", action="append", default=[], metavar="NAME=VALUE")
    args = ap.parse_args(argv)
    fo = overrides(args.flight, FlightParams())
    mo = overrides(args.mid, MidLevelParams())
    n, t, peaks, target, peak_qd = probe(args.gap, args.rise, args.max_s, fo, mo, verbose=True)
    gains = np.diff(peaks) if len(peaks) > 1 else np.array([math.nan])
    print(f"gap {args.gap} m rise {args.rise:+.2f} m {fo} {mo}: "
          f"{'gate reached in %d forward swings, %.1f s' % (n, t) if n else 'gate not reached in %.0f s' % t}; "
          f"target {target:.1f} J; mean gain {float(np.mean(gains)):.2f} J/swing; "
          f"peak joint speed {peak_qd:.1f} rad/s")


if __name__ == "__main__":
    main(sys.argv[1:])
