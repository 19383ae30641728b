"""MoE actor / critic / gated MoE: rsl-rl contract, routing, gradient isolation, dispatch, masks."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from faultloco.modules import GatedMoEActor, MoEActor, MoECritic, MoEGaussianDistribution

try:
    from tests.toy_env import EXPERT_OUTPUT_JOINTS, make_toy_obs
except ImportError:  # pytest rootdir-relative import
    from toy_env import EXPERT_OUTPUT_JOINTS, make_toy_obs

OBS_GROUPS = {"actor": ["policy"], "critic": ["critic"]}


def make_actor(obs: TensorDict, **kw) -> MoEActor:
    cfg = dict(
        num_experts=4,
        encoder_hidden_dims=[32, 32],
        expert_hidden_dims=[16],
        expert_output_joints=EXPERT_OUTPUT_JOINTS,
        estimator_cfg={"type": "mlp", "hidden_dims": [32]},
        classifier_cfg={"type": "mlp", "hidden_dims": [32]},
    )
    cfg.update(kw)
    return MoEActor(obs, OBS_GROUPS, "actor", 12, **cfg)


def with_expert(obs: TensorDict, k: int) -> TensorDict:
    obs = obs.clone()
    obs["expert"] = torch.full_like(obs["expert"], k)
    obs["fault_class"] = torch.full_like(obs["fault_class"], k)
    return obs


@pytest.fixture(scope="module")
def obs() -> TensorDict:
    return make_toy_obs(num_envs=64, seed=3)


def test_contract_shapes_and_masks(obs: TensorDict) -> None:
    torch.manual_seed(0)
    actor = make_actor(obs)
    assert actor.is_recurrent is False
    assert actor.obs_dim == 216 and actor.estimator_dim == 240
    a = actor(obs, stochastic_output=True)
    assert a.shape == (64, 12)
    assert actor.get_output_log_prob(a).shape == (64,)
    assert actor.output_entropy.shape == (64,)
    assert actor.output_std.shape == (64, 12) and actor.output_mean.shape == (64, 12)
    params = actor.output_distribution_params
    assert len(params) == 3 and all(p.shape == (64, 12) for p in params)
    kl = actor.get_kl_divergence(params, params)
    assert kl.shape == (64,) and torch.allclose(kl, torch.zeros(64))
    assert actor.get_hidden_state() is None
    actor.reset(torch.ones(64))
    actor.detach_hidden_state()
    # [T, B] leading dims (feed-forward actor behind a recurrent critic)
    obs_tb = obs.reshape(8, 8)
    assert actor(obs_tb).shape == (8, 8, 12)
    assert actor(obs_tb, stochastic_output=True).shape == (8, 8, 12)
    assert actor.get_output_log_prob(torch.zeros(8, 8, 12)).shape == (8, 8)

    # inactive joints are exactly 0 in mean and samples; entropy/log-prob count active dims only
    for k, joints in enumerate(EXPERT_OUTPUT_JOINTS):
        ok = with_expert(obs, k)
        inactive = [j for j in range(12) if j not in joints]
        mean = actor(ok)
        sample = actor(ok, stochastic_output=True)
        assert torch.all(mean[:, inactive] == 0) and torch.all(sample[:, inactive] == 0)
        assert torch.all(mean[:, joints] != 0)
        assert torch.all(actor.output_std[:, inactive] == 0)
        expected_entropy = len(joints) * (0.5 + 0.5 * math.log(2 * math.pi))  # std = 1
        assert torch.allclose(actor.output_entropy, torch.full((64,), expected_entropy))
        lp = actor.get_output_log_prob(actor.output_mean)
        assert torch.allclose(lp, torch.full((64,), -len(joints) * 0.5 * math.log(2 * math.pi)))


@pytest.mark.parametrize("dispatch", ["dense", "sparse", "grouped_mm"])
def test_one_fault_batch_trains_only_its_expert(obs: TensorDict, dispatch: str) -> None:
    torch.manual_seed(1)
    actor = make_actor(obs, train_dispatch=dispatch)
    critic = MoECritic(obs, OBS_GROUPS, "critic", 1, num_experts=4, encoder_hidden_dims=[32, 32],
                       expert_hidden_dims=[16], train_dispatch=dispatch)  # fmt: skip
    ok = with_expert(obs, 2)
    actions = actor(ok, stochastic_output=True).detach()
    actor(ok, stochastic_output=True)
    loss = -actor.get_output_log_prob(actions + 0.1).mean() - actor.output_entropy.mean()
    loss = loss + actor(ok).pow(2).mean() + critic(ok).pow(2).mean()
    loss.backward()
    for model in (actor, critic):
        for k, head in enumerate(model.experts):
            for name, p in head.named_parameters():
                assert p.grad is not None, f"expert {k} {name}: grad is None (DDP buckets would misalign)"
                if k == 2:
                    assert p.grad.abs().sum() > 0, f"selected expert {k} {name} got no gradient"
                else:
                    assert torch.all(p.grad == 0), f"expert {k} {name} got a gradient from expert-2 samples"
        assert any(p.grad.abs().sum() > 0 for p in model.encoder.parameters())
    std_grad = actor.distribution.std_param.grad
    assert std_grad[2].abs().sum() > 0
    assert torch.all(std_grad[[0, 1, 3]] == 0)
    # the inactive dims of expert 2 (RL leg: 2, 6, 10) get no std gradient either
    assert torch.all(std_grad[2, [2, 6, 10]] == 0)
    # aux nets are not trained by the policy loss (velocity from labels / estimator output is detached)
    assert all(p.grad is None for p in actor.estimator.parameters())
    assert all(p.grad is None for p in actor.classifier.parameters())


@pytest.mark.parametrize("model_kind", ["actor", "critic"])
def test_grouped_dense_dispatch_equals_the_per_head_loop(obs: TensorDict, model_kind: str) -> None:
    """The two-matmul evaluation of all heads gives the per-head loop's outputs and gradients."""
    import faultloco.modules.moe as moe

    torch.manual_seed(5)
    if model_kind == "actor":
        model = make_actor(obs, train_dispatch="dense")
    else:
        model = MoECritic(obs, OBS_GROUPS, "critic", 1, num_experts=4, encoder_hidden_dims=[32, 32],
                          expert_hidden_dims=[16], train_dispatch="dense")  # fmt: skip
    assert model._grouped and moe._grouped_heads(model.experts)

    def out_and_grads():
        model.zero_grad()
        y = model(obs)
        (y * torch.linspace(-1, 1, y.shape[-1])).pow(2).sum().backward()
        return y.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}

    grouped, grouped_grads = out_and_grads()
    model._grouped = False  # the per-head loop
    loop, loop_grads = out_and_grads()
    assert torch.allclose(grouped, loop, atol=1e-6, rtol=1e-5)
    assert grouped_grads.keys() == loop_grads.keys() and any("experts" in n for n in grouped_grads)
    for n, g in grouped_grads.items():
        assert torch.allclose(g, loop_grads[n], atol=1e-6, rtol=1e-5), n


