"""The formation task as a BenchMARL task (needs ``benchmarl``, which pins ``torchrl<0.12``).

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from baselines.benchmarl_task import FormationTask

    task = FormationTask.from_kwargs(scenario="paper-triangle", max_steps=250)
    config = ExperimentConfig.get_from_yaml()
    config.loggers = ["csv"]  # BenchMARL's default adds wandb, which is not installed with it
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
               critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=config).run()

A scenario family's training pool (:func:`formation_env.splits.train_pool`) is a task of its own, one per
team size (BenchMARL's task has one fixed group of agents)::

    task = FormationTask.from_pool(5, 64)  # 64 training scenarios of 5 robots; each copy draws one per reset

Value-based algorithms (``QmixConfig``, ``VdnConfig``, ``IqlConfig``) ask for discrete actions: the task then
makes its envs with ``action_type="discrete"`` (``Discrete(153)`` per robot, the grid documented in
:class:`formation_env.parallel.FormationParallelEnv`); the others get the continuous ones, as
``ExperimentConfig.prefer_continuous_actions`` chooses.

BenchMARL's envs are :class:`formation_env.torchrl_env.FormationTorchRLEnv`: ``num_envs`` copies stepped as
one batch of the compiled core (a vectorised env, as BenchMARL's VMAS tasks are, so BenchMARL adds no
``SerialEnv``), copy ``k`` seeded with ``seed + k``. The robots form one group ``"robot"``, whose flat infos
(``formation_env.parallel.INFO_KEYS``) are ``("robot", "info", key)``. BenchMARL 1.5 pins ``torchrl<0.12``,
so it cannot be installed beside this project's ``torchrl`` extra: install it in an environment of its own,
with the ``stacks`` extra (docs/integrations.md, "Version pins").
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

from benchmarl.environments.common import TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

import formation_env
from formation_env.core.model.config import FormationConfig
from formation_env.torchrl_env import GROUP, FormationTorchRLEnv

__all__ = ["FormationTask", "GROUP", "POOL"]

POOL = "pool"  # the config key of a pool task: {"n_robots", "size", "first_seed"} of formation_env.splits.train_pool


def _make(
    num_envs: int, config: dict[str, Any], pool: list[FormationConfig] | None, seed: int | None, device: Any
) -> EnvBase:
    if pool is None:
        env = FormationTorchRLEnv(num_envs, device=device, **config)
    else:
        env = FormationTorchRLEnv(num_envs, device=device, pool=pool)
    if seed is not None:
        env.set_seed(seed)  # copy k: seed + k
    return env


class FormationTask(TaskClass):
    """BenchMARL task class of ``formation_env/OmniFormation-v1``.

    ``config`` holds the env's keyword arguments (:meth:`from_kwargs`), or, for a pool task
    (:meth:`from_pool`), ``config["pool"]`` names the training pool and the other keys override
    fields of every scenario's :class:`~formation_env.core.model.config.FormationConfig`. Either is plain
    data: BenchMARL logs and pickles it; a pool's configs are built on first use and kept out of
    pickles (they hold the path tables, tens of megabytes).
    """

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> FormationTask:
        """The task with these keyword arguments of :func:`formation_env.parallel_env` (checked here)."""
        formation_env.parallel_env(**kwargs).close()  # an unknown keyword fails now, naming it
        return cls(name="omni_formation", config=dict(kwargs))

    @classmethod
    def from_pool(cls, n_robots: int, pool_size: int, first_seed: int = 0, **overrides: Any) -> FormationTask:
        """The task of ``train_pool(n_robots, pool_size, first_seed)``: each env copy draws one of these
        training scenarios at every reset (:class:`~formation_env.torchrl_env.FormationTorchRLEnv`'s ``pool``).

        Args:
            n_robots: the team size (one fixed group of ``n_robots`` agents, as BenchMARL needs).
            pool_size: the number of training scenarios, as :func:`formation_env.splits.train_pool` takes it
                (checked here).
            first_seed: the first scenario's generator seed, likewise.
            **overrides: fields of every scenario's config (``max_steps=100``, ``action_type="discrete"``, ...);
                an unknown one fails here, naming it.
        """
        pool = {"n_robots": n_robots, "size": pool_size, "first_seed": first_seed}
        task = cls(name=f"omni_formation_pool_n{n_robots}", config={POOL: pool, **overrides})
        task.pool_configs()  # builds and checks the pool now
        return task

    def pool_configs(self, action_type: str | None = None) -> list[FormationConfig] | None:
        """A pool task's scenario configs (``action_type`` overriding the task's), else None."""
        if POOL not in self.config:
            return None
        overrides = {k: v for k, v in self.config.items() if k != POOL}
        if action_type is not None:
            overrides["action_type"] = action_type
        key = overrides.get("action_type", "continuous")
        cache = self.__dict__.setdefault("_pool_cache", {})
        if key not in cache:
            from formation_env.splits import train_pool

            p = self.config[POOL]
            scenarios = train_pool(p["n_robots"], p["size"], p["first_seed"])
            cache[key] = [s.config(**copy.deepcopy(overrides)) for s in scenarios]
        return cache[key]

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state.pop("_pool_cache", None)  # rebuilt from config on first use
        return state

    def _configs(self) -> list[FormationConfig]:
        return self.pool_configs() or [formation_env.make_config(**self.config)]

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        wanted = "continuous" if continuous_actions else "discrete"
        given = self.config.get("action_type", wanted)
        if given != wanted:
            raise ValueError(
                f"action_type: the task was made with action_type={given!r}, but the algorithm asks for {wanted} "
                f"actions (continuous_actions={continuous_actions})"
            )
        pool = self.pool_configs(wanted)
        config = {} if pool is not None else {**copy.deepcopy(self.config), "action_type": wanted}
        return lambda: _make(num_envs, config, pool, seed, device)

    def supports_continuous_actions(self) -> bool:
        return self.config.get("action_type", "continuous") == "continuous"

    def supports_discrete_actions(self) -> bool:
        return self.config.get("action_type", "discrete") == "discrete"

    def has_state(self) -> bool:
        return False  # TorchRL's PettingZooWrapper reads no global state from a parallel env

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return max(int(c.max_steps) for c in self._configs())  # a pool's longest episode

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"robot_{i}" for i in range(self._configs()[0].n_robots)]}

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    # BenchMARL builds its models from the specs of one copy: the env's specs lead with the copies' dimension,
    # so these read the unbatched specs (as BenchMARL's VMAS task does).
    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            if "info" in spec[group].keys():
                del spec[(group, "info")]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        for group in self.group_map(env):
            del spec[(group, "observation")]
        return spec

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    @staticmethod
    def env_name() -> str:
        return "formation_env"
