"""Learned SB3 models as policies over the env's own dicts (``reset`` / ``act``), like the controllers.

A model folder (what ``formation-env train`` writes) holds ``config.yaml`` (``algo``, ``env``,
``normalize``), ``model.zip`` (SB3) and, when the config normalises, ``normalization.npz``: the
observation statistics as plain arrays (``mean``, ``var``, ``clip_obs``, ``epsilon``, ``shape``),
read without pickle. A model folder is trusted input all the same: loading ``model.zip``, like
any SB3 zip, can run code. A folder of BenchMARL's actors (``algo: mappo`` or ``ippo``, plain arrays,
no ``model.zip``) is read by :mod:`baselines.benchmarl_policy`; ``check_model_folder`` and
``LearnedPolicy.load`` hand it over there.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.benchmarl_policy import ALGOS as BENCHMARL_ALGOS
from baselines.benchmarl_policy import BenchmarlPolicy, check_benchmarl_folder
from baselines.numpy_actor import clip_in_place, numpy_actor
from formation_env.parallel import ACTION_DIM

NORMALIZATION = "normalization.npz"
ALGOS = ("ppo", "sac")  # config.yaml "algo": the SB3 class of model.zip
ENVS = ("shared", "central")  # config.yaml "env": one policy per robot, or the joint gymnasium view
# config.yaml "prior" (optional, shared models): the model gives a correction added to this controller's action
PRIORS = ("feedback",)


@dataclass(frozen=True)
class ObsNormalization:
    """VecNormalize's observation statistics: ``clip((obs - mean) / sqrt(var + epsilon), +-clip_obs)``."""

    mean: np.ndarray  # (obs_size,)
    var: np.ndarray  # (obs_size,), >= 0
    clip_obs: float  # > 0
    epsilon: float  # > 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "_std", np.sqrt(self.var + self.epsilon))  # VecNormalize's divisor, computed once

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        z = obs - self.mean
        z /= self._std
        return clip_in_place(z, -self.clip_obs, self.clip_obs).astype(np.float32)


def save_normalization(path: str | Path, mean: Any, var: Any, clip_obs: float, epsilon: float) -> Path:
    """Write observation statistics as plain arrays (``.npz``, no pickle)."""
    mean, var = np.asarray(mean, dtype=np.float64), np.asarray(var, dtype=np.float64)
    with Path(path).open("wb") as f:
        np.savez(
            f,
            mean=mean,
            var=var,
            clip_obs=np.float64(clip_obs),
            epsilon=np.float64(epsilon),
            shape=np.asarray(mean.shape, dtype=np.int64),
        )
    return Path(path)


