# PPO with parameter sharing across the scenario families (formation-env train --algo ppo --suite train):
# per team size 3..8, n_envs copies, each drawing a new training scenario from a pool at every reset.
algo: ppo
env: shared
n_envs: 4              # copies per team size (4 x (3+4+...+8) = 132 robot slots)
pool_size: 64          # training scenarios per team size (formation_env.splits.train_pool)
validation_per_size: 10  # validation-suite scenarios per team size in the final evaluation (never the test suite)
normalize: true
total_timesteps: 12000000
eval_freq: 400000      # [slot steps] between evaluations (validation scenarios, never the test suite)
n_eval_episodes: 33
checkpoint_freq: 1000000
hyperparams:
  n_steps: 128
  batch_size: 4224       # a quarter of n_steps x 132 slots
  n_epochs: 5
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [256, 256], log_std_init: -1.0}
