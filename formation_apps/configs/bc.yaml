# Behaviour cloning of the distributed NMPC into an SB3 (PPO) policy, parameter sharing.
algo: bc
env: shared
expert_episodes: 20    # NMPC episodes (different seeds) to label
epochs: 200
batch_size: 512
learning_rate: 1.0e-3
eval_freq: 50          # [epochs]
n_eval_episodes: 3
hyperparams:
  policy_kwargs: {net_arch: [128, 128], log_std_init: -2.0}
