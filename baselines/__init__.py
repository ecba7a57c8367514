"""RL baselines: SB3 policies and vec env (the ``rl`` extra) and a BenchMARL task class (the ``stacks`` extra).

The names below load on first use, so ``baselines.benchmarl_task`` imports where stable-baselines3 is absent.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__all__ = ["LearnedPolicy", "SharedPolicyVecEnv"]

_HOMES = {"LearnedPolicy": "baselines.policies", "SharedPolicyVecEnv": "baselines.vec_env"}


def __getattr__(name: str) -> Any:
    if name not in _HOMES:
        raise AttributeError(f"module 'baselines' has no attribute {name!r}")
    return getattr(import_module(_HOMES[name]), name)
