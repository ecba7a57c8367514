"""RL baselines on stable-baselines3 (needs the ``rl`` extra)."""

from baselines.policies import LearnedPolicy
from baselines.vec_env import SharedPolicyVecEnv

__all__ = ["LearnedPolicy", "SharedPolicyVecEnv"]
