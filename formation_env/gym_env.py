"""Centralised single-agent Gymnasium view of the formation task (for SB3 and friends)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from formation_env.core.model.discrete_actions import N_ACTIONS
from formation_env.parallel import ACTION_DIM, INFO_KEYS, FormationParallelEnv

__all__ = ["FormationGymEnv"]


class FormationGymEnv(gym.Env):
    """One agent controls every robot of a :class:`~formation_env.parallel.FormationParallelEnv`.

    - Observation: the robots' observations concatenated, ``(N * obs_dim,)`` float32.
    - Action: the robots' actions concatenated, ``Box(-1, 1, (N * 4,), float32)``; with
      ``action_type="discrete"``, ``MultiDiscrete([153] * N)``, each robot's action index (the parallel
      env's table).
    - Reward: the sum of the robots' rewards. ``terminated``/``truncated`` are the robots' (they
      end together).
    - Info: the parallel env's flat keys (``formation_env.parallel.INFO_KEYS``), each an array over
      the robots: ``(N,)`` for a scalar (``info["formation_error"][i]`` is robot ``i``'s), ``(N, 3)``
      for ``wheel_speeds`` and ``pose``. The same keys at reset and every step, so Gymnasium's vector
      envs stack them into ``(num_envs, N, ...)`` arrays.

    Takes the same keyword arguments as the parallel env. ``gymnasium.make_vec(ENV_ID, num_envs=...)``
    serves many copies from the batched simulator (:class:`formation_env.vector.FormationVectorEnv`).
    """

    metadata = FormationParallelEnv.metadata

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        self.parallel = FormationParallelEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        agents = self.parallel.possible_agents
        self._agents = agents
        box = self.parallel.observation_space(agents[0])
        n = len(agents)
        self.observation_space = spaces.Box(np.tile(box.low, n), np.tile(box.high, n), dtype=np.float32)
        self._discrete = self.parallel.action_table is not None
        self.action_space: spaces.Space = (
            spaces.MultiDiscrete(np.full(n, N_ACTIONS))
            if self._discrete
            else spaces.Box(-1.0, 1.0, (n * ACTION_DIM,), dtype=np.float32)
        )

    def _join(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([obs[a] for a in self._agents])

    def _info(self, infos: dict[str, dict[str, Any]]) -> dict[str, np.ndarray]:
        rows = [infos[a] for a in self._agents]
        return {k: np.array([r[k] for r in rows], dtype=np.float64) for k in INFO_KEYS}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, infos = self.parallel.reset(seed=seed, options=options)  # validates both before using either
        super().reset(seed=None if seed is None else int(seed))  # gymnasium refuses numpy integers
        return self._join(obs), self._info(infos)

    def step(self, action: np.ndarray):
        if self._discrete:  # indices, checked by the parallel env (integers in [0, 153))
            rows = np.asarray(action)
            if rows.shape != self.action_space.shape:
                raise ValueError(
                    f"action: expected {self.action_space.shape[0]} action indices, got shape {rows.shape}"
                )
        else:
            a = np.asarray(action, dtype=np.float64)
            if a.shape != self.action_space.shape:
                raise ValueError(f"action: expected shape {self.action_space.shape}, got {a.shape}")
            rows = a.reshape(len(self._agents), ACTION_DIM)
        obs, rew, term, trunc, infos = self.parallel.step(dict(zip(self._agents, rows)))
        reward = float(sum(rew.values()))
        return self._join(obs), reward, any(term.values()), any(trunc.values()), self._info(infos)

    def render(self):
        return self.parallel.render()

    def close(self) -> None:
        self.parallel.close()
