"""PCGrad on the per-fault-condition PPO loss (``algorithm.use_pcgrad``): the projection itself, and FaultPPO's
gradients against per-task gradients computed independently, on the toy env."""

from __future__ import annotations

import copy

import pytest
import torch
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_callable

from faultloco.runners import FaultLocoRunner
from faultloco.runners.pcgrad import conflict_share, project_conflicting

try:
    from tests.toy_env import ToyFaultEnv, small_train_cfg
except ImportError:
    from toy_env import ToyFaultEnv, small_train_cfg


def test_two_conflicting_gradients_are_projected_onto_each_others_normal_plane() -> None:
    g = torch.tensor([[1.0, 0.0], [-1.0, 1.0]])
    out = project_conflicting(g)
    assert torch.allclose(out, torch.tensor([[0.5, 0.5], [0.0, 1.0]]))
    assert (out[0] @ g[1]).abs() < 1e-6 and (out[1] @ g[0]).abs() < 1e-6
    assert conflict_share(g) == 1.0


def test_agreeing_and_empty_tasks_are_left_alone() -> None:
    g = torch.tensor([[1.0, 2.0, 0.0], [0.5, 0.0, 1.0], [0.0, 0.0, 0.0]])  # pairwise dots >= 0, one empty task
    out = project_conflicting(g)
    assert torch.equal(out, g)
    assert conflict_share(g) == 0.0
    assert torch.isfinite(project_conflicting(torch.zeros(3, 4))).all()


def test_projection_removes_every_conflict_with_the_tasks_it_was_projected_against_last() -> None:
    torch.manual_seed(0)
    g = torch.randn(4, 50)
    g[1] = -g[0] + 0.1 * torch.randn(50)  # a strong conflict
    out = project_conflicting(g, generator=torch.Generator().manual_seed(3))
    assert not torch.allclose(out, g)
    assert conflict_share(g) > 0
    # every projected gradient keeps a non-negative component along its own task's gradient
    assert ((out * g).sum(dim=1) >= -1e-5).all()
    with pytest.raises(ValueError, match="tasks, params"):
        project_conflicting(torch.zeros(5))


def _algorithm(use_pcgrad: bool, fault_probs: list[float], actor: str = "moe", aux_loss_coefs: dict | None = None,
               num_envs: int = 32, **algorithm):  # noqa: ANN202
    """An algorithm whose optimizer never steps, and one full-rollout mini-batch of the toy env."""
    if aux_loss_coefs is None:
        aux_loss_coefs = {"vel_est": 0.0, "fault_cls": 0.0} if actor == "moe" else {}
    cfg = small_train_cfg(actor, aux_loss_coefs=aux_loss_coefs)
    cfg["multi_gpu"] = None
    cfg["algorithm"].update(num_learning_epochs=1, num_mini_batches=1, max_grad_norm=1e9, use_pcgrad=use_pcgrad,
                            pcgrad_num_tasks=4, **algorithm)  # fmt: skip
    env = ToyFaultEnv(num_envs=num_envs, seed=0, fault_probs=fault_probs)
    obs = env.get_observations()
    torch.manual_seed(0)
    alg = resolve_callable(cfg["algorithm"]["class_name"]).construct_algorithm(obs, env, cfg, "cpu")
    alg.train_mode()
    alg.optimizer.step = lambda *a, **k: None  # keep the gradients, leave the parameters
    torch.manual_seed(1)
    with torch.inference_mode():
        for _ in range(cfg["num_steps_per_env"]):
            actions = alg.act(obs)
            obs, rew, dones, extras = env.step(actions)
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)
    torch.manual_seed(2)
    batch = next(alg.storage.mini_batch_generator(1, 1))
    return alg, batch


def _subset(batch: RolloutStorage.Batch, keep: torch.Tensor) -> RolloutStorage.Batch:
    return RolloutStorage.Batch(
        observations=batch.observations[keep], actions=batch.actions[keep], values=batch.values[keep],
        advantages=batch.advantages[keep], returns=batch.returns[keep],
        old_actions_log_prob=batch.old_actions_log_prob[keep],
        old_distribution_params=tuple(p[keep] for p in batch.old_distribution_params))  # fmt: skip


def _grads(params) -> torch.Tensor:  # noqa: ANN001
    return torch.cat([p.grad.reshape(-1) for p in params])


