"""``formation-env train``: PPO, SAC, centralised PPO, BC and DAgger on the formation env.

Hyperparameters live in ``formation_apps/configs/<algo>.yaml`` (like rl-baselines3-zoo's); ``--set
key=value`` overrides any entry (dotted keys reach into ``hyperparams``). Each run writes to
``<out>/<algo>-<scenario>-s<seed>/``: the config it used, TensorBoard logs, evaluations,
checkpoints, ``model.zip`` (with ``normalization.npz``, the observation statistics as plain
arrays, when the config normalises) and ``summary.json`` (an evaluation episode's metrics). The
run folder is written whole: into a hidden sibling, moved into place when training has finished.
"""

from __future__ import annotations

import inspect
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formation_apps.arguments import NONNEG_INT, CommandArgs, FieldError, arg, check_output, key_value, yaml_error
from formation_env.scenarios import SCENARIOS

CONFIGS = Path(__file__).parent / "configs"
ALGOS = ("ppo", "sac", "ppo-central", "bc", "dagger")
_RL = {
    "algo": str,
    "env": str,
    "n_envs": int,
    "total_timesteps": int,
    "eval_freq": int,
    "n_eval_episodes": int,
    "checkpoint_freq": int,
}
MAX_ENVS = 100_000  # copies of a training VecEnv: far beyond what trains on one machine
# SB3's numeric hyperparameters and their ranges, checked before any work (SB3 asserts some, deep inside)
# policy_kwargs.activation_fn in a config: its name, for the torch module SB3 takes (YAML holds no classes)
ACTIVATIONS = {"tanh": "Tanh", "relu": "ReLU"}
_HYPER_RANGES: dict[str, tuple[Any, str]] = {
    "n_steps": (lambda v: float(v).is_integer() and v >= 1, "a positive integer"),
    "batch_size": (lambda v: float(v).is_integer() and v >= 2, "an integer >= 2"),
    "n_epochs": (lambda v: float(v).is_integer() and v >= 1, "a positive integer"),
    "buffer_size": (lambda v: float(v).is_integer() and v >= 1, "a positive integer"),
    "learning_starts": (lambda v: float(v).is_integer() and v >= 0, "a non-negative integer"),
    "gradient_steps": (lambda v: float(v).is_integer() and v >= -1 and v != 0, "a positive integer or -1"),
    "learning_rate": (lambda v: math.isfinite(v) and v > 0, "a positive number"),
    "gamma": (lambda v: 0 < v <= 1, "a number in (0, 1]"),
    "gae_lambda": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
    "tau": (lambda v: 0 < v <= 1, "a number in (0, 1]"),
    "clip_range": (lambda v: math.isfinite(v) and v > 0, "a positive number"),
    "ent_coef": (lambda v: math.isfinite(v) and v >= 0, "a non-negative number"),
    "vf_coef": (lambda v: math.isfinite(v) and v >= 0, "a non-negative number"),
    "max_grad_norm": (lambda v: math.isfinite(v) and v > 0, "a positive number"),
}
_IMITATION = {
    "algo": str,
    "env": str,
    "expert_episodes": int,
    "epochs": int,
    "batch_size": int,
    "learning_rate": float,
    "n_eval_episodes": int,
}
_SUITE = {"pool_size": int, "validation_per_size": int}  # per team size: training and validation scenarios
# optional, suite runs: slot steps between the learning curve's points (bc and dagger: a point after every fit)
CURVE_KEYS = {"curve_freq": int}
# optional, bc and dagger: the controller whose action the student corrects (baselines.policies.PRIORS)
PRIOR_KEY = "prior"
REQUIRED = {
    "ppo": _RL,
    "sac": _RL,
    "ppo-central": _RL,
    "bc": _IMITATION,
    "dagger": {**_IMITATION, "rounds": int, "episodes_per_round": int},
}


TRAIN_SUITES = ("train",)  # the families' training split (formation_env.splits); the test suite is never trained on
SUITE_ALGOS = ("ppo", "bc", "dagger")  # shared policies (a central policy fits one team size)


