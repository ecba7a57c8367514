"""Learned SB3 models as policies over the env's own dicts (``reset`` / ``act``), like the controllers."""

from __future__ import annotations

from typing import Any

import numpy as np


class LearnedPolicy:
    """An SB3 model acting for every robot.

    Args:
        model: a trained SB3 model (``predict`` is used, deterministic).
        agents: the env's agent names, in order.
        central: the model was trained on the gymnasium view (joint observation and action);
            otherwise it is a shared per-robot policy.
    """

    def __init__(self, model: Any, agents: list[str], central: bool = False):
        self.model, self.agents, self.central = model, list(agents), central

    def reset(self, seed: int | None = None) -> None:
        """Stateless (feed-forward policies)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.central:
            joint = np.concatenate([observations[a] for a in self.agents])
            action, _ = self.model.predict(joint, deterministic=True)
            rows = np.asarray(action, dtype=np.float32).reshape(len(self.agents), -1)
            return dict(zip(self.agents, rows))
        live = [a for a in self.agents if a in observations]
        action, _ = self.model.predict(np.stack([observations[a] for a in live]), deterministic=True)
        return dict(zip(live, np.asarray(action, dtype=np.float32)))
