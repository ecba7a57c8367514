algo: dagger
scenario: paper-triangle
suite: null
seed: 0
env: shared
expert_episodes: 5
rounds: 10
episodes_per_round: 3
epochs: 50
batch_size: 512
learning_rate: 0.001
n_eval_episodes: 3
hyperparams:
  policy_kwargs:
    net_arch:
    - 128
    - 128
    log_std_init: -2.0
