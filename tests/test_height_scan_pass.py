"""The env step's pre-reward state pass skips the height scan; only the post-reset pass (observations) samples it."""

from __future__ import annotations

import torch

from faultloco.envs.math import rotate_xy, yaw_of


def test_rewards_never_read_the_pre_reset_height_scan(rough_env):
    env = rough_env
    passes = []
    update = env._update_state

    def recording(advance_timers, height_scan=True):
        passes.append(height_scan)
        return update(advance_timers, height_scan)

    env._update_state = recording
    try:
        env.state.height_scan_h = torch.full_like(env.state.height_scan_h, float("nan"))  # a stale scan
        gen = torch.Generator().manual_seed(0)
        obs, rewards, dones, _ = env.step(0.3 * torch.randn(env.num_envs, env.num_actions, generator=gen))
    finally:
        del env._update_state
    assert passes == [False, True]  # before the rewards without the scan, after the resets with it
    assert torch.isfinite(rewards).all(), "a reward or termination term read height_scan_h before the resets"
    # the observations' scan is sampled at the robots' final (post-reset) poses
    s = env.state
    xy = s.base_pos_w[:, None, :2] + rotate_xy(env._scan_points[None], yaw_of(s.base_quat_w)[:, None])
    assert torch.allclose(s.height_scan_h, env.terrain.height_at(xy), atol=1e-6)
    assert torch.isfinite(obs["policy"]).all()