def test_grouped_dispatch_only_for_one_hidden_layer_heads(obs: TensorDict) -> None:
    import faultloco.modules.moe as moe

    deep = make_actor(obs, expert_hidden_dims=[16, 16])
    assert not deep._grouped and not moe._grouped_heads(deep.experts) and make_actor(obs)._grouped
    assert deep(obs).shape == (64, 12)  # the per-head loop still serves it


@pytest.mark.parametrize("model_kind", ["actor", "critic"])
def test_grouped_mm_dispatch_equals_the_dense_one(obs: TensorDict, model_kind: str) -> None:
    """Sorting by expert and one grouped matmul per layer gives the dense dispatch's outputs and gradients, in
    training (autograd) and in the no-grad rollout, with each head's joints scattered as the dense path does."""

    def build(dispatch: str):
        torch.manual_seed(7)
        if model_kind == "actor":
            return make_actor(obs, train_dispatch=dispatch, inference_dispatch=dispatch)
        return MoECritic(obs, OBS_GROUPS, "critic", 1, num_experts=4, encoder_hidden_dims=[32, 32],
                         expert_hidden_dims=[16], train_dispatch=dispatch, inference_dispatch=dispatch)  # fmt: skip

    dense, grouped = build("dense"), build("grouped_mm")
    grouped.load_state_dict(dense.state_dict())
    results = []
    for model in (dense, grouped):
        y = model(obs)
        (y * torch.linspace(-1, 1, y.shape[-1])).pow(2).sum().backward()
        with torch.no_grad():
            rollout = model(obs)
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        results.append((y.detach(), rollout, grads))
    (y_d, r_d, g_d), (y_g, r_g, g_g) = results
    torch.testing.assert_close(y_g, y_d, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(r_g, r_d, atol=1e-6, rtol=1e-5)
    assert g_g.keys() == g_d.keys() and any("experts" in n for n in g_g)
    for n, g in g_g.items():
        torch.testing.assert_close(g, g_d[n], atol=1e-6, rtol=1e-5, msg=n)


def test_grouped_mm_dispatch_needs_one_hidden_layer_heads(obs: TensorDict) -> None:
    with pytest.raises(ValueError, match="grouped_mm' needs expert heads of one hidden layer"):
        make_actor(obs, expert_hidden_dims=[16, 16], train_dispatch="grouped_mm")
    with pytest.raises(ValueError, match=r"train_dispatch must be one of .*got 'fast'"):
        make_actor(obs, train_dispatch="fast")


def test_dense_sparse_and_inference_paths_agree(obs: TensorDict) -> None:
    torch.manual_seed(2)
    dense = make_actor(obs, train_dispatch="dense")
    sparse = make_actor(obs, train_dispatch="sparse")
    sparse.load_state_dict(dense.state_dict())
    out_d, out_s = dense(obs), sparse(obs)
    assert torch.allclose(out_d, out_s, atol=1e-6)
    out_d.pow(2).sum().backward()
    out_s.pow(2).sum().backward()
    for (n, pd), (_, ps) in zip(dense.named_parameters(), sparse.named_parameters()):
        if pd.grad is None:
            assert ps.grad is None or torch.all(ps.grad == 0), n
        else:
            assert torch.allclose(pd.grad, ps.grad, atol=1e-6), n
    # no-grad (rollout / inference): each expert runs on its own samples only
    calls = []
    hooks = [h.register_forward_hook(lambda m, i, o, k=k: calls.append((k, i[0].shape[0])))
             for k, h in enumerate(dense.experts)]  # fmt: skip
    with torch.no_grad():
        out_n = dense(obs)
    for h in hooks:
        h.remove()
    counts = torch.bincount(obs["expert"], minlength=4)
    assert sorted(calls) == sorted((k, int(c)) for k, c in enumerate(counts) if c > 0)
    assert torch.allclose(out_n, out_d.detach(), atol=1e-6)


def test_classifier_routing_equals_label_routing_where_right(obs: TensorDict) -> None:
    torch.manual_seed(3)
    actor = make_actor(obs, routing="label")
    with torch.no_grad():
        pred_expert = actor.classifier_expert(obs)
        a_label = actor(obs)
        actor.routing = "classifier"
        a_cls = actor(obs)
    right = pred_expert == obs["expert"]
    assert right.any() and (~right).any()  # untrained classifier: some right, some wrong
    # the same expert gives the same action; the sparse dispatch batches each expert's samples, and BLAS may round
    # a row differently in a batch of another size (1 ulp seen on an AMD EPYC), so equal up to float rounding
    torch.testing.assert_close(a_label[right], a_cls[right], rtol=0, atol=1e-6)
    assert not torch.allclose(a_label[~right], a_cls[~right])
    # eval mode routes by the classifier (eval_routing default) and feeds the estimated velocity
    actor.routing = "label"
    actor.eval()
    with torch.no_grad():
        a_eval = actor(obs)
        est = actor.estimate_velocity(obs)
        manual = obs.clone()
        manual["policy"][:, 0:3] = est
        manual["expert"] = pred_expert
        actor.train()
        a_manual = actor(manual)
    assert torch.allclose(a_eval, a_manual, atol=1e-6)


def test_velocity_slot(obs: TensorDict) -> None:
    torch.manual_seed(4)
    changed = obs.clone()
    changed["policy"][:, 0:3] += 1.0
    a_true = make_actor(obs, velocity_input="true")
    a_est = make_actor(obs, velocity_input="estimator")
    a_est.load_state_dict(a_true.state_dict())
    with torch.no_grad():
        assert not torch.allclose(a_true(obs), a_true(changed))
        assert torch.equal(a_est(obs), a_est(changed))  # the true velocity slot is ignored
        manual = obs.clone()
        manual["policy"][:, 0:3] = a_est.estimate_velocity(obs)
        assert torch.allclose(a_est(obs), a_true(manual), atol=1e-6)
    with pytest.raises(ValueError, match="vel_obs_slice"):
        make_actor(obs, vel_obs_slice=[210, 220])


def test_scheduled_routing_counter(obs: TensorDict) -> None:
    torch.manual_seed(5)
    actor = make_actor(obs, routing="scheduled", routing_schedule=[2, 6], velocity_input="scheduled",
                       velocity_schedule=[0, 4])  # fmt: skip
    assert actor.schedule_probs() == {"classifier_routing": 0.0, "estimator_velocity": 0.0}
    label_actor = make_actor(obs)
    label_actor.load_state_dict(actor.state_dict())
    with torch.no_grad():
        assert torch.equal(actor(obs), label_actor(obs))  # p = 0: label routing, true velocity
        rec = actor.last_decision_record()
        assert torch.equal(rec["moe_expert_used"], obs["expert"])
        for _ in range(4):
            actor.step_schedule()
        assert actor.schedule_probs() == {"classifier_routing": 0.5, "estimator_velocity": 1.0}
        for _ in range(4):
            actor.step_schedule()
        actor(obs)
        assert torch.equal(actor.last_decision_record()["moe_expert_used"], actor.classifier_expert(obs))
    # the counter is a buffer: saved and restored exactly
    sd = actor.state_dict()
    assert int(sd["update_counter"]) == 8
    fresh = make_actor(obs, routing="scheduled", routing_schedule=[2, 6])
    fresh.load_state_dict(sd)
    assert int(fresh.update_counter) == 8


def test_recorded_decisions_are_reused(obs: TensorDict) -> None:
    torch.manual_seed(6)
    actor = make_actor(obs, routing="scheduled", routing_schedule=[0, 2])
    actor.step_schedule()  # p = 0.5
    with torch.no_grad():
        actor(obs, stochastic_output=True)
        rec = actor.last_decision_record()
        forced = obs.clone()
        forced["moe_expert_used"] = (rec["moe_expert_used"] + 1) % 4
        a1 = actor(forced)
        manual = obs.clone()
        manual["expert"] = forced["moe_expert_used"]
        label_actor = make_actor(obs)
        label_actor.load_state_dict(actor.state_dict())
        assert torch.equal(a1, label_actor(manual))


def test_critic_routed_by_label(obs: TensorDict) -> None:
    torch.manual_seed(7)
    critic = MoECritic(obs, OBS_GROUPS, "critic", 1, num_experts=4, encoder_hidden_dims=[32, 32],
                       expert_hidden_dims=[16])  # fmt: skip
    v = critic(obs)
    assert v.shape == (64, 1)
    for k in range(4):
        ok = with_expert(obs, k)
        z = critic.get_latent(ok)
        assert torch.allclose(critic(ok), critic.experts[k](z), atol=1e-6)


def test_jit_export_and_errors(obs: TensorDict) -> None:
    torch.manual_seed(8)
    actor = make_actor(obs)
    actor.eval()
    jit = torch.jit.script(actor.as_jit())
    with torch.no_grad():
        assert torch.allclose(jit(obs["policy"], obs["estimator"]), actor(obs), atol=1e-6)
    with pytest.raises(ValueError, match="num_experts"):
        MoEActor(obs, OBS_GROUPS, "actor", 12)  # 'auto' without runner or expert_output_joints
    with pytest.raises(ValueError, match="class_to_expert"):
        make_actor(obs, num_fault_classes=6)
    with pytest.raises(ValueError, match="classifier"):
        make_actor(obs, classifier_cfg=None)  # eval_routing = classifier needs it
    actor.eval_routing = "label"
    with pytest.raises(ValueError, match="eval_routing='label'"):
        actor.as_jit()  # TorchScript has no label input: it would silently route by the classifier
    a = make_actor(obs, num_fault_classes=6, class_to_expert=[0, 1, 2, 3, 1, 2])
    assert a.classifier.num_classes == 6


def test_moe_distribution_kl_active_dims() -> None:
    mask = torch.tensor([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0]])
    d = MoEGaussianDistribution(3, num_experts=2, init_std=0.5, active_mask=mask)
    assert d.std_param.shape == (2, 3)
    mean = torch.tensor([[0.1, 0.2, 0.3], [0.1, 0.0, 0.0]])
    d.update(mean, torch.tensor([0, 1]))
    old = tuple(p.clone() for p in d.params)
    new_mean = mean + torch.tensor([[1.0, 1.0, 1.0], [1.0, 5.0, 5.0]])  # inactive dims of sample 1 moved
    kl = d.kl_divergence(old, (new_mean, old[1], old[2]))
    per_dim = 0.5 * (1.0 / 0.5) ** 2  # (dmu / sigma)^2 / 2
    assert torch.allclose(kl, torch.tensor([3 * per_dim, 1 * per_dim]))


