# MoE Large (the same model, observations and checkpoints as moe_large) with the three update settings that
# took its end-to-end training past 600 k steps/s on one H100 (docs/benchmarks.md, "Twenty-first session"):
# bf16 autocast, the estimator's and classifier's losses on 1/8 of each mini-batch, and bias gradients as one
# matmul each. Measured with the captured update (agent.algorithm.cuda_graph_update=true) and the env graph.
# Trained side by side with moe_large for 2.5 minutes (about 200 iterations, one seed): the learning curves
# agreed within what one seed resolves; no full-length run has used it yet.
inherit: [moe_large.yaml]
algorithm:
  use_mixed_precision: true
  aux_batch_fraction: 0.125
  matmul_bias_grad: true
