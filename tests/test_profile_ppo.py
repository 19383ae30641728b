"""benchmarks/profile_ppo.py: kernel binning and a CPU run of the profiled update (the GPU numbers are in docs)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from profile_ppo import kernel_category, profile_update  # noqa: E402


@pytest.mark.parametrize("name, category", [
    ("sm90_xmma_gemm_f32f32_tf32f32_f32_tn_n_tilesize128x128x32", "matmul"),
    ("void at::native::vectorized_elementwise_kernel<4, at::native::(anonymous namespace)::elu_kernel", "elementwise"),
    ("void at::native::reduce_kernel<512, 1, at::native::ReduceOp<float, at::native::func_wrapper_t", "reduction"),
    ("void at::native::index_elementwise_kernel<128, 4>", "index/gather"),
    ("void at::native::(anonymous namespace)::multi_tensor_apply_kernel<FusedAdamMathFunctor>", "optimizer/foreach"),
    ("void at::native::direct_copy_kernel_cuda", "copy"),
    ("my_custom_kernel", "other"),
])
def test_kernel_category(name: str, category: str) -> None:
    assert kernel_category(name) == category


def test_profile_update_on_cpu_attributes_ops_and_forwards() -> None:
    r = profile_update("moe_large", num_envs=16, steps=2, device="cpu", top=10, overrides=[])
    assert r["mini_batches"] == 20 and r["kernels_ms"] is None  # CPU: no kernels, CPU times only
    ops = [row["op"] for row in r["top_ops"]]
    assert any(op in ("aten::addmm", "aten::mm") for op in ops), ops
    spans = r["forward_span_ms"]
    # the expert heads (together), the encoders and both auxiliary networks have their own range
    for name in ("actor.experts", "critic.experts", "actor.encoder", "critic.encoder", "actor.estimator",
                 "actor.classifier"):  # fmt: skip
        assert spans[f"fwd:{name}"] > 0, name


def test_profile_leaves_the_models_as_they_were() -> None:
    from faultloco.config import load_named
    from faultloco.modules.bench import filled_ppo
    from profile_ppo import ROUGH_DIMS, annotate_forwards

    alg, _ = filled_ppo(load_named("agent", "moe_large"), num_envs=8, num_steps=2, **ROUGH_DIMS)
    labels: list[str] = []
    handles = annotate_forwards(alg.actor, "actor", labels)
    assert "mix_experts" in vars(alg.actor) and "fwd:actor.experts" in labels
    for h in handles:
        h.remove()
    assert "mix_experts" not in vars(alg.actor) and not alg.actor.encoder._forward_hooks