def load_normalization(path: str | Path, size: int | None = None) -> ObsNormalization:
    """Read and check ``normalization.npz`` (``size``: the model's observation size).

    Raises:
        ValueError: naming the file and what is wrong.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in ("mean", "var", "clip_obs", "epsilon", "shape") if k in data}
    except Exception as exc:  # a truncated or foreign file: zipfile, OSError, ValueError, EOFError ...
        raise ValueError(
            f"{path}: not a readable .npz of normalisation statistics ({type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:160]})"
        ) from None
    missing = {"mean", "var", "clip_obs", "epsilon", "shape"} - set(arrays)
    if missing:
        raise ValueError(f"{path}: missing {', '.join(sorted(missing))}")
    shape = tuple(int(n) for n in np.atleast_1d(arrays["shape"]))
    mean, var = arrays["mean"], arrays["var"]
    if mean.shape != shape or var.shape != shape or len(shape) != 1:
        raise ValueError(
            f"{path}: mean {mean.shape} and var {var.shape} must both have the stored shape {shape} (one axis)"
        )
    if size is not None and shape != (size,):
        raise ValueError(f"{path}: statistics for observations of size {shape[0]}, but model.zip takes {size}")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)):
        raise ValueError(f"{path}: mean and var must be finite, var >= 0")
    clip_obs, epsilon = float(arrays["clip_obs"]), float(arrays["epsilon"])
    if not (clip_obs > 0 and np.isfinite(clip_obs) and epsilon > 0 and np.isfinite(epsilon)):
        raise ValueError(f"{path}: clip_obs and epsilon must be positive numbers, got {clip_obs}, {epsilon}")
    return ObsNormalization(mean.astype(np.float64), var.astype(np.float64), clip_obs, epsilon)


def check_model_folder(run: str | Path) -> tuple[dict[str, Any], Any, ObsNormalization | None]:
    """Load and check a whole model folder: config, model and normalisation.

    Returns:
        ``(config, model, normalization or None)``; for a BenchMARL folder (``algo`` one of
        ``BENCHMARL_ALGOS``) the model is its actors by team size, without normalisation.

    Raises:
        ValueError: naming the file and what is wrong (one line), before any episode runs.
    """
    import yaml

    run = Path(run)
    if not run.is_dir():
        raise ValueError(f"{run}: no such model folder")
    path = run / "config.yaml"
    try:
        cfg = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ValueError(f"{path}: not valid YAML ({getattr(exc, 'problem', None) or exc}{where})") from None
    if not isinstance(cfg, dict):
        raise ValueError(f"{path}: expected a mapping with algo and env, got {type(cfg).__name__}")
    if cfg.get("algo") in BENCHMARL_ALGOS:
        return cfg, check_benchmarl_folder(run, cfg), None
    algo = "ppo" if cfg.get("algo") in ("bc", "dagger") else cfg.get("algo")  # imitation students are PPO models
    if algo not in ALGOS:
        raise ValueError(
            f"{path}: algo: expected one of {ALGOS + ('bc', 'dagger') + BENCHMARL_ALGOS}, got {cfg.get('algo')!r}"
        )
    if cfg.get("env") not in ENVS:
        raise ValueError(f"{path}: env: expected one of {ENVS}, got {cfg.get('env')!r}")
    check_prior(cfg.get("prior"), cfg["env"], f"{path}: prior")
    from stable_baselines3 import PPO, SAC

    path = run / "model.zip"
    if not path.is_file():
        raise ValueError(f"{path}: missing")
    try:
        model = (SAC if algo == "sac" else PPO).load(path, device="cpu")
    except Exception as exc:  # a corrupt zip: BadZipFile, KeyError, RuntimeError, pickle errors ...
        raise ValueError(
            f"{path}: cannot be loaded as an SB3 {algo.upper()} model ({type(exc).__name__}: "
            f"{' '.join(str(exc).split())[:160]})"
        ) from None
    space = model.observation_space
    if space is None or len(space.shape) != 1:
        raise ValueError(f"{path}: expected a flat (1-D) observation space, got {space}")
    norm = None
    path = run / NORMALIZATION
    if path.is_file():
        norm = load_normalization(path, size=space.shape[0])
    elif cfg.get("normalize"):
        old = " (vecnormalize.pkl, a pickle, is no longer read: retrain)" if (run / "vecnormalize.pkl").exists() else ""
        raise ValueError(f"{path}: missing, but config.yaml says normalize: true{old}")
    return cfg, model, norm


def check_prior(prior: Any, env: str, where: str = "prior") -> None:
    """A model's ``prior``: None, or one of :data:`PRIORS` for a shared (per-robot) model.

    Raises:
        ValueError: naming ``where`` and what was expected.
    """
    if prior is None:
        return
    if prior not in PRIORS:
        raise ValueError(f"{where}: expected one of {PRIORS} (or no prior), got {prior!r}")
    if env != "shared":
        raise ValueError(f"{where}: a prior corrects each robot's own action; it needs env: shared, got {env!r}")


class LearnedPolicy:
    """An SB3 model acting for every robot.

    A shared (per-robot) model reads any team of its observation layout. Made for an env with
    :meth:`for_env`, it also reads an env with fewer neighbour slots (a suite model, trained with
    ``max_degree=4``, on a paper scenario), whose observations it pads with empty slots.

    Args:
        model: a trained SB3 model (``predict`` is used, deterministic).
        agents: the env's agent names, in order.
        central: the model was trained on the gymnasium view (joint observation and action);
            otherwise it is a shared per-robot policy.
        normalizer: the observation statistics the model was trained with, if any.
        prior: ``"feedback"``: the model's output is a correction added to the feedback
            controller's action (:class:`controllers.FeedbackPolicy`) and the sum is clipped to
            the action box, so the policy starts from a controller that already keeps the
            formation; made for an env with :meth:`for_env`, whose config the controller needs.
    """

    def __init__(
        self,
        model: Any,
        agents: list[str],
        central: bool = False,
        normalizer: ObsNormalization | None = None,
        prior: str | None = None,
    ):
        check_prior(prior, "central" if central else "shared")
        self.model, self.agents, self.central = model, list(agents), central
        self.normalizer, self.prior = normalizer, prior
        self._prior: Any = None  # the prior controller's actions (array in, array out), set by for_env
        self._actor = numpy_actor(model)  # None: act through model.predict
        self._widen: Any = None  # (K, env's size) -> (K, the model's size), set by for_env
        self.source: Path | None = None  # the model.zip it was loaded from, named in errors

    @classmethod
    def load(cls, run: str | Path, agents: list[str]) -> LearnedPolicy | BenchmarlPolicy:
        """The model of a ``formation-env train`` folder, checked whole first (see ``check_model_folder``);
        a BenchMARL folder's actors as a :class:`~baselines.benchmarl_policy.BenchmarlPolicy`.

        Args:
            run: the model folder (trusted input: loading ``model.zip`` can run code).
            agents: the env's agent names, in order (:meth:`for_env` sets them from an env).

        Raises:
            ValueError: naming the file and what is wrong.
        """
        cfg, model, norm = check_model_folder(run)
        if cfg["algo"] in BENCHMARL_ALGOS:
            return BenchmarlPolicy(model, agents, source=run)
        policy = cls(model, agents, central=cfg["env"] == "central", normalizer=norm, prior=cfg.get("prior"))
        policy.source = Path(run) / "model.zip"
        return policy

    def for_agents(self, agents: list[str]) -> LearnedPolicy:
        """The same model acting for another team of the same observation layout."""
        other = copy.copy(self)  # shares the model and its numpy form
        other.agents = list(agents)
        return other

    def for_env(self, env: Any) -> LearnedPolicy:
        """The same model acting for ``env``'s robots (a parallel env), reading its observations.

        A shared model with more neighbour slots than the env's observation reads it padded with
        empty slots, exactly the observation of the env made with the model's ``max_degree``.

        Raises:
            ValueError: the model does not take the env's observations; names both sizes, and
                ``max_degree`` when the env has more neighbour slots than the model reads.
        """
        layout = env.layout
        other = self.for_agents(env.possible_agents)
        other._widen = None
        size, model = layout.dim, self.observation_size
        if self.central:
            if model != size * len(env.possible_agents) or self.action_size != ACTION_DIM * len(env.possible_agents):
                raise ValueError(
                    f"{self.source or 'model'}: a central model of joint observations of size {model}, the env's "
                    f"{len(env.possible_agents)} robots give {size * len(env.possible_agents)}"
                )
            return other
        if self.action_size != ACTION_DIM:
            raise ValueError(
                f"{self.source or 'model'}: gives actions of size {self.action_size}; the env's robots act with "
                f"{ACTION_DIM}"
            )
        other._widen = layout.reader_of(model, str(self.source or "model"))
        if self.prior is not None:
            other._prior = self.prior_controller(self.prior, env)
        return other

    @staticmethod
    def prior_controller(prior: str, env: Any) -> Any:
        """The prior controller ``prior`` (one of :data:`PRIORS`) for ``env``: ``(obs (K, dim), agents) -> (K, 4)``."""
        check_prior(prior, "shared")
        from controllers.feedback import FeedbackPolicy  # controllers sit below baselines

        return FeedbackPolicy(env).actions

    def fits(self, env: Any) -> bool:
        """Whether :meth:`for_env` takes ``env``."""
        try:
            self.for_env(env)
        except ValueError:
            return False
        return True

    @property
    def observation_size(self) -> int:
        return int(self.model.observation_space.shape[0])

    @property
    def action_size(self) -> int | None:
        shape = getattr(self.model.action_space, "shape", None)
        return int(shape[0]) if shape is not None and len(shape) == 1 else None

    def _predict(self, obs: np.ndarray) -> np.ndarray:
        if self._widen is not None:
            obs = self._widen(obs)
        if self.normalizer is not None:
            obs = self.normalizer(obs)
        if self._actor is not None:
            return self._actor(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)

    def reset(self, seed: int | None = None) -> None:
        """Stateless (feed-forward policies)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.central:
            joint = np.concatenate([observations[a] for a in self.agents])
            return dict(zip(self.agents, self._predict(joint).reshape(len(self.agents), -1)))
        live = [a for a in self.agents if a in observations]
        obs = np.array([observations[a] for a in live])  # np.stack costs 3x as much here
        actions = self._predict(obs)
        if self.prior is not None:
            if self._prior is None:
                raise RuntimeError(
                    f"{self.source or 'model'}: a model with a prior acts once made for an env (for_env)"
                )
            total = self._prior(obs, live)
            total += actions
            actions = clip_in_place(total, -1.0, 1.0)
        return dict(zip(live, actions))
