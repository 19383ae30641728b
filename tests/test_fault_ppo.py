"""FaultPPO: stock-PPO regression (to float rounding), joint auxiliary losses, recorded rollout decisions, schedule counter,
and the update benchmark on small sizes."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from rsl_rl.algorithms import PPO
from rsl_rl.utils import resolve_callable

from faultloco.modules.bench import benchmark_ppo_update, load_agent_cfg
from faultloco.runners import FaultPPO

try:
    from tests.toy_env import ToyFaultEnv, small_train_cfg
except ImportError:
    from toy_env import ToyFaultEnv, small_train_cfg


def build_and_update(cfg: dict, num_steps: int = 8, seed: int = 0, do_update: bool = True,  # noqa: ANN201
                     prepare=None):  # noqa: ANN001
    cfg = copy.deepcopy(cfg)
    cfg["multi_gpu"] = None
    cfg["num_steps_per_env"] = num_steps
    env = ToyFaultEnv(num_envs=16, seed=seed)
    obs = env.get_observations()
    torch.manual_seed(seed)
    alg = resolve_callable(cfg["algorithm"]["class_name"]).construct_algorithm(obs, env, cfg, "cpu")
    if prepare is not None:  # before the rollout, e.g. on the storage
        prepare(alg)
    alg.train_mode()
    torch.manual_seed(seed + 1)
    with torch.inference_mode():
        for _ in range(num_steps):
            actions = alg.act(obs)
            obs, rew, dones, extras = env.step(actions)
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)
    torch.manual_seed(seed + 2)
    loss = alg.update() if do_update else None
    return alg, loss


def stock(cfg: dict) -> dict:
    cfg = copy.deepcopy(cfg)
    cfg["algorithm"]["class_name"] = "PPO"
    cfg["algorithm"].pop("aux_loss_coefs", None)
    return cfg


def assert_same_params(a: torch.nn.Module, b: torch.nn.Module) -> None:
    # fused Adam with a float32 device learning rate rounds differently from rsl-rl's foreach Adam (~1e-8)
    for (n, pa), (_, pb) in zip(a.named_parameters(), b.named_parameters()):
        assert torch.allclose(pa, pb, rtol=1e-5, atol=1e-6), n


@pytest.mark.parametrize("actor", ["mlp", "moe"])
def test_matches_stock_ppo_without_aux(actor: str) -> None:
    cfg = small_train_cfg(actor, aux_loss_coefs={"vel_est": 0.0, "fault_cls": 0.0} if actor == "moe" else {})
    fault, loss_f = build_and_update(cfg)
    ref, loss_r = build_and_update(stock(cfg))
    assert isinstance(fault, FaultPPO) and type(ref) is PPO
    before, _ = build_and_update(cfg, do_update=False)
    assert not torch.equal(next(before.actor.parameters()), next(fault.actor.parameters()))  # it did update
    assert_same_params(fault.actor, ref.actor)
    assert_same_params(fault.critic, ref.critic)
    assert fault.learning_rate == pytest.approx(ref.learning_rate, rel=1e-6)
    for k in ("value", "surrogate", "entropy"):
        assert loss_f[k] == pytest.approx(loss_r[k], rel=1e-6)
    if actor == "moe":
        assert {"vel_est", "fault_cls", "Aux/fault_cls_acc", "Aux/vel_rmse", "MoE/expert_0_count",
                "MoE/expert_3_std"} <= set(loss_f)  # fmt: skip
        counts = sum(loss_f[f"MoE/expert_{k}_count"] for k in range(4))
        assert counts == 16 * 8
    else:
        assert set(loss_f) == {"value", "surrogate", "entropy"}


def test_aux_losses_join_the_ppo_step() -> None:
    cfg = small_train_cfg("moe", aux_loss_coefs={"vel_est": 1.0, "fault_cls": 1.0})
    fault, loss = build_and_update(cfg)
    ref, _ = build_and_update(stock(cfg))
    before, _ = build_and_update(cfg, do_update=False)
    for name in ("estimator", "classifier"):
        p_new = torch.cat([p.flatten() for p in getattr(fault.actor, name).parameters()])
        p_old = torch.cat([p.flatten() for p in getattr(before.actor, name).parameters()])
        p_ref = torch.cat([p.flatten() for p in getattr(ref.actor, name).parameters()])
        assert not torch.equal(p_new, p_old), f"{name} was not trained"
        assert torch.equal(p_ref, p_old), f"stock PPO must not train the {name}"
    assert math.isfinite(loss["vel_est"]) and math.isfinite(loss["fault_cls"])
    assert fault.actor.update_counter.item() == 1
    with pytest.raises(ValueError, match="no matching auxiliary loss"):
        build_and_update(small_train_cfg("moe", aux_loss_coefs={"vel_estimate": 1.0}), do_update=False)
    # gated MoE: load-balance loss in the same step
    _, gloss = build_and_update(small_train_cfg("gated"))
    assert {"vel_est", "load_balance", "gate_entropy", "MoE/gate_mean_0"} <= set(gloss)


def test_recorded_rollout_decisions_reproduce_log_probs() -> None:
    cfg = small_train_cfg("moe", routing="scheduled", routing_schedule=[0, 2], velocity_input="scheduled",
                          velocity_schedule=[0, 2])  # fmt: skip
    cfg = copy.deepcopy(cfg)
    cfg["multi_gpu"] = None
    env = ToyFaultEnv(num_envs=32, seed=0)
    obs = env.get_observations()
    torch.manual_seed(0)
    alg = FaultPPO.construct_algorithm(obs, env, cfg, "cpu")
    alg.actor.step_schedule()  # p = 0.5 for classifier routing and estimator velocity
    alg.train_mode()
    with torch.inference_mode():
        for _ in range(cfg["num_steps_per_env"]):
            actions = alg.act(obs)
            obs, rew, dones, extras = env.step(actions)
            alg.process_env_step(obs, rew, dones, extras)
    st = alg.storage
    flat = st.observations.flatten(0, 1)
    used = flat["moe_expert_used"]
    cls_expert = alg.actor.classifier_expert(flat)
    label = flat["expert"]
    assert (used != label).any() and (used == label).any()  # a mix of classifier and label routing
    assert torch.all((used == label) | (used == cls_expert))
    with torch.no_grad():
        alg.actor(flat, stochastic_output=True)
        lp = alg.actor.get_output_log_prob(st.actions.flatten(0, 1))
        assert torch.allclose(lp, st.actions_log_prob.flatten(), atol=1e-4)
        stripped = flat.exclude("moe_expert_used", "moe_vel_used")
        alg.actor(stripped, stochastic_output=True)
        lp_fresh = alg.actor.get_output_log_prob(st.actions.flatten(0, 1))
        assert not torch.allclose(lp_fresh, st.actions_log_prob.flatten(), atol=1e-4)


@pytest.mark.parametrize("name", ["moe_small", "mlp_small"])
def test_benchmark_ppo_update_small(name: str) -> None:
    cfg = load_agent_cfg(name)
    r = benchmark_ppo_update(cfg, num_envs=16, num_steps=2, repeats=1, warmup=0, critic_dim=50)
    assert r["update_s"] > 0 and r["act_step_s"] > 0
    assert all(math.isfinite(v) for k, v in r["loss"].items())
    assert r["actor_params"] > 0 and r["num_envs"] == 16


@pytest.mark.parametrize("kl, expected", [(0.05, 1e-3 / 1.5), (0.001, 1.5e-3), (0.01, 1e-3), (0.0, 1e-3)])
def test_device_learning_rate_follows_rsl_rl_rule(kl: float, expected: float) -> None:
    alg, _ = build_and_update(small_train_cfg("mlp"), do_update=False)
    assert isinstance(alg.optimizer.param_groups[0]["lr"], torch.Tensor)
    alg.learning_rate = 1e-3
    alg._adapt_learning_rate(torch.tensor(kl))  # desired_kl 0.01: /1.5 above 0.02, *1.5 below 0.005 (and > 0)
    assert alg.learning_rate == pytest.approx(expected, rel=1e-6)
    assert all(g["lr"] is alg.optimizer.param_groups[0]["lr"] for g in alg.optimizer.param_groups)


def test_non_adam_optimizer_keeps_host_learning_rate() -> None:
    cfg = small_train_cfg("mlp")
    cfg["algorithm"]["optimizer"] = "sgd"
    alg, loss = build_and_update(cfg)
    assert type(alg.optimizer) is torch.optim.SGD
    assert isinstance(alg.optimizer.param_groups[0]["lr"], float) and math.isfinite(loss["value"])


@pytest.mark.parametrize(("actor", "algorithm", "actor_cfg", "message", "absent"), [
    ("mlp", {"cuda_graph_update": True}, {}, "cuda_graph_update is not supported with: device cpu is not CUDA", None),
    # the critic kept dense dispatch, so only the actor is named
    ("moe", {"cuda_graph_update": True}, {"train_dispatch": "sparse"},
     r"actor\.train_dispatch=sparse \(use dense or grouped_mm\)", "critic.train_dispatch"),
    ("moe", {"capture_gathers": True}, {}, "capture_gathers needs algorithm.cuda_graph_update=true", None),
])
def test_captured_update_settings_it_cannot_honour_are_refused(actor: str, algorithm: dict, actor_cfg: dict,
                                                               message: str, absent: str | None) -> None:
    cfg = small_train_cfg(actor)
    cfg["algorithm"].update(algorithm)
    cfg["actor"].update(actor_cfg)
    with pytest.raises(ValueError, match=message) as err:
        build_and_update(cfg, do_update=False)
    if absent:
        assert absent not in str(err.value)


def test_learning_rate_survives_checkpoint_round_trip() -> None:
    alg, _ = build_and_update(small_train_cfg("moe"))
    alg.learning_rate = 3.3e-4
    saved = alg.save()
    fresh, _ = build_and_update(small_train_cfg("moe"), do_update=False)
    saved["optimizer_state_dict"]["param_groups"][0]["lr"] = 3.3e-4  # a checkpoint written with a float lr
    fresh.load(saved, None, strict=True)
    lr = fresh.optimizer.param_groups[0]["lr"]
    assert isinstance(lr, torch.Tensor) and fresh.learning_rate == pytest.approx(3.3e-4)
    assert all(g["lr"] is lr for g in fresh.optimizer.param_groups)


@pytest.mark.parametrize("actor", ["mlp", "moe", "gated"])
def test_mixed_precision_update_tracks_float32(actor: str) -> None:
    """rsl-rl's bf16 autocast (``use_mixed_precision``) through FaultPPO, MoE routing and aux losses included:
    same rollout, losses within bf16 rounding of the float32 update, parameters stay float32."""
    cfg = small_train_cfg(actor)
    _, ref = build_and_update(cfg)
    cfg["algorithm"]["use_mixed_precision"] = True
    alg, loss = build_and_update(cfg)
    assert set(loss) == set(ref)
    for name in ("value", "surrogate", "entropy"):
        assert math.isfinite(loss[name]) and abs(loss[name] - ref[name]) <= 0.05 * max(1.0, abs(ref[name])), name
    assert all(p.dtype == torch.float32 for p in alg.actor.parameters())


def test_matmul_precision_is_set_and_checked() -> None:
    """``algorithm.matmul_precision`` sets torch's float32 matmul precision; a wrong value names the key."""
    before = torch.get_float32_matmul_precision()
    try:
        cfg = small_train_cfg("mlp")
        cfg["algorithm"]["matmul_precision"] = "medium"
        build_and_update(cfg, do_update=False)
        assert torch.get_float32_matmul_precision() == "medium"
        cfg["algorithm"]["matmul_precision"] = "tf32"
        with pytest.raises(ValueError, match="algorithm.matmul_precision.*'tf32'"):
            build_and_update(cfg, do_update=False)
    finally:
        torch.set_float32_matmul_precision(before)


