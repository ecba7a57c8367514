# DAgger of the distributed NMPC across the scenario families (formation-env train --algo dagger --suite train):
# episodes go round the team sizes 3..8 and each size's pool of training scenarios. The student corrects the
# feedback law (prior: feedback): it learns the NMPC's action minus the feedback law's and acts as their sum.
algo: dagger
env: shared
prior: feedback
pool_size: 48          # training scenarios per team size (formation_env.splits.train_pool)
validation_per_size: 10  # validation-suite scenarios per team size in the final evaluation (never the test suite)
expert_episodes: 72    # initial BC data from the NMPC's own episodes
rounds: 8              # round r lets the expert act with probability beta = 0.5^r
episodes_per_round: 36
epochs: 30
batch_size: 1024
learning_rate: 1.0e-3
n_eval_episodes: 3
curve_freq: 1          # a learning-curve point after every fit; the model keeps the fit best on it (validation)
hyperparams:
  policy_kwargs: {net_arch: [256, 256], log_std_init: -2.0}
