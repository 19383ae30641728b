"""Timing of one ``FaultPPO.update()`` on a filled rollout storage with synthetic data of the real dims.

The lead calls this on a GPU (e.g. MoE Large vs MLP Large at 16384 envs x 24 steps)::

    from faultloco.modules.bench import benchmark_ppo_update, load_agent_cfg
    benchmark_ppo_update(load_agent_cfg("moe_large"), num_envs=16384, num_steps=24, device="cuda:0")

Observation groups are random tensors of the env's shapes: ``policy`` [N, P] (216 blind, 216 + heightmap rough),
``estimator`` [N, E=240], ``critic`` [N, C], labels ``base_lin_vel``, ``fault_class``, ``expert``,
``joint_health``, ``fault_onehot``. The storage is filled by ``alg.act`` / ``alg.process_env_step`` (so the
recorded routing decisions exist) and ``compute_returns``; ``update()`` then runs ``repeats`` times on the same
data (``storage.clear()`` only resets the write cursor).
"""

from __future__ import annotations

import copy
import inspect
import os
import statistics
import time

import torch
from tensordict import TensorDict

from rsl_rl.utils import resolve_callable

from faultloco.config import load_named, load_yaml

__all__ = ["benchmark_ppo_update", "filled_ppo", "load_agent_cfg", "synthetic_obs", "time_cuda_step"]


def load_agent_cfg(name: str) -> dict:
    """Load ``configs/agents/<name>.yaml`` (or a path) as a plain dict, its ``inherit`` chain resolved."""
    return load_yaml(name) if os.path.exists(name) else load_named("agent", name.removesuffix(".yaml"))


def synthetic_obs(
    num_envs: int,
    policy_dim: int = 216,
    estimator_dim: int = 240,
    critic_dim: int = 300,
    num_experts: int = 4,
    num_fault_classes: int = 4,
    device: str = "cpu",
    generator: torch.Generator | None = None,
) -> TensorDict:
    """Random observation TensorDict with every faultloco group."""
    g = generator
    fault_class = torch.randint(0, num_fault_classes, (num_envs,), generator=g, device=device)
    expert = fault_class % num_experts
    return TensorDict(
        {
            "policy": torch.randn(num_envs, policy_dim, generator=g, device=device),
            "estimator": torch.randn(num_envs, estimator_dim, generator=g, device=device),
            "critic": torch.randn(num_envs, critic_dim, generator=g, device=device),
            "base_lin_vel": torch.randn(num_envs, 3, generator=g, device=device),
            "fault_class": fault_class,
            "expert": expert,
            "joint_health": (torch.rand(num_envs, 12, generator=g, device=device) > 0.2).float(),
            "fault_onehot": torch.nn.functional.one_hot(expert, num_experts).float(),
        },
        batch_size=[num_envs],
        device=device,
    )


class _BenchEnv:
    """Just the VecEnv attributes ``construct_algorithm`` reads."""

    def __init__(self, num_envs: int, num_actions: int, num_experts: int, num_fault_classes: int, device: str):
        self.num_envs = num_envs
        self.num_actions = num_actions
        self.num_experts = num_experts
        self.num_fault_classes = num_fault_classes
        self.device = device
        self.cfg = {}