def test_moe_distribution_samples_have_the_expert_std() -> None:
    torch.manual_seed(3)
    mask = torch.tensor([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0]])
    d = MoEGaussianDistribution(3, num_experts=2, init_std=0.5, active_mask=mask)
    with torch.no_grad():
        d.std_param[1] = 2.0
    n = 20000
    expert = torch.arange(n) % 2
    mean = torch.tensor([0.3, -0.2, 0.1]).expand(n, 3) * mask[expert]
    d.update(mean, expert)
    x = d.sample()
    assert torch.allclose(x[expert == 0].mean(0), torch.tensor([0.3, -0.2, 0.1]), atol=0.02)
    assert torch.allclose(x[expert == 0].std(0), torch.full((3,), 0.5), rtol=0.03)
    assert x[expert == 1, 0].std().item() == pytest.approx(2.0, rel=0.03)
    assert torch.equal(x[expert == 1, 1:], torch.zeros(n // 2, 2))  # inactive dims stay 0


def test_gated_moe_load_balance_and_topk(obs: TensorDict) -> None:
    torch.manual_seed(9)
    k = 4
    uniform = torch.full((100, k), 1.0 / k)
    assert GatedMoEActor.load_balance_loss(uniform).item() == pytest.approx(1.0)
    collapsed = torch.zeros(100, k)
    collapsed[:, 0] = 1.0
    assert GatedMoEActor.load_balance_loss(collapsed).item() == pytest.approx(float(k))
    for _ in range(20):
        p = torch.softmax(3 * torch.randn(100, k), -1)
        assert GatedMoEActor.load_balance_loss(p).item() >= 1.0 - 1e-6
    assert GatedMoEActor.gate_entropy(uniform).item() == pytest.approx(math.log(k))
    assert GatedMoEActor.gate_entropy(collapsed).item() == pytest.approx(0.0, abs=1e-6)

    gated = GatedMoEActor(obs, OBS_GROUPS, "actor", 12, num_experts=k, encoder_hidden_dims=[32, 32],
                          expert_hidden_dims=[16], top_k=2, estimator_cfg={"hidden_dims": [32]})  # fmt: skip
    probs = gated.gate_probs(obs)
    w = gated.mixture_weights(probs)
    assert torch.allclose(w.sum(-1), torch.ones(64))
    assert torch.all((w > 0).sum(-1) == 2)
    a = gated(obs, stochastic_output=True)
    assert a.shape == (64, 12) and gated.output_entropy.shape == (64,)
    losses = gated.aux_losses(obs)
    assert set(losses) == {"vel_est", "load_balance", "gate_entropy"}
    losses["load_balance"].backward()
    assert gated.gate[0].weight.grad.abs().sum() > 0  # the load-balance loss trains the gate
    # zeroing the gate gives a uniform gate: the load-balance minimum
    for p in gated.gate.parameters():
        torch.nn.init.zeros_(p)
    assert gated.aux_losses(obs)["load_balance"].item() == pytest.approx(1.0)
    m = gated.aux_metrics(obs)
    assert m["MoE/gate_mean_0"] == pytest.approx(0.25)
    jit = torch.jit.script(gated.as_jit())
    gated.eval()
    with torch.no_grad():
        assert torch.allclose(jit(obs["policy"], obs["estimator"]), gated(obs), atol=1e-6)


def test_classifier_gate_routes_in_training_too(obs: TensorDict) -> None:
    """The confidence gate is part of the classifier's routing wherever it routes: rollouts, updates, evaluation."""
    torch.manual_seed(7)
    actor = make_actor(obs, routing="classifier", classifier_min_prob=0.999, classifier_fallback_expert=1)
    actor.train()
    assert torch.all(actor.routed_experts(obs) == 1)  # an untrained classifier is never 99.9 % sure
    ungated = make_actor(obs, routing="classifier")
    ungated.load_state_dict(actor.state_dict())
    ungated.train()
    assert not torch.all(ungated.routed_experts(obs) == 1)
    with pytest.raises(ValueError, match="classifier_min_prob=1.0 must be in"):
        make_actor(obs, classifier_min_prob=1.0)
    with pytest.raises(ValueError, match="classifier_fallback_expert=4 is not an expert"):
        make_actor(obs, classifier_fallback_expert=4)



def test_held_bernoulli_keeps_the_rate_and_persists() -> None:
    from faultloco.modules.moe import held_bernoulli

    torch.manual_seed(11)
    p, shape = torch.tensor(0.3), torch.Size([20000])
    for hold, flip_rate in ((1, 2 * 0.3 * 0.7), (20, 2 * 0.3 * 0.7 / 20)):
        prev, flips, rate = None, [], []
        for _ in range(40):
            draw = held_bernoulli(prev, p, shape, hold)
            if prev is not None:
                flips.append((draw != prev).float().mean().item())
            rate.append(draw.float().mean().item())
            prev = draw
        assert abs(sum(rate) / len(rate) - 0.3) < 0.02, (hold, rate)
        assert abs(sum(flips) / len(flips) - flip_rate) < 0.25 * flip_rate, (hold, flips)
    assert held_bernoulli(torch.ones(3, dtype=torch.bool), torch.tensor(0.0), torch.Size([4]), 20).shape == (4,)


def test_scheduled_routing_held_over_rollout_steps(obs: TensorDict) -> None:
    """With schedule_hold_steps the routing source of an env persists from step to step; without, it flips freely."""
    flips = {}
    for hold in (1, 200):
        torch.manual_seed(12)
        actor = make_actor(obs, routing="scheduled", routing_schedule=[0, 2], schedule_hold_steps=hold)
        actor.step_schedule()  # p = 0.5
        disagree = obs.clone()
        with torch.no_grad():
            disagree["expert"] = (actor.classifier_expert(obs) + 1) % 4  # the label never equals the classifier
            used = []
            for step in range(6):
                actor(disagree, stochastic_output=True)
                used.append(actor.last_decision_record()["moe_expert_used"])
                if step == 2:  # a call on another batch shape (e.g. the whole rollout) leaves the envs' draws alone
                    actor(torch.cat([disagree, disagree]))
        flips[hold] = sum(int((a != b).sum()) for a, b in zip(used, used[1:]))
    assert flips[1] > 100  # 5 transitions x 64 envs x 0.5 expected = 160
    assert flips[200] < 20  # expected 5 x 64 x 0.5 / 200 < 1


def test_schedule_hold_steps_must_be_positive(obs: TensorDict) -> None:
    with pytest.raises(ValueError, match="schedule_hold_steps"):
        make_actor(obs, routing="scheduled", schedule_hold_steps=0)


def test_aux_losses_normalize_the_history_once(obs: TensorDict) -> None:
    """Estimator and classifier read one normalized history: one normalizer pass per mini-batch, same losses."""
    torch.manual_seed(6)
    actor = make_actor(obs, aux_obs_normalization=True)
    actor.update_normalization(obs)
    calls = []
    handle = actor.aux_normalizer.register_forward_hook(lambda *_: calls.append(1))
    losses = actor.aux_losses(obs)
    handle.remove()
    assert len(calls) == 1
    assert torch.allclose(losses["vel_est"], actor.estimator.loss(actor.estimate_velocity(obs), obs["base_lin_vel"]))
    assert torch.allclose(losses["fault_cls"], actor.classifier.loss(actor.fault_logits(obs), obs["fault_class"]))
