# PPO with parameter sharing across the scenario families (formation-env train --algo ppo --suite train):
# per team size 3..8, n_envs copies, each drawing a new training scenario from a pool at every reset.
# Hundreds of copies with a small ReLU network, measured side by side with the small-batch configuration (132 slots,
# 256 x 256) by benchmarks/bench_train.py; ReLU instead of SB3's tanh: 93-95% validation success in each of three
# seeds where tanh gave 78-95% at 24M steps; 48M steps take about 17 min alone on 2 cores (docs/training.md).
algo: ppo
env: shared
n_envs: 32             # copies per team size (32 x (3+4+...+8) = 1056 robot slots)
pool_size: 64          # training scenarios per team size (formation_env.splits.train_pool)
validation_per_size: 10  # validation-suite scenarios per team size in the final evaluation (never the test suite)
normalize: true
total_timesteps: 48000000
eval_freq: 8000000     # [slot steps] between evaluations (validation pools, never the test suite)
n_eval_episodes: 33
checkpoint_freq: 8000000
curve_freq: 6000000    # [slot steps] between the learning curve's points (curve.csv, the validation suite)
hyperparams:
  n_steps: 64            # 64 x 1056 = 67,584 slot steps per iteration
  batch_size: 4224       # 16 minibatches
  n_epochs: 5
  learning_rate: lin_1.0e-3  # linear decay to 0
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5, activation_fn: relu}
