"""Deployment export and cost reports.

- :func:`export_policy_onnx`: one ONNX graph (dynamo exporter, opset 18). For the MoE actor: inputs
  ``policy_obs`` [1,P], ``estimator_obs`` [1,E]; the graph runs the velocity estimator (its output replaces the
  ``vel_obs_slice`` of the policy input), the fault classifier -> argmax -> ``class_to_expert``, and only the
  active expert, inside nested ONNX ``If`` nodes (a ``torch.cond`` chain). Outputs ``actions`` [1,12],
  ``base_lin_vel`` [1,3], ``fault_logits`` [1,C], ``expert`` [1] int64. ``check=True`` verifies that the graph
  has the conditional branches and that onnxruntime matches PyTorch (<= 1e-5) for every expert.
- :func:`model_report`: parameters and FLOPs (2 x multiply-adds of every Linear / Conv1d for one sample; bias
  adds, activations, normalizers and the softmax are not counted), total and active (C_enc + C_k per expert,
  plus estimator and classifier), for MoEActor, GatedMoEActor and rsl_rl's MLPModel.
- :func:`onnx_latency`: single-sample CPU latency of an exported file with onnxruntime (median over N runs).
"""

from __future__ import annotations

import inspect
import os
import time

import numpy as np
import torch
import torch.nn as nn
from tensordict import TensorDict

__all__ = [
    "count_if_nodes",
    "export_policy_onnx",
    "find_inputs_per_expert",
    "model_report",
    "module_cost",
    "onnx_latency",
    "verify_onnx",
]


# ==========================================================================================================
# ONNX export
# ==========================================================================================================
def _is_moe(policy: nn.Module) -> bool:
    return hasattr(policy, "experts") and hasattr(policy, "class_to_expert")


def export_policy_onnx(policy: nn.Module, path: str, verbose: bool = False, check: bool = True) -> str:
    """Export ``policy.as_onnx()`` to ``path`` with the dynamo exporter (opset 18); returns ``path``.

    With ``check`` (MoE actors routed by the classifier): assert the graph holds ``If`` nodes and that onnxruntime
    equals PyTorch within 1e-5 on inputs that select every expert.
    """
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    # rsl-rl 5.5.2 dropped the ``verbose`` argument of its models' as_onnx (5.5.0/5.5.1 take it; ours always do)
    takes_verbose = "verbose" in inspect.signature(policy.as_onnx).parameters
    onnx_model = policy.as_onnx(verbose=verbose) if takes_verbose else policy.as_onnx()
    onnx_model.to("cpu").eval()
    with torch.no_grad():
        torch.onnx.export(
            onnx_model,
            onnx_model.get_dummy_inputs(),
            path,
            export_params=True,
            opset_version=18,
            input_names=onnx_model.input_names,
            output_names=onnx_model.output_names,
            dynamo=True,
            verbose=verbose,
        )
    if check and _is_moe(policy):
        is_gated = hasattr(policy, "gate")
        if not is_gated and policy.num_experts > 1 and count_if_nodes(path) < policy.num_experts - 1:
            raise RuntimeError(f"{path}: expected >= {policy.num_experts - 1} If nodes (conditional experts)")
        gen = torch.Generator().manual_seed(0)
        p, e = onnx_model.policy_dim, onnx_model.estimator_dim
        inputs = [(torch.randn(1, p, generator=gen), torch.randn(1, e, generator=gen)) for _ in range(4)]
        if not is_gated:
            # every branch, forced through expert_override, plus classifier-routed inputs (override -1)
            forced = [(torch.randn(1, p, generator=gen), torch.randn(1, e, generator=gen), k)
                      for k in range(policy.num_experts)]
            routed = [] if onnx_model.route_by_label else [(pol, est, -1) for pol, est in inputs]
            inputs = forced + routed
        diffs = verify_onnx(policy, path, inputs)
        if max(diffs) > 1e-5:
            raise RuntimeError(f"ONNX output differs from PyTorch by {max(diffs):.3g} (> 1e-5)")
    return path


def count_if_nodes(path: str) -> int:
    """Number of ONNX ``If`` nodes in a file, nested subgraphs included."""
    import onnx

    def count(graph) -> int:  # noqa: ANN001
        n = 0
        for node in graph.node:
            n += node.op_type == "If"
            for attr in node.attribute:
                if attr.type == onnx.AttributeProto.GRAPH:
                    n += count(attr.g)
                for g in attr.graphs:
                    n += count(g)
        return n

    return count(onnx.load(path).graph)


