"""The MoE models on the real env: FaultLocoRunner trains, checks expert coverage, exports the deployment ONNX."""

from __future__ import annotations

import pytest
import torch

from faultloco.config import load_named
from faultloco.envs import make_env
from faultloco.runners import FaultLocoRunner


def _agent(name: str) -> dict:
    cfg = load_named("agent", name)
    cfg["num_steps_per_env"] = 8
    return cfg


@pytest.mark.parametrize("agent", ["moe_large", "mlp_small"])
def test_runner_trains_on_the_go2_env(agent, flat_env, tmp_path):
    runner = FaultLocoRunner(flat_env, _agent(agent), log_dir=str(tmp_path), device="cpu")
    runner.learn(2)
    assert (tmp_path / "model_1.pt").is_file()
    ckpt = torch.load(tmp_path / "model_1.pt", weights_only=False)
    assert ckpt["iter"] == 1 and "env_state" in ckpt["infos"]


def test_moe_deployment_onnx_from_the_env(flat_env, tmp_path):
    runner = FaultLocoRunner(flat_env, _agent("moe_small"), log_dir=None, device="cpu")
    path = runner.export_policy_to_onnx(str(tmp_path), "policy.onnx")  # checks every expert branch <= 1e-5
    assert (tmp_path / "policy.onnx").is_file() and path.endswith("policy.onnx")


def test_reduced_experts_must_cover_the_fault_set():
    env = make_env("go2_flat", 2, "cpu", **{"faults.set": "mirrored"})
    with pytest.raises(ValueError, match="RF"):
        FaultLocoRunner(env, _agent("moe_large"), log_dir=None, device="cpu")
    cfg = _agent("moe_large")
    cfg["actor"]["expert_output_joints"] = None
    FaultLocoRunner(env, cfg, log_dir=None, device="cpu")  # full-size experts drive every joint
