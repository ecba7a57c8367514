"""Per-robot NMPC update times (mean, median, p99, max) by horizon and solver, and the closed loop.

    python benchmarks/bench_nmpc.py [--steps 250] [--horizons 3 10 20] [--solvers gauss-newton ipopt]
                                    [--seeds 0] [--codegen on|off|both] [--repeats 1] [--out FILE]
    python benchmarks/bench_nmpc.py --scale [--robots 3 10 30 100] [--steps 250]
    python benchmarks/bench_nmpc.py --floor [--horizons 3] [--steps 250] [--repeats 5]
    python benchmarks/bench_nmpc.py --tolerances 1e-6/1e-6 1e-6/1e-4 1e-5/1e-3 [--horizons 3 10 20]

Each configuration runs the paper's experiment (3 robots) in closed loop for ``--steps`` control
periods from each seed; every update is counted (no warm-up is dropped: the start-up transient
is part of the tail). Update times are wall-clock around the solver calls, on one core. The closed
loop's real-time factor is simulated time over the wall time of the whole loop (env steps, policy
overhead, all robots' solves one after another, recording); "outside" is the share of that wall
time spent outside the solver calls.

``--codegen`` runs the Gauss-Newton SQP compiled to C (``on``, the default where a C compiler is
found: :mod:`controllers.nmpc.codegen`), evaluated by CasADi (``off``), or both, interleaved
configuration by configuration, ``--repeats`` times (so that a load that changes during the run
weighs on both alike).

``--scale`` runs teams of 3 to 100 robots (the zig-zag chain of ``default_formation``) on a circle
large enough for the chain (circumference 2.5x its length, radius at least 10 x the offsets) and
prints the per-robot closed-loop cost: loop wall time / (robots x steps).

``--tolerances`` runs the Gauss-Newton SQP with each pair of ``tol_pr``/``tol_du`` and prints its
iterations per update, the updates handed to IPOPT and the formation RMS after 10 s.

``--floor`` measures what the "outside" share cannot go below while the solves stay what they
are: the closed loop is run once, recording every robot's solve arguments and the team's actions,
then replayed ``--repeats`` times with a policy that only calls each robot's
``LocalProblem.solve`` on the recorded arguments (inputs written, solver chain timed as in the
controller, post-evaluation, read-back) and returns the recorded actions: env steps, recording
and the solve calls, none of the controller's other work (measurement, warm start, messages,
parameters, plan-to-action). It prints both loops' outside shares, repeat by repeat.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from controllers import DistributedNMPC
from controllers.nmpc.options import SqpOptions
from formation_apps.records import write_json
from formation_env import make_config, parallel_env
from formation_env.core.model.reference_paths import Circle
from formation_env.core.sim import compile_kernels
from formation_env.parallel import FormationParallelEnv
from formation_env.rollout import SETTLE_TIME, run_episode

TARGETS = (
    "targets: N=3 mean <= 0.3 ms, p99 <= 1 ms; N=10, 20 mean <= 1 ms, converged >= 99%; "
    "loop >= 100x real time, outside the solvers <= 20%; 100 robots within 1.5x of 3 per robot"
)


def measure(
    env: FormationParallelEnv, horizon: int, solver: str, seed: int, codegen: bool = True, **sqp: float
) -> dict:
    """One closed loop of ``env``: timing, convergence, hand-offs, failures and errors after 10 s
    (``sqp``: further :class:`SqpOptions`, e.g. ``tol_pr``, ``tol_du``)."""
    compile_kernels()  # before any clock starts
    policy = DistributedNMPC(env, horizon=horizon, solver=solver, sqp=SqpOptions(codegen=codegen, **sqp))
    start = time.perf_counter()
    ep = run_episode(env, policy, seed=seed)
    wall = time.perf_counter() - start
    times = np.concatenate([np.asarray(r.solve_ms) for r in policy.robots])
    stats = policy.stats
    n, steps = env.config.n_robots, len(ep.reward)
    k = min(int(round(SETTLE_TIME / env.config.dt)), steps)
    late = ep.metrics["formation_error"][k:] if k < steps else np.zeros(1)
    return {
        "horizon": horizon,
        "solver": solver if solver == "ipopt" else f"{solver}{'' if codegen else '/casadi'}",
        "seed": seed,
        "robots": n,
        "solve_ms_mean": float(times.mean()),
        "solve_ms_median": float(np.median(times)),
        "solve_ms_p99": float(np.percentile(times, 99)),
        "solve_ms_max": float(times.max()),
        "iterations_mean": float(np.mean([s["iterations"]["mean"] for s in stats.values()])),
        **sqp,
        "converged": float(np.mean([s["converged"] for s in stats.values()])),
        "failures": int(sum(s["failures"] for s in stats.values())),
        "rescues": int(sum(s["rescues"] for s in stats.values())),
        "solves": int(times.size),
        "real_time_factor": steps * env.config.dt / wall,
        "outside_solvers": 1.0 - float(times.sum()) / 1e3 / wall,
        "ms_per_robot_step": 1e3 * wall / (n * steps),
        "formation_error_rms_after_10s": float(np.sqrt(np.mean(late**2))),
        "formation_error_max_after_10s": float(late.max()),
    }


def floor(horizon: int, solver: str, seed: int, steps: int, repeats: int) -> list[dict]:
    """The controller's closed loop against its floor (see the module docstring), ``repeats`` pairs."""
    compile_kernels()
    env = parallel_env(max_steps=steps)
    policy = DistributedNMPC(env, horizon=horizon, solver=solver)
    calls: list[tuple] = []  # (problem, arguments) of every solve, in order
    for problem in {id(r.problem): r.problem for r in policy.robots}.values():
        solve = problem.solve

        def spy(*args, _solve=solve, _problem=problem):
            calls.append((_problem, args))
            return _solve(*args)

        problem.solve = spy
    actions, bounds = [], [0]  # the team's actions per step; calls[bounds[k] : bounds[k + 1]] are step k's solves

    class Recorded:
        def reset(self, seed=None):
            policy.reset(seed)

        def act(self, obs):
            actions.append(policy.act(obs))
            bounds.append(len(calls))
            return actions[-1]

    run_episode(env, Recorded(), seed=seed)
    for problem, _ in calls:
        problem.__dict__.pop("solve", None)  # the class's solve again

    class Floor:
        def reset(self, seed=None):
            self.k, self.seconds = 0, 0.0

        def act(self, obs):
            for problem, args in calls[bounds[self.k] : bounds[self.k + 1]]:
                self.seconds += problem.solve(*args).seconds
            self.k += 1
            return actions[self.k - 1]

    rows = []
    for _ in range(repeats):  # interleaved: the controller, then its floor
        row = {}
        for name, make in (
            ("controller", lambda: DistributedNMPC(env, horizon=horizon, solver=solver)),
            ("floor", Floor),
        ):
            p = make()
            start = time.perf_counter()
            run_episode(env, p, seed=seed)
            wall = time.perf_counter() - start
            solves = sum(sum(r.solve_ms) for r in p.robots) / 1e3 if name == "controller" else p.seconds
            row[name] = {"outside_solvers": 1.0 - solves / wall, "us_per_step_outside": 1e6 * (wall - solves) / steps}
        rows.append(row)
    return rows


