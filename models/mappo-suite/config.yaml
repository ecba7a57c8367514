algo: mappo
env: shared
framework: benchmarl
critic: centralised
team_sizes:
- 3
- 4
- 5
- 6
- 7
- 8
frames: 500000
seed: 0
pool_size: 64
first_seed: 0
set: {}
experiment:
  gamma: 0.99
  lr: 0.0003
  adam_eps: 1.0e-06
  clip_grad_norm: true
  clip_grad_val: 5
  on_policy_collected_frames_per_batch: 6000
  on_policy_n_envs_per_worker: 60
  on_policy_n_minibatch_iters: 5
  on_policy_minibatch_size: 1000
  share_policy_params: true
  evaluation: false
algorithm:
  share_param_critic: true
  clip_epsilon: 0.2
  entropy_coef: 0.0
  critic_coef: 1.0
  loss_critic_type: l2
  lmbda: 0.9
  scale_mapping: biased_softplus_1.0
  use_tanh_normal: true
  minibatch_advantage: false
model:
  num_cells:
  - 256
  - 256
  layer_class: torch.nn.modules.linear.Linear
  activation_class: torch.nn.modules.activation.Tanh
  activation_kwargs: null
  norm_class: null
  norm_kwargs: null
  num_feature_dims: 1
versions:
  python: 3.11.7
  formation_env: 0.2.0
  benchmarl: 1.5.2
  torchrl: 0.11.1
  tensordict: 0.11.0
  torch: 2.13.0+cpu
  numpy: 2.4.6
training:
  3:
    frames: 504000
    robot_steps: 1512000
    setup_s: 20.849
    wall_time_s: 183.452
    cpu_time_s: 161.619
    frames_per_s: 2747.3
    mean_return: -0.15535832941532135
  4:
    frames: 504000
    robot_steps: 2016000
    setup_s: 4.011
    wall_time_s: 240.057
    cpu_time_s: 181.53
    frames_per_s: 2099.5
    mean_return: -0.0611492283642292
  5:
    frames: 504000
    robot_steps: 2520000
    setup_s: 6.205
    wall_time_s: 338.16
    cpu_time_s: 216.921
    frames_per_s: 1490.4
    mean_return: -0.0896422266960144
  6:
    frames: 504000
    robot_steps: 3024000
    setup_s: 7.106
    wall_time_s: 484.877
    cpu_time_s: 247.88
    frames_per_s: 1039.4
    mean_return: -0.1335938274860382
  7:
    frames: 504000
    robot_steps: 3528000
    setup_s: 8.368
    wall_time_s: 587.492
    cpu_time_s: 298.345
    frames_per_s: 857.9
    mean_return: -0.05897269770503044
  8:
    frames: 504000
    robot_steps: 4032000
    setup_s: 9.427
    wall_time_s: 635.534
    cpu_time_s: 312.359
    frames_per_s: 793.0
    mean_return: -0.06470298022031784