def _sync(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def filled_ppo(
    agent_cfg: dict,
    policy_dim: int = 216,
    estimator_dim: int = 240,
    critic_dim: int = 300,
    num_actions: int = 12,
    num_experts: int = 4,
    num_fault_classes: int = 4,
    num_envs: int = 16384,
    num_steps: int = 24,
    device: str = "cpu",
    seed: int = 0,
):
    """The agent's algorithm with a rollout of synthetic observations stored and its returns computed.

    Returns ``(alg, act_times_s)``: ``alg.update()`` is ready to run (repeatedly: it only rewinds the storage),
    and ``act_times_s`` holds the wall time of each rollout ``alg.act`` step.
    """
    from faultloco.runners.runner import fill_algorithm_cfg_from_env, fill_model_cfg_from_env

    torch.manual_seed(seed)
    gen = torch.Generator(device=device).manual_seed(seed)
    env = _BenchEnv(num_envs, num_actions, num_experts, num_fault_classes, device)
    cfg = copy.deepcopy(agent_cfg)
    cfg["actor"] = fill_model_cfg_from_env(cfg["actor"], env)
    cfg["critic"] = fill_model_cfg_from_env(cfg["critic"], env)
    cfg["algorithm"] = fill_algorithm_cfg_from_env(cfg["algorithm"], env)
    cfg["num_steps_per_env"] = num_steps
    cfg["multi_gpu"] = None
    obs = synthetic_obs(num_envs, policy_dim, estimator_dim, critic_dim, num_experts, num_fault_classes, device, gen)
    alg_class = resolve_callable(cfg["algorithm"]["class_name"])
    alg = alg_class.construct_algorithm(obs, env, cfg, device)
    alg.train_mode()

    act_times = []
    with torch.inference_mode():
        for _ in range(num_steps):
            obs = synthetic_obs(num_envs, policy_dim, estimator_dim, critic_dim, num_experts, num_fault_classes,
                                device, gen)  # fmt: skip
            _sync(device)
            t0 = time.perf_counter()
            alg.act(obs)
            _sync(device)
            act_times.append(time.perf_counter() - t0)
            rewards = torch.randn(num_envs, generator=gen, device=device)
            dones = (torch.rand(num_envs, generator=gen, device=device) < 0.02).long()
            alg.process_env_step(obs, rewards, dones, {"time_outs": torch.zeros_like(dones)})
        alg.compute_returns(obs)
    return alg, act_times


def benchmark_ppo_update(agent_cfg: dict, repeats: int = 3, warmup: int = 1, **sizes) -> dict:
    """Median / mean wall time of ``alg.update()`` (seconds) and of one rollout ``alg.act`` step.

    ``sizes``: the keyword arguments of :func:`filled_ppo` (dims, ``num_envs``, ``num_steps``, ``device``,
    ``seed``). Returns a dict with ``update_s`` (median), ``update_mean_s``, ``update_times_s``, ``act_step_s``
    (median over the rollout), ``samples_per_s`` (num_envs * num_steps * epochs / update_s), ``actor_params``,
    ``critic_params``, ``loss`` (the last loss dict) and the sizes used.
    """
    bound = inspect.signature(filled_ppo).bind(agent_cfg, **sizes)
    bound.apply_defaults()
    used = {k: v for k, v in bound.arguments.items() if k != "agent_cfg"}
    device, num_envs, num_steps = used["device"], used["num_envs"], used["num_steps"]
    alg, act_times = filled_ppo(agent_cfg, **used)

    times = []
    loss = {}
    for i in range(warmup + repeats):
        _sync(device)
        t0 = time.perf_counter()
        loss = alg.update()
        _sync(device)
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    update_s = statistics.median(times)
    return {
        "update_s": update_s,
        "update_mean_s": statistics.fmean(times),
        "update_times_s": times,
        "act_step_s": statistics.median(act_times),
        "samples_per_s": num_envs * num_steps * alg.num_learning_epochs / update_s,
        "actor_params": sum(p.numel() for p in alg.actor.parameters()),
        "critic_params": sum(p.numel() for p in alg.critic.parameters()),
        **{k: used[k] for k in ("num_envs", "num_steps", "policy_dim", "estimator_dim", "critic_dim")},
        "device": str(device),
        "loss": {k: float(v) for k, v in loss.items()},
    }


def time_cuda_step(step, iters: int, graph: bool, warmup: int = 3) -> dict:
    """Mean ms of ``step()`` on the current CUDA device: ``warmup`` calls on a side stream (as
    ``torch.cuda.graphs`` asks before a capture), then, with ``graph``, one capture replayed ``iters`` times.
    A capture that fails (a host sync, an unsupported kernel) gives ``{"error": ...}`` instead."""
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        for _ in range(warmup):
            step()
    torch.cuda.current_stream().wait_stream(stream)
    run = step
    if graph:
        cuda_graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(cuda_graph):
                step()
        except Exception as e:  # a host sync or an unsupported kernel inside the capture
            return {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"}
        run = cuda_graph.replay
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(iters):
        run()
    torch.cuda.synchronize()
    return {"ms": 1e3 * (time.perf_counter() - t0) / iters}
