# SAC on the same parameter-sharing adapter.
algo: sac
env: shared
n_envs: 4
normalize: true       # VecNormalize observations and rewards (observation statistics saved as normalization.npz)
total_timesteps: 300000
eval_freq: 20000
n_eval_episodes: 5
checkpoint_freq: 100000
hyperparams:
  learning_rate: 3.0e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  gamma: 0.99
  tau: 0.005
  policy_kwargs: {net_arch: [128, 128]}
