num_steps_per_env: 24
save_interval: 50
check_for_nan: false
logger: tensorboard
obs_groups:
  actor:
  - policy
  - fault_onehot
  critic:
  - critic
  - fault_onehot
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
  aux_loss_coefs: {}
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
  class_name: MLPModel
  hidden_dims:
  - 32
  - 32
  - 32
  activation: elu
  obs_normalization: false
  distribution_cfg:
    class_name: faultloco.modules:SyncFreeGaussianDistribution
    init_std: 1.0
    std_type: scalar
critic:
  class_name: MLPModel
  hidden_dims:
  - 128
  - 128
  - 128
  activation: elu
  obs_normalization: false
seed: 42
run_name: 2026-12-25_09-50-59_mlp_small_pair
