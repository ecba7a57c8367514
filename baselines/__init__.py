"""RL baselines on stable-baselines3 (needs the ``rl`` extra)."""

from baselines.vec_env import SharedPolicyVecEnv

__all__ = ["SharedPolicyVecEnv"]
