"""Physics through the whole env on CPU: standing under PD on flat and rough ground, a failed leg sags."""

from __future__ import annotations

import torch

from faultloco.envs import make_env

from env_cfgs import NO_RANDOMIZATION, SMALL_ROUGH

HEALTHY = [{"pattern": "no_fail", "weight": 1.0}]
STIFF = {"robot.kp": 80.0, "robot.kd": 2.0, "faults.set": HEALTHY, **NO_RANDOMIZATION}


def _stand(env, seconds=2.0):
    """Zero actions (targets = default pose) for `seconds`; returns base height above the terrain [N]."""
    for _ in range(int(seconds / env.step_dt)):
        env.step(torch.zeros(env.num_envs, 12))
    base = env.sim.qpos[:, :3]
    return base[:, 2] - env.terrain.height_at(base[:, :2])


def test_stiff_pd_holds_the_default_pose_on_flat_ground():
    env = make_env("go2_flat", 4, "cpu", **STIFF)
    height = _stand(env)
    assert bool((env.episode_length_buf == 100).all()), "a standing robot must not terminate"
    assert torch.allclose(height, torch.full_like(height, 0.255), atol=0.02), height
    tilt = torch.linalg.norm(env.state.projected_gravity_b[:, :2], dim=-1)
    assert bool((tilt < 0.05).all())


def test_stiff_pd_holds_on_a_rough_tile():
    rough_only = {"terrain.sub_terrains": {"random_rough": {"type": "random_uniform", "proportion": 1.0}}}
    env = make_env("go2_rough", 4, "cpu", **STIFF, **SMALL_ROUGH, **rough_only)
    height = _stand(env)
    assert bool((env.episode_length_buf == 100).all())
    assert bool(((height > 0.21) & (height < 0.30)).all()), height


def test_paper_gains_sag_but_stand():
    env = make_env("go2_flat", 2, "cpu", **{"faults.set": HEALTHY, **NO_RANDOMIZATION})
    height = _stand(env)
    assert bool(((height > 0.12) & (height < 0.23)).all()), height  # design.md: about 0.17-0.18 m


def test_failed_leg_sags():
    lf = [{"pattern": "LF", "weight": 1.0}]
    env = make_env("go2_flat", 2, "cpu", **{**STIFF, "faults.set": lf})
    assert float(env.faults.kp_mult[0, 0]) == 0.0  # FL hip passive
    _stand(env)
    s = env.state
    fl_hip_z, fr_hip_z = s.hip_pos_w[:, 0, 2], s.hip_pos_w[:, 1, 2]
    assert bool((fl_hip_z < fr_hip_z - 0.03).all()), (fl_hip_z, fr_hip_z)
    assert bool((s.joint_torque[:, [0, 4, 8]] == 0).all()), "a zero-torque fault applies exactly zero torque"


def test_push_changes_the_world_frame_root_velocity(flat_env, monkeypatch):
    """Pushes are world-frame velocity changes (IsaacLab's push_by_setting_velocity). MuJoCo keeps the free joint's
    angular velocity in the body frame, so on a turned robot the angular part must be rotated; MuJoCo's own
    world-frame body velocity (cvel) is the judge."""
    env, sim = flat_env, flat_env.sim
    n = env.num_envs
    saved = sim.qpos.clone(), sim.qvel.clone()
    try:
        quat = torch.nn.functional.normalize(torch.randn(n, 4, generator=torch.Generator().manual_seed(3)), dim=-1)
        sim.qpos[:, 3:7] = quat
        sim.qvel.zero_()
        delta = torch.tensor([0.3, -0.2, 0.1, 0.4, -0.3, 0.25]).expand(n, 6)
        monkeypatch.setattr(env.randomizer, "push_due", lambda *a: (torch.ones(n, dtype=torch.bool), delta))
        env._apply_pushes()
        sim.refresh()
        base = env._base
        torch.testing.assert_close(sim.cvel[:, base, 0:3], delta[:, 3:6], atol=1e-5, rtol=0)
        torch.testing.assert_close(sim.qvel[:, 0:3], delta[:, 0:3], atol=1e-6, rtol=0)
    finally:
        sim.qpos.copy_(saved[0])
        sim.qvel.copy_(saved[1])
        sim.refresh()
