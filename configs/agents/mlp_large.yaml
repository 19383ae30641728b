# Monolithic baseline: rsl-rl's own MLPModel, paper "Large" actor [128, 128, 128];
# the fault one-hot is an extra input of actor and critic.
num_steps_per_env: 24
save_interval: 50
check_for_nan: false       # the env resets non-finite worlds itself; rsl-rl's check syncs the host per group per step
logger: tensorboard
obs_groups:
  actor: [policy, fault_onehot]
  critic: [critic, fault_onehot]
algorithm:
  class_name: faultloco.runners:FaultPPO
  num_learning_epochs: 5
  num_mini_batches: 4
  clip_param: 0.2
  gamma: 0.99
  lam: 0.95
  value_loss_coef: 1.0
  entropy_coef: 0.005
  learning_rate: 1.0e-3
  max_grad_norm: 1.0
  optimizer: adam
  use_clipped_value_loss: true
  schedule: adaptive
  desired_kl: 0.01
  normalize_advantage_per_mini_batch: false
  aux_loss_coefs: {}
  use_pcgrad: false          # PCGrad over the fault conditions' PPO gradients (on in the released MoE; costs a batched backward per network; docs/usage.md)
  pcgrad_num_tasks: auto     # PCGrad's tasks: auto = the env's experts
  pcgrad_task_group: expert  # the observation key with each sample's task (fault condition) index
  pcgrad_networks: [actor, critic]  # the networks PCGrad projects (docs/usage.md)
  cuda_graph_update: false  # capture the PPO mini-batch step in a CUDA graph (CUDA only; docs/benchmarks.md)
  capture_gathers: null     # the mini-batch gathers inside the update's graph too; null: whenever cuda_graph_update is on (docs/benchmarks.md)
  pad_gather_rows: null     # pad the rollout's observation rows to 16 bytes for torch's vectorized gather; null: whenever the captured gathers are on (3 ms off the fast update on an H100: docs/benchmarks.md)
  use_mixed_precision: false  # rsl-rl's bf16 autocast of the update's forward passes (docs/benchmarks.md)
  matmul_precision: high   # TF32 tensor cores for float32 matmuls on CUDA (docs/benchmarks.md)
  matmul_bias_grad: false  # bias gradients as one matmul instead of a column sum (the same sum, faster on a GPU; docs/benchmarks.md)
  symmetry_cfg: null       # rsl-rl's mirror augmentation / loss; faultloco.envs.symmetry:mirror_augmentation (docs/usage.md)
actor:
  class_name: MLPModel
  hidden_dims: [128, 128, 128]
  activation: elu
  obs_normalization: false
  distribution_cfg: {class_name: faultloco.modules:SyncFreeGaussianDistribution, init_std: 1.0, std_type: scalar}
critic:
  class_name: MLPModel
  hidden_dims: [128, 128, 128]
  activation: elu
  obs_normalization: false
