"""Where a PPO update's GPU time goes (issue 6: the MoE Large update is 3.3x the MLP's, and TF32 barely helps).

    python benchmarks/profile_ppo.py --agent moe_large mlp_large --num-envs 16384 --steps 24 [--out p.json] [key=value ...]

Builds the agent's algorithm on a filled rollout of synthetic observations of the rough task's widths (as
``faultloco-bench --ppo``), runs one eager update to warm up, then one more under ``torch.profiler``. The update
runs eagerly (``algorithm.cuda_graph_update=false``) so that every kernel belongs to the op that launched it;
the captured update runs the same kernels without the launch gaps. Reports, per agent, in ms per update:

- ``kernels_ms`` and ``kernel_launches``: the sum of all kernel times, and how many kernels ran (a captured graph
  still pays a few microseconds per kernel node, so a large count alone can bound the update);
- ``by_category_ms``: the kernels binned by name (matmul, elementwise, reduction, index/gather, copy,
  optimizer/foreach for Adam and the gradient norms, other), i.e. arithmetic against memory traffic;
- ``top_ops``: the ops (forward and backward, e.g. ``aten::addmm``, ``aten::elu_backward``) with the most kernel
  time of their own;
- ``forward_span_ms``: for each top-level submodule of actor and critic (the expert heads together), the GPU time
  span of its forward calls (a span, not a kernel sum: it includes any idle gaps).

The overrides are the agent's (``algorithm.matmul_precision=highest``, ``algorithm.use_mixed_precision=true``, ...).
On CPU it reports CPU times instead (a smoke test only). ``--count-ops`` instead counts the non-view ATen ops of one
update (forward and backward; each is at least one kernel on the GPU), which runs anywhere::

    python benchmarks/profile_ppo.py --count-ops --agent moe_large mlp_large --num-envs 64 --device cpu
"""

from __future__ import annotations

import argparse
from collections import Counter, defaultdict
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

from faultloco.cli.common import write_json
from faultloco.config import apply_overrides, load_named
from faultloco.modules.bench import filled_ppo

ROUGH_DIMS = {"policy_dim": 385, "critic_dim": 455}  # go2_rough's policy (with height scan) and critic widths

# kernel name fragments -> category, first match wins
CATEGORIES = (
    ("optimizer/foreach", ("adam", "multi_tensor", "foreach")),
    ("matmul", ("gemm", "cutlass", "cublas", "sm90_", "sm80_", "ampere_", "hopper", "xmma", "nvjet", "splitk")),
    ("reduction", ("reduce", "norm_kernel", "softmax", "cub::", "sum_kernel")),
    ("index/gather", ("index", "gather", "scatter", "take", "embedding")),
    ("copy", ("copy", "memcpy", "memset", "cat", "fill")),
    ("elementwise", ("elementwise", "vectorized", "unrolled", "elu", "relu", "tanh", "exp")),
)


def kernel_category(name: str) -> str:
    low = name.lower()
    for category, fragments in CATEGORIES:
        if any(f in low for f in fragments):
            return category
    return "other"


class _InstancePatch:
    """Undo for a method replaced on one instance (the ``remove()`` of a hook handle)."""

    def __init__(self, obj, name: str) -> None:
        self.obj, self.name = obj, name

    def remove(self) -> None:
        delattr(self.obj, self.name)


def annotate_forwards(model: torch.nn.Module, owner: str, labels: list[str]) -> list:
    """Open a ``record_function`` range around the forward of each direct child module. Expert heads are timed
    together, around ``mix_experts``: the dense dispatch evaluates them in stacked matmuls, not one by one."""
    handles = []
    for name, child in model.named_children():
        label = f"fwd:{owner}.{name}"
        labels.append(label)
        if isinstance(child, torch.nn.ModuleList):
            if callable(getattr(model, "mix_experts", None)):
                mix = model.mix_experts

                def timed_mix(*args, _mix=mix, _label=label, **kwargs):
                    with record_function(_label):
                        return _mix(*args, **kwargs)

                model.mix_experts = timed_mix
                handles.append(_InstancePatch(model, "mix_experts"))
            continue
        stack: list = []

        def enter(_m, _inp, label=label, stack=stack):
            rf = record_function(label)
            rf.__enter__()
            stack.append(rf)

        def leave(_m, _inp, _out, stack=stack):
            stack.pop().__exit__(None, None, None)

        handles += [child.register_forward_pre_hook(enter), child.register_forward_hook(leave)]
    return handles


def eager_filled_ppo(agent: str, num_envs: int, steps: int, device: str, overrides: list[str]):
    """The agent's eager (uncaptured) algorithm on a filled synthetic rollout, after one warm-up update (cuBLAS
    handles, autotuning, the allocator's pools)."""
    cfg = apply_overrides(load_named("agent", agent), overrides, source=f"agent {agent!r}")
    cfg["algorithm"]["cuda_graph_update"] = False
    alg, _ = filled_ppo(cfg, num_envs=num_envs, num_steps=steps, device=device, **ROUGH_DIMS)
    alg.update()
    return alg


