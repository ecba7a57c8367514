"""Per-robot NMPC solve times (median, p95) by horizon and solver, and the closed loop's speed.

    python benchmarks/bench_nmpc.py [--steps 100] [--horizons 3 10 20] [--solvers gauss-newton ipopt] [--out FILE]

Each configuration runs the paper's experiment (3 robots) in closed loop for ``--steps`` control
periods; the first 5 solves of each robot are dropped (warm-up). Solve times are wall-clock around
the solver call, on one core. The closed loop's real-time factor is simulated time over wall time
of the whole loop (env steps, policy overhead and all robots' solves, one after another).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from apps.records import write_json
from controllers import DistributedNMPC
from formation_env import parallel_env
from formation_env.rollout import run_episode


def measure(horizon: int, solver: str, steps: int) -> dict:
    env = parallel_env(max_steps=steps)
    policy = DistributedNMPC(env, horizon=horizon, solver=solver)
    env.reset(seed=0)  # compile (or load) the env's kernels before the clock starts
    env.step({a: np.zeros(4, dtype=np.float32) for a in env.agents})
    start = time.perf_counter()
    ep = run_episode(env, policy, seed=0)
    wall = time.perf_counter() - start
    times = np.concatenate([np.asarray(r.solve_ms[5:]) for r in policy.robots])
    k = min(int(round(10.0 / env.config.dt)), len(ep.reward))
    return {
        "horizon": horizon,
        "solver": solver,
        "solve_ms_median": float(np.median(times)),
        "solve_ms_p95": float(np.percentile(times, 95)),
        "failures": int(sum(r.failures for r in policy.robots)),
        "rescues": int(sum(r.rescues for r in policy.robots)),
        "solves": int(sum(len(r.solve_ms) for r in policy.robots)),
        "real_time_factor": len(ep.reward) * env.config.dt / wall,
        "formation_error_max_after_10s": float(ep.metrics["formation_error"][k:].max()) if k < len(ep.reward) else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--horizons", type=int, nargs="+", default=[3, 10, 20])
    parser.add_argument("--solvers", nargs="+", default=["gauss-newton", "ipopt"])
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rows = []
    print(
        f"{'solver':12s} {'N':>3s} {'median ms':>10s} {'p95 ms':>8s} {'failures':>12s} {'rescues':>8s} {'x real time':>12s}"
    )
    for solver in args.solvers:
        for horizon in args.horizons:
            r = measure(horizon, solver, args.steps)
            rows.append(r)
            print(f"{solver:12s} {horizon:3d} {r['solve_ms_median']:10.2f} {r['solve_ms_p95']:8.2f} "
                  f"{r['failures']:5d}/{r['solves']:<6d} {r['rescues']:8d} {r['real_time_factor']:12.1f}", flush=True)  # fmt: skip
    print("targets: median <= 1 ms at N = 3; closed loop >= 20x real time (paper: ~120 ms per update)")
    if args.out:
        print(f"wrote {write_json(rows, args.out)}")


if __name__ == "__main__":
    main()
