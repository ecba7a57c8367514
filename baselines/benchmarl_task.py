"""The formation task as a BenchMARL task (needs ``benchmarl``, which pins ``torchrl<0.12``).

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from baselines.benchmarl_task import FormationTask

    task = FormationTask.from_kwargs(scenario="paper-triangle", max_steps=250)
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
               critic_model_config=MlpConfig.get_from_yaml(), seed=0, config=ExperimentConfig.get_from_yaml()).run()

BenchMARL builds its envs with TorchRL's ``PettingZooWrapper`` over :func:`formation_env.parallel_env`
(``num_envs`` copies in a TorchRL ``SerialEnv`` when more than one); the robots form one group
``"robot"``, whose flat infos (``formation_env.parallel.INFO_KEYS``) become ``("robot", "info", key)``.
BenchMARL 1.5 cannot be installed beside torchrl 0.15 (this project's ``torchrl`` extra): install it in
an environment of its own (``pip install benchmarl`` brings torchrl 0.11).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

from benchmarl.environments.common import TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase, PettingZooWrapper, SerialEnv

import formation_env

__all__ = ["FormationTask", "GROUP"]

GROUP = "robot"  # TorchRL groups robot_0 .. robot_{N-1} by their names' prefix


def _make(config: dict[str, Any], seed: int | None, device: Any) -> EnvBase:
    return PettingZooWrapper(env=formation_env.parallel_env(**config), use_mask=False, seed=seed, device=device)


class FormationTask(TaskClass):
    """BenchMARL task class of ``formation_env/OmniFormation-v0``; ``config`` holds the env's keyword arguments."""

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> FormationTask:
        """The task with these keyword arguments of :func:`formation_env.parallel_env` (checked here)."""
        formation_env.parallel_env(**kwargs).close()  # an unknown keyword fails now, naming it
        return cls(name="omni_formation", config=dict(kwargs))

    def get_env_fun(
        self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any
    ) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("continuous_actions: the formation task has continuous actions only")
        config = copy.deepcopy(self.config)
        if num_envs == 1:
            return lambda: _make(config, seed, device)
        # copy k seeded with seed + k (as Gymnasium's vector envs do), so the copies differ
        makers = [lambda k=k: _make(config, None if seed is None else seed + k, device) for k in range(num_envs)]
        return lambda: SerialEnv(num_envs, makers, device=device)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_state(self) -> bool:
        return False  # TorchRL's PettingZooWrapper reads no global state from a parallel env

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(formation_env.make_config(**self.config).max_steps)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"robot_{i}" for i in range(formation_env.make_config(**self.config).n_robots)]}

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            if "info" in spec[group].keys():
                del spec[(group, "info")]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.observation_spec.clone()
        for group in self.group_map(env):
            del spec[(group, "observation")]
        return spec

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec

    @staticmethod
    def env_name() -> str:
        return "formation_env"