@dataclass(frozen=True)
class TrainArgs(CommandArgs):
    """``formation-env train``: one model, into the run folder ``<out>/<algo>-<scenario or suite>-s<seed>/``."""

    algo: str = arg(help="the algorithm", choices=ALGOS)
    scenario: str = arg("paper-triangle", "the named preset to train on", choices=sorted(SCENARIOS))
    suite: str | None = arg(
        None,
        "train across the scenario families on this split instead of one scenario: 'train' (ppo, bc, dagger; "
        "team sizes 3-8, models exported as <algo>-suite)",
    )
    seed: int = arg(0, "seeds torch, SB3 and the envs", check=NONNEG_INT)
    config: Path | None = arg(
        None, "YAML config (default: formation_apps/configs/<algo>.yaml, or <algo>-suite.yaml with --suite)"
    )
    overrides: dict[str, Any] = arg(  # dotted keys reach into mappings: {"hyperparams.n_steps": 64}
        {},
        "override a config entry, e.g. --set total_timesteps=5000 --set hyperparams.n_steps=64",
        flag="--set",
        metavar="KEY=VALUE",
    )
    out: Path = arg(Path("runs/train"), "parent of the run folder")
    progress: bool = arg(True, "no progress bar")  # SB3's progress bar
    export: Path | None = arg(
        None, "copy the trained model to <EXPORT>/<algo>-<scenario>/, or <algo>-suite/ (e.g. models)"
    )  # config, model and normalisation

    @property
    def target(self) -> str:
        """What the model is for: the scenario's name, or ``suite`` when trained across the families."""
        return "suite" if self.suite else self.scenario

    def run_name(self) -> str:
        return f"{self.algo}-{self.target}-s{self.seed}"

    def check(self) -> None:
        """The config with the overrides (:func:`load_config`), the run folder and the export folder."""
        load_config(self)
        check_output(self.out / self.run_name())
        if self.export is not None:
            check_output(self.export / f"{self.algo}-{self.target}", "export")


