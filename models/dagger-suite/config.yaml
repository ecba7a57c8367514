algo: dagger
scenario: paper-triangle
suite: train
seed: 1
env: shared
prior: feedback
pool_size: 48
validation_per_size: 10
expert_episodes: 72
rounds: 8
episodes_per_round: 36
epochs: 30
batch_size: 1024
learning_rate: 0.001
n_eval_episodes: 3
curve_freq: 1
hyperparams:
  policy_kwargs:
    net_arch:
    - 256
    - 256
    log_std_init: -2.0
