"""High-level controller (physics/optimise/): candidate evaluations per second with 1 and 2
threads (native mujoco.rollout), and the wall time to the first grasping solution in the
single-swing setup (physics.optimise.single_swing_setup).

``BENCH_OPTIMISE_ROW=0,1,2,3,4`` adds the demo row (6 holders 0.9 m apart) for those seeds at the
default time budget (``BENCH_OPTIMISE_BUDGET_S`` to change it): holders grasped, optimisation
seconds per holder, and the forward swings per transition (the paper's SFD runs classified from
the optimised motion), with the share taken in one forward swing (issue 11: at least 80 %)."""
import multiprocessing
import os
import statistics
import sys
import time

import numpy as np

import physics
from physics import batch_eval as be
from physics import optimise as op
from physics.swing_states import SFD, segment_trajectory

CANDIDATES = 32          # one batch = 2 CMA-ES generations of 16
STEPS = 400              # 0.8 s of swing at 2 ms (a typical state interval plus horizon)
REPEATS = 15          # paired repeats; 5 left the median ratio +-0.07 between runs on a shared VM


def _candidates(rng):
    """Smooth random torque curves (4 keys per shoulder over 0.8 s, within +-15 N m)."""
    dt = physics.SimSettings().timestep_s
    t = np.arange(STEPS) * dt
    key_t = np.linspace(0.0, STEPS * dt, 5)
    vals = rng.uniform(-15.0, 15.0, (CANDIDATES, 5, 2))
    vals[:, 0] = 0.0
    return op.eval_keys(key_t, vals, t)


def evals_per_second():
    setup = op.single_swing_setup()
    sim = physics.Simulator(setup.params, setup.holders, start=setup.start)
    snap = be.snapshot(sim)
    u = _candidates(np.random.default_rng(0))
    evs = {k: be.BatchEvaluator(sim.model, k) for k in (1, 2)}
    rates = {1: [], 2: []}
    cores = {1: [], 2: []}
    ratios = []
    try:
        for ev in evs.values():
            ev.run(snap, u[:4])  # warm up
        for _ in range(REPEATS):  # paired, interleaved: the machine's load hits both alike
            pair = {}
            for k, ev in evs.items():
                t0, c0 = time.perf_counter(), time.process_time()
                ev.run(snap, u)
                wall = time.perf_counter() - t0
                pair[k] = CANDIDATES / wall
                rates[k].append(pair[k])
                cores[k].append((time.process_time() - c0) / wall)  # cores this process got
            ratios.append(pair[2] / pair[1])
    finally:
        for ev in evs.values():
            ev.close()
    return ({k: statistics.median(v) for k, v in rates.items()}, statistics.median(ratios),
            {k: statistics.median(v) for k, v in cores.items()})


def _one_thread_worker(seconds, out):
    setup = op.single_swing_setup()
    sim = physics.Simulator(setup.params, setup.holders, start=setup.start)
    snap = be.snapshot(sim)
    u = _candidates(np.random.default_rng(0))
    with be.BatchEvaluator(sim.model, 1) as ev:
        ev.run(snap, u[:4])
        t0, done = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds:
            ev.run(snap, u)
            done += CANDIDATES
        out.put(done / (time.perf_counter() - t0))


def machine_ceiling(seconds=3.0):
    """The machine's own 2-core scaling: one single-thread evaluator process alone, then two at
    once (no shared pool, no shared memory).  Their summed rate over the lone one is the most a
    2-thread rollout can reach here (noisy neighbours and shared caches included)."""
    ctx = multiprocessing.get_context("spawn")
    rates = []
    for n in (1, 2):
        q = ctx.Queue()
        procs = [ctx.Process(target=_one_thread_worker, args=(seconds, q)) for _ in range(n)]
        for p in procs:
            p.start()
        got = [q.get() for _ in procs]
        for p in procs:
            p.join()
        rates.append(sum(got))
    return rates[0], rates[1]


