algo: ippo
env: shared
framework: benchmarl
critic: local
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
    setup_s: 11.729
    wall_time_s: 505.791
    cpu_time_s: 237.246
    frames_per_s: 996.5
    mean_return: -0.332771897315979
  4:
    frames: 504000
    robot_steps: 2016000
    setup_s: 8.144
    wall_time_s: 520.153
    cpu_time_s: 275.725
    frames_per_s: 968.9
    mean_return: -0.15616649389266968
  5:
    frames: 504000
    robot_steps: 2520000
    setup_s: 5.688
    wall_time_s: 523.568
    cpu_time_s: 325.644
    frames_per_s: 962.6
    mean_return: -0.13089706003665924
  6:
    frames: 504000
    robot_steps: 3024000
    setup_s: 6.523
    wall_time_s: 589.798
    cpu_time_s: 373.481
    frames_per_s: 854.5
    mean_return: -0.36522915959358215
  7:
    frames: 504000
    robot_steps: 3528000
    setup_s: 6.339
    wall_time_s: 579.347
    cpu_time_s: 432.545
    frames_per_s: 869.9
    mean_return: -0.13665173947811127
  8:
    frames: 504000
    robot_steps: 4032000
    setup_s: 4.154
    wall_time_s: 473.355
    cpu_time_s: 471.821
    frames_per_s: 1064.7
    mean_return: -0.2049631029367447
