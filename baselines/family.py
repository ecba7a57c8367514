"""Training across a scenario family: one SB3 VecEnv whose slots are robots of every team size.

A batch holds one team size (its arrays are ``(B, N, ...)``), so the family's VecEnv joins one
:class:`baselines.vec_env.SharedPolicyVecEnv` per team size, each over a pool of training
scenarios of that size (:func:`formation_env.splits.train_pool`) whose copies draw a new scenario
at every reset. Every scenario pads its observation to ``formation_env.families.DEGREE``
neighbour slots, so all slots share one observation and one action space, and one shared policy
acts for teams of 3 to 8 robots.

:class:`ConcatVecEnv` is written here: SB3 ships no VecEnv that concatenates VecEnvs (its
``DummyVecEnv`` and ``SubprocVecEnv`` take single envs), and SuperSuit's ``ConcatVecEnv`` has no
working ``seed`` with these versions.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from baselines.vec_env import SharedPolicyVecEnv
from formation_env.families import TEAM_SIZES
from formation_env.splits import VALIDATION_SEED_BASE, train_pool

__all__ = ["ConcatVecEnv", "family_vec_env", "family_scenarios", "TEAM_RANGE", "VALIDATION_SEED"]

TEAM_RANGE = tuple(range(TEAM_SIZES[0], TEAM_SIZES[1] + 1))
VALIDATION_SEED = VALIDATION_SEED_BASE  # validation scenarios' first generator seed (training pools start at 0)


class ConcatVecEnv(VecEnv):
    """VecEnvs of one observation shape and action space as one: the slots of ``envs[0]``, then ``envs[1]``, ...

    The observation space is the smallest box holding every env's. :meth:`seed` gives ``envs[k]``
    the seed ``seed + (the copies before it)`` (an env's copies: its ``n_copies``, else its slots),
    so that copy ``c`` of the whole is seeded ``seed + c``, the rule of every batched entry point.
    """

    def __init__(self, envs: Sequence[VecEnv]):
        self.envs = list(envs)
        if not self.envs:
            raise ValueError("envs: expected at least one VecEnv, got none")
        first = self.envs[0]
        for k, env in enumerate(self.envs[1:], start=1):
            if env.observation_space.shape != first.observation_space.shape or env.action_space != first.action_space:
                raise ValueError(
                    f"envs[{k}]: expected the observation shape {first.observation_space.shape} and the action "
                    f"space of envs[0], got {env.observation_space.shape} and {env.action_space}"
                )
        low = np.min([env.observation_space.low for env in self.envs], axis=0)
        high = np.max([env.observation_space.high for env in self.envs], axis=0)
        space = gym.spaces.Box(low, high, dtype=first.observation_space.dtype)
        self.sizes = [env.num_envs for env in self.envs]
        self.starts = np.concatenate([[0], np.cumsum(self.sizes)]).astype(int)
        super().__init__(int(self.starts[-1]), space, first.action_space)

    def _split(self, values: np.ndarray) -> list[np.ndarray]:
        return [values[a:b] for a, b in zip(self.starts[:-1], self.starts[1:])]

    def seed(self, seed: int | None = None) -> list[int | None]:
        if seed is None:
            return [s for env in self.envs for s in env.seed(None)]
        copies = np.concatenate([[0], np.cumsum([getattr(env, "n_copies", env.num_envs) for env in self.envs])])
        return [s for env, start in zip(self.envs, copies.tolist()) for s in env.seed(seed + int(start))]

    def reset(self) -> np.ndarray:
        for env, opts in zip(self.envs, self._split(np.array(self._options, dtype=object))):
            if any(opts):
                env.set_options(list(opts))
        obs = np.concatenate([env.reset() for env in self.envs])
        self._reset_options()
        self._gather_reset_infos()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        for env, part in zip(self.envs, self._split(np.asarray(actions))):
            env.step_async(part)

    def step_wait(self) -> VecEnvStepReturn:
        parts = [env.step_wait() for env in self.envs]
        obs = np.concatenate([p[0] for p in parts])
        rewards = np.concatenate([p[1] for p in parts])
        dones = np.concatenate([p[2] for p in parts])
        infos = [info for p in parts for info in p[3]]
        self._gather_reset_infos()
        return obs, rewards, dones, infos

    def _gather_reset_infos(self) -> None:
        self.reset_infos = [info for env in self.envs for info in env.reset_infos]

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _route(self, indices: VecEnvIndices) -> list[tuple[VecEnv, list[int]]]:
        """``(env, its local indices)`` for the slots ``indices``, in slot order."""
        out: list[tuple[VecEnv, list[int]]] = []
        for i in self._get_indices(indices):
            k = int(np.searchsorted(self.starts, i, side="right")) - 1
            local = i - int(self.starts[k])
            if out and out[-1][0] is self.envs[k]:
                out[-1][1].append(local)
            else:
                out.append((self.envs[k], [local]))
        return out

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [v for env, idx in self._route(indices) for v in env.get_attr(attr_name, idx)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for env, idx in self._route(indices):
            env.set_attr(attr_name, value, idx)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        return [
            v
            for env, idx in self._route(indices)
            for v in env.env_method(method_name, *method_args, indices=idx, **method_kwargs)
        ]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [v for env, idx in self._route(indices) for v in env.env_is_wrapped(wrapper_class, idx)]


def family_scenarios(per_size: int, first_seed: int = 0, team_sizes: Sequence[int] = TEAM_RANGE) -> list[Any]:
    """``train_pool(n, per_size, first_seed)`` of every team size, interleaved: 3, 4, ..., 8 robots, 3, 4, ..."""
    pools = [train_pool(n, per_size, first_seed) for n in team_sizes]
    return [pool[k] for k in range(per_size) for pool in pools]


def family_vec_env(
    copies_per_size: int,
    pool_size: int,
    first_seed: int = 0,
    team_sizes: Sequence[int] = TEAM_RANGE,
    step_infos: bool = True,
) -> ConcatVecEnv:
    """The family's training VecEnv: ``copies_per_size`` copies per team size, each drawing from a pool.

    Team size ``n`` draws from ``train_pool(n, pool_size, first_seed)``: the training split only,
    never the test suite. Seed it with :meth:`ConcatVecEnv.seed` before the first reset. ``step_infos``:
    as :class:`~baselines.vec_env.SharedPolicyVecEnv`'s.
    """
    if not (isinstance(copies_per_size, int) and copies_per_size >= 1):
        raise ValueError(f"copies_per_size: expected a positive integer, got {copies_per_size!r}")
    if not (isinstance(pool_size, int) and pool_size >= 1):
        raise ValueError(f"pool_size: expected a positive integer, got {pool_size!r}")
    envs = []
    for n in team_sizes:
        pool = [s.config() for s in train_pool(n, pool_size, first_seed)]
        envs.append(SharedPolicyVecEnv(None, copies_per_size, pool=pool, step_infos=step_infos))
    return ConcatVecEnv(envs)