def test_aux_batch_fraction_feeds_the_aux_losses_a_leading_share_of_each_mini_batch() -> None:
    cfg = small_train_cfg("moe")
    cfg["algorithm"]["aux_batch_fraction"] = 0.25
    alg, _ = build_and_update(cfg, do_update=False)  # rollout of 16 envs x 8 steps: mini-batches of 64
    seen: list[int] = []
    inner = alg.actor.aux_losses

    def spy(obs, masks=None):  # noqa: ANN001, ANN202
        seen.append(obs.batch_size[0])
        return inner(obs, masks=masks)

    alg.actor.aux_losses = spy
    before = [p.detach().clone() for p in alg.actor.estimator.parameters()]
    loss = alg.update()
    assert seen == [16] * 4  # 2 epochs x 2 mini-batches, a quarter of 64 each
    assert math.isfinite(loss["vel_est"]) and math.isfinite(loss["fault_cls"])
    assert any(not torch.equal(a, b) for a, b in zip(before, alg.actor.estimator.parameters()))
    for bad in (0.0, 1.5):
        cfg["algorithm"]["aux_batch_fraction"] = bad
        with pytest.raises(ValueError, match="aux_batch_fraction"):
            build_and_update(cfg, do_update=False)


def test_aux_loss_scale_leaves_the_policy_step_alone() -> None:
    """The aux networks get no gradient from PPO and the policy none from the aux losses; with their gradients
    clipped apart, scaling the aux losses a thousandfold changes nothing of the policy's update."""
    small = build_and_update(small_train_cfg("moe", aux_loss_coefs={"vel_est": 1.0, "fault_cls": 1.0}))[0]
    large = build_and_update(small_train_cfg("moe", aux_loss_coefs={"vel_est": 1e3, "fault_cls": 1e3}))[0]
    aux = {id(p) for m in (small.actor.estimator, small.actor.classifier) for p in m.parameters()}
    policy = [(n, p) for n, p in small.actor.named_parameters() if id(p) not in aux]
    assert len(policy) > 4
    large_params = dict(large.actor.named_parameters())
    for name, p in policy:
        assert torch.allclose(p, large_params[name], rtol=0, atol=1e-7), name
    # the aux nets did see the scale
    assert not torch.allclose(next(small.actor.classifier.parameters()), next(large.actor.classifier.parameters()))


