"""benchmarks/profile_step.py: each phase's torch ops, summed by name, nested phases left to their own entry."""

import importlib.util
import sys
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

BENCH = Path(__file__).parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))  # profile_step imports op_count from its own folder
spec = importlib.util.spec_from_file_location("profile_step", BENCH / "profile_step.py")
profile_step = importlib.util.module_from_spec(spec)
spec.loader.exec_module(profile_step)


def test_phase_ops_sums_each_phases_own_ops_per_step() -> None:
    a = torch.randn(256, 64)
    steps = 2
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            with record_function("state"):
                torch.mul(a, 2.0)
                torch.mul(a, 3.0)
                with record_function("rewards"):  # a phase inside another: its ops are its own
                    torch.cat([a, a])
            with record_function("rewards"):
                torch.exp(a)
    ops = profile_step.phase_ops(prof.events(), ["state", "rewards"], "cpu_time_total", steps, top=5)
    state = {o["op"]: o for o in ops["state"]["top"]}
    rewards = {o["op"]: o for o in ops["rewards"]["top"]}
    assert set(state) == {"aten::mul"} and state["aten::mul"]["calls_per_step"] == 2
    assert set(rewards) == {"aten::cat", "aten::exp"}
    assert ops["rewards"]["ops_per_step"] == 2 and ops["state"]["ops_per_step"] == 2
    assert ops["state"]["torch_ops_ms"] == state["aten::mul"]["ms_per_step"] > 0


def test_captured_profile_runs_without_phase_ranges(monkeypatch, capsys) -> None:
    """--captured (a smoke test on CPU, where nothing is captured): no phases, the step's compile setting reported."""
    import json

    monkeypatch.setattr(sys, "argv", ["profile_step.py", "--task", "go2_flat", "--num-envs", "4", "--steps", "2",
                                      "--device", "cpu", "--captured"])
    profile_step.main()
    result = json.loads(capsys.readouterr().out)
    assert result["captured"] is True and result["step_compiled"] is False  # auto: only a captured CUDA step
    assert result["per_phase_ms"] == {} and result["top_ops_by_phase"] == {}


def test_kernels_are_split_by_the_library_that_launched_them() -> None:
    own = profile_step.own_warp_kernels()
    assert {"sphere_heightfield_kernel", "pd_dc_motor_kernel", "kinematics_stale_kernel"} <= own
    kernels = [
        ("sphere_heightfield_kernel_094f40c7_cuda_kernel_forward", 400.0, 8),
        ("_kinematics_branch_95f8028e_cuda_kernel_forward", 100.0, 12),
        ("_update_gradient_JTDAJ_dense_tiled__locals__kernel_aa2a2b25_cuda_kernel_forward", 60.0, 8),
        ("triton_poi_fused_addcmul_index_0", 20.0, 4),
        ("void at::native::vectorized_elementwise_kernel<4, at::native::CUDAFunctor_add<float>>", 10.0, 2),
        ("memset32", 4.0, 98),
        ("Memcpy DtoD (Device -> Device)", 6.0, 2),
    ]
    kinds = profile_step.kernels_by_kind(kernels, own, steps=2)
    assert kinds["faultloco_warp"] == {"ms_per_step": 0.2, "launches_per_step": 4.0}
    assert kinds["mujoco_warp"]["ms_per_step"] == 0.08 and kinds["mujoco_warp"]["launches_per_step"] == 10.0
    assert kinds["inductor"]["ms_per_step"] == 0.01 and kinds["torch"]["launches_per_step"] == 1.0
    assert kinds["memset_memcpy"]["launches_per_step"] == 50.0