def count_update_ops(agent: str, num_envs: int, steps: int, device: str, top: int, overrides: list[str]) -> dict:
    """Non-view ATen ops of one eager update, in total, per mini-batch and by op name."""
    from op_count import OpCounter  # benchmarks/ is on sys.path when this file runs

    alg = eager_filled_ppo(agent, num_envs, steps, device, overrides)
    counter = OpCounter()
    with counter:
        alg.update()
    total = sum(counter.kernels.values())
    by_op = sum(counter.by_op.values(), start=Counter())
    mini_batches = alg.num_learning_epochs * alg.num_mini_batches
    return {"agent": agent, "overrides": overrides, "ops_per_update": total, "mini_batches": mini_batches,
            "ops_per_mini_batch": total / mini_batches, "top_ops": by_op.most_common(top)}


def profile_update(agent: str, num_envs: int, steps: int, device: str, top: int, overrides: list[str]) -> dict:
    alg = eager_filled_ppo(agent, num_envs, steps, device, overrides)
    cuda = torch.device(device).type == "cuda"
    labels: list[str] = []
    handles = annotate_forwards(alg.actor, "actor", labels) + annotate_forwards(alg.critic, "critic", labels)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    if cuda:
        torch.cuda.synchronize()
    with profile(activities=activities) as prof:
        alg.update()
        if cuda:
            torch.cuda.synchronize()
    for h in handles:
        h.remove()

    events = prof.key_averages()
    if cuda:
        kernels = [e for e in events if e.device_type.name == "CUDA" and e.key not in labels]
        kernel_ms = {e.key: e.device_time_total / 1e3 for e in kernels}
        kernel_calls = {e.key: e.count for e in kernels}
        ops = [e for e in events if e.device_type.name == "CPU" and e.key not in labels]
        op_ms = {e.key: e.self_device_time_total / 1e3 for e in ops}
        spans = {e.key: e.device_time_total / 1e3 for e in events if e.key in labels and e.device_type.name == "CUDA"}
    else:
        kernel_ms, kernel_calls = {}, {}
        op_ms = {e.key: e.self_cpu_time_total / 1e3 for e in events if e.key not in labels}
        spans = {e.key: e.cpu_time_total / 1e3 for e in events if e.key in labels}
    by_category: dict[str, float] = defaultdict(float)
    launches_by_category: dict[str, int] = defaultdict(int)
    for name, ms in kernel_ms.items():
        by_category[kernel_category(name)] += ms
        launches_by_category[kernel_category(name)] += kernel_calls[name]
    top_ops = sorted(op_ms.items(), key=lambda kv: -kv[1])[:top]
    top_kernels = sorted(kernel_ms.items(), key=lambda kv: -kv[1])[:top]
    return {
        "agent": agent,
        "overrides": overrides,
        "num_envs": num_envs,
        "num_steps": steps,
        "mini_batches": alg.num_learning_epochs * alg.num_mini_batches,
        "device": torch.cuda.get_device_name(device) if cuda else "cpu",
        "unit": "ms per update (" + ("kernel time on the device" if cuda else "CPU time") + ")",
        "kernels_ms": sum(kernel_ms.values()) if cuda else None,
        "kernel_launches": sum(kernel_calls.values()) if cuda else None,
        "by_category_ms": dict(sorted(by_category.items(), key=lambda kv: -kv[1])),
        "launches_by_category": dict(launches_by_category),
        "top_ops": [{"op": k[:100], "ms": v} for k, v in top_ops],
        "top_kernels": [{"kernel": k[:120], "ms": v, "calls": kernel_calls[k]} for k, v in top_kernels],
        "forward_span_ms": dict(sorted(spans.items(), key=lambda kv: -kv[1])),
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", nargs="+", default=["moe_large", "mlp_large"])
    p.add_argument("--num-envs", type=int, default=16384)
    p.add_argument("--steps", type=int, default=24, help="rollout length")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--top", type=int, default=20)
    p.add_argument("--count-ops", action="store_true", help="count the update's ATen ops instead of profiling")
    p.add_argument("--out", default=None)
    p.add_argument("overrides", nargs="*", help="agent config overrides key.sub=value")
    args = p.parse_args(argv)
    if args.count_ops:
        results = [count_update_ops(a, args.num_envs, args.steps, args.device, args.top, args.overrides)
                   for a in args.agent]  # fmt: skip
        for r in results:
            print(f"== {r['agent']}: {r['ops_per_update']} ops per update, {r['ops_per_mini_batch']:.0f} per mini-batch")
            print("   " + ", ".join(f"{name} {n}" for name, n in r["top_ops"]))
        if args.out:
            write_json(Path(args.out), {"results": results})
        return
    results = [profile_update(a, args.num_envs, args.steps, args.device, args.top, args.overrides) for a in args.agent]
    for r in results:
        print(f"== {r['agent']}: kernels {r['kernels_ms']} ms/update in {r['kernel_launches']} launches; "
              f"by category {r['by_category_ms']}, launches {r['launches_by_category']}")
        for row in r["top_ops"][:10]:
            print(f"   {row['ms']:9.2f}  {row['op']}")
        print(f"   forward spans: {r['forward_span_ms']}")
    if args.out:
        write_json(Path(args.out), {"results": results})


if __name__ == "__main__":
    main()