def main():
    rates, ratio, cores = evals_per_second()
    ncpu = os.cpu_count()
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    print(f"optimiser candidate evaluations ({CANDIDATES} candidates x {STEPS} RK4 steps, median of "
          f"{REPEATS}; {ncpu} cores, load average {load:.1f}):")
    print(f"  1 thread : {rates[1]:7.1f} evals/s  ({rates[1] * STEPS:9.0f} steps/s), CPU cores used {cores[1]:.2f}")
    print(f"  2 threads: {rates[2]:7.1f} evals/s  ({rates[2] * STEPS:9.0f} steps/s), CPU cores used {cores[2]:.2f}")
    print(f"  speed-up 2 vs 1 threads: {ratio:.2f}x (paired median; target >= 1.7x on 2 idle cores; "
          f"the 2-thread run got {cores[2]:.2f} cores of CPU time per wall second)")
    alone, two = machine_ceiling()
    print(f"  machine ceiling: two separate 1-thread processes at once {two:.1f} evals/s vs one alone "
          f"{alone:.1f} = {two / alone:.2f}x (what 2 threads could reach on this machine now)")
    setup = op.single_swing_setup()
    fs = physics.Simulator(setup.params, setup.holders, start=setup.start).run(None, 4.0)
    print(f"single-swing setup: {setup.description}")
    print(f"  free swing: min D_gt {np.nanmin(fs.d_gt_m):.3f} m, grasps {len(fs.grasp_events())}")
    seeds = [int(a) for a in os.environ.get("BENCH_OPTIMISE_SEEDS", "0").split(",")]
    for seed in seeds:
        r = op.optimise(setup.params, setup.holders, start=setup.start, seed=seed, nthread=2)
        first = r.first_grasp_wall_time_s
        g = r.grasps[0] if r.grasps else None
        print(f"  seed {seed}: success {r.success}, wall time to first grasping solution "
              f"{'-' if first is None else f'{first:.1f} s'}, total {r.wall_time_s:.1f} s, "
              f"{r.evaluations} evaluations"
              + (f", grasp at t={g.time_s:.3f} s, palm {g.palm_speed_m_s:.2f} m/s" if g else f" ({r.message})"))
    if os.environ.get("BENCH_OPTIMISE_ROW"):
        row_seeds = [int(a) for a in os.environ["BENCH_OPTIMISE_ROW"].split(",")]
        holders = physics.HolderLayout(tuple((0.9 * i, 0.0) for i in range(6)))
        budget = float(os.environ.get("BENCH_OPTIMISE_BUDGET_S", op.OptimiserConfig().time_budget_s))
        cfg = op.OptimiserConfig(time_budget_s=budget)
        print(f"demo row: 6 holders 0.9 m apart, gibbon body, start as the single-swing setup, "
              f"warm start: the previous swing's curve, budget {budget:.0f} s "
              f"(BENCH_OPTIMISE_BUDGET_S; the default is the sidebar's)")
        one, transitions = 0, 0
        for seed in row_seeds:
            r = op.optimise(setup.params, holders, start=setup.start, config=cfg, seed=seed, nthread=2,
                            warm_start="previous")
            swings = forward_swings_per_transition(r)
            one += sum(1 for n in swings if n == 1)
            transitions += len(swings)
            per = r.wall_time_s / len(r.grasps) if r.grasps else float("nan")
            print(f"  seed {seed}: success {r.success}, holders grasped {[e.holder for e in r.grasps]}, "
                  f"{r.wall_time_s:.0f} s ({per:.0f} s of optimisation per holder; goal <= 5 s), "
                  f"{r.evaluations} evaluations, {r.backtracks} backtracks, forward swings per "
                  f"transition {swings}, constraints feasible {r.constraints.get('feasible')}"
                  + (f" ({r.message})" if r.message else ""), flush=True)
        if transitions:
            print(f"  one forward swing per holder in {one} of {transitions} transitions "
                  f"({100.0 * one / transitions:.0f} %; issue 11 asks at least 80 %)")
    sys.stdout.flush()


def forward_swings_per_transition(result) -> list:
    """Forward swings (runs of the paper's SFD state, classified from the optimised motion) from
    the start, or a grasp, up to each next grasp."""
    traj = result.trajectory
    if traj is None or not result.grasps:
        return []
    sfd_starts = [iv.start_s for iv in segment_trajectory(traj) if iv.state == SFD]
    edges = [0.0] + [g.time_s for g in result.grasps]
    return [sum(1 for t in sfd_starts if a <= t < b) for a, b in zip(edges[:-1], edges[1:])]


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    main()