def test_aux_networks_keep_their_own_learning_rate_when_asked() -> None:
    """algorithm.aux_learning_rate: the estimator and classifier train in an Adam group of their own at a fixed rate
    (the authors' own optimizer, reference.md §7.3), while the policy's rate follows its KL; the split survives a
    checkpoint, and a checkpoint of the other layout is refused by name."""
    cfg = small_train_cfg("moe")
    cfg["algorithm"]["aux_learning_rate"] = 1e-3
    alg, _ = build_and_update(cfg, do_update=False)
    policy_group, aux_group = alg.optimizer.param_groups
    aux_params = {id(p) for m in (alg.actor.estimator, alg.actor.classifier) for p in m.parameters()}
    assert {id(p) for p in aux_group["params"]} == aux_params
    assert not aux_params & {id(p) for p in policy_group["params"]}
    alg._adapt_learning_rate(torch.tensor(0.05))  # a large policy KL: the policy's rate drops, not theirs
    assert alg.learning_rate == pytest.approx(1e-3 / 1.5, rel=1e-6)
    assert float(aux_group["lr"]) == pytest.approx(1e-3)
    before = [p.clone() for p in alg.actor.estimator.parameters()]
    loss = alg.update()
    assert math.isfinite(loss["vel_est"])
    assert any(not torch.equal(a, b) for a, b in zip(before, alg.actor.estimator.parameters()))
    saved = alg.save()
    fresh, _ = build_and_update(cfg, do_update=False)
    fresh.load(saved, None, strict=True)
    assert fresh.optimizer.param_groups[0]["lr"] is not fresh.optimizer.param_groups[1]["lr"]
    assert float(fresh.optimizer.param_groups[1]["lr"]) == pytest.approx(1e-3)
    shared, _ = build_and_update(small_train_cfg("moe"), do_update=False)
    with pytest.raises(ValueError, match="aux_learning_rate"):
        shared.load(saved, None, strict=True)
    with pytest.raises(ValueError, match="aux_learning_rate must be positive"):
        build_and_update({**cfg, "algorithm": {**cfg["algorithm"], "aux_learning_rate": 0.0}}, do_update=False)