@torch.no_grad()
def find_inputs_per_expert(
    export_module: nn.Module, num_trials: int = 4096, scales: tuple[float, ...] = (1.0, 3.0, 10.0), seed: int = 0
) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
    """Random ``(policy_obs [1,P], estimator_obs [1,E])`` pairs, one per expert the export module routes to."""
    gen = torch.Generator().manual_seed(seed)
    p, e = export_module.policy_dim, export_module.estimator_dim
    found: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    for scale in scales:
        pol = scale * torch.randn(num_trials, p, generator=gen)
        est = scale * torch.randn(num_trials, e, generator=gen)
        vel, logits = export_module._aux(pol, est)
        if hasattr(export_module, "gate"):
            expert = export_module._mix(export_module._latent(pol, vel))[1].argmax(-1)
        else:
            expert = export_module.class_to_expert[logits.argmax(-1)]
        for k in range(export_module.num_experts):
            if k not in found:
                idx = torch.nonzero(expert == k).flatten()
                if idx.numel() > 0:
                    i = int(idx[0])
                    found[k] = (pol[i : i + 1].clone(), est[i : i + 1].clone())
        if len(found) == export_module.num_experts:
            break
    return found


@torch.no_grad()
def verify_onnx(
    policy: nn.Module, path: str, inputs: list[tuple[torch.Tensor, torch.Tensor]], groups: tuple[str, str] | None = None
) -> list[float]:
    """Max abs difference between onnxruntime and the PyTorch policy (eval mode) for every input pair.

    Compares ``actions`` with ``policy(obs)`` and, for the other outputs, the policy's own estimator / classifier.
    """
    import onnxruntime as ort

    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    was_training = policy.training
    policy.eval()
    pol_group = policy.obs_groups[0] if groups is None else groups[0]
    est_group = getattr(policy, "estimator_group", "estimator") if groups is None else groups[1]
    diffs = []
    feeds = {i.name for i in sess.get_inputs()}
    eval_routing = getattr(policy, "eval_routing", None)
    try:
        for item in inputs:
            pol, est = item[0], item[1]
            override = int(item[2]) if len(item) > 2 else -1
            feed = {"policy_obs": pol.numpy(), "estimator_obs": est.numpy()}
            if "expert_override" in feeds:
                feed["expert_override"] = np.array([override], dtype=np.int64)
            outs = dict(zip(names, sess.run(None, feed)))
            obs = TensorDict({pol_group: pol, est_group: est}, batch_size=[1])
            if override >= 0:  # reference: the same policy routed by the label
                obs[getattr(policy, "expert_group", "expert")] = torch.tensor([override])
                policy.eval_routing = "label"
            try:
                ref = {"actions": policy(obs)}
            finally:
                if eval_routing is not None:
                    policy.eval_routing = eval_routing
            if getattr(policy, "estimator", None) is not None:
                ref["base_lin_vel"] = policy.estimate_velocity(obs)
            if getattr(policy, "classifier", None) is not None and "fault_logits" in names:
                ref["fault_logits"] = policy.fault_logits(obs)
                ref["expert"] = (torch.tensor([override]) if override >= 0 else policy.classifier_expert(obs)).float()
            d = 0.0
            for key, val in ref.items():
                d = max(d, float(np.abs(outs[key].astype(np.float64) - val.double().numpy()).max()))
            diffs.append(d)
    finally:
        policy.train(was_training)
    return diffs


