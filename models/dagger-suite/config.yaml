algo: dagger
scenario: paper-triangle
suite: train
seed: 0
env: shared
pool_size: 24
validation_per_size: 2
expert_episodes: 36
rounds: 6
episodes_per_round: 18
epochs: 30
batch_size: 1024
learning_rate: 0.001
n_eval_episodes: 3
hyperparams:
  policy_kwargs:
    net_arch:
    - 256
    - 256
    log_std_init: -2.0
