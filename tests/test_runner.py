"""Training through rsl-rl's stock OnPolicyRunner and through FaultLocoRunner: learning, metrics, env-filled
sizes, atomic checkpoints with env state, clear errors for checkpoints of another architecture, shipped configs."""

from __future__ import annotations

import copy
import glob
import math
import os

import pytest
import torch

from rsl_rl.runners import OnPolicyRunner

from faultloco.modules.bench import load_agent_cfg
from faultloco.runners import FaultLocoRunner, policy_only_checkpoint

try:
    from tests.toy_env import ToyFaultEnv, small_train_cfg
except ImportError:
    from toy_env import ToyFaultEnv, small_train_cfg

AGENT_CONFIGS = ["moe_large", "moe_medium", "moe_small", "mlp_large", "mlp_medium", "mlp_small", "gated_moe_large",
                 "moe_large_fast"]


def flat_params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.detach().flatten().clone() for p in module.parameters()])


def capture_losses(runner: OnPolicyRunner) -> list[dict]:
    losses: list[dict] = []
    update = runner.alg.update

    def wrapped() -> dict:
        d = update()
        losses.append(d)
        return d

    runner.alg.update = wrapped  # type: ignore[method-assign]
    return losses


def test_stock_runner_trains_moe(tmp_path) -> None:  # noqa: ANN001
    torch.manual_seed(0)
    env = ToyFaultEnv(num_envs=16, seed=0)
    cfg = small_train_cfg("moe", num_experts=4)
    runner = OnPolicyRunner(env, copy.deepcopy(cfg), log_dir=str(tmp_path), device="cpu")
    actor = runner.alg.actor
    before = {name: flat_params(getattr(actor, name)) for name in ("encoder", "experts", "estimator", "classifier")}
    losses = capture_losses(runner)
    runner.learn(num_learning_iterations=3)
    assert len(losses) == 3
    for d in losses:
        assert all(math.isfinite(v) for v in d.values()), d
    assert {"vel_est", "fault_cls", "MoE/expert_0_count"} <= set(losses[-1])
    for name, p in before.items():
        assert not torch.equal(p, flat_params(getattr(actor, name))), f"{name} did not change"
    assert os.path.exists(tmp_path / "model_0.pt") and os.path.exists(tmp_path / "model_2.pt")
    # the stock runner reloads the checkpoint and gives the inference policy
    runner2 = OnPolicyRunner(ToyFaultEnv(num_envs=16, seed=1), copy.deepcopy(cfg), log_dir=None, device="cpu")
    runner2.load(str(tmp_path / "model_2.pt"))
    policy = runner2.get_inference_policy()
    with torch.no_grad():
        assert policy(env.get_observations()).shape == (16, 12)


def make_fault_runner(cfg: dict, seed: int = 0, log_dir: str | None = None, num_envs: int = 16) -> FaultLocoRunner:
    torch.manual_seed(seed)
    return FaultLocoRunner(ToyFaultEnv(num_envs=num_envs, seed=seed), copy.deepcopy(cfg), log_dir=log_dir)


def test_fault_runner_fills_sizes_and_logs_metrics(tmp_path) -> None:  # noqa: ANN001
    cfg = small_train_cfg("moe", num_experts="auto", num_fault_classes="auto")
    cfg["critic"]["num_experts"] = "auto"
    runner = make_fault_runner(cfg, log_dir=str(tmp_path))
    assert runner.alg.actor.num_experts == 4 and runner.alg.critic.num_experts == 4
    assert runner.alg.actor.num_fault_classes == 4
    assert cfg["actor"]["num_experts"] == "auto"  # the caller's dict is not mutated
    runner.learn(num_learning_iterations=2)
    metrics = runner.logger.last_metrics
    assert {"Aux/fault_cls_acc", "Aux/vel_rmse", "MoE/expert_0_count", "MoE/expert_0_std"} <= set(metrics)
    assert sum(metrics[f"MoE/expert_{k}_count"] for k in range(4)) == 16 * cfg["num_steps_per_env"]
    # an MLPModel actor gets no num_experts key (it would be a TypeError)
    mlp = make_fault_runner(small_train_cfg("mlp"))
    assert "num_experts" not in mlp.cfg["actor"]


