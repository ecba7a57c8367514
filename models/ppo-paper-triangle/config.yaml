algo: ppo
scenario: paper-triangle
suite: null
seed: 0
env: shared
n_envs: 8
normalize: true
total_timesteps: 1000000
eval_freq: 20000
n_eval_episodes: 5
checkpoint_freq: 100000
hyperparams:
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs:
    net_arch:
    - 128
    - 128
    log_std_init: -1.0
