# Ablation: dense MoE with a learned softmax gate on the encoder latent (no fault label, no classifier),
# "Large" actor [128, 128, 128]: encoder [128, 128] + per-expert head [128] -> 12.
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
  # the authors' moe_rsl_rl gating defaults (reference.md §7.1): load balance +1e-4, gate entropy -1e-4 x H
  aux_loss_coefs: {vel_est: 1.0, load_balance: 1.0e-4, gate_entropy: -1.0e-4}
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
  class_name: faultloco.modules:GatedMoEActor
  num_experts: auto
  encoder_hidden_dims: [128, 128]
  expert_hidden_dims: [128]
  gate_hidden_dims: [128]    # the authors' gate MLP on the latent (reference.md §7.1); [] = linear
  top_k: null                # e.g. 1 or 2: keep the top-k gate weights, renormalised
  activation: elu
  obs_normalization: false
  distribution_cfg: {class_name: faultloco.modules:SyncFreeGaussianDistribution, init_std: 1.0, std_type: scalar}
  velocity_input: "true"
  velocity_schedule: [12000, 16000]
  eval_velocity_input: estimator
  vel_obs_slice: [0, 3]
  estimator_cfg: {type: mlp, hidden_dims: [128, 128, 128], activation: relu}
  classifier_cfg: null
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
