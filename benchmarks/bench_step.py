"""Single-env steps per second with random actions: formation_env against MPE2, in one run.

    python benchmarks/bench_step.py [--steps 20000] [--repeats 3] [--out runs/bench_step.json]

Both envs get the same treatment: 3 agents, continuous actions drawn beforehand from a seeded
generator (so sampling is not timed), a reset whenever the episode ends, a warm-up before the
clock starts, and the best of ``--repeats`` runs. MPE2 is optional (``pip install mpe2``, part of
the ``dev`` extra). Also prints the batched core's throughput (many copies in one array), the
figure VMAS reports.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np


def steps_per_second(env, steps: int, repeats: int, seed: int = 0) -> float:
    """Best-of-``repeats`` env.step rate of a PettingZoo parallel env under random actions."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    spaces = [env.action_space(a) for a in agents]
    pool = [{a: rng.uniform(sp.low, sp.high).astype(sp.dtype) for a, sp in zip(agents, spaces)} for _ in range(1000)]
    best = 0.0
    for rep in range(repeats + 1):  # the first pass is the warm-up
        n = steps if rep else min(steps, 2000)
        start = time.perf_counter()
        for k in range(n):
            if not env.agents:
                env.reset()
            env.step(pool[k % len(pool)])
        rate = n / (time.perf_counter() - start)
        if rep:
            best = max(best, rate)
    return best


def batched_steps_per_second(batch: int, steps: int) -> float:
    """Env-steps/s of the core simulator stepping ``batch`` copies at once."""
    from formation_env.core.sim import FormationSim
    from formation_env.scenarios import make_config

    sim = FormationSim(make_config(), batch=batch)
    rng = np.random.default_rng(0)
    sim.reset([sim.initial_state(rng) for _ in range(batch)])
    actions = rng.uniform(-1.0, 1.0, (8, batch, sim.n, 4))
    sim.step(actions[0])
    start = time.perf_counter()
    for k in range(steps):
        sim.step(actions[k % 8])
    return batch * steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="timed steps per repeat")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats (best is kept)")
    parser.add_argument("--out", type=Path, default=None, help="write the figures to this JSON file")
    args = parser.parse_args()

    import formation_env
    from apps.records import write_json

    results: dict[str, float | str] = {"python": platform.python_version(), "machine": platform.machine()}
    results["formation_env"] = steps_per_second(formation_env.parallel_env(), args.steps, args.repeats)
    try:
        from mpe2 import simple_formation_v1
    except ImportError:
        print("mpe2 is not installed (pip install mpe2): skipping the side-by-side figure")
    else:
        mpe = simple_formation_v1.parallel_env(N=3, continuous_actions=True)
        results["mpe2_simple_formation_v1"] = steps_per_second(mpe, args.steps, args.repeats)
        results["ratio"] = results["formation_env"] / results["mpe2_simple_formation_v1"]
    results["formation_env_batched_1000"] = batched_steps_per_second(1000, max(args.steps // 200, 20))

    print(f"{'env':38s} {'env-steps/s':>14s}")
    for key in ("formation_env", "mpe2_simple_formation_v1", "formation_env_batched_1000"):
        if key in results:
            print(f"{key:38s} {results[key]:14,.0f}")
    if "ratio" in results:
        print(f"ratio formation_env / mpe2: {results['ratio']:.1f}x (target: at least 10x)")
    if args.out:
        print(f"wrote {write_json(results, args.out)}")


if __name__ == "__main__":
    main()
