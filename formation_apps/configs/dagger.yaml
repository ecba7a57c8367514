# DAgger: the learner drives, the distributed NMPC labels the states it visits.
algo: dagger
env: shared
expert_episodes: 5     # initial BC data from the NMPC's own episodes
rounds: 10             # DAgger rounds; round r lets the expert act with probability beta = 0.5^r
episodes_per_round: 3
epochs: 50             # training epochs after each round
batch_size: 512
learning_rate: 1.0e-3
n_eval_episodes: 3
hyperparams:
  policy_kwargs: {net_arch: [128, 128], log_std_init: -2.0}
