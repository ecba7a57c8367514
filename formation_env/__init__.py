"""formation_env: flexible formation control of omnidirectional robots along one path.

``formation_env.parallel_env(**kwargs)`` makes the PettingZoo parallel env; importing the package
registers ``formation_env/OmniFormation-v0`` with both PettingZoo and Gymnasium.
"""

from __future__ import annotations

import gymnasium
import pettingzoo

from formation_env.core import paths
from formation_env.core.config import FormationConfig
from formation_env.gym_env import FormationGymEnv
from formation_env.parallel import FormationParallelEnv, parallel_env
from formation_env.scenarios import SCENARIOS, make_config

__version__ = "0.1.0"
ENV_ID = "formation_env/OmniFormation-v0"

__all__ = [
    "ENV_ID",
    "SCENARIOS",
    "FormationConfig",
    "FormationGymEnv",
    "FormationParallelEnv",
    "make_config",
    "parallel_env",
    "paths",
]

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="formation_env.gym_env:FormationGymEnv")
if ENV_ID not in pettingzoo.parallel_registry:
    pettingzoo.register("parallel", id=ENV_ID, entry_point="formation_env.parallel:FormationParallelEnv")