def load_config(args: TrainArgs) -> dict[str, Any]:
    """The YAML config with ``args.overrides`` applied, checked: keys used, their types, counts >= 1.

    Raises:
        FieldError: of ``config`` naming the file and the entry, or of ``overrides`` naming the ``--set`` key.
    """
    if args.suite is not None:
        if args.suite not in TRAIN_SUITES:
            raise FieldError(
                "suite", f"expected one of {TRAIN_SUITES} (training never sees the test suite), got {args.suite!r}"
            )
        if args.algo not in SUITE_ALGOS:
            raise FieldError(
                "suite", f"training across the families needs a shared policy ({SUITE_ALGOS}), not {args.algo}"
            )
    path = Path(args.config or CONFIGS / (f"{args.algo}-suite.yaml" if args.suite else f"{args.algo}.yaml"))

    def in_file(key: str) -> Callable[[str], FieldError]:
        return lambda message: FieldError("config", f"{path}: {key}: {message}")

    def in_set(key: str) -> Callable[[str], FieldError]:
        return lambda message: FieldError("overrides", message, where=f"--set {key}")

    def of(key: str) -> Callable[[str], FieldError]:  # the entry's value came from --set, or from the file
        return in_set(key) if key in args.overrides else in_file(key)

    if not path.is_file():
        raise FieldError("config", f"no such file {path}")
    import yaml  # the rl extra's: the package's core commands run without it

    try:
        cfg = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise FieldError("config", f"{path} is not valid YAML ({yaml_error(exc)})") from None
    if not isinstance(cfg, dict):
        raise FieldError("config", f"{path}: expected a YAML mapping, got {type(cfg).__name__}")
    required = {**REQUIRED[args.algo], **(_SUITE if args.suite else {})}
    for key, kind in required.items():
        if key not in cfg:
            raise FieldError("config", f"{path} has no {key!r} (needed by {args.algo})")
        if key in SCHEDULED and _scheduled(cfg[key]):  # the imitation students' learning rate; checked below
            continue
        cfg[key] = _typed(cfg[key], kind, in_file(key))
    if not isinstance(cfg.get("hyperparams", {}), dict):
        raise in_file("hyperparams")("expected a mapping")
    for key, value in args.overrides.items():
        *parents, leaf = key.split(".")
        target = cfg
        for i, part in enumerate(parents):
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise in_set(key)(f"{'.'.join(parents[: i + 1])} is not a mapping in the config")
        scheduled = leaf in SCHEDULED and _scheduled(value)  # checked below
        if not parents and leaf == PRIOR_KEY:  # a name, or null for none; checked below
            target[leaf] = value
            continue
        if leaf in target and target[leaf] is not None:
            value = value if scheduled else _typed(value, type(target[leaf]), in_set(key))
        elif not parents and leaf not in CURVE_KEYS:
            raise in_set(key)(f"not an entry of the config (entries: {', '.join(cfg)})")
        elif parents == ["hyperparams"]:
            _check_hyperparam(leaf, cfg, in_set(key))
        target[leaf] = value
    for key, kind in CURVE_KEYS.items():
        if cfg.get(key) is not None:
            cfg[key] = _typed(cfg[key], kind, of(key))
    for key, kind in {**required, **{k: v for k, v in CURVE_KEYS.items() if cfg.get(k) is not None}}.items():
        if kind is int and cfg[key] < 1:
            raise of(key)(f"expected a positive integer, got {cfg[key]!r}")
    if cfg.get("n_envs", 1) > MAX_ENVS:
        raise of("n_envs")(f"expected at most {MAX_ENVS} copies, got {cfg['n_envs']!r}")
    if "learning_rate" in cfg:  # bc and dagger: the Adam rate of every fit, or lin_<start>: decayed to 0 over each
        if _scheduled(cfg["learning_rate"]):
            _check_schedule(cfg["learning_rate"], of("learning_rate"))
        elif not cfg["learning_rate"] > 0:
            raise of("learning_rate")(
                f"expected a positive number or lin_<a positive number>, got {cfg['learning_rate']!r}"
            )
    for leaf, value in (cfg.get("hyperparams") or {}).items():
        check = _HYPER_RANGES.get(leaf)
        key = f"hyperparams.{leaf}"
        if leaf == "ent_coef" and isinstance(value, str) and value.startswith("auto"):  # SAC's learned coefficient
            continue
        if leaf in SCHEDULED and _scheduled(value):  # rl-baselines3-zoo's notation
            _check_schedule(value, of(key))
            continue
        if check is not None and not (
            isinstance(value, (int, float)) and not isinstance(value, bool) and check[0](value)
        ):
            raise of(key)(f"expected {check[1]}, got {value!r}")
    policy = (cfg.get("hyperparams") or {}).get("policy_kwargs")
    if (
        isinstance(policy, dict)
        and "activation_fn" in policy
        and not (isinstance(policy["activation_fn"], str) and policy["activation_fn"] in ACTIVATIONS)
    ):
        key = "hyperparams.policy_kwargs.activation_fn"
        raise of(key)(f"expected one of {sorted(ACTIVATIONS)}, got {policy['activation_fn']!r}")
    if cfg["env"] not in ("shared", "central"):
        raise of("env")(f"expected 'shared' or 'central', got {cfg['env']!r}")
    if cfg.get(PRIOR_KEY) is not None:
        from baselines.policies import PRIORS

        if args.algo not in ("bc", "dagger"):
            raise of(PRIOR_KEY)(f"a prior is for the imitation students (bc, dagger), not {args.algo}")
        if cfg[PRIOR_KEY] not in PRIORS:
            raise of(PRIOR_KEY)(f"expected one of {PRIORS}, got {cfg[PRIOR_KEY]!r}")
        if cfg["env"] != "shared":
            raise of(PRIOR_KEY)(f"a prior corrects each robot's own action: it needs env: shared, got {cfg['env']!r}")
    if args.suite:
        from baselines.family import TEAM_RANGE, VALIDATION_SEED

        if cfg["pool_size"] > VALIDATION_SEED:  # the validation suite's seeds start there
            raise of("pool_size")(f"expected at most {VALIDATION_SEED} (the validation scenarios' seeds start there)")
        per_size = len(validation_scenarios(10**6)) // len(TEAM_RANGE)
        if cfg["validation_per_size"] > per_size:
            msg = f"expected at most {per_size} (the validation suite's scenarios per team size)"
            raise of("validation_per_size")(msg)
    return cfg


