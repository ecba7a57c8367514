algo: ppo
scenario: paper-triangle
suite: train
seed: 0
env: shared
n_envs: 4
pool_size: 64
validation_per_size: 2
normalize: true
total_timesteps: 12000000
eval_freq: 400000
n_eval_episodes: 33
checkpoint_freq: 1000000
hyperparams:
  n_steps: 128
  batch_size: 4224
  n_epochs: 5
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
    - 256
    - 256
    log_std_init: -1.0
