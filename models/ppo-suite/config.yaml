algo: ppo
scenario: paper-triangle
suite: train
seed: 1
env: shared
n_envs: 64
pool_size: 64
validation_per_size: 10
normalize: true
total_timesteps: 96000000
eval_freq: 16000000
n_eval_episodes: 33
checkpoint_freq: 16000000
curve_freq: 12000000
hyperparams:
  n_steps: 32
  batch_size: 4224
  n_epochs: 2
  learning_rate: lin_1.0e-3
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
    - 64
    - 64
    log_std_init: -1.5
    activation_fn: relu
