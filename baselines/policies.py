"""Learned SB3 models as policies over the env's own dicts (``reset`` / ``act``), like the controllers."""

from __future__ import annotations

from pathlib import Path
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

    def __init__(self, model: Any, agents: list[str], central: bool = False, normalizer: Any = None):
        self.model, self.agents, self.central = model, list(agents), central
        self.normalizer = normalizer  # a saved SB3 VecNormalize, for its observation statistics

    @classmethod
    def load(cls, run: str | Path, agents: list[str]) -> LearnedPolicy:
        """The model of a ``formation-env train`` run folder (with its observation normalisation)."""
        import pickle

        import yaml
        from stable_baselines3 import PPO, SAC

        run = Path(run)
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        model = (SAC if cfg["algo"] == "sac" else PPO).load(run / "model.zip", device="cpu")
        normalizer = None
        if (run / "vecnormalize.pkl").is_file():
            with (run / "vecnormalize.pkl").open("rb") as f:
                normalizer = pickle.load(f)  # only its obs_rms and clip_obs are used
        return cls(model, agents, central=cfg["env"] == "central", normalizer=normalizer)

    def _predict(self, obs: np.ndarray) -> np.ndarray:
        if self.normalizer is not None and self.normalizer.norm_obs:
            rms = self.normalizer.obs_rms
            obs = np.clip((obs - rms.mean) / np.sqrt(rms.var + self.normalizer.epsilon),
                          -self.normalizer.clip_obs, self.normalizer.clip_obs).astype(np.float32)  # fmt: skip
        action, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(action, dtype=np.float32)

    def reset(self, seed: int | None = None) -> None:
        """Stateless (feed-forward policies)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.central:
            joint = np.concatenate([observations[a] for a in self.agents])
            return dict(zip(self.agents, self._predict(joint).reshape(len(self.agents), -1)))
        live = [a for a in self.agents if a in observations]
        return dict(zip(live, self._predict(np.stack([observations[a] for a in live]))))
