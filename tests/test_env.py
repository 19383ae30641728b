"""FaultLocoEnv on CPU: the rsl-rl VecEnv contract, resets, determinism, NaN handling, overflow errors."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict

from faultloco.config import ConfigError
from faultloco.envs import make_env
from faultloco.envs.sim import SimulationOverflowError

from env_cfgs import NO_RANDOMIZATION


def test_vecenv_contract(flat_env):
    env = flat_env
    assert env.num_envs == 8 and env.num_actions == 12
    assert int(env.max_episode_length) == 1000
    assert env.step_dt == pytest.approx(0.02)
    obs = env.get_observations()
    assert isinstance(obs, TensorDict) and obs.batch_size == torch.Size([8])
    for group in ("policy", "estimator", "critic", "base_lin_vel", "fault_class", "expert", "joint_health"):
        assert group in obs.keys()
    assert obs["policy"].shape == (8, 216)  # flat: no height scan
    assert obs["estimator"].shape == (8, 240)
    assert obs["fault_class"].dtype == torch.int64
    obs2, rew, dones, extras = env.step(torch.zeros(8, 12))
    assert rew.shape == (8,) and dones.shape == (8,)
    assert set(obs2.keys()) == set(obs.keys())
    assert extras["time_outs"].shape == (8,)
    assert "Sim/nonfinite_resets_total" in extras["log"]
    env.episode_length_buf = torch.randint(0, 999, (8,))
    assert env.episode_length_buf.dtype == torch.long


def test_timeouts_reset_and_are_flagged(flat_env):
    env = flat_env
    env.episode_length_buf = torch.full((8,), 998)
    _, _, dones, extras = env.step(torch.zeros(8, 12))
    assert bool(dones.all())
    assert bool(extras["time_outs"].any())
    assert bool((env.episode_length_buf == 0).all())


def test_bad_inputs_are_clear_errors():
    with pytest.raises(ValueError, match="num_envs"):
        make_env("go2_flat", 0, "cpu")
    with pytest.raises(ConfigError, match="unknown task"):
        make_env("go2_moon", 2, "cpu")
    with pytest.raises(ConfigError, match="sim.njmaxx"):
        make_env("go2_flat", 2, "cpu", **{"sim.njmaxx": 10})
    with pytest.raises(ValueError, match="Mars"):
        make_env("go2_flat", 2, "cpu", **{"faults.set": [{"pattern": "Mars", "weight": 1.0}]})
    with pytest.raises(ValueError, match="env.compile_rewards must be true, false or auto, got 'yes'"):
        make_env("go2_flat", 2, "cpu", **{"env.compile_rewards": "yes"})


def test_rewards_compile_by_default_only_on_cuda(flat_env):
    """env.compile_rewards: auto (the shipped setting) fuses the reward terms on CUDA only; CPU stays eager."""
    assert flat_env.cfg["env"]["compile_rewards"] == "auto"
    assert not flat_env.rewards.compiled
    assert flat_env._reward_compile_args("auto") == {"compile_terms": False, "compile_fallback": True}
    assert flat_env._reward_compile_args(True) == {"compile_terms": True, "compile_fallback": False}


def _rollout(env, steps, seed):
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        obs, rew, dones, _ = env.step(0.3 * torch.randn(env.num_envs, 12, generator=gen))
    return obs, rew


def test_cpu_stepping_is_deterministic_for_a_seed():
    a = make_env("go2_flat", 4, "cpu", **{"env.seed": 7})
    b = make_env("go2_flat", 4, "cpu", **{"env.seed": 7})
    oa, ra = _rollout(a, 15, 0)
    ob, rb = _rollout(b, 15, 0)
    assert torch.equal(a.sim.qpos, b.sim.qpos)
    assert torch.equal(ra, rb)
    for key in oa.keys():
        assert torch.equal(oa[key], ob[key]), key
    c = make_env("go2_flat", 4, "cpu", **{"env.seed": 8})
    _rollout(c, 15, 0)
    assert not torch.equal(a.sim.qpos, c.sim.qpos)


def test_resetting_chosen_worlds_leaves_others_bit_identical():
    a = make_env("go2_flat", 4, "cpu", **NO_RANDOMIZATION)
    b = make_env("go2_flat", 4, "cpu", **NO_RANDOMIZATION)
    _rollout(a, 10, 1)
    _rollout(b, 10, 1)
    a.reset(torch.tensor([0, 2]))
    b.reset(torch.tensor([], dtype=torch.long))  # same random draws, no world reset
    assert torch.equal(a.sim.qpos[[1, 3]], b.sim.qpos[[1, 3]])
    assert not torch.equal(a.sim.qpos[0], b.sim.qpos[0])
    _rollout(a, 10, 2)
    _rollout(b, 10, 2)
    assert torch.equal(a.sim.qpos[[1, 3]], b.sim.qpos[[1, 3]])
    assert torch.equal(a.sim.qvel[[1, 3]], b.sim.qvel[[1, 3]])


def test_nonfinite_world_is_reset_and_counted(flat_env):
    env = flat_env
    before = env.nonfinite_count.clone()
    env.sim.qvel[3, :] = float("nan")
    obs, rew, dones, extras = env.step(torch.zeros(8, 12))
    assert bool(dones[3]) and int(env.episode_length_buf[3]) == 0
    assert torch.isfinite(env.sim.qpos).all() and torch.isfinite(env.sim.qvel).all()
    assert all(torch.isfinite(v.float()).all() for v in obs.values())
    assert torch.isfinite(rew).all()
    assert int(env.nonfinite_count - before) == 1
    assert float(extras["log"]["Sim/nonfinite_resets_total"]) >= 1


def test_runaway_world_is_reset_and_counted(flat_env):
    env = flat_env
    before = env.runaway_count.clone()
    env.sim.qvel[5, 2] = 500.0  # finite but absurd: the base shoots up at 500 m/s
    obs, rew, dones, extras = env.step(torch.zeros(8, 12))
    assert bool(dones[5]) and int(env.episode_length_buf[5]) == 0
    assert float(rew[5]) == 0.0 and env.sim.qvel[5].abs().max() < env.sim_cfg.max_qvel
    assert int(env.runaway_count - before) == 1
    assert float(extras["log"]["Sim/runaway_resets_total"]) >= 1


@pytest.mark.parametrize("override, needle", [({"sim.nconmax": 1}, "nconmax"), ({"sim.njmax": 14}, "NEFC")])
def test_buffer_overflow_raises_clear_error(override, needle):
    env = make_env("go2_flat", 2, "cpu", **override, **{"env.overflow_check_interval": 1, "sim.on_overflow": "raise"})
    with pytest.raises(SimulationOverflowError, match=needle):
        for _ in range(40):  # the robot lands after about 0.3 s
            env.step(torch.zeros(2, 12))


def test_buffer_overflow_resets_the_world_by_default():
    env = make_env("go2_flat", 2, "cpu", **{"sim.njmax": 14, "env.overflow_check_interval": 1})
    resets = 0
    for _ in range(40):  # no SimulationOverflowError: the overflowing worlds are reset instead
        _, rew, dones, extras = env.step(torch.zeros(2, 12))
        resets += int(dones.sum())
    assert int(env.overflow_count) > 0 and resets >= int(env.overflow_count)
    assert float(extras["log"]["Sim/overflow_resets_total"]) == float(env.overflow_count)


def test_stock_rsl_rl_runner_trains_two_iterations(tmp_path):
    from rsl_rl.runners import OnPolicyRunner

    env = make_env("go2_flat", 8, "cpu")
    cfg = {
        "num_steps_per_env": 8,
        "save_interval": 50,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 2, "num_mini_batches": 2},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [32, 32],
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 1.0},
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [32, 32]},
    }
    runner = OnPolicyRunner(env, copy.deepcopy(cfg), log_dir=str(tmp_path), device="cpu")
    before = [p.clone() for p in runner.alg.actor.parameters()]
    runner.learn(num_learning_iterations=2)
    after = list(runner.alg.actor.parameters())
    assert runner.current_learning_iteration == 1
    assert any(not torch.equal(x, y) for x, y in zip(before, after))
    assert all(torch.isfinite(p).all() for p in after)
    assert (tmp_path / "model_1.pt").is_file()


def test_stand_window_reaches_the_observations_and_rewards_judge_the_seen_command(flat_env):
    """In [700, 800) the policy must see the zero command the rewards judge; a step's rewards use the command
    the policy acted on, and the schedule moves only after them (reference.md §1 step order, §4)."""
    env = flat_env
    cols = [start for term, start, stop in env.observations.group_layout("policy") if term == "commands"]
    assert len(cols) == 1
    c = slice(cols[0], cols[0] + 3)
    env.episode_length_buf = torch.full_like(env.episode_length_buf, 698)
    obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))  # t = 699: still moving
    alive = env.episode_length_buf == 699
    assert alive.any()
    seen_cmd = env.commands.command[alive].clone()
    assert (seen_cmd.norm(dim=1) > 0.01).any(), "the schedule must be moving before the window"
    seen_policy = obs["policy"][alive][:, c]
    assert not torch.all(seen_policy == 0)
    rewarded = {}
    orig = env.rewards.compute
    env.rewards.compute = lambda s: (rewarded.setdefault("cmd", s.commands.clone()), orig(s))[1]
    try:
        obs, *_ = env.step(torch.zeros(env.num_envs, env.num_actions))  # t = 700: the window opens
    finally:
        env.rewards.compute = orig
    still = alive & (env.episode_length_buf == 700)
    assert still.any()
    # the rewards of the step that opened the window judged the command the policy had seen
    torch.testing.assert_close(rewarded["cmd"][still], seen_cmd[still[alive]])
    # the policy now sees the stand command (noise aside: std 0.01, bias 0.01)
    assert bool((env.commands.command[still] == 0).all())
    assert bool((obs["policy"][still][:, c].abs() < 0.1).all())
