"""An SB3 ``VecEnv`` over the batched formation simulator with parameter sharing.

Every robot of every env copy is one slot, so one SB3 policy acts for all robots (the
MAPPO/IPPO-style shared-parameter baseline). All copies step in one compiled call
(:class:`formation_env.batch.FormationBatch`); finished copies are reset alone. Written here rather
than taken from SuperSuit: with gymnasium 1.x, pettingzoo 1.27 and SB3 2.x, SuperSuit's VecEnv has no
working ``seed`` (so ``PPO(seed=...)`` crashes), its copies start from the same state after a
pre-reset, and it never sets ``TimeLimit.truncated`` (VecMonitor and VecNormalize do work with it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from copy import deepcopy
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from formation_env.batch import FormationBatch
from formation_env.core.kernels.scenario_pool import check_pool
from formation_env.core.model.config import FormationConfig
from formation_env.parallel import ACTION_DIM, FormationParallelEnv, _info_dict


class SharedPolicyVecEnv(VecEnv):
    """``n_envs`` copies of a parallel env, each robot of each copy one slot of the VecEnv.

    Slot ``e * n_robots + i`` is robot ``i`` of copy ``e``. Copy ``e`` is seeded ``seed + e`` at the
    first reset after :meth:`seed` (every batched entry point of formation_env seeds so, as
    Gymnasium's vector envs do); later resets continue each copy's own generator, so copy ``e`` runs
    exactly as ``env_fn()`` seeded ``seed + e``. When a copy's episode ends, all
    its slots report ``done``, carry ``terminal_observation`` and ``TimeLimit.truncated`` in their
    infos, and the copy is reset.

    The copies share one config: ``env_fn()`` is called once, and that env (``self.env``, never stepped)
    answers ``get_attr``, ``set_attr`` and ``env_method`` for every slot; the copies' state lives in
    ``self.batch``.

    With a ``pool`` of configs (one team size and observation layout; a scenario family's training
    pool), each copy runs one of them and draws another at each reset (``FormationBatch`` with
    ``assignment="sample"``); the observation space's bounds are then the union of the pool's.

    With ``action_type="discrete"`` each slot's action space is the env's ``Discrete(153)`` (for SB3's DQN),
    its action an index into the env's table.

    Args:
        env_fn: makes one parallel env (for example ``lambda: formation_env.parallel_env()``); with a
            ``pool`` it may be None (an env of ``pool[0]``).
        n_envs: number of copies.
        pool: configs the copies draw their scenario from (default: ``env_fn()``'s only).
        step_infos: each slot's info of a step carries the env's info keys (``formation_env.parallel.INFO_KEYS``);
            with False a step's infos are empty dicts but for the keys of an episode's end
            (``terminal_observation``, ``TimeLimit.truncated``), which is all SB3's algorithms and
            ``VecMonitor`` read: training uses it, where building a thousand dicts per step took about
            half of a PPO rollout's time. Reset infos keep every key.
    """

    def __init__(
        self,
        env_fn: Callable[[], FormationParallelEnv] | None,
        n_envs: int = 1,
        pool: Sequence[FormationConfig] | None = None,
        step_infos: bool = True,
    ):
        if not (isinstance(n_envs, int) and n_envs >= 1):
            raise ValueError(f"n_envs: expected a positive integer, got {n_envs!r}")
        if env_fn is None and not pool:
            raise ValueError("env_fn: expected a callable making a parallel env (or a non-empty pool), got None")
        self.env = env_fn() if env_fn is not None else FormationParallelEnv(config=pool[0])
        self.n_copies = n_envs
        if pool is None:
            self.batch = FormationBatch(self.env.config, n_envs)
        else:
            if env_fn is not None and self.env.config.n_robots != pool[0].n_robots:
                raise ValueError(
                    f"pool: expected configs of env_fn()'s {self.env.config.n_robots} robots, "
                    f"got {pool[0].n_robots} in pool[0]"
                )
            self.batch = FormationBatch(check_pool(pool), n_envs, assignment="sample")
        self.agents = list(self.env.possible_agents)
        self.n_agents = len(self.agents)
        first = self.agents[0]
        space = self.env.observation_space(first) if pool is None else self.batch.observation_space()
        super().__init__(n_envs * self.n_agents, space, self.env.action_space(first))
        self._actions: np.ndarray | None = None
        self._renderer: Any = None
        self.step_infos = bool(step_infos)

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed copy ``e`` with ``seed + e`` at the next reset; returns each slot's seed (its copy's).

        SB3's own rule, ``seed + slot``, would seed copy ``e`` with ``seed + e * n_robots``.
        """
        if seed is None:  # as SB3 does: distinct copies all the same
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._seeds = [int(seed) + e for e in range(self.n_copies) for _ in range(self.n_agents)]
        return self._seeds

    # ------------------------------------------------------------------ stepping
    def reset(self) -> np.ndarray:
        n = self.n_agents
        seeds = [self._seeds[e * n] for e in range(self.n_copies)]
        options = [self._options[e * n] or None for e in range(self.n_copies)]
        if all(o is None for o in options):
            self.batch.reset(None, seeds)
        else:  # options differ between slots: reset copy by copy
            for e in range(self.n_copies):
                self.batch.reset([e], [seeds[e]], options[e])
        self._store_reset_infos(np.arange(self.n_copies))
        self._reset_seeds()
        self._reset_options()
        return self._observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called before step_async()")
        batch = self.batch
        if batch.action_tables is None:
            batch.step(self._actions.reshape(self.n_copies, self.n_agents, ACTION_DIM))
        else:  # action_type="discrete": one index per slot (SB3's DQN)
            batch.step(batch.look_up(self._actions.reshape(self.n_copies, self.n_agents)))
        self._actions = None
        done = batch.terminated | batch.truncated
        rewards = batch.reward.reshape(-1).astype(np.float32)
        dones = np.repeat(done, self.n_agents)
        infos = self._infos() if self.step_infos else [{} for _ in range(self.num_envs)]
        ended = np.flatnonzero(done)
        if len(ended):
            limit = (batch.truncated & ~batch.terminated).tolist()
            for e in ended.tolist():
                for i in range(self.n_agents):
                    info = infos[e * self.n_agents + i]
                    info["TimeLimit.truncated"] = limit[e]
                    info["terminal_observation"] = batch.obs[e, i].copy()
            batch.reset(ended)
            self._store_reset_infos(ended)
        return self._observations(), rewards, dones, infos

    def _observations(self) -> np.ndarray:
        return self.batch.obs.reshape(self.num_envs, -1).copy()

    def _infos(self, copies: np.ndarray | None = None) -> list[dict[str, Any]]:
        """Each slot's flat info (``formation_env.parallel.INFO_KEYS``) for ``copies`` (default all), slot order."""
        b = self.batch
        idx = slice(None) if copies is None else copies
        terms = b.out.reward_terms[idx].reshape(-1, b.out.reward_terms.shape[-1]).tolist()
        metrics = b.out.metrics[idx].reshape(-1, b.out.metrics.shape[-1]).tolist()
        wheels = b.sim.wheels[idx].reshape(-1, 3).copy()
        pose = b.sim.pose[idx].reshape(-1, 3).copy()
        penalty = np.repeat(b.penalty[idx], self.n_agents).tolist()
        return [_info_dict(*row) for row in zip(terms, metrics, wheels, pose, penalty)]

    def _store_reset_infos(self, copies: np.ndarray) -> None:
        for k, info in zip(self._slots(copies), self._infos(copies)):
            self.reset_infos[k] = info

    def _slots(self, copies: np.ndarray) -> list[int]:
        return (np.asarray(copies)[:, None] * self.n_agents + np.arange(self.n_agents)).reshape(-1).tolist()

    def close(self) -> None:
        self.env.close()
        self.batch.close()  # later steps and resets raise
        if self._renderer is not None:
            self._renderer.close()

    # ------------------------------------------------------------------ attribute access (per slot)
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.env, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Sets the attribute of the shared env (so of every copy: they share one config)."""
        setattr(self.env, attr_name, deepcopy(value))

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        method = getattr(self.env, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]  # the copies are plain ParallelEnvs

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One frame per copy (``rgb_array``) when the env was made with ``render_mode="rgb_array"``."""
        if self.env.render_mode != "rgb_array":
            return [None] * self.n_copies
        if self._renderer is None:
            from formation_env.render import Renderer

            self._renderer = Renderer(self.batch.config, human=False)
        sim = self.batch.sim
        return [
            self._renderer.draw(SimpleNamespace(pose=sim.pose[e : e + 1], s=sim.s[e : e + 1]), int(step))
            for e, step in enumerate(self.batch.steps)
        ]