def _typed(value: Any, kind: type, error: Callable[[str], FieldError]) -> Any:
    """``value`` as the config's type ``kind`` (numbers from YAML strings like ``1e6``); else ``error(message)``."""
    if kind in (int, float) and isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    ok = True
    if kind is bool or isinstance(value, bool):
        ok = isinstance(value, bool) and kind is bool
    elif kind is int:
        ok = isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        value = int(value) if ok else value
    elif kind is float:
        ok = isinstance(value, (int, float)) and math.isfinite(value)
        value = float(value) if ok else value
    else:
        ok = isinstance(value, kind)
    if not ok:
        label = {
            bool: "true or false",
            int: "an integer",
            float: "a finite number",
            str: "a string",
            list: "a list",
            dict: "a mapping",
        }.get(kind, kind.__name__)
        raise error(f"expected {label} (as in the config), got {value!r}")
    return value


SCHEDULED = ("learning_rate", "clip_range")  # may be "lin_<start>": from start at the first update to 0 at the last


def _scheduled(value: Any) -> bool:
    return isinstance(value, str) and value.startswith("lin_")


def _check_schedule(value: str, error: Callable[[str], FieldError]) -> None:
    start = _number(value.removeprefix("lin_"))
    if start is None or not (math.isfinite(start) and start > 0):
        raise error(f"expected lin_<a positive number> (linear decay to 0), got {value!r}")


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def schedules(hyper: dict[str, Any]) -> dict[str, Any]:
    """``hyper`` as SB3's keyword arguments: every ``"lin_<start>"`` entry as SB3's linear schedule from
    ``start`` down to 0, ``policy_kwargs.activation_fn`` from its name (:data:`ACTIVATIONS`) to the torch module."""
    from stable_baselines3.common.utils import LinearSchedule

    out = dict(hyper)
    for key in SCHEDULED:
        value = out.get(key)
        if _scheduled(value):
            out[key] = LinearSchedule(float(value.removeprefix("lin_")), 0.0, 1.0)
    policy = out.get("policy_kwargs")
    if isinstance(policy, dict) and isinstance(policy.get("activation_fn"), str):
        import torch

        out["policy_kwargs"] = {**policy, "activation_fn": getattr(torch.nn, ACTIVATIONS[policy["activation_fn"]])}
    return out


def _check_hyperparam(leaf: str, cfg: dict[str, Any], error: Callable[[str], FieldError]) -> None:
    """An added ``hyperparams`` entry must be a keyword argument of the SB3 algorithm."""
    try:
        from stable_baselines3 import PPO, SAC
    except ImportError:
        return
    algo = SAC if cfg.get("algo") == "sac" else PPO
    names = set(inspect.signature(algo.__init__).parameters) - {"self", "policy", "env"}
    if leaf not in names:
        raise error(f"not a keyword argument of stable_baselines3.{algo.__name__}")


def make_vec(cfg: dict[str, Any], args: TrainArgs, n_envs: int, seed: int, first_seed: int = 0) -> Any:
    """The training VecEnv: ``n_envs`` copies of the scenario, or per team size across the families.

    Across the families each copy draws its scenario from ``train_pool(n, cfg["pool_size"],
    first_seed)`` at every reset (``baselines.family``). A shared env's step infos carry only the keys
    of an episode's end (``step_infos=False``): the learners and ``VecMonitor`` read no others.
    """
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecMonitor

    from baselines.family import family_vec_env
    from baselines.vec_env import SharedPolicyVecEnv
    from formation_env import FormationGymEnv, parallel_env

    if cfg["env"] == "central":
        return make_vec_env(lambda: FormationGymEnv(scenario=args.scenario), n_envs=n_envs, seed=seed)
    if cfg["env"] != "shared":
        raise ValueError(f"env: expected 'shared' or 'central' in the config, got {cfg['env']!r}")
    if args.suite:
        venv = family_vec_env(n_envs, cfg["pool_size"], first_seed, step_infos=False)
    else:
        venv = SharedPolicyVecEnv(lambda: parallel_env(scenario=args.scenario), n_envs=n_envs, step_infos=False)
    venv.seed(seed)
    return VecMonitor(venv)


VALIDATION_PER_SIZE = 10  # default validation scenarios per team size in a family model's final evaluation: all 60


