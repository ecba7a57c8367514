"""Episodes of many copies at once: the batched path behind the vector envs.

:class:`FormationBatch` keeps, for ``B`` copies of one episode definition (or of a pool of them), what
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

from formation_env.core.kernels.episodes import (
    INFO_METRICS,
    INFO_PENALTY,
    INFO_POSE,
    INFO_TERMS,
    INFO_WHEELS,
    N_INFO,
    Episodes,
)
from formation_env.core.model import validators
from formation_env.core.model.config import FormationConfig
from formation_env.core.model.config_checks import check_reset_options
from formation_env.core.model.discrete_actions import N_ACTIONS, discrete_action_table
from formation_env.core.model.injected_faults import FaultModel
from formation_env.core.model.layout import METRIC_FIELDS, N_TERM
from formation_env.core.sim import FormationSim
from formation_env.parallel import INFO_KEYS, REWARD_KEYS, FormationParallelEnv

__all__ = ["ASSIGNMENTS", "FormationBatch"]


ASSIGNMENTS = ("cycle", "sample")
MAX_COPIES = 10**8  # copies of one batch: far beyond any machine's memory (each takes ~1 kB per robot)


class FormationBatch:
    """``batch`` copies of the formation task with per-copy episodes.

    Args:
        config: the episode definition of every copy, or a pool of them (a sequence of configs of one
            team size, observation layout, ``dt`` and faults: a scenario family's training pool; see
            :mod:`formation_env.core.kernels.scenario_pool`).
        batch: number of copies ``B``.
        assignment: with a pool, which scenario a copy runs: ``"cycle"``, copy ``b`` always runs
            ``config[b % P]``; ``"sample"``, each reset of a copy draws one uniformly, from a generator
            of the copy's own seeded apart from its episode's (so copy ``b`` seeded ``s`` on scenario
            ``c`` runs exactly as a single env of ``config[c]`` seeded ``s``).

    Attributes (arrays shaped ``(B, ...)``, rewritten by :meth:`reset` and :meth:`step`):
        obs: ``(B, N, obs_dim)`` float32, what the robots observe (after the faults, if any).
        reward: ``(B, N)`` float64, each robot's reward, the termination penalty included.
        terminated, truncated: ``(B,)`` bool, the episode ends of the last step.
        penalty: ``(B,)`` float64, ``termination_penalty`` where the last step terminated, else 0.
        steps: ``(B,)`` int64, steps since each copy's reset.
        scenario: ``(B,)`` int64, the pool index each copy runs (zeros without a pool).
        action_tables: with ``action_type="discrete"`` (the same for every pool entry), ``(P, 153, 4)``,
            each pool entry's table of continuous actions (``formation_env.core.model.discrete_actions``), which
            :meth:`look_up` indexes; None with continuous actions.
    """

    def __init__(self, config: FormationConfig | Sequence[FormationConfig], batch: int, assignment: str = "cycle"):
        if assignment not in ASSIGNMENTS:
            raise ValueError(f"assignment: expected one of {ASSIGNMENTS}, got {assignment!r}")
        self.assignment = assignment
        self.batch = batch = validators.integer("batch", batch, 1, MAX_COPIES)
        self.sim = FormationSim(config, batch=batch, name="config")
        self.pool = self.sim.configs
        self.scenario = self.sim.scenario  # the simulator's array, shared
        self.config = self.pool[0]
        config = self.config
        for k, cfg in enumerate(self.pool[1:], start=1):
            if cfg.action_type != config.action_type:
                raise ValueError(
                    f"config[{k}].action_type: expected {config.action_type!r} as in config[0] (one batch shares its "
                    f"action space), got {cfg.action_type!r}"
                )
        self.action_tables = (
            np.stack([discrete_action_table(cfg) for cfg in self.pool]) if config.action_type == "discrete" else None
        )
        self._max_steps = np.array([c.max_steps for c in self.pool], dtype=np.int64)
        self._penalty = np.array([float(c.termination_penalty) for c in self.pool])
        self._pickers: list[np.random.Generator | None] = [None] * batch
        self.n = self.sim.n
        self.out = self.sim.new_output()
        self.rngs: list[np.random.Generator | None] = [None] * batch
        self.steps = np.zeros(batch, dtype=np.int64)
        self.obs = np.zeros((batch, self.n, self.sim.obs_dim), dtype=np.float32)
        self.reward = np.zeros((batch, self.n))
        self.terminated = np.zeros(batch, dtype=np.bool_)
        self.truncated = np.zeros(batch, dtype=np.bool_)
        self.penalty = np.zeros(batch)
        self.restart = np.zeros(batch, dtype=np.bool_)
        self.reward_sum = np.zeros(batch)
        self._ready = False  # every copy has a generator (has been reset)
        self.episodes = Episodes(
            self.restart,
            np.zeros(batch, dtype=np.uint64),
            np.zeros((batch, 4 * self.n)),
            self.steps,
            self.terminated,
            self.truncated,
            self.penalty,
            self.reward,
            self.reward_sum,
            self.obs,
            np.zeros_like(self.obs),
            np.zeros((N_INFO, batch, self.n)),
            self.scenario,
            self._max_steps,
            self._penalty,
            self.sim._pool_end,
        )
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
        seeds = [validators.seed("seed", s) for s in seeds]
        given = check_reset_options(self.config, options, self.sim.geometry)
        fresh = {
            b: (np.random.default_rng(seed), np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,))))
            for b, seed in zip(idx.tolist(), seeds)
            if seed is not None or self.rngs[b] is None
        }
        rngs = [fresh[b][0] if b in fresh else self.rngs[b] for b in idx.tolist()]
        pickers = [fresh[b][1] if b in fresh else self._pickers[b] for b in idx.tolist()]
        if given:  # drawn, checked, and only then kept: a rejected call changes nothing
            kept = [g.bit_generator.state for g in rngs + pickers], self.scenario[idx].copy()
            try:
                self._assign(idx, pickers)
                poses, s = self.sim.initial_arrays(rngs, idx)
                poses, s = given.get("poses", poses), given.get("s", s)
                self.sim.check_start(
                    np.broadcast_to(poses, (len(idx), self.n, 3)), np.broadcast_to(s, (len(idx), self.n)), idx, given
                )
            except ValueError:
                for g, state in zip(rngs + pickers, kept[0]):
                    g.bit_generator.state = state
                self.sim.assign(idx, kept[1])
                raise
        else:
            self._assign(idx, pickers)
        for b, (rng, picker) in fresh.items():
            self.rngs[b], self._pickers[b] = rng, picker
            self.episodes.rng_state[b] = rng.bit_generator.ctypes.state_address  # what episode steps draw from
        if given:
            out = self.sim.reset_arrays(poses, s, given.get("twists"), out=self.out, copies=idx)
        else:  # the common case (every autoreset): one compiled call from the draws to the first outputs
            out = self.sim.start(idx, rngs, self.out)
        self._ready = self._ready or all(rng is not None for rng in self.rngs)
        self.steps[idx] = 0
        self.terminated[idx] = False
        self.truncated[idx] = False
        self.restart[idx] = False
        self.penalty[idx] = 0.0
        self.reward[idx] = 0.0
        self.reward_sum[idx] = 0.0
        if self._faults is None:
            self.obs[idx] = out.obs[idx]
        else:  # each copy's faults draw from a generator of their own, after its initial state (as the single env)
            for b in idx.tolist():
                fm = self._faults[b]
                fm.reset(np.random.default_rng(self.rngs[b].integers(2**63)), out.obs[b : b + 1])
                self.obs[b] = fm.observe(out.obs[b : b + 1])[0]
        return idx

    def _assign(self, copies: np.ndarray, pickers: list[np.random.Generator]) -> None:
        """Draw each reset copy's scenario from its picker, with ``assignment="sample"`` and a pool."""
        if self.assignment == "sample" and len(self.pool) > 1:
            self.sim.assign(copies, [p.integers(len(self.pool)) for p in pickers])

    def look_up(self, actions: Any, name: str = "actions") -> np.ndarray:
        """``action_type="discrete"``: action indices ``(B, N)``, integers in ``[0, 153)``, to the continuous
        actions ``(B, N, 4)`` they stand for (each copy's pool entry's table) for :meth:`step` and
        :meth:`step_episodes`. Errors name ``name``."""
        if self.action_tables is None:
            raise ValueError(
                f"{name}: action indices need action_type='discrete' (this batch's actions are continuous)"
            )
        idx = np.asarray(actions)
        if idx.shape != (self.batch, self.n) or idx.dtype.kind not in "biu":
            raise ValueError(
                f"{name}: expected integer action indices of shape {(self.batch, self.n)} (action_type='discrete'), "
                f"got an array of dtype {idx.dtype} and shape {idx.shape}"
            )
        if idx.dtype.kind == "b":  # indices 0 and 1, as Gymnasium's Discrete takes bools (not a mask)
            idx = idx.astype(np.intp)
        if idx.min() < 0 or idx.max() >= N_ACTIONS:
            bad = idx[(idx < 0) | (idx >= N_ACTIONS)]
            raise ValueError(f"{name}: expected action indices in [0, {N_ACTIONS}), got {bad[0]}")
        if len(self.pool) == 1:
            return self.action_tables[0][idx]
        return self.action_tables[self.scenario[:, None], idx]

    def step(self, actions: np.ndarray) -> None:
        """Advance every copy by ``dt`` with ``actions`` ``(B, N, 4)``; read the results from the attributes.

        Copies whose episode ended are stepped too: reset them first (the vector envs do).
        """
        actions = validators.action_array("actions", actions)
        if self._faults is None:
            out = self.sim.step(actions, out=self.out)
        else:
            parts = [fm.actuate(actions[b : b + 1]) for b, fm in enumerate(self._faults)]
            first = np.concatenate([p[0] for p in parts])
            second = np.concatenate([p[1] for p in parts])
            out = self.sim.step(second, out=self.out, first=first, fraction=np.array([p[2] for p in parts]))
        self.steps += 1
        np.copyto(self.terminated, out.terminated)
        if len(self.pool) == 1:
            np.greater_equal(self.steps, self.config.max_steps, out=self.truncated)
            np.multiply(self.terminated, float(self.config.termination_penalty), out=self.penalty)
        else:
            np.greater_equal(self.steps, self._max_steps[self.scenario], out=self.truncated)
            np.multiply(self.terminated, self._penalty[self.scenario], out=self.penalty)
        if np.any(self.sim.path_end != np.inf):
            self.truncated |= self.sim.s.max(axis=1) >= self.sim.path_end
        np.subtract(out.reward, self.penalty[:, None], out=self.reward)
        if self._faults is None:
            self.obs[:] = out.obs
        else:
            for b, fm in enumerate(self._faults):
                self.obs[b] = fm.observe(out.obs[b : b + 1])[0]

    def step_episodes(self, actions: np.ndarray, obs: np.ndarray | None = None, info: np.ndarray | None = None) -> None:
        """One vector step with ``NEXT_STEP`` autoresets: copies in ``restart`` reset, the others step.

        A copy whose episode ended on the previous call (``restart``) is reset from its generator,
        ignoring its action (reward 0, neither flag set); every other copy steps with ``actions``
        ``(B, N, 4)``. ``restart`` is then set where an episode ended, and ``reward_sum`` holds each
        copy's reward summed over its robots. Without faults, and unless restarts draw their scenario
        from a pool (``assignment="sample"``), this is one compiled call over the batch
        (:mod:`formation_env.core.kernels.episodes`); it gives what :meth:`step` then :meth:`reset` of the
        restarting copies give.

        Args:
            obs: an array ``(B, N, obs_dim)`` float32 to receive the observations too (e.g. one to hand
                out), besides :attr:`obs`.
            info: an array ``(N_INFO, B, N)`` to receive the info block (:meth:`info_dict` names its rows).

        :meth:`step` and :meth:`reset` do not read ``restart``: mixing them with this call, clear it
        (``reset`` does for the copies it resets).
        """
        if not self._ready:
            raise RuntimeError("step_episodes() before every copy was reset")
        actions = validators.action_array("actions", actions)
        if actions.shape != (self.batch, self.n, 4):
            raise ValueError(f"actions: expected shape {(self.batch, self.n, 4)}, got {actions.shape}")
        for name, given, dtype in (("obs", obs, np.float32), ("info", info, np.float64)):
            shape = self.obs.shape if name == "obs" else (N_INFO, self.batch, self.n)
            if given is not None and not (
                isinstance(given, np.ndarray)
                and given.shape == shape
                and given.dtype == dtype
                and given.flags.c_contiguous
            ):
                raise ValueError(f"{name}: expected a C-contiguous {np.dtype(dtype).name} array of shape {shape}")
        episodes = self.episodes
        if obs is not None or info is not None:
            episodes = episodes._replace(
                obs_out=episodes.obs_out if obs is None else obs, info_out=episodes.info_out if info is None else info
            )
        if self._faults is None and (self.assignment == "cycle" or len(self.pool) == 1):
            self.sim.step_episodes(actions, episodes, self.out)
            return
        # faults, or restarts that draw their scenario: the steps and resets in Python
        due = np.flatnonzero(self.restart)
        self.step(actions)
        if len(due):
            self.reset(due)
        np.logical_or(self.terminated, self.truncated, out=self.restart)
        # robot by robot, in order, as the single view and the kernel add them (np.sum adds pairwise from 8 on)
        np.copyto(self.reward_sum, self.reward[:, 0])
        for i in range(1, self.n):
            self.reward_sum += self.reward[:, i]
        episodes.obs_out[...] = self.obs
        self.info_block(episodes.info_out)

    def info_block(self, block: np.ndarray | None = None) -> np.ndarray:
        """The infos of the last step or reset as one array ``(N_INFO, B, N)`` (into ``block`` if given)."""
        out, sim = self.out, self.sim
        block = np.empty((N_INFO, self.batch, self.n)) if block is None else block
        block[INFO_TERMS : INFO_TERMS + N_TERM] = np.moveaxis(out.reward_terms, -1, 0)
        block[INFO_PENALTY] = self.penalty[:, None]
        block[INFO_METRICS : INFO_METRICS + len(METRIC_FIELDS)] = np.moveaxis(out.metrics, -1, 0)
        block[INFO_WHEELS : INFO_WHEELS + 3] = np.moveaxis(sim.wheels, -1, 0)
        block[INFO_POSE : INFO_POSE + 3] = np.moveaxis(sim.pose, -1, 0)
        return block

    @staticmethod
    def info_dict(block: np.ndarray) -> dict[str, np.ndarray]:
        """The flat info keys (``formation_env.parallel.INFO_KEYS``) as views of an info block: ``(B, N)``
        arrays, ``(B, N, 3)`` for ``wheel_speeds`` and ``pose``."""
        infos = {k: block[INFO_TERMS + j] for j, k in enumerate(REWARD_KEYS[:N_TERM])}
        infos[REWARD_KEYS[N_TERM]] = block[INFO_PENALTY]
        infos.update({k: block[INFO_METRICS + j] for j, k in enumerate(METRIC_FIELDS)})
        infos["wheel_speeds"] = block[INFO_WHEELS : INFO_WHEELS + 3].transpose(1, 2, 0)
        infos["pose"] = block[INFO_POSE : INFO_POSE + 3].transpose(1, 2, 0)
        assert tuple(infos) == INFO_KEYS
        return infos

    def close(self) -> None:
        """Later resets and steps raise ``RuntimeError`` (after a step under way in another thread has returned)."""
        self.sim.close()

    # the kernel draws through raw addresses of the generators' states: a copy (pickle, deepcopy) has
    # generators of its own, whose addresses are taken anew
    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        for b, rng in enumerate(self.rngs):
            if rng is not None:
                self.episodes.rng_state[b] = rng.bit_generator.ctypes.state_address

    def observation_space(self) -> Any:
        """One robot's observation space: the parallel env's, or the smallest box holding every pool entry's."""
        from gymnasium import spaces

        envs = [FormationParallelEnv(config=cfg) for cfg in self.pool]
        boxes = [env.observation_space(env.possible_agents[0]) for env in envs]
        if len(boxes) == 1:
            return boxes[0]
        low = np.min([b.low for b in boxes], axis=0)
        high = np.max([b.high for b in boxes], axis=0)
        return spaces.Box(low, high, dtype=boxes[0].dtype)

    def info_arrays(self) -> dict[str, np.ndarray]:
        """The flat info keys (``formation_env.parallel.INFO_KEYS``) of the last step or reset, in new arrays."""
        return self.info_dict(self.info_block())
