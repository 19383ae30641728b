"""ONNX deployment graph (conditional experts, equality with PyTorch for every expert), parameter / FLOP report
against hand-computed counts, onnxruntime latency."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from tensordict import TensorDict

from rsl_rl.models import MLPModel

from faultloco.modules import GatedMoEActor, MoEActor
from faultloco.modules.aux import VelocityEstimator
from faultloco.runners import FaultLocoRunner, count_if_nodes, model_report, onnx_latency, verify_onnx
from faultloco.runners.export import export_policy_onnx, find_inputs_per_expert, module_cost

try:
    from tests.toy_env import ToyFaultEnv, small_train_cfg
except ImportError:
    from toy_env import ToyFaultEnv, small_train_cfg


@pytest.fixture(scope="module")
def exported(tmp_path_factory):  # noqa: ANN001, ANN201
    torch.manual_seed(0)
    env = ToyFaultEnv(num_envs=16, seed=0)
    runner = FaultLocoRunner(env, small_train_cfg("moe"), log_dir=None)
    runner.learn(1)
    out = tmp_path_factory.mktemp("onnx")
    path = runner.export_policy_to_onnx(str(out), "policy.onnx")  # check=True: If nodes + every expert <= 1e-5
    return runner, path


def test_onnx_graph_is_conditional_and_matches_torch(exported) -> None:  # noqa: ANN001
    runner, path = exported
    actor = runner.alg.get_policy()
    model = onnx.load(path)
    onnx.checker.check_model(model)
    top_ops = [n.op_type for n in model.graph.node]
    assert "If" in top_ops and count_if_nodes(path) == actor.num_experts - 1  # nested If chain
    # no expert weights outside the conditional branches: the top level holds no Gemm/MatMul of expert size
    assert [i.name for i in model.graph.input] == ["policy_obs", "estimator_obs", "expert_override"]
    assert [o.name for o in model.graph.output] == ["actions", "base_lin_vel", "fault_logits", "expert"]

    inputs = find_inputs_per_expert(actor.as_onnx())
    assert sorted(inputs) == [0, 1, 2, 3]
    diffs = verify_onnx(actor, path, [(pol, est, -1) for pol, est in inputs.values()])
    assert max(diffs) <= 1e-5, diffs
    forced = verify_onnx(actor, path, [(pol, est, 3 - k) for k, (pol, est) in inputs.items()])
    assert max(forced) <= 1e-5, forced

    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    none = np.array([-1], dtype=np.int64)
    for k, (pol, est) in inputs.items():
        feed = {"policy_obs": pol.numpy(), "estimator_obs": est.numpy(), "expert_override": none}
        actions, vel, logits, expert = sess.run(None, feed)
        assert actions.shape == (1, 12) and vel.shape == (1, 3) and logits.shape == (1, 4)
        assert expert.dtype == np.int64 and expert.shape == (1,) and int(expert[0]) == k
        inactive = [j for j in range(12) if j not in actor.experts[k].joints.tolist()]
        assert np.all(actions[0, inactive] == 0.0)
    # deployment semantics: the true velocity in policy_obs is ignored (the estimator fills the slot)
    pol, est = inputs[1]
    pol2 = pol.clone()
    pol2[0, 0:3] += 5.0
    a1 = sess.run(["actions"], {"policy_obs": pol.numpy(), "estimator_obs": est.numpy(), "expert_override": none})[0]
    a2 = sess.run(["actions"], {"policy_obs": pol2.numpy(), "estimator_obs": est.numpy(), "expert_override": none})[0]
    assert np.array_equal(a1, a2)
    lat = onnx_latency(path, num_runs=50, warmup=5)
    assert 0 < lat["median_us"] < 1e5


def test_classifier_route_threshold() -> None:
    from faultloco.modules import classifier_route

    class_to_expert = torch.tensor([0, 1, 2, 3])
    logits = torch.tensor([[0.0, 5.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.3], [0.0, 0.0, 0.0, 9.0]])
    assert classifier_route(logits, class_to_expert, 0.0, 0).tolist() == [1, 3, 3]  # the paper's argmax
    # below 0.9 the fallback (healthy) expert drives: row 1 is nearly uniform (max prob 0.30)
    assert classifier_route(logits, class_to_expert, 0.9, 0).tolist() == [1, 0, 3]
    assert classifier_route(logits, torch.tensor([3, 2, 1, 0]), 0.9, 2).tolist() == [2, 2, 0]


def test_unsure_classifier_falls_back_in_torch_onnx_and_torchscript(tmp_path) -> None:  # noqa: ANN001
    torch.manual_seed(0)
    env = ToyFaultEnv(num_envs=16, seed=0)
    cfg = small_train_cfg("moe", classifier_min_prob=0.5, classifier_fallback_expert=2)
    runner = FaultLocoRunner(env, cfg, log_dir=None)
    actor = runner.alg.get_policy()
    with torch.no_grad():  # a classifier that knows nothing: uniform probabilities (0.25) everywhere
        last = [m for m in actor.classifier.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.weight.zero_()
        last.bias.zero_()
    actor.eval()
    obs = env.get_observations()
    assert torch.all(actor.classifier_expert(obs) == 2)
    path = runner.export_policy_to_onnx(str(tmp_path), "policy.onnx")  # check=True: ONNX == torch within 1e-5
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    pol, est = obs["policy"][:1], obs["estimator"][:1]
    feed = {"policy_obs": pol.numpy(), "estimator_obs": est.numpy(), "expert_override": np.array([-1])}
    actions, _, _, expert = sess.run(None, feed)
    assert int(expert[0]) == 2
    inactive = [j for j in range(12) if j not in actor.experts[2].joints.tolist()]
    assert np.all(actions[0, inactive] == 0.0)
    scripted = torch.jit.script(actor.as_jit())
    assert torch.allclose(scripted(obs["policy"], obs["estimator"]), actor(obs), atol=1e-5)


def test_gated_export_and_mlp_export(tmp_path) -> None:  # noqa: ANN001
    torch.manual_seed(1)
    obs = ToyFaultEnv(num_envs=8).get_observations()
    groups = {"actor": ["policy"], "critic": ["critic"]}
    gated = GatedMoEActor(obs, groups, "actor", 12, num_experts=3, encoder_hidden_dims=[16, 16],
                          expert_hidden_dims=[8], estimator_cfg={"hidden_dims": [16]})  # fmt: skip
    path = export_policy_onnx(gated, str(tmp_path / "gated.onnx"))
    diffs = verify_onnx(gated, path, [(obs["policy"][i : i + 1], obs["estimator"][i : i + 1]) for i in range(4)])
    assert max(diffs) <= 1e-5
    assert count_if_nodes(path) == 0  # dense mixture, no routing branches

    mlp = MLPModel(obs, {"actor": ["policy", "fault_onehot"]}, "actor", 12, hidden_dims=[16, 16],
                   distribution_cfg={"class_name": "GaussianDistribution"})  # fmt: skip
    mlp_path = export_policy_onnx(mlp, str(tmp_path / "mlp.onnx"))
    x = torch.cat([obs["policy"], obs["fault_onehot"]], -1)[:1]
    out = ort.InferenceSession(mlp_path).run(None, {"obs": x.numpy()})[0]
    with torch.no_grad():
        assert np.abs(out - mlp(obs[:1]).numpy()).max() <= 1e-5


def tiny_obs() -> TensorDict:
    n = 4
    return TensorDict(
        {
            "policy": torch.randn(n, 10),
            "estimator": torch.randn(n, 8),  # history 2 x 4 features
            "critic": torch.randn(n, 5),
            "expert": torch.tensor([0, 1, 0, 1]),
            "fault_class": torch.tensor([0, 1, 0, 1]),
            "base_lin_vel": torch.randn(n, 3),
        },
        batch_size=[n],
    )


def test_model_report_hand_counts() -> None:
    obs = tiny_obs()
    groups = {"actor": ["policy"], "critic": ["critic"]}
    moe = MoEActor(obs, groups, "actor", 3, num_experts=2, encoder_hidden_dims=[6, 5], expert_hidden_dims=[4],
                   expert_output_joints=[[0, 1, 2], [0, 2]], history_length=2,
                   estimator_cfg={"hidden_dims": [7]}, classifier_cfg={"hidden_dims": [7]})  # fmt: skip
    r = model_report(moe)
    # encoder 10->6->5: (60+6) + (30+5) params, 2*(60+30) FLOPs
    assert r["params"]["encoder"] == 101 and r["flops"]["encoder"] == 180
    # experts 5->4->3 and 5->4->2
    assert r["params"]["experts"] == [24 + 15, 24 + 10] and r["flops"]["experts"] == [2 * (20 + 12), 2 * (20 + 8)]
    # estimator 8->7->3, classifier 8->7->2
    assert r["params"]["estimator"] == 63 + 24 and r["flops"]["estimator"] == 2 * (56 + 21)
    assert r["params"]["classifier"] == 63 + 16 and r["flops"]["classifier"] == 2 * (56 + 14)
    assert r["params"]["distribution"] == 2 * 3  # per-expert std [K, A]
    assert r["total_params"] == 101 + 39 + 34 + 87 + 79 + 6
    assert r["active_flops"] == [180 + 64 + 154 + 140, 180 + 56 + 154 + 140]
    assert r["policy_active_flops"] == [180 + 64, 180 + 56]
    assert r["total_flops"] == 180 + 64 + 56 + 154 + 140
    assert r["active_params"] == [101 + 39 + 87 + 79, 101 + 34 + 87 + 79]

    mlp = MLPModel(obs, groups, "actor", 3, hidden_dims=[6], distribution_cfg={"class_name": "GaussianDistribution"})
    rm = model_report(mlp)
    assert rm["params"]["mlp"] == 66 + 21 and rm["total_params"] == 90 and rm["flops"]["mlp"] == 2 * (60 + 18)
    assert rm["active_flops"] == [156]

    gated = GatedMoEActor(obs, groups, "actor", 3, num_experts=2, encoder_hidden_dims=[6, 5],
                          expert_hidden_dims=[4], history_length=2, estimator_cfg={"hidden_dims": [7]})  # fmt: skip
    rg = model_report(gated)
    assert rg["params"]["gate"] == 5 * 2 + 2 and rg["flops"]["gate"] == 2 * 10
    # dense mixture: every expert runs
    assert rg["active_flops"] == [180 + 2 * 64 + 154 + 20] * 2

    # TCN: features 4, history 2, 3 channels, kernel 2, one block, fc 5 -> 3
    tcn = VelocityEstimator(8, type="tcn", history_length=2, channels=3, kernel_size=2, dilations=[1], fc_dim=5)
    params, flops = module_cost(tcn, 8)
    conv1, conv2, down = 3 * 2 * 4 * 2, 3 * 2 * 3 * 2, 3 * 2 * 4  # MACs: out (C x L) x in_ch x kernel
    fc = 3 * 5 + 5 * 3
    assert flops == 2 * (conv1 + conv2 + down + fc)
    assert params == (4 * 3 * 2 + 3) + (3 * 3 * 2 + 3) + (4 * 3 + 3) + (3 * 5 + 5) + (5 * 3 + 3)
