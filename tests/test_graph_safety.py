"""CUDA-graph safety, checked on CPU: the env's persistent buffers keep their storage across steps.

On CUDA the post-physics work is captured once and replayed; a captured graph keeps reading the buffers that
existed at capture time. Per-step code that *rebinds* a persistent tensor (``self.x = torch.where(...)``
instead of ``self.x.copy_(...)``) would leave the graph reading a stale copy from the second replay on. This test
walks every tensor held by the env, its sim layer and its managers, steps (with resets, onsets, pushes and
resampling on the path) and requires the same data pointer for each of them afterwards.
"""

from __future__ import annotations

import torch

from faultloco.envs import make_env
from faultloco.envs.packed_log import PackedLog

# Per-step outputs may be fresh tensors: the graph returns them, nothing reads them at the next step's start.
OUTPUT_ATTRS = {"state", "_obs", "extras", "_graph_out"}


def _tensors(obj, prefix: str, seen: set, out: dict, depth: int = 0) -> None:
    if depth > 3 or id(obj) in seen:
        return
    seen.add(id(obj))
    items = obj.items() if isinstance(obj, dict) else (
        enumerate(obj) if isinstance(obj, (list, tuple)) else vars(obj).items() if hasattr(obj, "__dict__") else []
    )
    for key, value in items:
        name = f"{prefix}.{key}"
        if depth == 0 and key in OUTPUT_ATTRS:
            continue
        if isinstance(value, torch.Tensor):
            out[name] = value.data_ptr()
        elif isinstance(value, (dict, list, tuple)) or (
            hasattr(value, "__dict__") and type(value).__module__.startswith("faultloco")
        ):
            _tensors(value, name, seen, out, depth + 1)


def _pointers(env) -> dict:
    out: dict = {}
    _tensors(env, "env", set(), out)
    return out


def test_persistent_buffers_are_updated_in_place():
    env = make_env("go2_flat", 8, "cpu", **{
        "faults.onset": {"mode": "random", "min_s": 0.02, "max_s": 0.1, "probability": 1.0},
        "randomization.push.interval_s": [0.02, 0.04],
    })
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        env.step(torch.randn(8, 12, generator=gen))
    before = _pointers(env)
    assert len(before) > 100, "the walk must reach the managers' buffers"
    env.episode_length_buf = torch.tensor([998, 998, 998, 0, 0, 0, 549, 799])  # resets and command resampling
    for _ in range(4):
        env.step(torch.randn(8, 12, generator=gen))
    after = _pointers(env)
    rebound = sorted(k for k in before if k in after and after[k] != before[k])
    assert not rebound, f"per-step code rebinds these buffers (use .copy_): {rebound}"


class _Replay:
    """Stands in for a captured CUDA graph on CPU: replaying runs the recorded work again."""

    def __init__(self, fn) -> None:
        self.replay = fn


def test_replayed_step_outputs_are_not_overwritten_by_the_next_step(flat_env):
    """rsl-rl keeps the observations it acted on and stores them after the *next* env.step: a replayed step,
    whose graph writes into static buffers, must hand out copies (else the storage gets the next obs)."""
    env = flat_env
    actions = torch.zeros(env.num_envs, env.num_actions)
    obs0, rewards0, dones0, extras0 = env.step(actions)
    static = tuple(x.clone() for x in (obs0, rewards0, dones0))  # the graph's static output buffers
    static_log = PackedLog(extras0["log"])

    def post() -> None:
        obs, rewards, dones, extras = env._post_physics()
        for dst, src in zip(static, (obs, rewards, dones)):
            dst.copy_(src)
        static_log.buffer.copy_(PackedLog(extras["log"]).buffer)

    env._actions_in = torch.zeros_like(actions)
    env._graph = (_Replay(lambda: env._pre_physics(env._actions_in)), _Replay(post))
    env._graph_out = (*static, {"time_outs": torch.zeros(env.num_envs, dtype=torch.bool), "log": {}})
    env._graph_log = static_log
    try:
        gen = torch.Generator().manual_seed(0)
        obs, rewards, dones, extras = env.step(torch.randn(env.num_envs, env.num_actions, generator=gen))
        kept = obs.clone(), rewards.clone(), dones.clone(), {k: v.clone() for k, v in extras["log"].items()}
        assert list(extras["log"]) == list(extras0["log"])  # every entry, in the eager step's order
        env.step(torch.randn(env.num_envs, env.num_actions, generator=gen))
        assert not torch.equal(static[0]["policy"], kept[0]["policy"])  # the static buffers did move on
        assert all(torch.equal(obs[k], kept[0][k]) for k in obs.keys())
        assert torch.equal(rewards, kept[1]) and torch.equal(dones, kept[2])
        assert all(torch.equal(extras["log"][k], kept[3][k]) for k in kept[3])
    finally:
        env._graph, env._graph_log, env._eager_steps = None, None, 0
