algo: bc
scenario: paper-triangle
suite: null
seed: 0
env: shared
expert_episodes: 20
epochs: 200
batch_size: 512
learning_rate: 0.001
eval_freq: 50
n_eval_episodes: 3
hyperparams:
  policy_kwargs:
    net_arch:
    - 128
    - 128
    log_std_init: -2.0
