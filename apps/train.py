"""``formation-env train``: PPO, SAC, centralised PPO, BC and DAgger on the formation env.

Hyperparameters live in ``apps/configs/<algo>.yaml`` (like rl-baselines3-zoo's); ``--set
key=value`` overrides any entry (dotted keys reach into ``hyperparams``). Each run writes to
``<out>/<algo>-<scenario>-s<seed>/``: the config it used, TensorBoard logs, evaluations,
checkpoints, ``model.zip`` (with ``vecnormalize.pkl`` when the config normalises) and
``summary.json`` (an evaluation episode's metrics).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

CONFIGS = Path(__file__).parent / "configs"
ALGOS = ("ppo", "sac", "ppo-central", "bc", "dagger")


@dataclass
class TrainArgs:
    algo: str  # one of ALGOS
    scenario: str = "paper-triangle"
    seed: int = 0
    out: Path = Path("runs/train")
    config: Path | None = None  # default: apps/configs/<algo>.yaml
    overrides: dict[str, Any] = field(default_factory=dict)  # dotted keys, e.g. {"hyperparams.n_steps": 64}
    progress: bool = True
    export: Path | None = None  # also copy config, model and normalisation to <export>/<algo>-<scenario>/


def load_config(args: TrainArgs) -> dict[str, Any]:
    if args.algo not in ALGOS:
        raise ValueError(f"algo: expected one of {ALGOS}, got {args.algo!r}")
    path = args.config or CONFIGS / f"{args.algo}.yaml"
    if not Path(path).is_file():
        raise ValueError(f"config: no such file {path}")
    cfg = yaml.safe_load(Path(path).read_text())
    for key, value in args.overrides.items():
        node, *rest = key.split(".")
        target = cfg
        for part in [node, *rest][:-1]:
            target = target.setdefault(part, {})
        target[[node, *rest][-1]] = value
    return cfg


def make_vec(cfg: dict[str, Any], scenario: str, n_envs: int, seed: int) -> Any:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecMonitor

    from baselines.vec_env import SharedPolicyVecEnv
    from formation_env import FormationGymEnv, parallel_env

    if cfg["env"] == "central":
        return make_vec_env(lambda: FormationGymEnv(scenario=scenario), n_envs=n_envs, seed=seed)
    if cfg["env"] != "shared":
        raise ValueError(f"env: expected 'shared' or 'central' in the config, got {cfg['env']!r}")
    venv = SharedPolicyVecEnv(lambda: parallel_env(scenario=scenario), n_envs=n_envs)
    venv.seed(seed)
    return VecMonitor(venv)


def train(args: TrainArgs) -> Path:
    """Train one model; returns its run folder."""
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines import imitation
    from baselines.policies import LearnedPolicy
    from controllers import DistributedNMPC
    from formation_env import parallel_env
    from formation_env.rollout import run_episode

    cfg = load_config(args)
    run = Path(args.out) / f"{args.algo}-{args.scenario}-s{args.seed}"
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"algo": args.algo, "scenario": args.scenario,
                                                     "seed": args.seed, **cfg}, sort_keys=False))  # fmt: skip
    torch.manual_seed(args.seed)  # training scripts seed globally; SB3's seed= covers the rest
    hyper = dict(cfg.get("hyperparams", {}))
    result: dict[str, Any] = {}
    if args.algo in ("bc", "dagger"):
        model = PPO("MlpPolicy", make_vec(cfg, args.scenario, 1, args.seed), seed=args.seed, device="cpu", **hyper)
        env = parallel_env(scenario=args.scenario)
        expert = DistributedNMPC(env)
        fit = imitation.behaviour_cloning if args.algo == "bc" else imitation.dagger
        result["training"] = fit(model, env, expert, cfg, args.seed)
    else:
        n_envs = int(cfg["n_envs"])
        venv = make_vec(cfg, args.scenario, n_envs, args.seed)
        eval_env = make_vec(cfg, args.scenario, 1, args.seed + 10_000)
        if cfg.get("normalize"):  # the stage cost is ~1e-3 per step: normalise rewards (and observations)
            venv = VecNormalize(venv, gamma=float(hyper.get("gamma", 0.99)))
            eval_env = VecNormalize(eval_env, training=False, norm_reward=False)  # EvalCallback syncs its stats
        algo = PPO if cfg["algo"] == "ppo" else SAC
        model = algo("MlpPolicy", venv, seed=args.seed, device="cpu", tensorboard_log=str(run / "tb"), **hyper)
        per_call = venv.num_envs  # callbacks count calls of env.step; each call is num_envs slot steps
        callbacks = CallbackList([
            EvalCallback(eval_env, n_eval_episodes=int(cfg["n_eval_episodes"]),
                         eval_freq=max(int(cfg["eval_freq"]) // per_call, 1), log_path=str(run / "eval"),
                         best_model_save_path=str(run / "best"), verbose=0),
            CheckpointCallback(save_freq=max(int(cfg["checkpoint_freq"]) // per_call, 1),
                               save_path=str(run / "checkpoints"), name_prefix="model"),
        ])  # fmt: skip
        model.learn(total_timesteps=int(cfg["total_timesteps"]), callback=callbacks, progress_bar=args.progress)
    model.save(run / "model.zip")
    if isinstance(model.get_env(), VecNormalize):
        model.get_env().save(str(run / "vecnormalize.pkl"))
    env = parallel_env(scenario=args.scenario)
    policy = LearnedPolicy.load(run, env.possible_agents)
    result["evaluation"] = run_episode(env, policy, seed=args.seed + 20_000).summary()
    (run / "summary.json").write_text(json.dumps(result, indent=2, default=float))
    if args.export is not None:
        import shutil

        dest = Path(args.export) / f"{args.algo}-{args.scenario}"
        dest.mkdir(parents=True, exist_ok=True)
        for name in ("config.yaml", "model.zip", "vecnormalize.pkl", "summary.json"):
            if (run / name).is_file():
                shutil.copy2(run / name, dest / name)
        print(f"exported {dest}")
    ev = result["evaluation"]
    print(f"{args.algo} on {args.scenario} (seed {args.seed}): evaluation return {ev['return']:.4f}, "
          f"formation error RMS after 10 s {ev['formation_error_rms']:.4f} m, terminated {ev['terminated']}")  # fmt: skip
    print(f"wrote {run}")
    return run


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["a.b=3", "c=[1, 2]"]`` -> ``{"a.b": 3, "c": [1, 2]}`` (values parsed as YAML)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set: expected key=value, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = yaml.safe_load(value)
    return out
