"""Why a flight holder is not let go for: per forward swing on it, the energy reached against
the release target and the brake, the predictions made, and why each was refused.

Runs one of bench_flight's random rows (the same seed and generator; row index ``--row``) with
the controller's prediction log (``RicochetController.debug``) and prints, for the holder
``--holder`` (default: the one the row stops at) or every flight holder (``--all``), one line
per forward swing on it:

* ``E`` the energy relative to the held holder (the controller's ``energy_j``): at the bottom
  of the forward swing, the highest within the release window's angles (forward, holding arm
  within ``release_min_theta_deg`` .. ``release_max_theta_deg``: what the window's energy gate
  reads) and the highest of the whole forward swing (the over-the-top brake's turn at the back
  of the swing whips the trunk and reads high for a moment); ``target`` the release target
  then; ``BRAKE`` whether the over-the-top brake fired in the forward swing (the energy above
  ``over_top_energy_j`` or the swing past ``over_top_theta_deg``);
* ``theta`` the highest holding-arm angle of the swing;
* ``pred`` the predictions of the swing: simulated, screened (the parabola screen: out of
  reach), and of the simulated ones the refusals by reason: ``miss`` (no catch; the closest
  palm distance of the best; of them, how many passed within the grasp tolerance faster than
  the grip's ``grasp_max_speed_m_s``, i.e. too fast to grip), ``palm`` (caught faster than ``catch_palm_speed_m_s``),
  ``shoulder`` (catching shoulder below ``catch_shoulder_min_deg``), ``joint`` (the impact
  leaves a shoulder faster than the catch's joint-speed cap); ``ok`` the accepted one.
  A refused catch may fail more than one rule: each is counted.

Then the totals per holder.  Run: ``nice .venv/bin/python bench/diag_flight.py --row 2
[--holder 2] [--seed 12] [--max-s 120] [--all] [--flight NAME=VALUE]``.
"""
from __future__ import annotations

import argparse
import math
import pathlib
import sys
from collections import Counter

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
for p in (str(HERE.parent), str(HERE)):
    if p not in sys.path:
        sys.path.insert(0, p)

import physics  # noqa: E402
from bench_flight import HOLDERS, SEED, overrides, random_row  # noqa: E402
from physics.midlevel import MidLevelParams  # noqa: E402
from physics.ricochet import FlightParams, RicochetController  # noqa: E402
from physics.swing_states import SBD, SFD, SFU  # noqa: E402
from physics.traverse import run_traverse  # noqa: E402


