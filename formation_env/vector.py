"""Gymnasium vector env of the formation task, served by the batched simulator.

    import gymnasium as gym
    import formation_env

    envs = gym.make_vec("formation_env/OmniFormation-v1", num_envs=1000, vectorization_mode="vector_entry_point")

is :class:`FormationVectorEnv`: one ``step`` call advances every copy in one compiled call (no Python
loop over copies or robots). Each copy is the Gymnasium view :class:`formation_env.gym_env.FormationGymEnv`:
same spaces, rewards, episode ends and infos, so ``vectorization_mode="sync"`` gives the same trajectories,
in each of Gymnasium's autoreset modes (``make_vec(..., autoreset_mode="SameStep")`` here,
``make_vec(..., vectorization_mode="sync", vector_kwargs={"autoreset_mode": "SameStep"})`` there).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from formation_env.batch import FormationBatch
from formation_env.core.kernels.episodes import N_INFO
from formation_env.core.model import validators
from formation_env.gym_env import FormationGymEnv
from formation_env.parallel import ACTION_DIM

__all__ = ["FormationVectorEnv"]


class FormationVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`~formation_env.gym_env.FormationGymEnv` stepped as one batch.

    - Spaces: ``single_observation_space`` and ``single_action_space`` are the Gymnasium view's (every
      robot's observation and action concatenated); ``observation_space`` and ``action_space`` batch them
      (``gymnasium.vector.utils.batch_space``): observations ``(num_envs, N * obs_dim)`` float32, actions
      ``(num_envs, N * 4)``; with ``action_type="discrete"``, each copy's ``MultiDiscrete([153] * N)``, which
      ``batch_space`` batches into an integer ``Box(0, 152, (num_envs, N))`` of action indices.
    - Rewards ``(num_envs,)`` float64: the sum over the robots, ``termination_penalty`` included.
    - Seeds: ``reset(seed=s)`` seeds copy ``i`` with ``s + i`` (as ``SyncVectorEnv`` does); a list seeds
      copy by copy. Each copy draws its initial states from its own generator, as a single env does.
    - Autoreset: Gymnasium's three modes, as ``SyncVectorEnv`` steps them (``autoreset_mode``):

      - ``NEXT_STEP`` (the default): a copy whose episode ended is reset alone on the next ``step``,
        which ignores its action and returns its first observation with reward 0 and both flags
        false. The whole step, restarts included, is one compiled call.
      - ``SAME_STEP``: a copy whose episode ends is reset within that ``step``, which returns its
        first observation and its reset infos, with the terminal step's reward and flags; the
        terminal observation is ``infos["final_obs"]`` (an object array, ``None`` for the other
        copies) and the terminal infos ``infos["final_info"]`` (a vector info dict with its masks),
        both with their masks ``_final_obs``, ``_final_info``, and only on steps where a copy ended.
      - ``DISABLED``: no copy is reset by ``step``; stepping a copy whose episode ended raises
        ``RuntimeError`` (naming the copies) until it is reset with
        ``reset(options={"reset_mask": mask})``.

      In every mode ``reset(options={"reset_mask": mask})`` resets the copies where ``mask`` is true.
    - Infos: Gymnasium's vector infos, the flat keys of ``formation_env.parallel.INFO_KEYS`` as arrays
      ``(num_envs, N)`` (``(num_envs, N, 3)`` for ``wheel_speeds`` and ``pose``), each with its ``_key`` mask.
    - Rendering: with ``render_mode="rgb_array"``, ``render()`` returns a tuple of frames, one per copy
      (Gymnasium's vector convention; each frame is the single env's, ``(H, W, 3)`` uint8, drawn by
      :class:`formation_env.render.Renderer`), and ``render(env_index=i)`` copy ``i``'s frame alone
      (as VMAS does), since drawing every copy of a large batch takes tens of milliseconds per copy.

    Args:
        num_envs: number of copies.
        render_mode: ``None`` or ``"rgb_array"``.
        autoreset_mode: an :class:`gymnasium.vector.AutoresetMode` or its value (``"NextStep"``,
            ``"SameStep"``, ``"Disabled"``), as ``SyncVectorEnv`` takes it; ``gymnasium.make_vec(...,
            autoreset_mode=...)`` passes it here.
        **kwargs: the keyword arguments of the parallel env (``scenario``, ``max_steps``, ``config``, ...),
            the same for every copy.
    """

    metadata = {**FormationGymEnv.metadata, "render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        **kwargs: Any,
    ):
        if not (isinstance(num_envs, int | np.integer) and not isinstance(num_envs, bool) and num_envs >= 1):
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected one of {self.metadata['render_modes']} or None, got {render_mode!r}"
                + ("; render a single env to watch an episode in a window" if render_mode == "human" else "")
            )
        try:
            mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AutoresetMode(autoreset_mode)
        except (ValueError, TypeError):
            raise ValueError(
                f"autoreset_mode: expected a gymnasium.vector.AutoresetMode or one of "
                f"{[m.value for m in AutoresetMode]}, got {autoreset_mode!r}"
            ) from None
        view = FormationGymEnv(**kwargs)  # validates the keywords and defines the per-copy spaces
        self.config = view.parallel.config
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        # per instance, as SyncVectorEnv sets them (TorchRL's GymWrapper reads the attribute)
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.single_observation_space = view.observation_space
        self.single_action_space = view.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.batch = FormationBatch(self.config, self.num_envs)
        self.n_robots = self.batch.n
        self._started = False
        self._renderer: Any = None
        view.close()

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every copy (or those of ``options["reset_mask"]``); returns ``(observations, infos)``."""
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        elif isinstance(seed, (list, tuple, np.ndarray)):
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed: expected an int or {self.num_envs} seeds, got {len(seeds)}")
        else:
            raise ValueError(f"seed: expected None, an int or a list of {self.num_envs} seeds, got {seed!r}")
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            copies = np.arange(self.num_envs)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"options['reset_mask']: expected a bool array ({self.num_envs},) with a True value")
            copies = np.flatnonzero(mask)
            if not self._started and not mask.all():
                raise RuntimeError("reset(options={'reset_mask': ...}) before the first full reset()")
        self.batch.reset(copies, [seeds[b] for b in copies.tolist()], options or None)
        if isinstance(seed, int | np.integer):  # the vector env's own generator, as VectorEnv.reset seeds it
            super().reset(seed=int(seed))
        self._started = True
        present = np.zeros(self.num_envs, dtype=np.bool_)
        present[copies] = True
        return self._observations(), self._infos(present)

    def step(self, actions: np.ndarray):
        """Step every copy, resetting those whose episode ended as ``autoreset_mode`` says (class docstring)."""
        if not self._started:
            raise RuntimeError("step() called before reset()")
        if self.batch.action_tables is not None:  # action_type="discrete": indices (num_envs, N) into the table
            a = self.batch.look_up(actions)
        else:
            a = validators.action_array("actions", actions)
            if a.shape != self.action_space.shape:
                raise ValueError(f"actions: expected shape {self.action_space.shape}, got {a.shape}")
            if not np.isfinite(a).all():
                raise ValueError("actions: expected finite values")
        a = a.reshape(self.num_envs, self.n_robots, ACTION_DIM)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            batch = self.batch
            # the step writes the observations and the infos straight into the arrays handed out
            obs = np.empty(batch.obs.shape, dtype=np.float32)
            block = np.empty((N_INFO, self.num_envs, self.n_robots))
            batch.step_episodes(a, obs, block)
            infos = self._info_dict(block, np.ones(self.num_envs, np.bool_))
            rewards, terminated, truncated = batch.reward_sum.copy(), batch.terminated.copy(), batch.truncated.copy()
            return obs.reshape(self.num_envs, -1), rewards, terminated, truncated, infos
        return self._step_without_restarts(a)

    def _step_without_restarts(self, actions: np.ndarray):
        """``SAME_STEP`` and ``DISABLED``: every copy steps; with ``SAME_STEP`` the copies that ended then reset."""
        batch = self.batch
        if self.autoreset_mode == AutoresetMode.DISABLED:
            ended = np.flatnonzero(batch.terminated | batch.truncated)  # kept until a reset clears them
            if len(ended):
                raise RuntimeError(
                    f"step(): the episodes of copies {ended.tolist()} ended and autoreset_mode is DISABLED: "
                    "reset them first with reset(options={'reset_mask': mask}) (no copy was stepped)"
                )
        batch.step(actions)
        # robot by robot, in order, as the single view adds them (np.sum adds pairwise from 8 robots on)
        rewards = batch.reward[:, 0].copy()
        for i in range(1, self.n_robots):
            rewards += batch.reward[:, i]
        terminated, truncated = batch.terminated.copy(), batch.truncated.copy()
        obs = self._observations()
        block = batch.info_block()
        every = np.ones(self.num_envs, np.bool_)
        ended = terminated | truncated
        if self.autoreset_mode == AutoresetMode.DISABLED or not ended.any():
            return obs, rewards, terminated, truncated, self._info_dict(block, every)
        copies = np.flatnonzero(ended)
        final_obs = np.full(self.num_envs, None, dtype=object)
        for b in copies.tolist():
            final_obs[b] = obs[b].copy()
        final_block = block.copy()
        final_block[:, ~ended] = 0.0  # as Gymnasium fills the copies without the key
        batch.reset(copies)  # each from its own generator, as the single env's reset() without a seed
        obs[copies] = batch.obs[copies].reshape(len(copies), -1)
        block[:, copies] = batch.info_block()[:, copies]
        infos: dict[str, Any] = {"final_obs": final_obs, "_final_obs": ended.copy()}
        infos["final_info"], infos["_final_info"] = self._info_dict(final_block, ended), ended.copy()
        infos.update(self._info_dict(block, every))
        return obs, rewards, terminated, truncated, infos

    def _observations(self) -> np.ndarray:
        return self.batch.obs.reshape(self.num_envs, -1).copy()

    def _infos(self, present: np.ndarray) -> dict[str, np.ndarray]:
        block = self.batch.info_block()
        block[:, ~present] = 0.0
        return self._info_dict(block, present)

    def _info_dict(self, block: np.ndarray, present: np.ndarray) -> dict[str, np.ndarray]:
        infos: dict[str, np.ndarray] = {}
        for key, value in FormationBatch.info_dict(block).items():
            infos[key] = value
            infos[f"_{key}"] = present.copy()
        return infos

    def render(self, env_index: int | None = None) -> tuple[np.ndarray, ...] | np.ndarray | None:
        """Frames of the copies' current states: a tuple of every copy's, or copy ``env_index``'s alone.

        Each frame is the one a single env in the same state draws (``(H, W, 3)`` uint8); ``None`` when
        ``render_mode`` is ``None``.
        """
        copies = (
            range(self.num_envs)
            if env_index is None
            else [validators.integer("env_index", env_index, 0, self.num_envs - 1)]
        )
        if self.render_mode is None:
            return None
        if self.closed:
            raise RuntimeError("render() called after close()")
        if not self._started:
            raise RuntimeError("render() called before reset()")
        if self._renderer is None:
            from formation_env.render import Renderer

            self._renderer = Renderer(self.config)
        frames = tuple(self._renderer.draw(self.batch.sim, int(self.batch.steps[b]), b) for b in copies)
        return frames if env_index is None else frames[0]

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.batch.close()  # later steps and resets raise
