"""env.compile_step: the env step's torch work through torch.compile (inductor) must do what the eager step does.

The compiled step is checked in lockstep with an eager one: both envs take the same actions, and after each step
the eager env's whole state is copied into the compiled one, so every step starts from the same state and the
two can differ only by one step's float rounding (fused kernels round differently, and MuJoCo's iterative solver
carries that a little further). A miscompiled step differs by far more: inductor once wrote the last step's
actions into ``prev_actions`` (three chained copies between buffers), which this test catches.
"""

from __future__ import annotations

import warnings

import pytest
import torch

from env_cfgs import SMALL_ROUGH
from env_tensors import step_tensors
from faultloco.envs import make_env

N_ENVS = 8
# 0.2 s episodes: every robot times out at its tenth step, so the resets run inside the compiled step too
SHORT_EPISODES = {**SMALL_ROUGH, "env.episode_length_s": 0.2}


def _flat(env, obs, rewards, dones) -> dict[str, torch.Tensor]:
    """Every tensor of the env's state, its actuator inputs, this step's outputs, by name."""
    actuator = {k: getattr(env.sim, k) for k in ("kp", "kd", "saturation", "target", "xfrc_applied")}
    return step_tensors(env, obs, rewards, dones, actuator=actuator)


def _differences(eager: dict, compiled: dict) -> dict[str, float]:
    """Per tensor: the relative norm of the difference (floats) or the share of entries that differ (others)."""
    diff = {}
    for key, a in eager.items():
        b = compiled[key]
        if a.numel() == 0:
            continue
        if a.dtype.is_floating_point:
            diff[key] = float(torch.linalg.norm((a - b).flatten()) / (torch.linalg.norm(a.flatten()) + 1e-6))
        else:
            diff[key] = float((a != b).float().mean())
    return diff


@pytest.fixture(scope="module")
def lockstep_envs():
    eager = make_env("go2_rough", N_ENVS, "cpu", **SHORT_EPISODES, **{"env.compile_step": False})
    compiled = make_env("go2_rough", N_ENVS, "cpu", **SHORT_EPISODES, **{"env.compile_step": True})
    return eager, compiled


def test_compiled_step_matches_the_eager_step_in_lockstep(lockstep_envs):
    eager, compiled = lockstep_envs
    assert compiled.step_compiled and not eager.step_compiled
    gen = torch.Generator().manual_seed(0)
    worst: dict[str, tuple[float, int]] = {}
    resets = 0
    for i in range(14):
        actions = 2.0 * torch.randn(N_ENVS, 12, generator=gen)
        a, b = eager.step(actions), compiled.step(actions)
        resets += int(a[2].sum())
        for key, d in _differences(_flat(eager, *a[:3]), _flat(compiled, *b[:3])).items():
            if d > worst.get(key, (0.0, -1))[0]:
                worst[key] = (d, i)
        compiled.set_state(eager.get_state())
        compiled.set_sim_state(eager.get_sim_state())
    assert compiled.step_compiled, "the compiled step fell back to eager"
    assert resets >= N_ENVS, "no reset ran inside the compiled step"
    too_far = {k: v for k, v in worst.items() if v[0] > 2e-2}
    assert not too_far, f"compiled step differs from the eager one (relative difference, step): {too_far}"
    # the actions history is exact: no rounding enters it
    assert worst.get("sim/buffers/prev_actions", (0.0,))[0] == 0.0


def test_compile_step_setting_is_checked_and_auto_stays_eager_on_cpu(rough_env):
    assert rough_env.cfg["env"]["compile_step"] == "auto"
    assert not rough_env.step_compiled  # auto compiles only a step captured on CUDA
    with pytest.raises(ValueError, match="env.compile_step must be true, false or auto, got 'yes'"):
        make_env("go2_flat", 2, "cpu", **{"env.compile_step": "yes"})


def test_a_failed_compile_under_auto_restores_the_state_and_steps_eagerly():
    """A compile that fails after it has changed the state (as a graph break's first half would): the step is run
    again eagerly from the state before it, so the env steps exactly as an eager one. The first step runs eagerly
    and records the random draws (step_random.py); the second is the compile."""
    reference = make_env("go2_flat", 4, "cpu", **{"env.compile_step": False})
    env = make_env("go2_flat", 4, "cpu", **{"env.compile_step": False})
    env.step_compiled, env._compile_fallback, env._compile_untried = True, True, True  # as auto on CUDA sets them
    env._compiled_pre = env._pre_physics

    def failing_post():
        env.episode_length += 5  # a partial side effect before the failure
        raise RuntimeError("inductor exploded")

    env._compiled_post = failing_post
    actions = 0.3 * torch.ones(4, 12)
    env.step(actions), reference.step(actions)  # recorded eagerly: nothing compiled yet
    assert env.step_compiled and env._compile_untried and {"pre", "post"} <= env.random.tapes.keys()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs, rewards, dones, _ = env.step(actions)
    assert any("torch.compile of the env step failed (RuntimeError: inductor exploded)" in str(w.message)
               for w in caught)
    assert not env.step_compiled
    ref_obs, ref_rewards, ref_dones, _ = reference.step(actions)
    assert torch.equal(env.episode_length, reference.episode_length)
    assert torch.allclose(rewards, ref_rewards) and torch.equal(dones, ref_dones)
    assert torch.allclose(obs["policy"], ref_obs["policy"])
    env.step(actions)  # and goes on eagerly
    assert torch.equal(env.episode_length, torch.full((4,), 3, dtype=torch.long))


def test_compile_step_true_raises_a_failed_compile():
    env = make_env("go2_flat", 2, "cpu", **{"env.compile_step": False})
    env.step_compiled, env._compile_fallback, env._compile_untried = True, False, True  # as compile_step: true sets
    env._compiled_pre = env._pre_physics

    def failing_post():
        raise RuntimeError("inductor exploded")

    env._compiled_post = failing_post
    env.step(torch.zeros(2, 12))  # the first step records the random draws eagerly
    with pytest.raises(RuntimeError, match="inductor exploded"):
        env.step(torch.zeros(2, 12))


def test_play_and_refine_leave_the_step_uncompiled_unless_asked():
    """A 1,000-step evaluation gains under a second from the compiled step and pays 15-60 s to compile it."""
    import argparse

    from faultloco.cli.common import without_step_compile
    from faultloco.cli.play import _eval_task_cfg
    from faultloco.envs import make_task_cfg

    cfg = make_task_cfg("go2_rough", {})
    assert cfg["env"]["compile_step"] == "auto"
    assert without_step_compile(dict(cfg, env=dict(cfg["env"])), [])["env"]["compile_step"] is False
    assert without_step_compile(dict(cfg, env=dict(cfg["env"])), ["env.compile_step=auto"])["env"]["compile_step"] == "auto"
    args = argparse.Namespace(onset="reset", seed=0, eval_noise="on")
    assert _eval_task_cfg(cfg, args, [])["env"]["compile_step"] is False
    assert _eval_task_cfg(cfg, args, ["env.compile_step=true"], shipped="go2_rough")["env"]["compile_step"] is True
    assert cfg["env"]["compile_step"] == "auto"  # the run's own config is left as it was