def validation_scenarios(per_size: int) -> list[Any]:
    """The first ``per_size`` scenarios of every team size in the validation suite (``formation_env.splits``)."""
    from formation_env.splits import load_suite

    suite = load_suite("validation")
    seen: dict[int, int] = {}
    out = []
    for scenario in suite:
        seen[scenario.n_robots] = seen.get(scenario.n_robots, 0) + 1
        if seen[scenario.n_robots] <= per_size:
            out.append(scenario)
    return out


def evaluate(args: TrainArgs, run: Path, per_size: int = VALIDATION_PER_SIZE) -> dict[str, Any]:
    """The trained model on one episode of its scenario, or on ``per_size`` validation scenarios of every team size.

    Validation scenarios come from the validation suite (training-split seeds no training pool
    reaches), never from the test suite, each seeded as ``formation-env bench --suite validation``
    seeds it, so the figures are that benchmark's for this model.
    """
    import numpy as np

    from baselines.policies import LearnedPolicy
    from formation_env import parallel_env
    from formation_env.rollout import run_episode, succeeded

    if not args.suite:
        env = parallel_env(scenario=args.scenario)
        policy = LearnedPolicy.load(run, env.possible_agents).for_env(env)
        return run_episode(env, policy, seed=args.seed + 20_000).summary()
    rows = []
    policy = None
    for scenario in validation_scenarios(per_size):
        env = scenario.make_env()
        policy = (LearnedPolicy.load(run, env.possible_agents) if policy is None else policy).for_env(env)
        rows.append(run_episode(env, policy, seed=scenario.seed).summary())
    rms = [r["formation_error_rms"] for r in rows]
    ok = [succeeded(r) for r in rows]
    return {
        "return": float(np.mean([r["return"] for r in rows])),
        "formation_error_rms": float(np.median(rms)),
        "terminated": int(sum(r["terminated"] for r in rows)),
        "success_rate": float(np.mean(ok)),
        "episodes": len(rows),
    }


def train(args: TrainArgs) -> Path:
    """Train one model; returns its run folder (written whole: an interrupted run leaves the old one as it was)."""
    from formation_apps.records import output_folder

    cfg = load_config(args)
    final = args.out / args.run_name()
    if args.export is not None:
        check_output(args.export / f"{args.algo}-{args.target}", "export")
    with output_folder(final) as run:
        result = _train(args, cfg, run)
    if args.export is not None:
        import shutil

        dest = Path(args.export) / f"{args.algo}-{args.target}"
        with output_folder(dest) as staging:
            for name in ("config.yaml", "model.zip", "normalization.npz", "summary.json"):
                if (final / name).is_file():
                    shutil.copy2(final / name, staging / name)
        print(f"exported {dest}")
    ev = result["evaluation"]
    where = f"{ev['episodes']} validation scenarios" if args.suite else args.scenario
    median = "median " if args.suite else ""
    print(
        f"{args.algo} on {where} (seed {args.seed}, {result['wall_time_s'] / 60:.1f} min, "
        f"{result['cpu_time_s'] / 60:.1f} CPU min): evaluation return "
        f"{ev['return']:.4f}, {median}formation error RMS after 10 s {ev['formation_error_rms']:.4f} m, "
        f"terminated {ev['terminated']}" + (f", success {ev['success_rate']:.0%}" if args.suite else "")
    )
    print(f"wrote {final}")
    return final