@pytest.mark.parametrize("actor", ["moe", "mlp"])
def test_fault_ppo_sums_the_projected_per_condition_gradients(actor: str) -> None:
    """Two fault conditions: the shared parameters get PCGrad's sum of the two gradients, each computed here by
    plain PPO on that condition's samples alone (weighted by its share), and the other parameters their plain
    gradient."""
    pc, batch = _algorithm(True, [0.5, 0.5, 0.0, 0.0], actor)
    plain, plain_batch = _algorithm(False, [0.5, 0.5, 0.0, 0.0], actor)
    out = pc._mini_batch_step(batch)
    assert 0.0 <= float(out["PCGrad/actor_conflict_share"]) <= 1.0
    tasks = batch.observations["expert"].reshape(-1)
    assert set(tasks.tolist()) == {0, 1}
    shared = {name: params for name, params in pc._pcgrad_groups}
    if actor == "moe":
        assert [id(p) for p in shared["actor"]] == [id(p) for p in pc.actor.encoder.parameters()]
    per_task = {"actor": [], "critic": []}
    plain_models = {"actor": plain.actor, "critic": plain.critic}
    index = {name: [i for i, p in enumerate(getattr(pc, name).parameters()) if id(p) in {id(q) for q in params}]
             for name, params in shared.items()}  # fmt: skip
    for k in (0, 1):
        keep = tasks == k
        plain._mini_batch_step(_subset(plain_batch, keep))
        share = keep.float().mean()
        for name, model in plain_models.items():
            params = [p for i, p in enumerate(model.parameters()) if i in index[name]]
            per_task[name].append(share * _grads(params))
    for name, params in shared.items():
        g = torch.stack(per_task[name])
        expected = project_conflicting(g).sum(dim=0)
        assert torch.allclose(_grads(params), expected, rtol=1e-4, atol=1e-6), name
        step_change = float(out[f"PCGrad/{name}_step_change"])
        assert step_change == pytest.approx(float((expected - g.sum(dim=0)).norm() / g.sum(dim=0).norm()), rel=1e-3)
        if conflict_share(g) > 0:
            assert step_change > 0 and not torch.allclose(_grads(params), g.sum(dim=0), rtol=1e-4, atol=1e-6)
    # the parameters only one condition reaches (the MoE's heads) keep the plain full-batch gradient
    if actor == "moe":
        plain._mini_batch_step(plain_batch)
        for (n, p), q in zip(pc.actor.experts.named_parameters(), plain.actor.experts.parameters()):
            assert torch.allclose(p.grad, q.grad, rtol=1e-4, atol=1e-7), n


def test_one_fault_condition_gives_the_plain_gradient() -> None:
    pc, batch = _algorithm(True, [1.0, 0.0, 0.0, 0.0])
    plain, plain_batch = _algorithm(False, [1.0, 0.0, 0.0, 0.0])
    out = pc._mini_batch_step(batch)
    plain._mini_batch_step(plain_batch)
    assert float(out["PCGrad/actor_conflict_share"]) == 0.0 and float(out["PCGrad/actor_step_change"]) == 0.0
    for (n, p), q in zip(pc.actor.named_parameters(), plain.actor.parameters()):
        if p.grad is not None:
            assert torch.allclose(p.grad, q.grad, rtol=1e-5, atol=1e-7), n


def test_pcgrad_refuses_what_it_cannot_split() -> None:
    cfg = small_train_cfg("mlp")
    cfg["multi_gpu"] = None
    env = ToyFaultEnv(num_envs=8, seed=0)
    obs = env.get_observations()
    auto = copy.deepcopy(cfg)
    auto["algorithm"].update(use_pcgrad=True)
    with pytest.raises(ValueError, match="pcgrad_num_tasks is 'auto'"):
        resolve_callable(cfg["algorithm"]["class_name"]).construct_algorithm(obs, env, auto, "cpu")
    one = copy.deepcopy(cfg)
    one["algorithm"].update(use_pcgrad=True, pcgrad_num_tasks=1)
    with pytest.raises(ValueError, match="at least 2 tasks"):
        resolve_callable(cfg["algorithm"]["class_name"]).construct_algorithm(obs, env, one, "cpu")
    sym = copy.deepcopy(cfg)
    sym["algorithm"].update(use_pcgrad=True, pcgrad_num_tasks=4, symmetry_cfg={
        "use_data_augmentation": True, "use_mirror_loss": False,
        "data_augmentation_func": "faultloco.envs.symmetry:mirror_augmentation"})
    with pytest.raises(ValueError, match="use_pcgrad is not supported with: symmetry"):
        resolve_callable(cfg["algorithm"]["class_name"]).construct_algorithm(obs, env, sym, "cpu")


def test_runner_gives_pcgrad_one_task_per_env_expert() -> None:
    cfg = small_train_cfg("mlp")
    cfg["algorithm"]["use_pcgrad"] = True
    runner = FaultLocoRunner(ToyFaultEnv(num_envs=8, seed=0, num_experts=3), cfg, log_dir=None, device="cpu")
    assert runner.alg.pcgrad_num_tasks == 3
    before = [p.clone() for p in runner.alg.actor.parameters()]
    runner.learn(num_learning_iterations=1)
    assert any(not torch.equal(a, b) for a, b in zip(before, runner.alg.actor.parameters()))


