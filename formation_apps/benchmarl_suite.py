"""MAPPO and IPPO through BenchMARL on the scenario families: one experiment per team size, exported for the benchmark.

    python -m formation_apps.benchmarl_suite --algo mappo --frames 1000000 --seed 0 --out models/mappo-suite

needs BenchMARL (the ``stacks`` extra, in an environment of its own; see :mod:`baselines.benchmarl_task`).
For each team size (3 to 8, or ``--sizes``) it runs a BenchMARL experiment on that size's training pool
(:meth:`~baselines.benchmarl_task.FormationTask.from_pool`, ``--pool-size`` scenarios from generator seed
``--first-seed``): one actor shared by the robots (``share_policy_params``), MAPPO's critic centralised (it
reads every robot's observation), IPPO's local (each robot's own). ``--frames`` counts BenchMARL's
frames, team steps of one env copy (a team of ``N`` robots gives ``N`` robot steps each), per team
size; BenchMARL rounds it up to whole batches. Its settings are BenchMARL's yaml defaults
(``benchmarl/conf``) but for :data:`EXPERIMENT_CHANGES` (each with its reason) and ``--set KEY=VALUE``.

The model folder ``--out`` is written whole (:func:`formation_apps.records.output_folder`: built in a hidden
sibling, moved into place when every size has trained), and read by the main environment without
BenchMARL (:mod:`baselines.benchmarl_policy`; ``formation-env bench --policies nmpc <folder>``):

- ``config.yaml``: ``algo``, ``env: shared``, ``framework: benchmarl``, ``team_sizes``, ``frames``,
  ``seed``, the pool, the settings, the versions, and per team size the frames trained, the seconds
  of its setup (the pool's configs and BenchMARL's experiment), the wall and CPU seconds of the
  experiment's run (collection and training), frames per second of that run and the last batch's
  mean episode return (of the stochastic policy; None when no episode ended in it);
- ``actor_n<N>.npz``: each size's actor as plain arrays (:func:`baselines.benchmarl_policy.save_actor`),
  the network from a robot's observation to its action distribution's parameters and what maps
  them to the deterministic action;
- ``logs/n<N>/``: the csv logger's scalars of each experiment (BenchMARL's own run folder, with its
  pickled config, stays in a temporary folder that is removed).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.experiment import Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from baselines.benchmarl_policy import FRAMEWORK, actor_file, save_actor
from baselines.benchmarl_task import GROUP, FormationTask
from formation_env.families import TEAM_SIZES

__all__ = ["ALGORITHMS", "EXPERIMENT_CHANGES", "OptionError", "SuiteRun", "actor_arrays", "run_suite", "main"]

ALGORITHMS = {"mappo": MappoConfig, "ippo": IppoConfig}
CRITIC = {"mappo": "centralised", "ippo": "local"}
POOL_SIZE = (
    64  # training scenarios per team size, as the project's SB3 PPO suite (formation_apps/configs/ppo-suite.yaml)
)

# The values of BenchMARL's conf/experiment/base_experiment.yaml (1.5.2) this entry point changes, and why (times
# measured with 5 robots on one core). The rest stay: gamma 0.99, Adam eps 1e-6, gradient norm clipped at 5,
# on_policy_collected_frames_per_batch 6000.
EXPERIMENT_CHANGES: dict[str, Any] = {
    # the env's copies step as one compiled batch, so a collector step of many copies costs little more than one of
    # a few: collecting a batch took 2.7 s with the yaml's 10 copies, 1.2 s with 30, 0.7 s with 60. 60 copies: 100
    # steps each per batch (an episode is 250 steps), and most of a 64-scenario pool in every batch
    "on_policy_n_envs_per_worker": 60,
    # the yaml's 45 passes over each batch in minibatches of 400 frames (675 gradient steps per batch) would take
    # nearly all of a CPU run; 5 passes, as the SB3 PPO suite had when this was set (n_epochs: 5), in minibatches of 1000 team
    # steps, 3000 to 8000 robot samples (the SB3 suite's minibatch is 4224): 30 gradient steps, 2.2 s per batch
    "on_policy_n_minibatch_iters": 5,
    "on_policy_minibatch_size": 1000,
    "lr": 3e-4,  # the yaml's 5e-5 goes with its 675 steps per batch; 3e-4 is PPO's usual (and the SB3 suite's) rate
    # the exported actors are evaluated by the project's benchmark (the validation suite); BenchMARL's own
    # evaluation would add its test env's rollouts to the training time
    "evaluation": False,
    "render": False,
    "loggers": ["csv"],  # the yaml adds wandb, which is not installed
    "create_json": False,
    # the yaml's own values, set here because this module relies on them: one actor for every robot, no checkpoints
    # (BenchMARL's run folder is temporary; the folder written is the actors)
    "share_policy_params": True,
    "checkpoint_interval": 0,
    "checkpoint_at_end": False,
}
# ExperimentConfig fields --set may not change: this module sets them (frames, folders) or relies on them
FIXED = {
    "max_n_frames",
    "max_n_iters",
    "share_policy_params",
    "loggers",
    "save_folder",
    "restore_file",
    "checkpoint_interval",
    "checkpoint_at_end",
    "prefer_continuous_actions",
    "collect_with_grad",
    "sampling_device",
    "train_device",
    "buffer_device",
}
EXPERIMENT_RECORD = (  # the ExperimentConfig fields an on-policy run reads, recorded in config.yaml
    "gamma",
    "lr",
    "adam_eps",
    "clip_grad_norm",
    "clip_grad_val",
    "on_policy_collected_frames_per_batch",
    "on_policy_n_envs_per_worker",
    "on_policy_n_minibatch_iters",
    "on_policy_minibatch_size",
    "share_policy_params",
    "evaluation",
)


class OptionError(ValueError):
    """A bad option of :func:`run_suite`, found before any training."""


@dataclass
class SuiteRun:
    """What :func:`run_suite` wrote: the folder, its config, and each size's trained BenchMARL policy."""

    folder: Path
    config: dict[str, Any]
    policies: dict[int, Any] = field(default_factory=dict)  # team size -> the group's ProbabilisticActor


