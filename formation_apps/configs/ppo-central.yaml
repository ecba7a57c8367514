# Centralised PPO on the gymnasium view: joint observation, joint action, summed reward.
algo: ppo
env: central
n_envs: 8
normalize: true       # VecNormalize observations and rewards (observation statistics saved as normalization.npz)
total_timesteps: 1000000
eval_freq: 20000
n_eval_episodes: 5
checkpoint_freq: 100000
hyperparams:
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: {net_arch: [256, 256], log_std_init: -1.0}