def test_a_learned_gate_shares_every_policy_parameter_but_the_estimators() -> None:
    """The gate mixes all experts for every sample, so PCGrad projects all of the gated actor's policy."""
    cfg = small_train_cfg("gated")
    cfg["multi_gpu"] = None
    cfg["algorithm"].update(use_pcgrad=True, pcgrad_num_tasks=4)
    env = ToyFaultEnv(num_envs=8, seed=0)
    alg = resolve_callable(cfg["algorithm"]["class_name"]).construct_algorithm(env.get_observations(), env, cfg, "cpu")
    shared = {id(p) for p in dict(alg._pcgrad_groups)["actor"]}
    estimator = {id(p) for p in alg.actor.estimator.parameters()}
    assert shared == {id(p) for p in alg.actor.parameters()} - estimator
    assert {id(p) for p in alg.actor.gate.parameters()} <= shared


def test_the_encoders_task_gradients_through_its_output_equal_the_whole_graphs() -> None:
    """The MoE's per-condition gradients, backpropagated from the encoder's output through the encoder alone, are
    the per-condition losses' gradients through the whole network (the slower way, used for models without a
    shared module)."""
    recorded = {}
    for way in ("output", "whole"):
        alg, batch = _algorithm(True, [0.25, 0.25, 0.25, 0.25])
        assert set(alg._pcgrad_captures) == {"actor", "critic"}
        if way == "whole":
            alg._pcgrad_captures = {}
        inner = alg.pcgrad_task_gradients
        alg.pcgrad_task_gradients = lambda *a, inner=inner, way=way: recorded.setdefault(way, inner(*a))
        alg._mini_batch_step(batch)
        recorded[way + "_grads"] = _grads(alg.actor.encoder.parameters())
    for name in ("actor", "critic"):
        assert recorded["output"][name].shape == (4, recorded["whole"][name].shape[1])
        assert torch.allclose(recorded["output"][name], recorded["whole"][name], rtol=1e-4, atol=1e-7), name
    assert torch.allclose(recorded["output_grads"], recorded["whole_grads"], rtol=1e-4, atol=1e-7)


def test_pcgrad_keeps_the_aux_losses_gradient_on_the_shared_parameters() -> None:
    """A learned gate's load-balance and entropy losses reach the parameters PCGrad projects: with one fault
    condition (nothing to project) the gradient is plain PPO's plus theirs, as without PCGrad."""
    grads = []
    for use_pcgrad in (True, False):
        alg, batch = _algorithm(use_pcgrad, [1.0, 0.0, 0.0, 0.0], "gated", num_envs=16, aux_loss_coefs={
            "vel_est": 0.0, "fault_cls": 0.0, "load_balance": 1.0, "gate_entropy": 0.5})
        alg._mini_batch_step(batch)
        grads.append(_grads(alg.actor.gate.parameters()))
    aux_only = grads[1].abs().max()
    assert aux_only > 0 and torch.allclose(grads[0], grads[1], rtol=1e-4, atol=1e-7)


def test_pcgrad_networks_leaves_the_others_plain() -> None:
    """``pcgrad_networks: [critic]`` projects the critic's encoder only: the actor gets plain PPO's gradient."""
    pc, batch = _algorithm(True, [0.25, 0.25, 0.25, 0.25], pcgrad_networks=["critic"])
    plain, plain_batch = _algorithm(False, [0.25, 0.25, 0.25, 0.25])
    assert [name for name, _ in pc._pcgrad_groups] == ["critic"]
    out = pc._mini_batch_step(batch)
    plain._mini_batch_step(plain_batch)
    assert "PCGrad/critic_conflict_share" in out and "PCGrad/actor_conflict_share" not in out
    for (n, p), q in zip(pc.actor.named_parameters(), plain.actor.parameters()):
        if p.grad is not None:
            assert torch.allclose(p.grad, q.grad, rtol=1e-5, atol=1e-7), n
    assert float(out["PCGrad/critic_conflict_share"]) > 0  # so the critic's projection changes its gradient
    assert not torch.allclose(_grads(pc.critic.encoder.parameters()), _grads(plain.critic.encoder.parameters()),
                                  rtol=1e-4, atol=1e-7)
    for bad in (["policy"], []):
        with pytest.raises(ValueError, match="pcgrad_networks must be a non-empty subset"):
            _algorithm(True, [0.25, 0.25, 0.25, 0.25], pcgrad_networks=bad)
