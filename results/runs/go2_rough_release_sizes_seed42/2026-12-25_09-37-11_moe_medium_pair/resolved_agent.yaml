num_steps_per_env: 24
save_interval: 50
check_for_nan: false
logger: tensorboard
obs_groups:
  actor:
  - policy
  critic:
  - critic
algorithm:
  class_name: faultloco.runners:FaultPPO
  num_learning_epochs: 5
  num_mini_batches: 4
  clip_param: 0.2
  gamma: 0.99
  lam: 0.95
  value_loss_coef: 1.0
  entropy_coef: 0.005
  learning_rate: 0.001
  max_grad_norm: 1.0
  optimizer: adam
  use_clipped_value_loss: true
  schedule: adaptive
  desired_kl: 0.01
  normalize_advantage_per_mini_batch: false
  aux_loss_coefs:
    vel_est: 1.0
    fault_cls: 1.0
  aux_batch_fraction: 1.0
  aux_learning_rate: 0.001
  log_aux_metrics: true
  use_pcgrad: false
  pcgrad_num_tasks: auto
  pcgrad_task_group: expert
  pcgrad_networks:
  - actor
  - critic
  cuda_graph_update: true
  capture_gathers: null
  pad_gather_rows: null
  use_mixed_precision: false
  matmul_precision: high
  matmul_bias_grad: false
  symmetry_cfg: null
actor:
  class_name: faultloco.modules:MoEActor
  num_experts: auto
  num_fault_classes: auto
  encoder_hidden_dims:
  - 64
  - 64
  expert_hidden_dims:
  - 64
  activation: elu
  obs_normalization: false
  distribution_cfg:
    class_name: faultloco.modules:MoEGaussianDistribution
    init_std: 1.0
    std_type: scalar
    std_range:
    - 0.001
    - 2.0
  expert_output_joints:
  - - 0
    - 1
    - 2
    - 3
    - 4
    - 5
    - 6
    - 7
    - 8
    - 9
    - 10
    - 11
  - - 1
    - 5
    - 9
    - 2
    - 6
    - 10
    - 3
    - 7
    - 11
  - - 0
    - 4
    - 8
    - 1
    - 5
    - 9
    - 3
    - 7
    - 11
  - - 0
    - 4
    - 8
    - 1
    - 5
    - 9
  class_to_expert: null
  routing: label
  routing_schedule:
  - 12000
  - 16000
  eval_routing: classifier
  classifier_min_prob: 0.0
  classifier_fallback_expert: 0
  velocity_input: 'true'
  velocity_schedule:
  - 12000
  - 16000
  schedule_hold_steps: 1
  eval_velocity_input: estimator
  vel_obs_slice:
  - 0
  - 3
  train_dispatch: dense
  inference_dispatch: dense
  expert_group: expert
  fault_class_group: fault_class
  estimator_cfg:
    type: mlp
    hidden_dims:
    - 128
    - 128
    - 128
    activation: relu
  classifier_cfg:
    type: mlp
    hidden_dims:
    - 128
    - 128
    - 128
    activation: relu
  history_length: 5
  aux_obs_normalization: true
  estimator_group: estimator
  vel_label_group: base_lin_vel
critic:
  class_name: faultloco.modules:MoECritic
  num_experts: auto
  encoder_hidden_dims:
  - 128
  - 128
  expert_hidden_dims:
  - 128
  activation: elu
  obs_normalization: false
  expert_group: expert
  train_dispatch: dense
  inference_dispatch: dense
seed: 42
run_name: 2026-12-25_09-37-11_moe_medium_pair