def test_capture_gathers_defaults_to_the_captured_updates_setting() -> None:
    cfg = load_agent_cfg("moe_large")
    assert cfg["algorithm"]["capture_gathers"] is None  # shipped: follow cuda_graph_update
    alg, _ = build_and_update(small_train_cfg("moe"), do_update=False)  # eager update, no capture_gathers key
    assert alg.capture_gathers is False


def _same_batch(a, b) -> None:
    keys = list(a.observations.keys(include_nested=True, leaves_only=True))
    assert keys == list(b.observations.keys(include_nested=True, leaves_only=True))
    for k in keys:
        assert torch.equal(a.observations[k], b.observations[k]), k
    for k in ("actions", "values", "advantages", "returns", "old_actions_log_prob"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k
    assert len(a.old_distribution_params) == len(b.old_distribution_params) > 0
    for pa, pb in zip(a.old_distribution_params, b.old_distribution_params):
        assert torch.equal(pa, pb)


def test_captured_gathers_draw_rsl_rls_mini_batches() -> None:
    """capture_gathers gathers inside the graph what rsl-rl's generator gathers outside it: same rows, same order."""
    from faultloco.runners.ppo import _gather_batch

    alg, _ = build_and_update(small_train_cfg("moe"), do_update=False)
    alg.num_learning_epochs, alg.num_mini_batches = 2, 4
    torch.manual_seed(7)
    expected = list(alg.storage.mini_batch_generator(alg.num_mini_batches, alg.num_learning_epochs))
    torch.manual_seed(7)
    got = [_gather_batch(alg.rollout_sources(), idx) for idx in alg.mini_batch_indices()]
    assert len(got) == len(expected) == 8
    for a, b in zip(got, expected):
        _same_batch(a, b)
    assert not torch.equal(got[0].actions, got[1].actions)  # the slices differ


def _padded_alg(actor: str):  # noqa: ANN202
    """A rollout into storage whose observation rows were padded to 16 bytes before it (every width here)."""
    from faultloco.runners.ppo import pad_observation_rows

    padded: list[str] = []
    alg, _ = build_and_update(small_train_cfg(actor), do_update=False,
                              prepare=lambda a: padded.extend(pad_observation_rows(a.storage.observations, 0)))
    return alg, padded


@pytest.mark.parametrize("actor", ["moe", "mlp"])
def test_padded_observation_rows_gather_whole_rows_and_change_nothing(actor: str) -> None:
    """capture_gathers pads the rollout's observation rows to 16 bytes so that torch's CUDA gather takes its
    vectorized kernel. The storage keeps its shapes and values, the gathered mini-batches read the padded rows
    whole (their row stride is the padded width) and equal the unpadded ones, and so do the losses."""
    from faultloco.runners.ppo import ROW_ALIGN_BYTES, _gather_batch

    alg, padded = _padded_alg(actor)
    plain, _ = build_and_update(small_train_cfg(actor), do_update=False)
    assert padded, "the toy env's widths are not all multiples of 4 floats"
    obs = alg.storage.observations
    for key in obs.keys(include_nested=True, leaves_only=True):
        assert obs[key].shape == plain.storage.observations[key].shape, key
        assert torch.equal(obs[key], plain.storage.observations[key]), key
        if key in padded:
            assert obs[key].stride(-2) * obs[key].element_size() % ROW_ALIGN_BYTES == 0, key
    alg.num_learning_epochs, alg.num_mini_batches = 2, 4
    plain.num_learning_epochs, plain.num_mini_batches = 2, 4
    torch.manual_seed(7)
    expected = list(plain.storage.mini_batch_generator(plain.num_mini_batches, plain.num_learning_epochs))
    torch.manual_seed(7)
    got = [_gather_batch(alg.rollout_sources(), idx) for idx in alg.mini_batch_indices()]
    for a, b in zip(got, expected):
        _same_batch(a, b)
        for key in padded:  # gathered as whole padded rows, not through a plain src[idx]
            assert a.observations[key].stride(0) == obs[key].stride(-2) > obs[key].shape[-1], key
    torch.manual_seed(3)
    loss_padded = alg._mini_batch_step(got[0])
    torch.manual_seed(3)
    loss_plain = plain._mini_batch_step(expected[0])
    assert loss_padded.keys() == loss_plain.keys()
    for name in loss_plain:
        torch.testing.assert_close(loss_padded[name], loss_plain[name], rtol=1e-5, atol=1e-6, msg=name)


def test_an_update_of_padded_storage_matches_the_plain_one() -> None:
    """The whole update (rsl-rl's generator, the normalizers, the aux metrics) reads the padded views as it reads
    plain buffers."""
    alg, _ = _padded_alg("moe")
    plain, _ = build_and_update(small_train_cfg("moe"), do_update=False)
    torch.manual_seed(2)
    got = alg.update()
    torch.manual_seed(2)
    expected = plain.update()
    assert got.keys() == expected.keys()
    for name, value in expected.items():
        assert got[name] == pytest.approx(value, rel=1e-4, abs=1e-6), name


def test_padded_rows_without_the_captured_gathers_are_refused() -> None:
    cfg = small_train_cfg("moe")
    cfg["algorithm"]["pad_gather_rows"] = True  # cuda_graph_update is off on CPU, so no captured gathers
    with pytest.raises(ValueError, match=r"pad_gather_rows needs the captured gathers"):
        build_and_update(cfg, do_update=False)


@pytest.mark.parametrize(("cuda_graph_update", "capture_gathers", "padded"),
                         [(False, None, False), (True, None, True), (True, False, False)])
def test_padded_rows_follow_the_captured_gathers_by_default(monkeypatch: pytest.MonkeyPatch, cuda_graph_update: bool,
                                                            capture_gathers: bool | None, padded: bool) -> None:
    """``pad_gather_rows: null`` (the shipped configs) pads exactly when the captured gathers run. The CUDA check
    is skipped here so that the captured update's constructor runs on CPU; nothing is captured before an update."""
    from faultloco.runners.ppo import ROW_ALIGN_BYTES, FaultPPO

    monkeypatch.setattr(FaultPPO, "_check_capturable", lambda self: None)
    cfg = small_train_cfg("moe")
    cfg["algorithm"].update(cuda_graph_update=cuda_graph_update, capture_gathers=capture_gathers,
                            pad_gather_rows=None)
    alg, _ = build_and_update(cfg, num_steps=2, do_update=False)
    assert alg.pad_gather_rows is padded
    rows = {k: v for k, v in alg.storage.observations.items(include_nested=True, leaves_only=True)
            if v.shape[-1] * v.element_size() >= 256 and v.shape[-1] * v.element_size() % ROW_ALIGN_BYTES}
    assert rows, "the toy env has no unaligned wide rows"
    for key, v in rows.items():
        assert (v.stride(-2) != v.shape[-1]) is padded, key


def test_gather_rows_falls_back_where_the_rows_are_not_wider() -> None:
    from faultloco.runners.ppo import _gather_rows

    x = torch.arange(30.0).reshape(10, 3)
    idx = torch.tensor([9, 0, 4])
    assert torch.equal(_gather_rows(x, idx), x[idx])
    wide = torch.arange(40.0).reshape(10, 4)
    view = wide[:, :3]
    assert torch.equal(_gather_rows(view, idx), wide[idx][:, :3])
    assert _gather_rows(view, idx).stride(0) == 4
    tail = wide[:, 1:]  # a view whose last row would run past the storage if read 4 wide: plain gather
    assert torch.equal(_gather_rows(tail, idx), wide[idx][:, 1:])
    assert _gather_rows(tail, idx).stride(0) == 3


def test_captured_sources_follow_a_replaced_buffer() -> None:
    """rsl-rl assigns new advantages at every compute_returns; the captured sources must see the new values."""
    from faultloco.runners.ppo import _refresh_moved

    alg, _ = build_and_update(small_train_cfg("moe"), do_update=False)
    captured = alg.rollout_sources()
    kept = {k: captured.observations[k].data_ptr() for k in captured.observations.keys(True, True)}
    old_ptr = captured.advantages.data_ptr()
    with torch.inference_mode():
        alg.storage.values.add_(0.5)  # a different rollout's values
        alg.compute_returns(alg.storage.observations[-1])
    assert alg.storage.advantages.data_ptr() != old_ptr  # rsl-rl's compute_returns replaced the buffer
    assert not torch.equal(captured.advantages, alg.storage.advantages.flatten(0, 1))  # the graph would read stale ones
    _refresh_moved(captured, alg.rollout_sources())
    assert captured.advantages.data_ptr() == old_ptr  # the graph's buffer, now holding the new values
    assert torch.equal(captured.advantages, alg.storage.advantages.flatten(0, 1))
    assert {k: captured.observations[k].data_ptr() for k in kept} == kept


def test_normalizer_update_keeps_its_buffers_in_place() -> None:
    """A captured mini-batch step reads the tensors it was captured with; rsl-rl's EmpiricalNormalization assigns a
    new ``_std`` at every update, so the update must write the new values back into the old storage."""
    cfg = small_train_cfg("moe", aux_obs_normalization=True, obs_normalization=True)
    alg, _ = build_and_update(cfg, do_update=False)
    normalizers = [alg.actor.aux_normalizer, alg.actor.obs_normalizer]
    storage = [{n: b.data_ptr() for n, b in m.named_buffers()} for m in normalizers]
    alg.update()
    for norm, ptrs in zip(normalizers, storage):
        assert {n: b.data_ptr() for n, b in norm.named_buffers()} == ptrs
        assert int(norm.count) > 0
        torch.testing.assert_close(norm._std, torch.sqrt(norm._var))  # the new std, in the old tensor
        assert not torch.allclose(norm._std, torch.ones_like(norm._std))


def test_buffers_kept_in_place_refuses_a_reshaped_buffer() -> None:
    from faultloco.runners.ppo import buffers_kept_in_place

    m = torch.nn.Module()
    m.register_buffer("x", torch.zeros(3))
    with pytest.raises(RuntimeError, match="'x'.*changed shape"):
        with buffers_kept_in_place(m):
            m.x = torch.zeros(4)


@pytest.mark.parametrize("actor", ["mlp", "moe"])
def test_an_update_leaves_every_tensor_where_a_captured_step_reads_it(actor: str) -> None:
    """CUDA graphs read fixed addresses: after the first update (which creates Adam's state), no update may move a
    parameter, buffer or optimizer tensor. rsl-rl's normalizers assign a new ``_std`` each update; this is the
    CPU check for that class of bug (tests/test_gpu_capture.py is the GPU one)."""
    cfg = small_train_cfg(actor, obs_normalization=True, **({"aux_obs_normalization": True} if actor == "moe" else {}))
    cfg["critic"]["obs_normalization"] = True
    alg, _ = build_and_update(cfg)
    env = ToyFaultEnv(num_envs=16, seed=5)
    obs = env.get_observations()
    before = alg.tensor_addresses()
    assert any(k.endswith("_std (buffer)") for k in before)  # a normalizer is there to test
    with torch.inference_mode():
        for _ in range(alg.storage.num_transitions_per_env):
            obs, rew, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)
    alg.update()
    after = alg.tensor_addresses()
    moved = sorted(k for k in before if after.get(k) != before[k])
    assert not moved, moved


def test_a_replay_refuses_tensors_that_moved_since_the_capture() -> None:
    """A graph replay after a tensor was replaced would read stale memory: the update raises, naming it."""
    alg, _ = build_and_update(small_train_cfg("moe", aux_obs_normalization=True))
    alg._graph = object()  # stands in for a captured step (CPU: no CUDA graph)
    alg._captured_addresses = alg.tensor_addresses()
    norm = alg.actor.aux_normalizer
    norm._std = norm._std.clone()  # what rsl-rl's EmpiricalNormalization.update does
    with pytest.raises(RuntimeError, match=r"replaced since the capture.*aux_normalizer\._std"):
        alg.update()
