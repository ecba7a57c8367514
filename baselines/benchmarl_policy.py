"""BenchMARL's MAPPO and IPPO actors as policies over the env's own dicts, read with numpy alone.

``python -m formation_apps.benchmarl_suite`` (which needs BenchMARL, in an environment of its own) trains
one experiment per team size and writes a model folder the main environment reads without it:

- ``config.yaml``: ``algo`` (``mappo`` or ``ippo``), ``env: shared``, ``framework: benchmarl``,
  ``team_sizes`` and the training record (frames, seed, settings, versions, seconds per team size);
- ``actor_n<N>.npz`` for each team size ``N``: the shared actor of that size's experiment as plain
  arrays (:func:`save_actor`), read with ``allow_pickle=False``.

An actor is the MLP from a robot's observation to the parameters of its action distribution,
``weight_k`` ``(in, out)`` and ``bias_k`` ``(out,)`` for layers ``k = 0 .. L-1``, ``activation``
between layers (none after the last); the last layer gives ``2 * 4`` values, the location and the
unmapped scale (BenchMARL's ``NormalParamExtractor`` splits them in halves). The deterministic
action (TorchRL's ``ExplorationType.DETERMINISTIC``, what BenchMARL evaluates) is, for
``distribution``:

- ``tanh_normal`` (BenchMARL's default, ``use_tanh_normal: true``): TorchRL's
  ``TanhNormal.deterministic_sample``, the location through ``SafeTanhTransform``
  (``clip(tanh(loc), -(1 - 1e-6), 1 - 1e-6)``) and then onto ``[action_low, action_high]``
  (``mid + half_width * t``, the identity on the env's ``[-1, 1]``, where TorchRL skips it);
- ``normal`` (``use_tanh_normal: false``): the location itself, which :class:`BenchmarlPolicy`
  clips into the action box as the env would.

The scale never enters the deterministic action. A team size without an actor is refused by
:meth:`BenchmarlPolicy.for_env`, naming it; narrower observation layouts (fewer neighbour slots,
the paper scenarios) are padded with empty slots, as :meth:`baselines.policies.LearnedPolicy.for_env`
pads them.
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.parallel import ACTION_DIM

__all__ = [
    "ALGOS",
    "FRAMEWORK",
    "BenchmarlActor",
    "BenchmarlPolicy",
    "actor_file",
    "check_benchmarl_folder",
    "is_benchmarl_folder",
    "load_actor",
    "save_actor",
]

ALGOS = ("mappo", "ippo")  # config.yaml "algo" of a BenchMARL folder
FRAMEWORK = "benchmarl"  # config.yaml "framework"
ACTIVATIONS = ("tanh", "relu")
DISTRIBUTIONS = ("tanh_normal", "normal")
# TorchRL's SafeTanhTransform clamps tanh to 1 - torch.finfo(float32).resolution
TANH_LIMIT = np.float32(1.0 - float(np.finfo(np.float32).resolution))
_ACTOR = re.compile(r"actor_n(\d+)\.npz")


def actor_file(n_robots: int) -> str:
    """The file name of the actor of teams of ``n_robots`` robots."""
    return f"actor_n{n_robots}.npz"


def is_benchmarl_folder(folder: str | Path) -> bool:
    """Whether ``folder`` looks like a BenchMARL model folder (it holds an ``actor_n<N>.npz``), unchecked."""
    folder = Path(folder)
    return folder.is_dir() and any(_ACTOR.fullmatch(p.name) for p in folder.iterdir())


@dataclass(frozen=True, eq=False)  # arrays: identity, not elementwise, equality
class BenchmarlActor:
    """``obs (K, d) -> deterministic actions (K, 4)`` of a BenchMARL PPO-family actor (see the module docstring)."""

    weights: tuple[np.ndarray, ...]  # (in_k, out_k) float32
    biases: tuple[np.ndarray, ...]  # (out_k,) float32
    activation: str  # one of ACTIVATIONS, between layers
    distribution: str  # one of DISTRIBUTIONS
    low: np.ndarray  # (4,) float32
    high: np.ndarray  # (4,) float32

    @property
    def observation_size(self) -> int:
        return int(self.weights[0].shape[0])

    def distribution_params(self, obs: np.ndarray) -> np.ndarray:
        """The network's output, ``(K, 8)``: the location, then the unmapped scale."""
        x = np.asarray(obs, dtype=np.float32)
        last = len(self.weights) - 1
        for k, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            x = x @ weight + bias
            if k < last:
                x = np.tanh(x) if self.activation == "tanh" else np.maximum(x, np.float32(0))
        return x

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        loc = self.distribution_params(obs)[..., :ACTION_DIM]
        if self.distribution == "normal":
            return loc
        t = np.clip(np.tanh(loc), -TANH_LIMIT, TANH_LIMIT)
        return (self.high + self.low) / np.float32(2) + (self.high - self.low) / np.float32(2) * t


