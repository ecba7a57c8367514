"""Steps per second with random actions: formation_env against MPE2 (single env) and VMAS (1,000 envs), in one run.

    python benchmarks/bench_step.py [--steps 20000] [--repeats 3] [--envs 1000] [--threads N] [--vmas-threads 1]
                                    [--out runs/bench_step.json]

Single env: both envs get the same treatment: 3 agents, continuous actions drawn beforehand from a
seeded generator (so sampling is not timed), a reset whenever the episode ends, a warm-up before the
clock starts, and ``--repeats`` timed runs of ``--steps`` steps each, in alternation so that both see
the same machine load, each timed run after a few untimed steps of its own; best and mean of the
runs, and of the ratios of the runs side by side. MPE2 is optional (``pip install mpe2``, part of
the ``dev`` extra; ``simple_formation_v2`` in mpe2 1.2, ``simple_formation_v1`` before).

Batched: ``--envs`` copies of the paper scenario through ``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")`` (autoresets included) against VMAS's ``navigation`` with 3
agents and as many envs on CPU with ``--vmas-threads`` torch threads (default one; ``pip install -e
".[bench]"``), timed in alternation so that both see the same machine load, each timed run after a
few untimed steps of its own; best and mean of ``--repeats``. Ours runs on ``--threads`` threads (default ``NUMBA_NUM_THREADS``, see
:mod:`formation_env.core.runtime.threads`).
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np


def single_stepper(env, seed: int = 0) -> Callable[[int], float]:
    """``run(n)``: the env.step rate of ``n`` steps of a PettingZoo parallel env under random actions.

    The actions are drawn here, beforehand, from a seeded generator; the env resets whenever its
    episode ends, and one call carries on from the state the last one left.
    """
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    agents = list(env.possible_agents)
    spaces = [env.action_space(a) for a in agents]
    pool = [{a: rng.uniform(sp.low, sp.high).astype(sp.dtype) for a, sp in zip(agents, spaces)} for _ in range(1000)]

    def run(n: int) -> float:
        start = time.perf_counter()
        for k in range(n):
            if not env.agents:
                env.reset()
            env.step(pool[k % len(pool)])
        return n / (time.perf_counter() - start)

    return run


def single_rates(envs: dict[str, Any], steps: int, repeats: int) -> dict[str, list[float]]:
    """Env-steps/s of each single env of ``envs`` (name: env), ``repeats`` timed runs each, alternating."""
    runs = {name: single_stepper(env) for name, env in envs.items()}
    for run in runs.values():  # the warm-up (compiled code loaded, caches filled)
        run(min(steps, 2000))
    rates: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(repeats):  # each timed run right after a short warm-up of its own (the other env ran in between)
        for name, run in runs.items():
            run(20)
            rates[name].append(run(steps))
    return rates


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


def vector_rates(n_envs: int, steps: int, repeats: int, vmas_threads: int = 1) -> dict[str, list[float]]:
    """Env-steps/s of ``make_vec`` (n_envs copies) and of VMAS navigation (n_envs envs), alternating."""
    import gymnasium as gym

    import formation_env

    envs = gym.make_vec(formation_env.ENV_ID, num_envs=n_envs, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    ours_pool = rng.uniform(-1.0, 1.0, (8, *envs.action_space.shape)).astype(np.float32)

    def ours(n: int) -> float:
        start = time.perf_counter()
        for k in range(n):
            envs.step(ours_pool[k % 8])
        return n_envs * n / (time.perf_counter() - start)

    runs: dict[str, list[float]] = {"ours": []}
    peer = None
    try:
        import torch
        import vmas
    except ImportError:
        print("vmas is not installed (pip install -e '.[bench]'): skipping the batched side-by-side figure")
    else:
        torch.set_num_threads(vmas_threads)
        venv = vmas.make_env("navigation", num_envs=n_envs, device="cpu", continuous_actions=True, n_agents=3, seed=0)
        venv.reset()
        gen = torch.Generator().manual_seed(0)
        vmas_pool = [[torch.rand(n_envs, 2, generator=gen) * 2 - 1 for _ in range(3)] for _ in range(8)]

        def peer(n: int) -> float:
            start = time.perf_counter()
            for k in range(n):
                venv.step(vmas_pool[k % 8])
            return n_envs * n / (time.perf_counter() - start)

        runs["vmas"] = []
    for _ in range(repeats):  # each timed run right after a short warm-up of its own (the other env ran in between)
        ours(5)
        runs["ours"].append(ours(steps))
        if peer is not None:
            peer(3)
            runs["vmas"].append(peer(steps))
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="timed steps per repeat")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats (best and mean are kept)")
    parser.add_argument("--envs", type=int, default=1000, help="copies for the batched figures")
    parser.add_argument("--threads", type=int, default=None, help="threads of our batch (default NUMBA_NUM_THREADS)")
    parser.add_argument("--vmas-threads", type=int, default=1, help="torch threads of VMAS")
    parser.add_argument("--out", type=Path, default=None, help="write the figures to this JSON file")
    args = parser.parse_args()

    import formation_env
    from formation_apps.records import write_json
    from formation_env.core.runtime import threads

    threads.set_threads(args.threads)

    results: dict[str, float | str] = {"python": platform.python_version(), "machine": platform.machine()}
    results["threads"] = str(threads.threads_for(args.envs))
    results["vmas_threads"] = str(args.vmas_threads)
    singles: dict[str, Any] = {"formation_env": formation_env.parallel_env()}
    mpe_module = None
    for name in ("simple_formation_v2", "simple_formation_v1"):  # mpe2 1.2 renamed v1 to v2
        try:
            mpe_module = __import__(f"mpe2.{name}", fromlist=[name])
        except ImportError:
            continue
        mpe_name = f"mpe2_{name}"
        break
    if mpe_module is None:
        print("mpe2 (simple_formation_v2 or _v1) is not installed (pip install mpe2): skipping the single-env figure")
    else:
        singles[mpe_name] = mpe_module.parallel_env(N=3, continuous_actions=True)
    rates = single_rates(singles, args.steps, args.repeats)
    for key, values in rates.items():  # the bare name is the best run, as before
        results[key], results[f"{key}_mean"] = max(values), float(np.mean(values))
    if mpe_module is not None:
        ratios = [a / b for a, b in zip(rates["formation_env"], rates[mpe_name])]
        results["ratio_single_best"], results["ratio_single_mean"] = max(ratios), float(np.mean(ratios))
        results["ratio_single"] = results["ratio_single_mean"]
    runs = vector_rates(args.envs, max(args.steps // 200, 20), args.repeats, args.vmas_threads)
    for key, values in runs.items():
        results[f"{key}_vector_{args.envs}_best"] = max(values)
        results[f"{key}_vector_{args.envs}_mean"] = float(np.mean(values))
    if "vmas" in runs:
        ratios = [a / b for a, b in zip(runs["ours"], runs["vmas"])]
        results["ratio_vector_best"], results["ratio_vector_mean"] = max(ratios), float(np.mean(ratios))

    print(f"{'env':44s} {'env-steps/s':>14s}")
    for key, value in results.items():
        if isinstance(value, float) and not key.startswith("ratio"):
            print(f"{key:44s} {value:14,.0f}")
    if "ratio_single" in results:
        print(
            f"single env, formation_env / mpe2: best {results['ratio_single_best']:.1f}x, "
            f"mean {results['ratio_single_mean']:.1f}x (target: at least 10x)"
        )
    if "ratio_vector_best" in results:
        print(
            f"{args.envs} envs, make_vec ({results['threads']} threads) / VMAS navigation ({args.vmas_threads} torch "
            f"threads): best {results['ratio_vector_best']:.2f}x, mean {results['ratio_vector_mean']:.2f}x "
            "(target: at least 10x)"
        )
    if args.out:
        print(f"wrote {write_json(results, args.out)}")


if __name__ == "__main__":
    main()
