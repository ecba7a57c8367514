"""Episodes of many copies at once: the batched path behind the vector envs.

:class:`FormationBatch` keeps, for ``B`` copies of one episode definition, what
:class:`formation_env.parallel.FormationParallelEnv` keeps for one: a seeded generator per copy,
the step counter, the episode-end rules (termination, ``max_steps``, the end of an open path) and
the ``termination_penalty``. A step is one call of the compiled simulator over ``(B, N, ...)``
arrays; copies are reset alone, each from its own generator, so copy ``b`` seeded with ``s`` runs
exactly as a single env seeded with ``s``. The Gymnasium vector env (:mod:`formation_env.vector`)
and the parameter-sharing SB3 VecEnv (:mod:`baselines.vec_env`) only translate these arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from formation_env.core import checks
from formation_env.core.config import FormationConfig
from formation_env.core.config_checks import check_reset_options
from formation_env.core.faults import FaultModel
from formation_env.core.layout import METRIC_FIELDS, N_TERM
from formation_env.core.sim import FormationSim
from formation_env.parallel import INFO_KEYS, REWARD_KEYS

__all__ = ["FormationBatch"]


class FormationBatch:
    """``batch`` copies of the formation task with per-copy episodes.

    Args:
        config: the episode definition (the same for every copy).
        batch: number of copies ``B``.

    Attributes (arrays shaped ``(B, ...)``, rewritten by :meth:`reset` and :meth:`step`):
        obs: ``(B, N, obs_dim)`` float32, what the robots observe (after the faults, if any).
        reward: ``(B, N)`` float64, each robot's reward, the termination penalty included.
        terminated, truncated: ``(B,)`` bool, the episode ends of the last step.
        penalty: ``(B,)`` float64, ``termination_penalty`` where the last step terminated, else 0.
        steps: ``(B,)`` int64, steps since each copy's reset.
    """

    def __init__(self, config: FormationConfig, batch: int):
        self.config = config
        self.batch = batch
        self.sim = FormationSim(config, batch=batch)
        self.n = self.sim.n
        self.out = self.sim.new_output()
        self.rngs: list[np.random.Generator | None] = [None] * batch
        self.steps = np.zeros(batch, dtype=np.int64)
        self.obs = np.zeros((batch, self.n, self.sim.obs_dim), dtype=np.float32)
        self.reward = np.zeros((batch, self.n))
        self.terminated = np.zeros(batch, dtype=np.bool_)
        self.truncated = np.zeros(batch, dtype=np.bool_)
        self.penalty = np.zeros(batch)
        faults = config.faults
        self._faults = (
            [FaultModel(faults, self.sim.layout, 1, self.n, config.wheel_speed_limit) for _ in range(batch)]
            if faults is not None and faults.active
            else None
        )

    def reset(
        self,
        copies: Sequence[int] | np.ndarray | None = None,
        seeds: Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> np.ndarray:
        """Reset ``copies`` (default all), copy ``copies[k]`` seeded with ``seeds[k]`` (None: continue its generator).

        ``options`` as :meth:`formation_env.parallel.FormationParallelEnv.reset` takes them (the same for
        every copy reset). Both are checked before any generator is touched. Returns the copies reset.
        """
        idx = np.arange(self.batch) if copies is None else np.asarray(copies, dtype=np.int64).reshape(-1)
        seeds = [None] * len(idx) if seeds is None else list(seeds)
        if len(seeds) != len(idx):
            raise ValueError(f"seeds: expected one per copy reset ({len(idx)}), got {len(seeds)}")
        seeds = [checks.seed("seed", s) for s in seeds]
        given = check_reset_options(self.config, options, self.sim.geometry)
        for b, seed in zip(idx.tolist(), seeds):
            if seed is not None or self.rngs[b] is None:
                self.rngs[b] = np.random.default_rng(seed)
        poses, s = self.sim.initial_arrays([self.rngs[b] for b in idx.tolist()])
        out = self.sim.reset_arrays(
            given.get("poses", poses), given.get("s", s), given.get("twists"), out=self.out, copies=idx
        )
        self.steps[idx] = 0
        self.terminated[idx] = False
        self.truncated[idx] = False
        self.penalty[idx] = 0.0
        self.reward[idx] = 0.0
        if self._faults is None:
            self.obs[idx] = out.obs[idx]
        else:  # each copy's faults draw from a generator of their own, after its initial state (as the single env)
            for b in idx.tolist():
                fm = self._faults[b]
                fm.reset(np.random.default_rng(self.rngs[b].integers(2**63)), out.obs[b : b + 1])
                self.obs[b] = fm.observe(out.obs[b : b + 1])[0]
        return idx

    def step(self, actions: np.ndarray) -> None:
        """Advance every copy by ``dt`` with ``actions`` ``(B, N, 4)``; read the results from the attributes.

        Copies whose episode ended are stepped too: reset them first (the vector envs do).
        """
        actions = np.asarray(actions, dtype=np.float64)
        if self._faults is None:
            out = self.sim.step(actions, out=self.out)
        else:
            parts = [fm.actuate(actions[b : b + 1]) for b, fm in enumerate(self._faults)]
            first = np.concatenate([p[0] for p in parts])
            second = np.concatenate([p[1] for p in parts])
            out = self.sim.step(second, out=self.out, first=first, fraction=np.array([p[2] for p in parts]))
        self.steps += 1
        np.copyto(self.terminated, out.terminated)
        np.greater_equal(self.steps, self.config.max_steps, out=self.truncated)
        if self.sim.path_end != np.inf:
            self.truncated |= self.sim.s.max(axis=1) >= self.sim.path_end
        np.multiply(self.terminated, float(self.config.termination_penalty), out=self.penalty)
        np.subtract(out.reward, self.penalty[:, None], out=self.reward)
        if self._faults is None:
            self.obs[:] = out.obs
        else:
            for b, fm in enumerate(self._faults):
                self.obs[b] = fm.observe(out.obs[b : b + 1])[0]

    def info_arrays(self) -> dict[str, np.ndarray]:
        """The flat info keys (``formation_env.parallel.INFO_KEYS``) as new arrays ``(B, N)`` or ``(B, N, 3)``."""
        out, sim = self.out, self.sim
        infos = {k: out.reward_terms[..., j].copy() for j, k in enumerate(REWARD_KEYS[:N_TERM])}
        infos[REWARD_KEYS[N_TERM]] = np.repeat(self.penalty[:, None], self.n, axis=1)
        infos.update({k: out.metrics[..., j].copy() for j, k in enumerate(METRIC_FIELDS)})
        infos["wheel_speeds"] = sim.wheels.copy()
        infos["pose"] = sim.pose.copy()
        assert tuple(infos) == INFO_KEYS
        return infos
