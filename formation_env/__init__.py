"""formation_env: flexible formation control of omnidirectional robots along one path.

PettingZoo's factories are here and in :mod:`formation_env.omni_formation_v1`:
``formation_env.parallel_env(**kwargs)`` makes the parallel env, ``formation_env.env(**kwargs)``
the (wrapped) AEC env and ``formation_env.raw_env(**kwargs)`` the unwrapped AEC env. Importing the
package registers ``formation_env/OmniFormation-v1`` with PettingZoo (both forms) and Gymnasium,
whose ``gymnasium.make_vec(ENV_ID, num_envs=...)`` serves the copies from the batched simulator
(:class:`formation_env.vector.FormationVectorEnv`). PettingZoo's registry (``pettingzoo.register``,
``pettingzoo.make``) came with PettingZoo 1.27: with 1.26.1, the lowest release the package supports
(the one AgileRL 2.58 needs), nothing is registered there and ``pettingzoo.make`` is unavailable,
while the factories, the Gymnasium registration and everything else work as with 1.27 and later.
"""

from __future__ import annotations

import gymnasium
import pettingzoo

from formation_env import paths
from formation_env.core.model.config import FormationConfig
from formation_env.families import Scenario, generate
from formation_env.gym_env import FormationGymEnv
from formation_env.omni_formation_v1 import env, parallel_env, raw_env
from formation_env.parallel import FormationParallelEnv
from formation_env.scenarios import SCENARIOS, ConfigKeywordError, make_config

__version__ = "0.2.0"
ENV_ID = "formation_env/OmniFormation-v1"

__all__ = [
    "ENV_ID",
    "SCENARIOS",
    "ConfigKeywordError",
    "FormationConfig",
    "FormationGymEnv",
    "FormationParallelEnv",
    "Scenario",
    "env",
    "generate",
    "make_config",
    "parallel_env",
    "paths",
    "raw_env",
]

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="formation_env.gym_env:FormationGymEnv",
        vector_entry_point="formation_env.vector:FormationVectorEnv",
    )
if hasattr(pettingzoo, "register"):  # PettingZoo >= 1.27; 1.26 has no registry (see above)
    if ENV_ID not in pettingzoo.parallel_registry:
        pettingzoo.register("parallel", id=ENV_ID, entry_point="formation_env.omni_formation_v1:parallel_env")
    if ENV_ID not in pettingzoo.aec_registry:
        pettingzoo.register("aec", id=ENV_ID, entry_point="formation_env.omni_formation_v1:env")
