# Behaviour cloning of the distributed NMPC across the scenario families (formation-env train --algo bc --suite train).
algo: bc
env: shared
pool_size: 12          # training scenarios per team size (formation_env.splits.train_pool): 72 episodes visit each once
validation_per_size: 10  # validation-suite scenarios per team size in the final evaluation (never the test suite)
expert_episodes: 72    # NMPC episodes, round the team sizes and pools
epochs: 100
batch_size: 1024
learning_rate: 1.0e-3
n_eval_episodes: 3
hyperparams:
  policy_kwargs: {net_arch: [256, 256], log_std_init: -2.0}