def save_actor(
    path: str | Path,
    weights: list[np.ndarray],
    biases: list[np.ndarray],
    activation: str,
    distribution: str,
    low: Any,
    high: Any,
    n_robots: int,
) -> Path:
    """Write an actor as plain arrays (``.npz``, no pickle); ``weights[k]`` is ``(in, out)``. Checked by reading back."""
    arrays: dict[str, np.ndarray] = {}
    for k, (weight, bias) in enumerate(zip(weights, biases, strict=True)):
        arrays[f"weight_{k}"] = np.asarray(weight, dtype=np.float32)
        arrays[f"bias_{k}"] = np.asarray(bias, dtype=np.float32)
    arrays["activation"] = np.asarray(activation, dtype=np.str_)
    arrays["distribution"] = np.asarray(distribution, dtype=np.str_)
    arrays["action_low"] = np.asarray(low, dtype=np.float32).reshape(-1)
    arrays["action_high"] = np.asarray(high, dtype=np.float32).reshape(-1)
    arrays["n_robots"] = np.asarray(n_robots, dtype=np.int64)
    with Path(path).open("wb") as f:
        np.savez(f, **arrays)
    load_actor(path, n_robots)  # what the loader refuses is never written
    return Path(path)


def load_actor(path: str | Path, n_robots: int | None = None) -> BenchmarlActor:
    """Read and check an ``actor_n<N>.npz`` (``n_robots``: the team size it must be for).

    Raises:
        ValueError: naming the file and the field that is wrong.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise ValueError(f"{path}: missing") from None
    except Exception as exc:  # a truncated or foreign file, or an object array: zipfile, OSError, ValueError ...
        raise ValueError(
            f"{path}: not a readable .npz of actor arrays ({type(exc).__name__}: {' '.join(str(exc).split())[:160]})"
        ) from None
    layers = 0
    while f"weight_{layers}" in arrays:
        layers += 1
    expected = {"activation", "distribution", "action_low", "action_high", "n_robots"}
    expected |= {f"{name}_{k}" for k in range(max(layers, 1)) for name in ("weight", "bias")}
    missing, extra = sorted(expected - set(arrays)), sorted(set(arrays) - expected)
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}")
    if extra:
        raise ValueError(f"{path}: unexpected arrays {', '.join(extra)} (layers are numbered 0 .. {layers - 1})")
    text = {}
    for name, allowed in (("activation", ACTIVATIONS), ("distribution", DISTRIBUTIONS)):
        value = arrays[name]
        if value.shape != () or value.dtype.kind != "U" or str(value) not in allowed:
            raise ValueError(f"{path}: {name}: expected one of {allowed}, got {value!r}")
        text[name] = str(value)
    n = arrays["n_robots"]
    if n.shape != () or n.dtype.kind not in "iu" or int(n) < 1:
        raise ValueError(f"{path}: n_robots: expected a positive integer, got {n!r}")
    if n_robots is not None and int(n) != n_robots:
        raise ValueError(f"{path}: n_robots: the actor is for teams of {int(n)} robots, the file name says {n_robots}")
    weights, biases = [], []
    width = None
    for k in range(layers):
        weight, bias = arrays[f"weight_{k}"], arrays[f"bias_{k}"]
        if weight.ndim != 2 or (width is not None and weight.shape[0] != width):
            want = "(in, out)" if width is None else f"({width}, out), the output size of layer {k - 1}"
            raise ValueError(f"{path}: weight_{k} has shape {weight.shape}, expected {want}")
        if bias.shape != (weight.shape[1],):
            raise ValueError(f"{path}: bias_{k} has shape {bias.shape}, expected ({weight.shape[1]},)")
        for name, a in ((f"weight_{k}", weight), (f"bias_{k}", bias)):
            if a.dtype.kind != "f":
                raise ValueError(f"{path}: {name}: expected floats, got dtype {a.dtype}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{path}: {name}: holds non-finite values")
        width = weight.shape[1]
        weights.append(weight.astype(np.float32))
        biases.append(bias.astype(np.float32))
    if width != 2 * ACTION_DIM:
        raise ValueError(
            f"{path}: weight_{layers - 1} gives {width} outputs, expected {2 * ACTION_DIM} (a location and a "
            f"scale per action entry)"
        )
    bounds = []
    for name in ("action_low", "action_high"):
        a = arrays[name]
        if a.shape != (ACTION_DIM,) or a.dtype.kind != "f" or not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: {name}: expected {ACTION_DIM} finite floats, got shape {a.shape}")
        bounds.append(a.astype(np.float32))
    if not np.all(bounds[0] < bounds[1]):
        raise ValueError(f"{path}: action_low must be below action_high, got {bounds[0]} and {bounds[1]}")
    return BenchmarlActor(tuple(weights), tuple(biases), text["activation"], text["distribution"], *bounds)


def check_benchmarl_folder(run: str | Path, cfg: dict[str, Any]) -> dict[int, BenchmarlActor]:
    """Check a BenchMARL model folder whose ``config.yaml`` reads as ``cfg``; returns its actors by team size.

    Raises:
        ValueError: naming the file (and field) that is wrong, one line.
    """
    run = Path(run)
    path = run / "config.yaml"
    if cfg.get("algo") not in ALGOS:
        raise ValueError(f"{path}: algo: expected one of {ALGOS}, got {cfg.get('algo')!r}")
    if cfg.get("framework") != FRAMEWORK:
        raise ValueError(f"{path}: framework: expected {FRAMEWORK!r}, got {cfg.get('framework')!r}")
    if cfg.get("env") != "shared":
        raise ValueError(f"{path}: env: expected 'shared' (one actor for every robot), got {cfg.get('env')!r}")
    sizes = cfg.get("team_sizes")
    if (
        not isinstance(sizes, list)
        or not sizes
        or not all(type(n) is int and n >= 1 for n in sizes)
        or len(set(sizes)) != len(sizes)
    ):
        raise ValueError(f"{path}: team_sizes: expected a list of distinct positive integers, got {sizes!r}")
    actors = {n: load_actor(run / actor_file(n), n) for n in sizes}
    stray = sorted(p.name for p in run.iterdir() if _ACTOR.fullmatch(p.name) and p.name not in map(actor_file, sizes))
    if stray:
        raise ValueError(f"{path}: team_sizes: {sizes} does not list {', '.join(stray)}, which the folder holds")
    first = next(iter(actors.values()))
    for n, actor in actors.items():
        if actor.observation_size != first.observation_size:
            raise ValueError(
                f"{run / actor_file(n)}: weight_0 reads observations of size {actor.observation_size}, the "
                f"folder's other actors {first.observation_size}"
            )
    return actors


class BenchmarlPolicy:
    """BenchMARL's shared actors acting for every robot, the actor of the team's size.

    Made for an env with :meth:`for_env`, it reads an env with fewer neighbour slots than the actors
    (trained with ``max_degree=4``) too, padding its observations with empty slots.

    Args:
        actors: the actor of each team size (:func:`check_benchmarl_folder`).
        agents: the env's agent names, in order (their number picks the actor).
        source: the model folder, named in errors.
    """

    def __init__(self, actors: dict[int, BenchmarlActor], agents: list[str], source: str | Path | None = None):
        self.actors, self.agents = dict(actors), list(agents)
        self.source = None if source is None else Path(source)
        self._widen: Any = None  # (K, env's size) -> (K, the actors' size), set by for_env

    @classmethod
    def load(cls, run: str | Path, agents: list[str]) -> BenchmarlPolicy:
        """The actors of a ``python -m formation_apps.benchmarl_suite`` folder, checked whole first.

        Raises:
            ValueError: naming the file and what is wrong.
        """
        from baselines.policies import check_model_folder

        cfg, actors, _ = check_model_folder(run)
        if cfg["algo"] not in ALGOS:
            raise ValueError(f"{Path(run) / 'config.yaml'}: algo: expected one of {ALGOS}, got {cfg['algo']!r}")
        return cls(actors, agents, source=run)

    @property
    def observation_size(self) -> int:
        return next(iter(self.actors.values())).observation_size

    def _where(self) -> str:
        return str(self.source) if self.source is not None else "BenchMARL actors"

    def actor(self) -> BenchmarlActor:
        """The actor of this team's size.

        Raises:
            ValueError: there is none; names the team size and the sizes there are.
        """
        n = len(self.agents)
        if n not in self.actors:
            raise ValueError(
                f"{self._where()}: no actor for teams of {n} robots ({actor_file(n)}); it has actors for "
                f"{', '.join(str(k) for k in sorted(self.actors))} robots"
            )
        return self.actors[n]

    def for_agents(self, agents: list[str]) -> BenchmarlPolicy:
        """The same actors acting for another team (of the same observation layout)."""
        other = copy.copy(self)
        other.agents = list(agents)
        return other

    def for_env(self, env: Any) -> BenchmarlPolicy:
        """The actor of ``env``'s team size acting for its robots (a parallel env), reading its observations.

        Raises:
            ValueError: no actor for the team size, or the actors do not take the env's observations
                (names both sizes, and ``max_degree`` when the env has more neighbour slots).
        """
        layout = env.layout
        other = self.for_agents(env.possible_agents)
        other.actor()
        other._widen = layout.reader_of(self.observation_size, self._where())
        return other

    def fits(self, env: Any) -> bool:
        """Whether :meth:`for_env` takes ``env``."""
        try:
            self.for_env(env)
        except ValueError:
            return False
        return True

    def reset(self, seed: int | None = None) -> None:
        """Stateless (feed-forward actors)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        actor = self.actor()
        live = [a for a in self.agents if a in observations]
        obs = np.array([observations[a] for a in live], dtype=np.float32)
        if self._widen is not None:
            obs = self._widen(obs)
        actions = np.clip(actor(obs), actor.low, actor.high).astype(np.float32, copy=False)
        return dict(zip(live, actions))
