"""An SB3 ``VecEnv`` over the formation ParallelEnv with parameter sharing.

Every robot of every env copy is one slot, so one SB3 policy acts for all robots (the
MAPPO/IPPO-style shared-parameter baseline). Written here rather than taken from SuperSuit: with
gymnasium 1.x, pettingzoo 1.27 and SB3 2.x, SuperSuit's VecEnv has no working ``seed`` (so
``PPO(seed=...)`` crashes), its copies start from the same state after a pre-reset, and it never
sets ``TimeLimit.truncated`` (VecMonitor and VecNormalize do work with it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from formation_env.parallel import FormationParallelEnv


class SharedPolicyVecEnv(VecEnv):
    """``n_envs`` copies of a parallel env, each robot of each copy one slot of the VecEnv.

    Slot ``e * n_robots + i`` is robot ``i`` of copy ``e``. Copies are seeded ``seed + e * n_robots``
    (distinct) at the first reset after :meth:`seed`; later resets continue each copy's own
    generator. When a copy's episode ends, all its slots report ``done``, carry
    ``terminal_observation`` and ``TimeLimit.truncated`` in their infos, and the copy is reset.

    Args:
        env_fn: makes one parallel env (for example ``lambda: formation_env.parallel_env()``).
        n_envs: number of copies.
    """

    def __init__(self, env_fn: Callable[[], FormationParallelEnv], n_envs: int = 1):
        if not (isinstance(n_envs, int) and n_envs >= 1):
            raise ValueError(f"n_envs: expected a positive integer, got {n_envs!r}")
        self.envs = [env_fn() for _ in range(n_envs)]
        self.agents = list(self.envs[0].possible_agents)
        self.n_agents = len(self.agents)
        first = self.agents[0]
        super().__init__(
            n_envs * self.n_agents, self.envs[0].observation_space(first), self.envs[0].action_space(first)
        )
        self._obs = np.zeros((self.num_envs, *self.observation_space.shape), dtype=np.float32)
        self._actions: np.ndarray | None = None

    # ------------------------------------------------------------------ stepping
    def reset(self) -> np.ndarray:
        for e, env in enumerate(self.envs):
            seed = self._seeds[e * self.n_agents]
            options = self._options[e * self.n_agents] or None
            obs, infos = env.reset(seed=seed, options=options)
            self._write(e, obs)
            for i, a in enumerate(self.agents):
                self.reset_infos[e * self.n_agents + i] = infos[a]
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called before step_async()")
        actions = self._actions.reshape(len(self.envs), self.n_agents, -1)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for e, env in enumerate(self.envs):
            obs, rew, term, trunc, info = env.step(dict(zip(self.agents, actions[e])))
            done = not env.agents
            for i, a in enumerate(self.agents):
                k = e * self.n_agents + i
                rewards[k] = rew[a]
                dones[k] = done
                infos[k] = dict(info[a])
                if done:
                    infos[k]["TimeLimit.truncated"] = bool(trunc[a] and not term[a])
                    infos[k]["terminal_observation"] = obs[a]
            if done:
                obs, reset_infos = env.reset()
                for i, a in enumerate(self.agents):
                    self.reset_infos[e * self.n_agents + i] = reset_infos[a]
            self._write(e, obs)
        self._actions = None
        return self._obs.copy(), rewards, dones, infos

    def _write(self, e: int, obs: dict[str, np.ndarray]) -> None:
        self._obs[e * self.n_agents : (e + 1) * self.n_agents] = [obs[a] for a in self.agents]

    def close(self) -> None:
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ attribute access (per slot)
    def _copies(self, indices: VecEnvIndices) -> list[FormationParallelEnv]:
        return [self.envs[k // self.n_agents] for k in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(env, attr_name) for env in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for env in self._copies(indices):
            setattr(env, attr_name, deepcopy(value))

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:  # fmt: skip
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._copies(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]  # the copies are plain ParallelEnvs

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [env.render() for env in self.envs]
