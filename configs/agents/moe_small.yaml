# Fault-aware MoE actor-critic, paper "Small" actor [32, 32, 32]:
# shared encoder [32, 32] + per-expert head [32] -> d_k outputs (reference.md §7.1 "backbone" split).
num_steps_per_env: 24
save_interval: 50
check_for_nan: false       # the env resets non-finite worlds itself; rsl-rl's check syncs the host per group per step
logger: tensorboard
obs_groups:
  actor: [policy]
  critic: [critic]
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
  aux_loss_coefs: {vel_est: 1.0, fault_cls: 1.0}
  aux_batch_fraction: 1.0    # share of each mini-batch the aux losses see (< 1: faster update; docs/benchmarks.md)
  aux_learning_rate: 1.0e-3  # the estimator and classifier in an Adam group of their own at this fixed rate (the authors trained them apart at 1e-3); null: the policy's KL-adapted rate (the runs before the fifteenth session)
  log_aux_metrics: true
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
  class_name: faultloco.modules:MoEActor
  num_experts: auto          # FaultLocoRunner fills it from env.num_experts
  num_fault_classes: auto    # ... and from env.num_fault_classes
  encoder_hidden_dims: [32, 32]
  expert_hidden_dims: [32]
  activation: elu
  obs_normalization: false
  distribution_cfg:
    class_name: faultloco.modules:MoEGaussianDistribution
    init_std: 1.0
    std_type: scalar
    std_range: [0.001, 2.0]
  # reference [12, 9, 9, 6] experts, type-major joint indices in output order:
  # 0 healthy (all), 1 FL down (FR, RL, RR), 2 RL down (FL, FR, RR), 3 RL+RR down (FL, FR).
  # Must match the env's expert indexing; null = every expert drives all 12 joints.
  expert_output_joints:
    - [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]
    - [1, 5, 9, 2, 6, 10, 3, 7, 11]
    - [0, 4, 8, 1, 5, 9, 3, 7, 11]
    - [0, 4, 8, 1, 5, 9]
  class_to_expert: null      # null = identity (num_fault_classes == num_experts)
  routing: label             # label | classifier | scheduled
  routing_schedule: [12000, 16000]
  eval_routing: classifier   # deployment: the fault classifier picks the expert
  classifier_min_prob: 0.0   # > 0: below this class probability the fallback (healthy) expert drives
  classifier_fallback_expert: 0
  velocity_input: "true"     # "true" | estimator | scheduled  (quote "true": YAML would make it a bool)
  velocity_schedule: [12000, 16000]
  schedule_hold_steps: 1     # scheduled draws persist ~this many rollout steps (1 = a fresh draw every step)
  eval_velocity_input: estimator
  vel_obs_slice: [0, 3]
  train_dispatch: dense      # dense | sparse (both DDP-safe) | grouped_mm (sparse, sync-free; experimental)
  inference_dispatch: dense  # rollout / eval: dense is sync-free (1.6 against 2.8 ms per MoE Large act, H100); sparse runs each expert on its own samples only
  expert_group: expert
  fault_class_group: fault_class
  # auxiliary networks on the estimator history (reference.md §7.3); type mlp | tcn
  estimator_cfg: {type: mlp, hidden_dims: [128, 128, 128], activation: relu}
  classifier_cfg: {type: mlp, hidden_dims: [128, 128, 128], activation: relu}
  history_length: 5
  aux_obs_normalization: true
  estimator_group: estimator
  vel_label_group: base_lin_vel
critic:
  # always [128, 128, 128] (paper: the critic is the same for every actor size), routed by the expert label
  class_name: faultloco.modules:MoECritic
  num_experts: auto
  encoder_hidden_dims: [128, 128]
  expert_hidden_dims: [128]
  activation: elu
  obs_normalization: false
  expert_group: expert
  train_dispatch: dense      # dense | sparse, as the actor's
  inference_dispatch: dense