def onnx_latency(
    path: str,
    inputs: dict[str, np.ndarray] | None = None,
    num_runs: int = 1000,
    warmup: int = 50,
    intra_op_threads: int = 1,
) -> dict[str, float]:
    """Single-sample CPU latency of an ONNX file with onnxruntime: median / p90 / mean over ``num_runs`` (µs)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = intra_op_threads
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
    if inputs is None:
        rng = np.random.default_rng(0)
        inputs = {}
        for i in sess.get_inputs():
            shape = [d if isinstance(d, int) else 1 for d in i.shape]
            dtype = np.int64 if "int64" in i.type else np.float32
            inputs[i.name] = rng.standard_normal(shape).astype(dtype) if dtype == np.float32 else np.zeros(shape, dtype)
    for _ in range(warmup):
        sess.run(None, inputs)
    times = np.empty(num_runs)
    for i in range(num_runs):
        t0 = time.perf_counter_ns()
        sess.run(None, inputs)
        times[i] = (time.perf_counter_ns() - t0) / 1e3
    return {
        "median_us": float(np.median(times)),
        "p90_us": float(np.percentile(times, 90)),
        "mean_us": float(times.mean()),
        "num_runs": num_runs,
        "intra_op_threads": intra_op_threads,
    }


# ==========================================================================================================
# Parameter / FLOP report
# ==========================================================================================================
@torch.no_grad()
def module_cost(module: nn.Module | None, input_dim: int) -> tuple[int, int]:
    """``(parameters, FLOPs)`` of a module on one sample ``[1, input_dim]``; FLOPs = 2 x MACs of Linear/Conv1d."""
    if module is None:
        return 0, 0
    params = sum(p.numel() for p in module.parameters())
    macs = [0]

    def hook(mod: nn.Module, inp: tuple, out: torch.Tensor) -> None:
        if isinstance(mod, nn.Linear):
            macs[0] += mod.in_features * out.numel()
        elif isinstance(mod, nn.Conv1d):
            macs[0] += out.numel() * (mod.in_channels // mod.groups) * mod.kernel_size[0]

    handles = [m.register_forward_hook(hook) for m in module.modules() if isinstance(m, (nn.Linear, nn.Conv1d))]
    try:
        was_training = module.training
        module.eval()
        module(torch.zeros(1, input_dim))
        module.train(was_training)
    finally:
        for h in handles:
            h.remove()
    return params, 2 * macs[0]


def model_report(model: nn.Module) -> dict:
    """Parameters and FLOPs per sample, total and active, for MoEActor / GatedMoEActor / MoECritic / MLPModel.

    Keys: ``type``, ``obs_dim``, ``params`` / ``flops`` (per component), ``total_params`` (all parameters incl.
    the action std), ``total_flops`` (dense: every expert + estimator + classifier [+ gate]),
    ``active_params`` / ``active_flops`` (list per expert: C_enc + C_k + estimator + classifier [+ gate]),
    ``policy_active_flops`` (list: C_enc + C_k only). For an MLPModel, active = total.
    """
    name = type(model).__name__
    dist = getattr(model, "distribution", None)
    dist_params = sum(p.numel() for p in dist.parameters()) if dist is not None else 0
    if hasattr(model, "experts"):
        enc_p, enc_f = module_cost(model.encoder, model.obs_dim)
        experts = [module_cost(h, model.latent_dim) for h in model.experts]
        est_dim = getattr(model, "estimator_dim", 0)
        est_p, est_f = module_cost(getattr(model, "estimator", None), est_dim)
        cls_p, cls_f = module_cost(getattr(model, "classifier", None), est_dim)
        gate_p, gate_f = module_cost(getattr(model, "gate", None), model.latent_dim)
        aux_p, aux_f = est_p + cls_p + gate_p, est_f + cls_f + gate_f
        if hasattr(model, "gate"):
            # dense mixture: every expert runs on every sample
            active_p = [enc_p + sum(p for p, _ in experts) + aux_p] * len(experts)
            active_f = [enc_f + sum(f for _, f in experts) + aux_f] * len(experts)
            policy_f = [enc_f + gate_f + sum(f for _, f in experts)] * len(experts)
        else:
            active_p = [enc_p + p + aux_p for p, _ in experts]
            active_f = [enc_f + f + aux_f for _, f in experts]
            policy_f = [enc_f + f for _, f in experts]
        return {
            "type": name,
            "obs_dim": model.obs_dim,
            "estimator_dim": est_dim,
            "num_experts": len(experts),
            "params": {
                "encoder": enc_p,
                "experts": [p for p, _ in experts],
                "estimator": est_p,
                "classifier": cls_p,
                "gate": gate_p,
                "distribution": dist_params,
            },
            "flops": {
                "encoder": enc_f,
                "experts": [f for _, f in experts],
                "estimator": est_f,
                "classifier": cls_f,
                "gate": gate_f,
            },
            "total_params": sum(p.numel() for p in model.parameters()),
            "total_flops": enc_f + sum(f for _, f in experts) + aux_f,
            "active_params": active_p,
            "active_flops": active_f,
            "policy_active_flops": policy_f,
        }
    if hasattr(model, "mlp"):
        p, f = module_cost(model.mlp, model.obs_dim)
        return {
            "type": name,
            "obs_dim": model.obs_dim,
            "params": {"mlp": p, "distribution": dist_params},
            "flops": {"mlp": f},
            "total_params": sum(q.numel() for q in model.parameters()),
            "total_flops": f,
            "active_params": [p],
            "active_flops": [f],
            "policy_active_flops": [f],
        }
    raise TypeError(f"model_report does not know {name}")
