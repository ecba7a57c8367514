"""What every controller in this package looks like: a policy over the env's own dicts."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    """``reset`` at the start of an episode, then ``act`` once per step.

    ``act`` takes the env's observation dict (``{"robot_0": obs, ...}``) and returns its action
    dict, so that the benchmark treats NMPC, feedback and learned policies alike.
    """

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


def env_config(env: Any) -> Any:
    """The :class:`formation_env.FormationConfig` behind a parallel env, a Gymnasium view or a wrapper (or itself)."""
    from formation_env.core.model.config import FormationConfig

    if isinstance(env, FormationConfig):
        return env
    for candidate in (env, getattr(env, "unwrapped", None), getattr(getattr(env, "unwrapped", None), "parallel", None)):
        config = getattr(candidate, "config", None)
        if config is not None:
            return config
    raise ValueError(f"env: expected a formation_env environment, got {type(env).__name__}")