def experiment_config(frames: int, save_folder: str | Path, sets: dict[str, Any]) -> ExperimentConfig:
    """BenchMARL's yaml defaults with :data:`EXPERIMENT_CHANGES`, then the ExperimentConfig entries of ``sets``."""
    config = ExperimentConfig.get_from_yaml()
    for key, value in EXPERIMENT_CHANGES.items():
        setattr(config, key, value)
    config.max_n_frames = int(frames)
    config.max_n_iters = None
    config.save_folder = str(save_folder)
    for key, value in sets.items():
        if "." not in key:
            if key in FIXED:
                raise ValueError(f"--set {key}: set by this module, not an option")
            _set(config, key, value, key)
    return config


def algorithm_config(algo: str, sets: dict[str, Any]) -> Any:
    """BenchMARL's yaml defaults of ``algo`` (``mappo`` or ``ippo``), with ``sets``' ``algorithm.<field>`` entries."""
    config = ALGORITHMS[algo].get_from_yaml()
    for key, value in sets.items():
        if key.startswith("algorithm."):
            _set(config, key.removeprefix("algorithm."), value, key)
    return config


def model_config(sets: dict[str, Any]) -> MlpConfig:
    """BenchMARL's MLP defaults (two layers of 256, tanh), with ``sets``' ``model.num_cells`` (actor and critic)."""
    config = MlpConfig.get_from_yaml()
    for key, value in sets.items():
        if key.startswith("model."):
            if key != "model.num_cells":
                raise ValueError(f"--set {key}: of the model only model.num_cells can be set")
            _set(config, "num_cells", value, key)
    return config


