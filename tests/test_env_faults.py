"""Fault kinds through the whole env and physics (CPU): locked joints hold, weak motors are weaker,
mid-episode onsets switch the actuators and the labels at the sampled step."""

from __future__ import annotations

import torch
from env_cfgs import NO_RANDOMIZATION

from faultloco.envs import make_env

STIFF = {"robot.kp": 80.0, "robot.kd": 2.0, **NO_RANDOMIZATION}
LF_CALF = 8  # type-major index of the FL calf


def _run(env, steps, actions=None):
    for _ in range(steps):
        env.step(torch.zeros(env.num_envs, 12) if actions is None else actions)


def test_locked_joint_holds_its_onset_position_against_commands():
    env = make_env("go2_flat", 2, "cpu", **{
        **STIFF,
        "faults.set": [{"pattern": "LF_calf", "weight": 1.0, "kind": "locked"}],
        "faults.onset": {"mode": "random", "min_s": 0.5, "max_s": 0.5, "probability": 1.0},
    })
    _run(env, 20)  # healthy until 0.5 s = step 25
    assert bool(env.faults.joint_health[:, LF_CALF].eq(1).all())
    _run(env, 10)
    assert bool(env.faults.lock_mask[:, LF_CALF].all()) and bool(env.faults.joint_health[:, LF_CALF].eq(0).all())
    lock = env.faults.lock_pos[:, LF_CALF].clone()
    push = torch.zeros(2, 12)
    push[:, LF_CALF] = 3.0  # command the calf far away (target +1.5 rad): the brake must hold it
    _run(env, 40, push)
    calf = env.state.joint_pos[:, LF_CALF]
    assert torch.allclose(calf, lock, atol=0.05), (calf, lock)


def test_weak_motor_torque_is_scaled():
    weak = [{"pattern": "LH", "weight": 1.0, "kind": "weak"}]
    env = make_env("go2_flat", 2, "cpu", **{**STIFF, "faults.set": weak, "faults.weak.range": [0.25, 0.25]})
    big = torch.full((2, 12), 3.0)  # saturate every motor
    _run(env, 20, big)
    tau = env.state.joint_torque.abs()
    rl = [2, 6, 10]  # RL hip, thigh, calf (type-major)
    limits = torch.tensor([23.7] * 8 + [45.43] * 4)
    assert bool((tau[:, rl] <= 0.25 * limits[rl] + 1e-4).all())
    assert bool((tau[:, [0, 4, 8]] > 0.25 * limits[[0, 4, 8]]).any()), "healthy motors reach beyond the weak cap"
    assert float(env.faults.kp_mult[0, 2]) == 0.25 and float(env.faults.joint_health[0, 2]) == 0.0


def test_mid_episode_zero_torque_onset_switches_torque_and_labels_at_the_sampled_step():
    env = make_env("go2_flat", 2, "cpu", **{
        **STIFF,
        "faults.set": [{"pattern": "LF", "weight": 1.0}],
        "faults.onset": {"mode": "random", "min_s": 0.3, "max_s": 0.3, "probability": 1.0},
    })
    onset = int(env.faults.onset_step[0])
    assert onset == 15
    fl = [0, 4, 8]
    while int(env.episode_length_buf[0]) < onset - 1:
        env.step(torch.zeros(2, 12))
        assert int(env.get_observations()["fault_class"][0]) == env.faults.healthy_class
        assert bool((env.state.joint_torque[:, fl].abs().sum(-1) > 0).all())
    _run(env, 2)
    obs = env.get_observations()
    assert int(obs["expert"][0]) == 1 and int(obs["fault_class"][0]) == 0  # LF is class 0 of this set
    assert bool((env.state.joint_torque[:, fl] == 0).all())
