# PPO with parameter sharing across the scenario families (formation-env train --algo ppo --suite train):
# per team size 3..8, n_envs copies, each drawing a new training scenario from a pool at every reset.
# 2,112 robot slots (64 copies per size) with a small ReLU network and two passes over each batch: 11.7x the
# slot steps per second of the small-batch configuration (132 slots, 256 x 256), measured side by side by
# benchmarks/bench_train.py; ReLU instead of SB3's tanh made the seeds agree; two passes instead of five over twice
# the copies of half the steps ran 1.8x the previous configuration's slot steps per second and learned at least as
# much per CPU minute; a run of 96M steps took 15-17 CPU min (docs/training.md).
algo: ppo
env: shared
n_envs: 64             # copies per team size (64 x (3+4+...+8) = 2112 robot slots)
pool_size: 64          # training scenarios per team size (formation_env.splits.train_pool)
validation_per_size: 10  # validation-suite scenarios per team size in the final evaluation (never the test suite)
normalize: true
total_timesteps: 96000000
eval_freq: 16000000    # [slot steps] between evaluations (validation pools, never the test suite)
n_eval_episodes: 33
checkpoint_freq: 16000000
curve_freq: 12000000   # [slot steps] between the learning curve's points (curve.csv, the validation suite)
hyperparams:
  n_steps: 32            # 32 x 2112 = 67,584 slot steps per iteration
  batch_size: 4224       # 16 minibatches
  n_epochs: 2
  learning_rate: lin_1.0e-3  # linear decay to 0
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.5, activation_fn: relu}
