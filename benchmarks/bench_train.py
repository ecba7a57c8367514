"""PPO training throughput across the scenario families: the shipped config against the small-batch one.

    python benchmarks/bench_train.py [--iterations 4] [--rounds 2] [--config formation_apps/configs/ppo-suite.yaml]

Both configurations train SB3's PPO end to end, rollouts and updates, through the same code as
``formation-env train --algo ppo --suite train`` (``formation_apps.train.make_vec``, ``VecNormalize``, one
torch thread):

- ``small-batch``: the configuration the suite model was first trained with: 4 copies per team
  size (132 robot slots), ``n_steps`` 128, minibatches of 4,224, 5 epochs, a 256 x 256 network;
- ``shipped``: ``formation_apps/configs/ppo-suite.yaml``, hundreds of copies and large minibatches.

After one untimed iteration (numba's compilation or cache load, torch's first calls), each round
times ``--iterations`` PPO iterations of each configuration in turn, so that both see the same
machine. An iteration is one rollout of ``n_steps`` steps of every slot plus its update; its rate
is its slot steps over its wall time (SB3's ``time/fps`` counts the same steps). Prints, per
configuration, the mean rate over all timed iterations, the slowest iteration's rate (the tail),
the split between rollout and update, and the ratio of the means.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

SMALL_BATCH = {  # the first suite configuration, kept here as the reference point
    "algo": "ppo",
    "env": "shared",
    "n_envs": 4,
    "pool_size": 64,
    "normalize": True,
    "hyperparams": {
        "n_steps": 128,
        "batch_size": 4224,
        "n_epochs": 5,
        "learning_rate": 3.0e-4,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "policy_kwargs": {"net_arch": [256, 256], "log_std_init": -1.0},
    },
}


SHIPPED = Path(__file__).resolve().parents[1] / "formation_apps" / "configs" / "ppo-suite.yaml"


class _Clock:
    """An SB3 callback that records each rollout's start and end (``perf_counter``)."""

    def __init__(self) -> None:
        from stable_baselines3.common.callbacks import BaseCallback

        clock = self

        class Callback(BaseCallback):
            def _on_rollout_start(self) -> None:
                clock.marks.append(("start", time.perf_counter()))

            def _on_rollout_end(self) -> None:
                clock.marks.append(("end", time.perf_counter()))

            def _on_step(self) -> bool:
                return True

            def _on_training_end(self) -> None:
                clock.marks.append(("done", time.perf_counter()))

        self.marks: list[tuple[str, float]] = []
        self.callback = Callback()

    def iterations(self) -> list[tuple[float, float]]:
        """``(rollout s, update s)`` of every iteration: start -> end -> next start (or the end of training)."""
        times = [t for _, t in self.marks]
        kinds = [k for k, _ in self.marks]
        out = []
        for k in range(len(kinds) - 2):
            if kinds[k] == "start" and kinds[k + 1] == "end" and kinds[k + 2] in ("start", "done"):
                out.append((times[k + 1] - times[k], times[k + 2] - times[k + 1]))
        return out


def build(name: str, cfg: dict[str, Any]) -> Any:
    """The PPO model of ``cfg`` on the families' training VecEnv, as ``formation-env train`` builds it."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from formation_apps.train import TrainArgs, make_vec, schedules

    torch.set_num_threads(1)
    args = TrainArgs(algo="ppo", suite="train", seed=0)
    venv = VecNormalize(make_vec(cfg, args, int(cfg["n_envs"]), seed=0), gamma=cfg["hyperparams"]["gamma"])
    model = PPO("MlpPolicy", venv, seed=0, device="cpu", **schedules(cfg["hyperparams"]))
    model.learn(venv.num_envs * cfg["hyperparams"]["n_steps"])  # untimed: compilation, first calls
    print(
        f"  {name}: {venv.num_envs} slots, {venv.num_envs * cfg['hyperparams']['n_steps']:,} slot steps per iteration"
    )
    return model


def timed(model: Any, iterations: int) -> list[tuple[float, float]]:
    clock = _Clock()
    per_iteration = model.get_env().num_envs * model.n_steps
    model.learn(iterations * per_iteration, callback=clock.callback, reset_num_timesteps=False)
    return clock.iterations()


def main(argv: list[str] | None = None) -> None:
    import yaml

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=4, help="timed PPO iterations per configuration and round")
    parser.add_argument("--rounds", type=int, default=2, help="rounds, each timing every configuration in turn")
    parser.add_argument("--config", type=Path, default=SHIPPED, help="the config to compare (default: the shipped one)")
    args = parser.parse_args(argv)
    for name in ("iterations", "rounds"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}: expected a positive integer, got {getattr(args, name)}")
    shipped = yaml.safe_load(args.config.read_text())
    configs = {"small-batch": SMALL_BATCH, "shipped": shipped}
    print("building (one untimed iteration each):")
    models = {name: build(name, cfg) for name, cfg in configs.items()}
    results: dict[str, list[tuple[float, float]]] = {name: [] for name in configs}
    for r in range(args.rounds):
        for name, model in models.items():
            results[name] += timed(model, args.iterations)
        print(f"  round {r + 1}/{args.rounds} done")
    steps = {name: m.get_env().num_envs * m.n_steps for name, m in models.items()}
    print(f"\nSB3 PPO end to end, {args.rounds} x {args.iterations} iterations each, slot steps/s:")
    print(f"{'config':<12} {'mean':>10} {'slowest':>10} {'rollout':>9} {'update':>9}")
    means = {}
    for name, its in results.items():
        rollout, update = np.array(its).T
        rates = steps[name] / (rollout + update)
        means[name] = steps[name] * len(its) / float(np.sum(rollout + update))
        share = float(np.sum(rollout) / np.sum(rollout + update))
        print(f"{name:<12} {means[name]:>10,.0f} {rates.min():>10,.0f} {share:>9.0%} {1 - share:>9.0%}")
    print(f"\nshipped / small-batch: {means['shipped'] / means['small-batch']:.1f}x (means)")


if __name__ == "__main__":
    main()