class DiagController(RicochetController):
    """Books per forward swing on a flight holder: the peak energy and swing angle, the target,
    the brake, and the predictions made in it (from ``self.debug``)."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.debug = []
        self.diag = []          # one dict per forward swing on a flight holder
        self._sw = None

    def _open(self, sim):
        self._sw = {"holder": int(self._target), "t0": float(sim.time_s), "e_max": -math.inf,
                    "theta_max": -math.inf, "e_win": -math.inf, "e_bottom": None, "target": self.energy_target_j, "brake": False,
                    "debug_from": len(self.debug), "released": False}

    def _close_swing(self):
        sw = self._sw
        if sw is None:
            return
        sw["preds"] = self.debug[sw["debug_from"]:]
        self.diag.append(sw)
        self._sw = None

    def __call__(self, t_s, sim):
        out = super().__call__(t_s, sim)
        if not sim.holding_hand or not self._fly or self._target is None:
            if self._sw is not None and not sim.holding_hand:
                self._sw["released"] = True
                self._close_swing()
            return out
        st = self._prev_state
        if st in (SFD, SFU):
            if self._sw is None or self._sw["holder"] != self._target:
                self._close_swing()
                self._open(sim)
            sw = self._sw
            sw["e_max"] = max(sw["e_max"], self.energy_j)
            sw["target"] = self.energy_target_j
            hand = sim.holding_hand
            ih = 3 if hand == "L" else 4
            th = math.degrees(math.pi - (math.pi - (float(sim.data.qpos[2]) + float(sim.data.qpos[ih]) + math.pi))
                              % (2 * math.pi))
            thd = float(sim.data.qvel[2]) + float(sim.data.qvel[ih])
            if sw["e_bottom"] is None and th >= 0.0 and thd > 0.0:
                sw["e_bottom"] = self.energy_j
            if thd > 0.0 and self.flight.release_min_theta_deg <= th <= self.flight.release_max_theta_deg:
                sw["e_win"] = max(sw["e_win"], self.energy_j)
            sw["theta_max"] = max(sw["theta_max"], th)
            if th > self.mid.over_top_theta_deg or -th > self.mid.over_top_theta_deg or self.energy_j > self.mid.over_top_energy_j:
                sw["brake"] = True  # the over-the-top brake (the mid level's _decide_mode)
        elif st == SBD and self._sw is not None:
            self._close_swing()
        return out


def classify(pred, flight: FlightParams, joint_cap: float, tol_m: float = 0.03):
    """The reasons a prediction was refused (empty: accepted)."""
    if "miss_m" in pred:
        if math.isinf(pred["miss_m"]):
            return ["screened"]
        # a palm that came within the grasp tolerance without a grasp passed too fast to grip
        return ["fastpass"] if pred["miss_m"] <= tol_m else ["miss"]
    why = []
    if pred["palm_speed_m_s"] > flight.catch_palm_speed_m_s:
        why.append("palm")
    if pred["catch_shoulder_deg"] < flight.catch_shoulder_min_deg:
        why.append("shoulder")
    if pred["joint_speed_rad_s"] > joint_cap:
        why.append("joint")
    return why


def swing_line(k, sw, flight, joint_cap, tol_m):
    c = Counter()
    best_miss = math.inf
    catches = []
    for _t, other, pred in sw["preds"]:
        why = classify(pred, flight, joint_cap, tol_m)
        for w in why or ["ok"]:
            c[w] += 1
        if "miss_m" in pred and math.isfinite(pred["miss_m"]):
            best_miss = min(best_miss, pred["miss_m"])
        if "palm_speed_m_s" in pred:
            catches.append((other, pred, why))
    sim_n = sum(1 for _t, _o, p in sw["preds"] if not ("miss_m" in p and math.isinf(p["miss_m"])))
    eb = sw["e_bottom"] if sw["e_bottom"] is not None else math.nan
    s = (f"  swing {k:2d} t={sw['t0']:6.1f} s: E bottom {eb:5.1f} / window {sw['e_win']:5.1f} / max "
         f"{sw['e_max']:5.1f} J, target {sw['target']:5.1f} J"
         f"{' BRAKE' if sw['brake'] else '      '} theta_max {sw['theta_max']:5.0f} deg; "
         f"pred {sim_n} simulated, {c['screened']} screened")
    if sim_n:
        s += (f"; miss {c['miss'] + c['fastpass']} (closest {best_miss:.3f} m; {c['fastpass']} passed "
              f"within the grasp tolerance too fast to grip), palm {c['palm']}, shoulder "
              f"{c['shoulder']}, joint {c['joint']}, ok {c['ok']}")
    if catches:
        # the refused catches' figures: palm speed, catching shoulder, impact joint speed
        best = min(catches, key=lambda x: x[1]["palm_speed_m_s"])
        o, p, why = best
        s += (f"; slowest catch (arm {o:.0f}): palm {p['palm_speed_m_s']:.2f} m/s, shoulder "
              f"{p['catch_shoulder_deg']:.0f} deg, joint {p['joint_speed_rad_s']:.1f} rad/s "
              f"[{','.join(why) or 'ok'}]")
    if sw["released"]:
        s += "  -> RELEASED"
    return s, c, sim_n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--row", type=int, default=2)
    ap.add_argument("--holder", type=int, default=None, help="the holder (target) to show; default the last tried")
    ap.add_argument("--all", action="store_true", help="every flight holder of the row")
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--max-s", type=float, default=120.0)
    ap.add_argument("--flight", action="append", default=[], metavar="NAME=VALUE")
    args = ap.parse_args(argv)
    over = overrides(args.flight, FlightParams())
    rng = np.random.default_rng(args.seed)
    for _ in range(args.row + 1):
        holders, spacing, angles = random_row(rng, HOLDERS)
    params = physics.PrimateParams()
    flight = FlightParams(**over)
    mid = MidLevelParams(gait="auto")
    ctrl = DiagController(params, holders, mid, flight=flight)
    traj, st = run_traverse(params, holders, None, mid, max_duration_s=args.max_s, controller=ctrl,
                            raise_on_unreachable=False, settle_s=0.2)
    ctrl._close_swing()
    reached = len(st["holders_reached"])
    end = ("crossed" if st["success"] else "fell" if st["fall"] else
           f"stopped: {st['failure']['reason']}" if st["failure"] else "timed out")
    print(f"row {args.row} (seed {args.seed}): gaps {', '.join(f'{g:.2f}' for g in spacing)} m; "
          f"steps {', '.join(f'{a:+.0f}' for a in angles)} deg")
    print(f"  {reached}/{HOLDERS - 1} holders, {end} at {float(traj.time_s[-1]):.1f} s; "
          f"peak joint speed {float(np.abs(traj.qvel[:, 3:5]).max()):.1f} rad/s; "
          f"{ctrl.predictions} predictions ({ctrl.predictions_screened} screened)")
    joint_cap = ctrl._catch_joint_speed()
    holders_shown = sorted({sw["holder"] for sw in ctrl.diag})
    if not args.all:
        h = args.holder if args.holder is not None else (ctrl.diag[-1]["holder"] if ctrl.diag else None)
        holders_shown = [h] if h is not None else []
    pos = np.asarray(holders.positions_m, dtype=float)
    for h in holders_shown:
        sws = [sw for sw in ctrl.diag if sw["holder"] == h]
        gap = float(np.hypot(*(pos[h] - pos[h - 1])))
        dz = float(pos[h][1] - pos[h - 1][1])
        print(f" holder {h} ({gap:.2f} m, dz {dz:+.2f} m; base target "
              f"{flight.release_energy_j(params, pos[h - 1], pos[h]):.1f} J, "
              f"brake {flight.over_top_energy_j:.0f} J): {len(sws)} forward swings")
        tot = Counter()
        tot_sim = 0
        in_window = 0
        for k, sw in enumerate(sws):
            line, c, n = swing_line(k, sw, flight, joint_cap, ctrl.settings.grasp_tolerance_m)
            tot += c
            tot_sim += n
            in_window += bool(sw["preds"])
            print(line)
        print(f" holder {h} totals: forward swings {len(sws)}, with predictions {in_window}, braked "
              f"{sum(sw['brake'] for sw in sws)}; predictions simulated {tot_sim}, screened "
              f"{tot['screened']}; refused: miss {tot['miss'] + tot['fastpass']} ({tot['fastpass']} too fast to "
              f"grip), palm {tot['palm']}, shoulder "
              f"{tot['shoulder']}, joint {tot['joint']}; accepted {tot['ok']}", flush=True)
    return ctrl, traj, st


if __name__ == "__main__":
    main(sys.argv[1:])
