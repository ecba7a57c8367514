"""``SharedPolicyVecEnv.step`` rate under random actions (the VecEnv that ``formation-env train --algo ppo`` uses).

    python benchmarks/bench_vec_env.py [--n-envs 8] [--steps 2000] [--repeats 3] [--scenario paper-triangle]

``--n-envs`` copies of the parallel env, every robot a slot (8 copies x 3 robots = 24 slots, as in
``formation_apps/configs/ppo.yaml``); actions drawn beforehand from a seeded generator, finished copies reset
alone (resets included), a warm-up before the clock starts; prints the best and mean of ``--repeats``
runs in VecEnv steps, env steps (one step of one copy) and slot steps (SB3's timesteps) per second.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines.vec_env import SharedPolicyVecEnv
from formation_env import parallel_env


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenario", default="paper-triangle")
    args = parser.parse_args(argv)
    for name in ("n_envs", "steps", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')}: expected a positive integer, got {getattr(args, name)}")
    venv = SharedPolicyVecEnv(lambda: parallel_env(scenario=args.scenario), n_envs=args.n_envs)
    venv.seed(0)
    venv.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, venv.num_envs, 4)).astype(np.float32)
    for a in actions[: min(200, args.steps)]:  # warm-up: numba compiles or loads its cache
        venv.step(a)
    rates = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        for a in actions:
            venv.step(a)
        rates.append(args.steps / (time.perf_counter() - start))
    best, mean = max(rates), float(np.mean(rates))
    per_step = {"VecEnv steps": 1, "env steps": args.n_envs, "slot steps": venv.num_envs}
    print(f"SharedPolicyVecEnv, {args.n_envs} copies x {venv.num_envs // args.n_envs} robots, {args.steps} steps:")
    for label, k in per_step.items():
        print(f"  {label}/s: best {k * best:,.0f}, mean {k * mean:,.0f}")


if __name__ == "__main__":
    main()
