# PPO with parameter sharing: one policy for every robot (SharedPolicyVecEnv slots).
algo: ppo
env: shared            # shared: SharedPolicyVecEnv over the parallel env; central: the gymnasium view
n_envs: 8              # env copies (x3 robots = 24 slots on the paper scenario)
normalize: true       # VecNormalize observations and rewards (observation statistics saved as normalization.npz)
total_timesteps: 1000000
eval_freq: 20000       # [slot steps] between evaluations
n_eval_episodes: 5
checkpoint_freq: 100000
hyperparams:           # keyword arguments of stable_baselines3.PPO
  n_steps: 256
  batch_size: 1024
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: {net_arch: [128, 128], log_std_init: -1.0}