def test_checkpoint_roundtrip_and_env_state(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    cfg = small_train_cfg("moe", routing="scheduled", routing_schedule=[0, 4])
    runner = make_fault_runner(cfg, log_dir=str(tmp_path / "run"))
    runner.learn(num_learning_iterations=2)
    runner.env.fault_probs = torch.tensor([0.1, 0.2, 0.3, 0.4])
    runner.env.total_steps = 1234
    path = str(tmp_path / "ckpt" / "model.pt")
    runner.save(path, infos={"note": "x"})
    assert [f for f in os.listdir(tmp_path / "ckpt") if f != "model.pt"] == []  # no temp file left

    other = make_fault_runner(cfg, seed=5)
    infos = other.load(path)
    assert infos["note"] == "x" and infos["env_state"]["total_steps"] == 1234
    assert torch.equal(other.env.fault_probs, runner.env.fault_probs) and other.env.total_steps == 1234
    assert other.current_learning_iteration == runner.current_learning_iteration
    assert int(other.alg.actor.update_counter) == int(runner.alg.actor.update_counter) == 2
    obs = runner.env.get_observations()
    p1, p2 = runner.get_inference_policy(), other.get_inference_policy()
    with torch.no_grad():
        assert torch.equal(p1(obs), p2(obs))
    s1, s2 = runner.alg.optimizer.state_dict(), other.alg.optimizer.state_dict()
    assert s1["param_groups"] == s2["param_groups"]
    for k, st in s1["state"].items():
        for name, v in st.items():
            assert torch.equal(torch.as_tensor(v), torch.as_tensor(s2["state"][k][name])), (k, name)

    # a failing write leaves the previous checkpoint intact and no temp file
    def boom(*args, **kwargs) -> None:  # noqa: ANN002, ANN003
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        runner.save(path)
    monkeypatch.undo()
    assert os.listdir(tmp_path / "ckpt") == ["model.pt"]
    assert torch.load(path, weights_only=False)["infos"]["note"] == "x"


def test_policy_only_checkpoint_evaluates_but_refuses_resume(tmp_path) -> None:  # noqa: ANN001
    cfg = small_train_cfg("moe")
    runner = make_fault_runner(cfg, log_dir=str(tmp_path / "run"))
    runner.learn(num_learning_iterations=1)
    full, slim = str(tmp_path / "full.pt"), str(tmp_path / "slim.pt")
    runner.save(full)
    policy_only_checkpoint(full, slim)
    assert os.path.getsize(slim) < os.path.getsize(full)
    saved = torch.load(slim, weights_only=False)
    assert {"critic_state_dict", "optimizer_state_dict"}.isdisjoint(saved) and "env_state" not in saved["infos"]
    other = make_fault_runner(cfg, seed=3)
    other.load(slim, load_cfg={"actor": True, "critic": False, "optimizer": False, "iteration": True})
    obs = runner.env.get_observations()
    with torch.no_grad():
        assert torch.equal(runner.get_inference_policy()(obs), other.get_inference_policy()(obs))
    with pytest.raises(ValueError, match="no optimizer or critic state.*not resumed"):
        make_fault_runner(cfg).load(slim)


def test_wrong_architecture_gives_clear_error(tmp_path) -> None:  # noqa: ANN001
    small = small_train_cfg("moe")
    large = copy.deepcopy(small)
    large["actor"]["encoder_hidden_dims"] = [64, 64]
    large["actor"]["expert_hidden_dims"] = [64]
    path = str(tmp_path / "small.pt")
    make_fault_runner(small).save(path)
    runner = make_fault_runner(large)
    with pytest.raises(ValueError, match=r"actor.*\n.*shape mismatches: encoder\.0\.weight: checkpoint \(32, 216\) "
                                         r"vs model \(64, 216\)"):  # fmt: skip
        runner.load(path)
    # a checkpoint of a different model type names the missing / unexpected keys
    mlp_path = str(tmp_path / "mlp.pt")
    make_fault_runner(small_train_cfg("mlp")).save(mlp_path)
    with pytest.raises(ValueError, match="missing in checkpoint: .*encoder"):
        runner.load(mlp_path)


@pytest.mark.parametrize("name", AGENT_CONFIGS)
def test_shipped_agent_configs_train(name: str) -> None:
    cfg = load_agent_cfg(name)
    assert cfg["num_steps_per_env"] == 24 and cfg["save_interval"] == 50
    alg = cfg["algorithm"]
    assert alg["class_name"] == "faultloco.runners:FaultPPO"
    assert (alg["learning_rate"], alg["schedule"], alg["desired_kl"], alg["clip_param"], alg["entropy_coef"]) == (
        1e-3, "adaptive", 0.01, 0.2, 0.005)  # fmt: skip
    assert (alg["value_loss_coef"], alg["gamma"], alg["lam"], alg["num_learning_epochs"], alg["num_mini_batches"],
            alg["max_grad_norm"]) == (1.0, 0.99, 0.95, 5, 4, 1.0)  # fmt: skip
    runner = make_fault_runner(cfg, num_envs=8)
    critic = runner.alg.critic
    hidden = [m.out_features for m in critic.modules() if isinstance(m, torch.nn.Linear)]
    assert hidden[:3] == [128, 128, 128]  # critic [128, 128, 128] (MLP, or MoE encoder + expert)
    losses = capture_losses(runner)
    runner.learn(num_learning_iterations=1)
    assert all(math.isfinite(v) for v in losses[0].values())
    assert not glob.glob("model_*.pt")


def test_the_fast_preset_is_moe_large_with_only_the_three_update_settings_changed() -> None:
    """moe_large_fast must stay checkpoint-compatible with moe_large: same model, only update numerics differ."""
    base, fast = load_agent_cfg("moe_large"), load_agent_cfg("moe_large_fast")
    changed = {k for k in base["algorithm"] if base["algorithm"][k] != fast["algorithm"].get(k)}
    assert changed == {"use_mixed_precision", "aux_batch_fraction", "matmul_bias_grad"}
    assert fast["algorithm"]["aux_batch_fraction"] == 0.125
    fast["algorithm"] = base["algorithm"]
    assert fast == base


def test_fault_logger_bins_episodes_like_rsl_rl_without_per_step_transfers(tmp_path) -> None:  # noqa: ANN001
    """Same 100-episode buffers as rsl-rl's Logger, but filled once per iteration (at log), not every step."""
    from rsl_rl.utils.logger import Logger

    from faultloco.runners import FaultLogger

    cfg = {"algorithm": {}}
    args = dict(cfg=cfg, env_cfg={}, num_envs=6, is_distributed=False, gpu_world_size=1, gpu_global_rank=0,
                device="cpu")
    stock, ours = Logger(log_dir=None, **args), FaultLogger(log_dir=None, **args)
    for logger in (stock, ours):
        logger.writer = object()  # process_env_step bins only when a writer exists
    gen = torch.Generator().manual_seed(0)
    for _ in range(50):
        rewards = torch.randn(6, generator=gen)
        dones = (torch.rand(6, generator=gen) < 0.2).long()
        extras = {"log": {"x": torch.ones(())}}
        stock.process_env_step(rewards, dones, extras)
        ours.process_env_step(rewards, dones, extras)
    assert len(stock.rewbuffer) > 20 and len(ours.rewbuffer) == 0  # nothing moved to the host yet
    ours.flush_finished_episodes()
    assert list(ours.rewbuffer) == pytest.approx(list(stock.rewbuffer))
    assert list(ours.lenbuffer) == list(stock.lenbuffer)
    assert torch.allclose(ours.cur_reward_sum, stock.cur_reward_sum)
    assert torch.equal(ours.cur_episode_length, stock.cur_episode_length)
    assert len(ours.ep_extras) == len(stock.ep_extras) == 50


def test_fault_logger_waits_for_the_gpu_once_per_rollout(monkeypatch) -> None:  # noqa: ANN001
    """On CUDA the logger syncs after the rollout's last step only, so rsl-rl's collection time is the GPU's."""
    from faultloco.runners import FaultLogger

    cfg = {"algorithm": {}, "num_steps_per_env": 4}
    logger = FaultLogger(log_dir=None, cfg=cfg, env_cfg={}, num_envs=3, is_distributed=False, gpu_world_size=1,
                         gpu_global_rank=0, device="cpu")
    logger.writer = object()
    syncs = []
    monkeypatch.setattr(torch.cuda, "synchronize", lambda device=None: syncs.append(device))
    step = lambda: logger.process_env_step(torch.ones(3), torch.zeros(3, dtype=torch.long), {})  # noqa: E731
    for _ in range(4):
        step()
    assert syncs == []  # a CPU logger never syncs
    logger.flush_finished_episodes()
    logger.device = "cuda:0"  # as if built on a GPU (the buffers stay on the CPU for this test)
    counts = []
    for _ in range(2):  # two iterations: 4 steps, then log() flushes
        for _ in range(4):
            step()
            counts.append(len(syncs))
        logger.flush_finished_episodes()
    assert counts == [0, 0, 0, 1, 1, 1, 1, 2] and syncs == ["cuda:0", "cuda:0"]


def test_a_cuda_run_logs_its_device_memory(monkeypatch) -> None:  # noqa: ANN001
    """On CUDA each iteration's metrics carry torch's peak and the device's whole use (Warp's arrays included), in
    GB; a CPU run logs neither."""
    from faultloco.runners.runner import gpu_memory_metrics

    assert gpu_memory_metrics("cpu") == {}
    asked = []
    monkeypatch.setattr(torch.cuda, "mem_get_info", lambda d: asked.append(("info", d)) or (30e9, 80e9))
    monkeypatch.setattr(torch.cuda, "max_memory_allocated", lambda d: asked.append(("peak", d)) or 2.5e9)
    got = gpu_memory_metrics("cuda:1")
    assert got == pytest.approx({"Perf/gpu_memory_peak_gb": 2.5, "Perf/gpu_memory_used_gb": 50.0})
    assert {d for _, d in asked} == {torch.device("cuda:1")}


def test_env_state_loads_as_rsl_rl_keys_do(tmp_path) -> None:  # noqa: ANN001
    """Without a load_cfg everything is restored, the env state too; a load_cfg (rsl-rl's play pattern) restores only
    what it names, so evaluating a checkpoint does not overwrite the evaluation env's faults and generator."""
    cfg = small_train_cfg("moe")
    path = str(tmp_path / "model.pt")
    make_fault_runner(cfg).save(path)
    for load_cfg, restored in ((None, True), ({"actor": True}, False), ({"actor": True, "env_state": True}, True)):
        runner = make_fault_runner(cfg, seed=5)
        calls = []
        runner.env.set_state = calls.append
        runner.load(path, load_cfg=load_cfg)
        assert bool(calls) == restored, load_cfg


def test_a_schedule_that_starts_after_the_run_is_named() -> None:
    from faultloco.cli.train import schedule_notes

    actor = {"routing": "scheduled", "routing_schedule": [12000, 16000], "velocity_input": "scheduled",
             "velocity_schedule": [10, 20]}
    (note,) = schedule_notes(actor, max_iterations=3000)
    assert "actor.routing=scheduled" in note and "12000" in note and "2999" in note
    assert schedule_notes({**actor, "routing": "label"}, max_iterations=3000) == []
    assert schedule_notes(actor, max_iterations=20000) == []


def test_logged_action_std_leaves_out_the_joints_an_expert_does_not_drive() -> None:
    from faultloco.runners.runner import active_action_std

    std = torch.tensor([[0.5, 0.5, 0.0], [0.5, 0.0, 0.0]])  # two samples of reduced-output experts
    assert active_action_std(std).mean().item() == pytest.approx(0.5)
    full = torch.full((2, 3), 0.4)
    assert active_action_std(full).mean().item() == pytest.approx(0.4)