def _set(config: Any, name: str, value: Any, key: str) -> None:
    """``config.name = value`` for a dataclass field, of the default's type (ValueError naming ``--set key``)."""
    names = {f.name for f in dataclasses.fields(config)}
    if name not in names:
        raise ValueError(f"--set {key}: not a field of BenchMARL's {type(config).__name__}")
    old = getattr(config, name)
    kinds = {bool: (bool,), int: (int,), float: (int, float), str: (str,), list: (list,)}.get(type(old))
    if kinds is not None and (not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds)):
        raise ValueError(f"--set {key}: expected a {type(old).__name__} like the default {old!r}, got {value!r}")
    setattr(config, name, float(value) if isinstance(old, float) else value)


def actor_arrays(experiment: Experiment) -> dict[str, Any]:
    """The trained actor of ``experiment``'s robot group as :func:`~baselines.benchmarl_policy.save_actor`'s arguments.

    BenchMARL's continuous MAPPO and IPPO actor (``benchmarl.algorithms.mappo``) is a ``ProbabilisticActor``
    over an MLP model (``MultiAgentMLP``, its parameters shared by the agents), a ``NormalParamExtractor``
    (the output's halves: location, scale) and ``TanhNormal`` (``low`` and ``high``, the action box) or
    ``IndependentNormal``. Anything else (another model, a norm layer, ``tanh_loc``) is refused.

    Raises:
        ValueError: the policy is not of that form, naming what differs.
    """
    from benchmarl.models.mlp import Mlp
    from tensordict.nn import NormalParamExtractor, ProbabilisticTensorDictModule
    from torchrl.modules import IndependentNormal, MultiAgentMLP, TanhNormal

    policy = experiment.group_policies[GROUP]
    found = {
        kind: [m for m in policy.modules() if isinstance(m, kind)]
        for kind in (Mlp, NormalParamExtractor, ProbabilisticTensorDictModule)
    }
    if any(len(v) != 1 for v in found.values()):
        counts = ", ".join(f"{len(v)} {k.__name__}" for k, v in found.items())
        raise ValueError(f"policy: expected one MLP model, NormalParamExtractor and distribution, found {counts}")
    model, head = found[Mlp][0], found[ProbabilisticTensorDictModule][0]
    if list(model.in_keys) != [(GROUP, "observation")]:
        raise ValueError(f"policy: the actor reads {model.in_keys}, expected only {(GROUP, 'observation')}")
    net = model.mlp
    if not isinstance(net, MultiAgentMLP) or not net.share_params or net.centralized:
        raise ValueError("policy: expected a MultiAgentMLP shared by the agents, each reading its own observation")
    weights, biases, activations = [], [], []
    for module in net.get_stateful_net():  # torchrl's MLP: Linear, activation, ..., Linear
        if isinstance(module, torch.nn.Linear):
            if len(weights) > len(activations):
                raise ValueError("policy: two linear layers without an activation between them")
            weights.append(module.weight.detach().cpu().numpy().T.copy())
            bias = module.bias
            biases.append(np.zeros(weights[-1].shape[1]) if bias is None else bias.detach().cpu().numpy().copy())
        elif type(module) in (torch.nn.Tanh, torch.nn.ReLU) and len(weights) == len(activations) + 1:
            activations.append(type(module).__name__.lower())
        else:
            raise ValueError(f"policy: the MLP holds {module!r}; only Linear layers with Tanh or ReLU between them")
    if len(activations) != len(weights) - 1 or len(set(activations)) > 1:
        raise ValueError(f"policy: expected one kind of activation between the layers, got {activations}")
    space = experiment.action_spec[GROUP, "action"].space
    low, high = space.low, space.high
    kwargs = dict(head.distribution_kwargs or {})
    if head.distribution_class is TanhNormal:
        if set(kwargs) - {"low", "high"}:
            raise ValueError(f"policy: TanhNormal with {sorted(set(kwargs) - {'low', 'high'})}, expected low and high")
        distribution = "tanh_normal"
        low, high = kwargs.get("low", -1.0), kwargs.get("high", 1.0)  # TanhNormal's defaults
    elif head.distribution_class is IndependentNormal and not kwargs:
        distribution = "normal"
    else:
        raise ValueError(f"policy: distribution {head.distribution_class.__name__}({kwargs}) is not exported")
    bounds = []
    for name, value in (("low", low), ("high", high)):  # the group's box, (agents, 4): the same for every robot
        rows = np.broadcast_to(torch.as_tensor(value).cpu().numpy(), (len(experiment.group_map[GROUP]), 4))
        if not (rows == rows[0]).all():
            raise ValueError(f"policy: the action box's {name} differs between the robots: {rows}")
        bounds.append(rows[0])
    low, high = bounds
    return {
        "weights": weights,
        "biases": biases,
        "activation": activations[0] if activations else "tanh",
        "distribution": distribution,
        "low": low,
        "high": high,
        "n_robots": len(experiment.group_map[GROUP]),
    }