def scale_env(n_robots: int, steps: int) -> FormationParallelEnv:
    """``n_robots`` in the zig-zag chain on a circle that fits it (offsets far from its centre)."""
    chain = 0.4 * (n_robots - 1)
    radius = max(10 * 0.4, 2.5 * chain / (2 * np.pi))
    return FormationParallelEnv(config=make_config(n_robots=n_robots, path=Circle(radius), max_steps=steps))


def _table(rows: list[dict], key: str) -> None:
    print(
        f"{key:>19s} {'N':>3s} {'mean':>7s} {'median':>7s} {'p99':>7s} {'max':>7s} {'conv %':>7s} "
        f"{'rescues':>7s} {'fails':>6s} {'x real':>7s} {'outside':>8s} {'ms/robot/step':>14s}"
    )
    for r in rows:
        print(
            f"{r[key]!s:>19s} {r['horizon']:3d} {r['solve_ms_mean']:7.3f} {r['solve_ms_median']:7.3f} "
            f"{r['solve_ms_p99']:7.3f} {r['solve_ms_max']:7.2f} {100 * r['converged']:7.2f} {r['rescues']:7d} "
            f"{r['failures']:6d} {r['real_time_factor']:7.1f} {100 * r['outside_solvers']:7.1f}% "
            f"{r['ms_per_robot_step']:14.3f}",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=250)
    parser.add_argument("--horizons", type=int, nargs="+", default=[3, 10, 20])
    parser.add_argument("--solvers", nargs="+", default=["gauss-newton", "ipopt"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--scale", action="store_true", help="team sizes instead of horizons")
    parser.add_argument("--robots", type=int, nargs="+", default=[3, 10, 30, 100])
    parser.add_argument("--floor", action="store_true", help="the closed loop against its floor (solve calls only)")
    parser.add_argument(
        "--repeats", type=int, default=None, help="loop pairs of --floor (5), else runs of each row (1)"
    )
    parser.add_argument("--codegen", choices=("on", "off", "both"), default="on", help="the SQP compiled to C or not")
    parser.add_argument(
        "--tolerances",
        nargs="+",
        default=None,
        metavar="TOL_PR/TOL_DU",
        help="the Gauss-Newton SQP's tolerances instead of the solvers: iterations, hand-offs and errors per pair",
    )
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    rows = []
    if args.tolerances:
        print(f"{'tol_pr/tol_du':>14s} {'H':>3s} {'SQP it':>7s} {'to IPOPT':>8s} {'formation RMS [m]':>18s}")
        for pair in args.tolerances:
            tol_pr, tol_du = (float(v) for v in pair.split("/"))
            for horizon in args.horizons:
                r = measure(
                    parallel_env(max_steps=args.steps),
                    horizon,
                    "gauss-newton",
                    args.seeds[0],
                    True,
                    tol_pr=tol_pr,
                    tol_du=tol_du,
                )
                rows.append(r)
                print(
                    f"{pair:>14s} {horizon:3d} {r['iterations_mean']:7.2f} {r['rescues']:8d} "
                    f"{r['formation_error_rms_after_10s']:18.3g}",
                    flush=True,
                )
    elif args.floor:
        rows = floor(args.horizons[0], args.solvers[0], args.seeds[0], args.steps, args.repeats or 5)
        for r in rows:
            c, f = r["controller"], r["floor"]
            print(
                f"controller {100 * c['outside_solvers']:5.1f}% outside ({c['us_per_step_outside']:6.1f} us/step), "
                f"floor {100 * f['outside_solvers']:5.1f}% ({f['us_per_step_outside']:6.1f} us/step)",
                flush=True,
            )
    elif args.scale:
        for n in args.robots:
            rows.append(measure(scale_env(n, args.steps), args.horizons[0], args.solvers[0], args.seeds[0]))
        _table(rows, "robots")
        base = rows[0]["ms_per_robot_step"]
        print(
            "per-robot cost relative to the first row: "
            + ", ".join(f"{r['robots']}: {r['ms_per_robot_step'] / base:.2f}x" for r in rows)
        )
    else:
        codegen = {"on": (True,), "off": (False,), "both": (False, True)}[args.codegen]
        for _ in range(args.repeats or 1):
            for solver in args.solvers:
                for horizon in args.horizons:
                    for seed in args.seeds:
                        for on in codegen if solver == "gauss-newton" else (True,):
                            rows.append(measure(parallel_env(max_steps=args.steps), horizon, solver, seed, on))
        _table(rows, "solver")
    print("update times in ms per robot; " + TARGETS)
    if args.out:
        print(f"wrote {write_json(rows, args.out)}")


if __name__ == "__main__":
    main()