def _train(args: TrainArgs, cfg: dict[str, Any], run: Path) -> dict[str, Any]:
    """Train into the (staging) folder ``run``; returns the summary written there."""
    import torch
    import yaml
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    from baselines import imitation
    from baselines.family import VALIDATION_SEED, family_scenarios
    from baselines.policies import save_normalization
    from controllers import DistributedNMPC
    from formation_env import parallel_env

    started, cpu_started = time.perf_counter(), time.process_time()
    header = {"algo": args.algo, "scenario": args.scenario, "suite": args.suite, "seed": args.seed}
    (run / "config.yaml").write_text(yaml.safe_dump({**header, **cfg}, sort_keys=False))
    torch.manual_seed(args.seed)  # training scripts seed globally; SB3's seed= covers the rest
    torch.set_num_threads(1)  # one core per run (sweeps run several side by side); small MLPs gain little from more
    hyper = schedules(cfg.get("hyperparams", {}))
    result: dict[str, Any] = {}
    if args.algo in ("bc", "dagger"):
        model = PPO("MlpPolicy", make_vec(cfg, args, 1, args.seed), seed=args.seed, device="cpu", **hyper)
        if args.suite:  # episodes go round the team sizes and the pools' scenarios
            tasks = imitation.ScenarioTasks(family_scenarios(cfg["pool_size"]), DistributedNMPC)
        else:
            env = parallel_env(scenario=args.scenario)
            tasks = [(env, DistributedNMPC(env))]
        fit = imitation.behaviour_cloning if args.algo == "bc" else imitation.dagger
        curve = None
        if args.suite and cfg.get("curve_freq"):  # a point after every fit (baselines.curves)
            from baselines.curves import CurveRecorder

            per_size = int(cfg.get("validation_per_size", VALIDATION_PER_SIZE))
            curve = CurveRecorder(validation_scenarios(per_size), run / "curve.csv")
        result["training"] = fit(model, tasks, cfg, args.seed, curve=curve)
    else:
        n_envs = int(cfg["n_envs"])
        venv = make_vec(cfg, args, n_envs, args.seed)
        eval_env = make_vec(cfg, args, 1, args.seed + 10_000, first_seed=VALIDATION_SEED)
        if cfg.get("normalize"):  # the stage cost is ~1e-3 per step: normalise rewards (and observations)
            venv = VecNormalize(venv, gamma=float(hyper.get("gamma", 0.99)))
            eval_env = VecNormalize(eval_env, training=False, norm_reward=False)  # EvalCallback syncs its stats
        algo = PPO if cfg["algo"] == "ppo" else SAC
        model = algo("MlpPolicy", venv, seed=args.seed, device="cpu", tensorboard_log=str(run / "tb"), **hyper)
        per_call = venv.num_envs  # callbacks count calls of env.step; each call is num_envs slot steps
        callbacks = [
            EvalCallback(
                eval_env,
                n_eval_episodes=int(cfg["n_eval_episodes"]),
                eval_freq=max(int(cfg["eval_freq"]) // per_call, 1),
                log_path=str(run / "eval"),
                best_model_save_path=str(run / "best"),
                verbose=0,
            ),
            CheckpointCallback(
                save_freq=max(int(cfg["checkpoint_freq"]) // per_call, 1),
                save_path=str(run / "checkpoints"),
                name_prefix="model",
            ),
        ]
        if args.suite and cfg.get("curve_freq"):  # the learning curve on the validation suite (baselines.curves)
            from baselines.curves import ValidationCurve

            per_size = int(cfg.get("validation_per_size", VALIDATION_PER_SIZE))
            callbacks.append(ValidationCurve(validation_scenarios(per_size), cfg["curve_freq"], run / "curve.csv"))
        model.learn(
            total_timesteps=int(cfg["total_timesteps"]), callback=CallbackList(callbacks), progress_bar=args.progress
        )
    model.save(run / "model.zip")
    vec = model.get_env()
    if isinstance(vec, VecNormalize) and vec.norm_obs:  # plain arrays, not a pickle (baselines/policies.py)
        save_normalization(run / "normalization.npz", vec.obs_rms.mean, vec.obs_rms.var, vec.clip_obs, vec.epsilon)
    # training, not the evaluation below; CPU seconds of this process too (one core: torch runs one thread), which
    # a machine shared with other work does not inflate as it does the wall time
    result["wall_time_s"] = time.perf_counter() - started
    result["cpu_time_s"] = time.process_time() - cpu_started
    result["evaluation"] = evaluate(args, run, int(cfg.get("validation_per_size", VALIDATION_PER_SIZE)))
    (run / "summary.json").write_text(json.dumps(result, indent=2, default=float))
    return result


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["a.b=3", "c=[1, 2]"]`` -> ``{"a.b": 3, "c": [1, 2]}`` (values parsed as YAML)."""
    import argparse

    out = {}
    for item in items:
        try:
            key, value = key_value(item)
        except argparse.ArgumentTypeError as exc:
            raise ValueError(f"--set: {exc}") from None
        out[key] = value
    return out