def _versions() -> dict[str, str | None]:
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("formation_env", "benchmarl", "torchrl", "tensordict", "torch", "numpy"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def _plain(value: Any) -> Any:
    """``value`` as YAML-safe plain data (classes by their dotted name)."""
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def run_suite(
    algo: str,
    frames: int,
    seed: int,
    out: str | Path,
    pool_size: int = POOL_SIZE,
    first_seed: int = 0,
    sizes: Sequence[int] | None = None,
    sets: dict[str, Any] | None = None,
    progress: bool = True,
) -> SuiteRun:
    """Train ``algo`` on each team size's pool and write the model folder ``out`` whole (see the module docstring).

    Raises:
        OptionError: a bad option, before any training (a ValueError).
        ValueError: an actor that cannot be exported (``out`` is then left as it was).
    """
    import yaml

    from formation_apps.records import check_output_folder, output_folder

    try:  # every setting, the first pool and the output folder, before any training
        if algo not in ALGORITHMS:
            raise ValueError(f"algo: expected one of {tuple(ALGORITHMS)}, got {algo!r}")
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
            raise ValueError(f"frames: expected a positive integer, got {frames!r}")
        lo, hi = TEAM_SIZES
        sizes = list(range(lo, hi + 1)) if sizes is None else list(sizes)
        if not sizes or len(set(sizes)) != len(sizes) or not all(type(n) is int and lo <= n <= hi for n in sizes):
            raise ValueError(f"sizes: expected distinct team sizes in {lo}..{hi}, got {sizes!r}")
        sets = dict(sets or {})
        for key in sets:
            if "." in key and key.split(".", 1)[0] not in ("algorithm", "model"):
                raise ValueError(
                    f"--set {key}: expected an ExperimentConfig field, algorithm.<field> or model.num_cells"
                )
        settings = experiment_config(frames, "", sets)
        settings.validate(on_policy=True)
        algorithm, model = algorithm_config(algo, sets), model_config(sets)
        check_output_folder(out)
        started = time.perf_counter()
        tasks = {sizes[0]: FormationTask.from_pool(sizes[0], pool_size, first_seed)}  # checks the pool's arguments
        first_pool_s = time.perf_counter() - started
    except ValueError as exc:
        raise OptionError(str(exc)) from None
    torch.set_num_threads(1)  # one core per run; small MLPs gain little from more, and runs go side by side

    record: dict[str, Any] = {
        "algo": algo,
        "env": "shared",
        "framework": FRAMEWORK,
        "critic": CRITIC[algo],
        "team_sizes": sizes,
        "frames": frames,
        "seed": seed,
        "pool_size": pool_size,
        "first_seed": first_seed,
        "set": sets,
        "experiment": {k: getattr(settings, k) for k in EXPERIMENT_RECORD},
        "algorithm": _plain(dataclasses.asdict(algorithm)),
        "model": _plain(dataclasses.asdict(model)),
        "versions": _versions(),
        "training": {},
    }
    result = SuiteRun(Path(out), record)
    with output_folder(out) as staging:
        for n in sizes:
            started = time.perf_counter() - (first_pool_s if n == sizes[0] else 0.0)  # setup: the pool and experiment
            task = tasks.pop(n) if n in tasks else FormationTask.from_pool(n, pool_size, first_seed)
            with tempfile.TemporaryDirectory(prefix=f"benchmarl-n{n}-") as tmp:
                experiment = Experiment(
                    task=task,
                    algorithm_config=algorithm,
                    model_config=model,
                    critic_model_config=model,
                    seed=seed,
                    config=experiment_config(frames, tmp, sets),
                )
                setup = time.perf_counter() - started
                wall, cpu = time.perf_counter(), time.process_time()
                experiment.run()
                wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
                save_actor(staging / actor_file(n), **actor_arrays(experiment))
                logs = staging / "logs" / f"n{n}"
                logs.mkdir(parents=True)
                for csv in Path(experiment.folder_name).rglob("*.csv"):  # <run>/<name>/scalars/<scalar>.csv
                    shutil.copyfile(csv, logs / csv.name)
            done = int(experiment.total_frames)
            mean_return = float(experiment.mean_return)
            mean_return = mean_return if math.isfinite(mean_return) else None  # NaN: no episode ended in the batch
            record["training"][n] = {
                "frames": done,
                "robot_steps": done * n,
                "setup_s": round(setup, 3),
                "wall_time_s": round(wall, 3),
                "cpu_time_s": round(cpu, 3),
                "frames_per_s": round(done / wall, 1),
                "mean_return": mean_return,
            }
            result.policies[n] = experiment.group_policies[GROUP]
            if progress:
                ret = "n/a" if mean_return is None else f"{mean_return:.4g}"
                print(
                    f"{algo} n={n}: {done} frames ({done * n} robot steps) in {wall:.1f} s wall, {cpu:.1f} s CPU "
                    f"({done / wall:.0f} frames/s; setup {setup:.1f} s), last batch's mean return {ret}",
                    flush=True,
                )
        (staging / "config.yaml").write_text(yaml.safe_dump(record, sort_keys=False))
    if progress:
        print(f"wrote {out}")
    return result


def main(argv: list[str] | None = None) -> int:
    from formation_apps.arguments import key_value

    parser = argparse.ArgumentParser(
        prog="python -m formation_apps.benchmarl_suite",
        description="MAPPO or IPPO (BenchMARL) on each team size's training pool, exported for formation-env bench.",
    )
    parser.add_argument("--algo", choices=tuple(ALGORITHMS), required=True)
    parser.add_argument("--frames", type=int, required=True, help="BenchMARL frames (team steps) per team size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="the model folder (written whole, replaced)")
    parser.add_argument("--pool-size", type=int, default=POOL_SIZE, help="training scenarios per team size")
    parser.add_argument("--first-seed", type=int, default=0, help="generator seed of each pool's first scenario")
    lo, hi = TEAM_SIZES
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help=f"team sizes (default {lo}..{hi})")
    parser.add_argument(
        "--set",
        type=key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an ExperimentConfig field (e.g. on_policy_collected_frames_per_batch=3000), algorithm.<field> "
        "(e.g. algorithm.entropy_coef=0.01) or model.num_cells (e.g. model.num_cells=[128,128]); values in YAML",
    )
    args = parser.parse_args(argv)
    try:
        run_suite(
            args.algo, args.frames, args.seed, args.out, args.pool_size, args.first_seed, args.sizes, dict(args.set)
        )
    except OptionError as exc:
        parser.error(str(exc))
    return 0


if __name__ == "__main__":
    sys.exit(main())
