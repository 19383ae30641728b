"""Physics through the whole env on CPU: standing under PD on flat and rough ground, a failed leg sags."""

from __future__ import annotations

import math

import pytest
import torch

from faultloco.envs import make_env

from env_cfgs import MUJOCO_CONTACTS, NO_RANDOMIZATION, SMALL_ROUGH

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


def test_joint_acc_is_the_velocity_change_of_the_last_physics_step():
    """IsaacLab differences joint velocities over one physics step; a difference over the 20 ms policy step would
    average away the fast accelerations that joints_acc_l2 penalises."""
    env = make_env("go2_flat", 2, "cpu", **NO_RANDOMIZATION)
    sim = env.sim
    sim.target.copy_(sim.target + 0.3 * torch.randn_like(sim.target, generator=torch.Generator().manual_seed(0)))
    before = sim.get_state()
    sim.step()
    full = sim.qvel.clone()
    sim.set_state(before)
    sim.decimation -= 1
    sim.step()
    sim.decimation += 1
    three = sim.qvel.clone()
    sim.set_state(before)
    sim.step()
    torch.testing.assert_close(sim.qvel, full, atol=0, rtol=0)
    env._update_state(advance_timers=True)
    expected = (full - three)[:, env._i_qvel] / env.sim_cfg.physics_dt
    torch.testing.assert_close(env.state.joint_acc, expected)
    per_policy_step = (full - before["qvel"])[:, env._i_qvel] / env.step_dt
    assert not torch.allclose(env.state.joint_acc, per_policy_step, atol=1e-2)


def test_foot_terrain_height_is_the_mean_of_a_3x3_scan_under_each_foot(rough_env):
    """reference.md §3: 0.1 x 0.1 m at 0.05 m, yaw-aligned, the mean hit height; on rough ground one point under the
    foot reads differently."""
    env, sim = rough_env, rough_env.sim
    saved = sim.qpos.clone()
    try:
        # spread the robots over the whole terrain (centred on the origin), off the flat spawn platforms
        extent = torch.tensor(env.terrain.heights.shape[::-1], dtype=torch.float32) * env.terrain.cfg.horizontal_scale
        spread = torch.rand(env.num_envs, 2, generator=torch.Generator().manual_seed(1)) - 0.5
        sim.qpos[:, 0:2] = spread * extent * 0.8
        sim.refresh()
        env._update_state(advance_timers=False)
        _check_foot_scan(env)
    finally:
        sim.qpos.copy_(saved)
        sim.refresh()
        env._update_state(advance_timers=False)


def _check_foot_scan(env):
    from faultloco.envs.math import rotate_xy
    from faultloco.envs.observations import foot_scan_points

    s = env.state
    grid = rotate_xy(foot_scan_points()[None, None], s.base_yaw[:, None, None])  # [N, 1, 9, 2]
    xy = s.foot_pos_w[:, :, None, :2] + grid
    expected = env.terrain.height_at(xy.reshape(-1, 2)).reshape(env.num_envs, 4, 9).mean(-1)
    torch.testing.assert_close(s.foot_terrain_h, expected, atol=1e-6, rtol=0)
    centre = env.terrain.height_at(s.foot_pos_w[..., :2].reshape(-1, 2)).reshape(env.num_envs, 4)
    assert float((centre - s.foot_terrain_h).abs().max()) > 1e-3, "the scan must differ from one point somewhere"


def test_state_terrain_heights_match_the_torch_lookup(rough_env):
    """The state pass's one-kernel lookup (Terrain.sample_around) gives what the torch chain gives (the grids
    turned by the base yaw with rotate_xy, added to the foot / base xy, height_at): after a step, and with the
    robots spread over the terrain at random yaws, with and without the height scan."""
    env, sim = rough_env, rough_env.sim
    env.step(torch.zeros(env.num_envs, env.num_actions))
    _check_state_terrain_heights(env)
    saved = sim.qpos.clone()
    try:
        g = torch.Generator().manual_seed(2)
        extent = torch.tensor([env.terrain.size_x, env.terrain.size_y])
        sim.qpos[:, 0:2] = (torch.rand(env.num_envs, 2, generator=g) - 0.5) * extent * 0.9
        half_yaw = (torch.rand(env.num_envs, generator=g) * 2 - 1) * math.pi / 2
        zero = torch.zeros_like(half_yaw)
        sim.qpos[:, 3:7] = torch.stack((half_yaw.cos(), zero, zero, half_yaw.sin()), dim=-1)
        sim.refresh()
        stale_scan = env.state.height_scan_h.clone()
        env._update_state(advance_timers=False, height_scan=False)
        assert torch.equal(env.state.height_scan_h, stale_scan), "the pass without the scan must leave it"
        _check_state_terrain_heights(env, with_scan=False)
        env._update_state(advance_timers=False)
        _check_state_terrain_heights(env)
        assert float(env.state.height_scan_h.std(dim=1).max()) > 0.01, "the robots must stand on uneven ground"
    finally:
        sim.qpos.copy_(saved)
        sim.refresh()
        env._update_state(advance_timers=False)


def _check_state_terrain_heights(env, with_scan=True):
    from faultloco.envs.math import rotate_xy

    s, height_at = env.state, env.terrain.height_at
    turn = lambda points: rotate_xy(points[None], s.base_yaw[:, None])  # noqa: E731
    base_xy = s.base_pos_w[:, None, :2]
    foot = height_at(s.foot_pos_w[:, :, None, :2] + turn(env._foot_points)[:, None]).mean(-1)
    torch.testing.assert_close(s.foot_terrain_h, foot, atol=1e-5, rtol=0)
    torch.testing.assert_close(s.pose_scan_h, height_at(base_xy + turn(env._pose_points)), atol=1e-5, rtol=0)
    if with_scan:
        torch.testing.assert_close(s.height_scan_h, height_at(base_xy + turn(env._scan_points)), atol=1e-5, rtol=0)


def test_contact_peak_spans_the_last_three_physics_steps():
    """IsaacLab's ContactSensor (history_length 3) updates every physics step; a foot landing hard peaks in the first
    substep, which the 3-step history leaves out."""
    env = make_env("go2_flat", 2, "cpu", **NO_RANDOMIZATION)
    sim = env.sim
    for _ in range(25):
        env.step(torch.zeros(env.num_envs, 12))
    sim.qvel[:, 2] = -1.0  # the standing robot hits the ground
    before, decimation = sim.get_state(), sim.decimation
    per_substep = []
    sim.decimation = 1
    try:
        for _ in range(decimation):
            sim.step()
            per_substep.append(torch.linalg.norm(sim.contact_force, dim=-1))
    finally:
        sim.decimation = decimation
    per_substep = torch.stack(per_substep)
    sim.set_state(before)
    sim.step()
    torch.testing.assert_close(sim.peak_contact_force, per_substep[1:].amax(0))
    assert bool((per_substep[0, :, 13:17] > per_substep[1:, :, 13:17].amax(0)).any()), "the landing peaks first"


def test_foot_timers_advance_at_every_physics_step():
    """IsaacLab's ContactSensor (track_air_time) advances air and contact times at every 5 ms physics step from the
    current net force: the timers must follow that rule substep by substep, not count whole 20 ms policy steps."""
    env = make_env("go2_flat", 2, "cpu", **NO_RANDOMIZATION)
    sim, dt = env.sim, env.sim_cfg.physics_dt
    gen = torch.Generator().manual_seed(0)
    for _ in range(10):
        env.step(torch.randn(env.num_envs, 12, generator=gen))
    timers = sim.contact_timers
    expected = {name: t.clone() for name, t in timers.items()}
    decimation, transitions = sim.decimation, 0
    sim.decimation = 1
    try:
        for substep in range(40):
            if substep % decimation == 0:  # a new random joint target every policy step: the feet lift and land
                sim.target.copy_(env.default_joint_pos + 0.6 * torch.randn(env.num_envs, 12, generator=gen))
            sim.step()
            contact = torch.linalg.norm(sim.contact_force[:, 13:17], dim=-1) > env.sim_cfg.contact_force_threshold
            air, touch = expected["air_time"], expected["contact_time"]
            transitions += int(((air > 0) & contact).sum() + ((touch > 0) & ~contact).sum())
            expected["last_air_time"] = torch.where((air > 0) & contact, air + dt, expected["last_air_time"])
            expected["last_contact_time"] = torch.where((touch > 0) & ~contact, touch + dt,
                                                        expected["last_contact_time"])
            expected["air_time"] = torch.where(contact, torch.zeros_like(air), air + dt)
            expected["contact_time"] = torch.where(contact, touch + dt, torch.zeros_like(touch))
            for name in expected:
                torch.testing.assert_close(timers[name], expected[name], atol=1e-5, rtol=0, msg=name)
    finally:
        sim.decimation = decimation
    assert transitions > 0, "the random targets must make some foot lift off or land"
    steps = torch.cat([t.flatten() for t in timers.values()]) / (decimation * dt)
    assert bool(((steps - steps.round()).abs() > 0.1).any()), "some phase must end between policy steps"
    assert env.feet.air_time.data_ptr() == timers["air_time"].data_ptr(), "the env reads the simulation's timers"


def test_contact_history_is_checked():
    from faultloco.envs.sim import SimCfg

    for bad in (0, 1.5):
        with pytest.raises(ValueError, match="contact_history"):
            SimCfg.from_dict({"contact_history": bad})
    assert SimCfg.from_dict({"decimation": 2}).contact_history == 3  # counts the whole policy step
    with pytest.raises(ValueError, match="contact_force_threshold"):
        SimCfg.from_dict({"contact_force_threshold": -1.0})
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="constants_refresh_interval"):
            SimCfg.from_dict({"constants_refresh_interval": bad})


def test_each_foot_draws_its_own_friction(rough_env):
    """randomization.yaml: IsaacLab gives every collision shape its own material bucket, so the four feet of one
    robot slip differently; the drawn values reach MuJoCo's geom_friction."""
    env = rough_env
    feet = torch.as_tensor(env.index.foot_geom_ids)
    friction = env.sim.model_fields["geom_friction"][:, feet, 0]  # [N, 4]
    torch.testing.assert_close(friction, env.randomizer.values()["foot_friction"])
    assert bool(((friction >= 0.2) & (friction <= 1.25)).all())
    assert bool((friction.max(-1).values - friction.min(-1).values > 1e-3).all()), friction


def _mujoco_inverse_weights(env, world: int):
    """MuJoCo C's set_const for one world's randomized masses, inertias, COM and armature."""
    import copy

    import mujoco

    mjm = copy.copy(env.sim.mjm)
    for name in ("body_mass", "body_inertia", "body_ipos", "dof_armature"):
        getattr(mjm, name)[:] = env.sim.model_fields[name][world].double().cpu().numpy()
    mujoco.mj_setConst(mjm, mujoco.MjData(mjm))
    return torch.from_numpy(mjm.dof_invweight0).float(), torch.from_numpy(mjm.body_invweight0).float()


def _inverse_weights(env, world: int):
    state = env.sim.get_state()
    return state["const/dof_invweight0"][world], state["const/body_invweight0"][world]


def test_constraint_inverse_weights_follow_each_worlds_masses_and_armature():
    """MuJoCo scales each constraint's softness by inverse weights that set_const derives from the masses and the
    armature. Every world gets its own (a shared row held world 0's), and after the resets' armature draws they
    are recomputed every ``sim.constants_refresh_interval`` steps."""
    env = make_env("go2_rough", 3, "cpu", **SMALL_ROUGH, **{"sim.constants_refresh_interval": 2})
    assert len({float(m) for m in env.sim.model_fields["body_mass"][:, env._base]}) == 3  # masses differ
    for world in range(3):
        for ours, theirs in zip(_inverse_weights(env, world), _mujoco_inverse_weights(env, world)):
            torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-6)
    env.reset(env_ids=[1])  # world 1 draws a new armature
    stale, fresh = _inverse_weights(env, 1)[0], _mujoco_inverse_weights(env, 1)[0]
    assert (stale - fresh).abs().max() > 1e-3 * fresh.abs().max()
    env.step(torch.zeros(3, 12))
    torch.testing.assert_close(_inverse_weights(env, 1)[0], stale)  # not yet: every second step
    env.step(torch.zeros(3, 12))
    for world in range(3):
        for ours, theirs in zip(_inverse_weights(env, world), _mujoco_inverse_weights(env, world)):
            torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-6)
    # a simulation state saved when these constants had one shared row: recomputed per world on load
    state = env.sim.get_state()
    expected = state["const/dof_invweight0"].clone()
    for key in ("const/dof_invweight0", "const/body_invweight0"):
        state[key] = state[key][:1].clone()
    env.sim.set_state(state)
    torch.testing.assert_close(_inverse_weights(env, 2)[0], expected[2])


def test_the_first_torque_after_a_reset_fills_the_delay_line():
    """IsaacLab resets the actuator's DelayBuffer with the env, and its first push fills every slot: a joint with a
    two-step lag applies its first torque at once, not two physics steps of zero torque."""
    import warp as wp

    from faultloco.envs.actuator import MAX_DELAY, pd_dc_motor_kernel

    def arr(values, dtype=float):
        return wp.array(values, dtype=dtype, device="cpu")

    history = wp.zeros((1, MAX_DELAY + 1, 1), dtype=float, device="cpu")
    primed = wp.zeros((1, 1), dtype=int, device="cpu")
    ctrl, applied = wp.zeros((1, 1), dtype=float, device="cpu"), wp.zeros((1, 1), dtype=float, device="cpu")
    outs = []
    for target in (0.1, 0.2, 0.3, 0.4):  # kp 20, q = qd = 0: torques 2, 4, 6, 8
        wp.launch(pd_dc_motor_kernel, dim=(1, 1), device="cpu",
                  inputs=[arr([[0.0]]), arr([[0.0]]), arr([0], int), arr([0], int), arr([0], int), arr([[target]]),
                          arr([[20.0]]), arr([[0.0]]), arr([[23.7]]), arr([[23.7]]), arr([30.1]), arr([2], int),
                          history, primed],
                  outputs=[ctrl, applied])
        outs.append(float(applied.numpy()[0, 0]))
    assert outs == pytest.approx([2.0, 2.0, 2.0, 4.0]) and primed.numpy()[0, 0] == 1


def test_a_reset_empties_only_the_reset_worlds_delay_lines(rough_env):
    sim = rough_env.sim
    rough_env.step(torch.zeros(rough_env.num_envs, 12))
    assert bool((sim.torque_primed == 1).all())
    mask = torch.zeros(rough_env.num_envs, dtype=torch.bool)
    mask[1] = True
    sim.reset_worlds(mask, sim.qpos.clone(), sim.qvel.clone())
    assert sim.torque_primed[1].eq(0).all() and sim.torque_primed[~mask].eq(1).all()
    rough_env.step(torch.zeros(rough_env.num_envs, 12))
    assert bool((sim.torque_primed == 1).all())


def test_base_velocity_is_the_base_com_velocity(rough_env):
    """IsaacLab's root_lin_vel_b (the reference's base velocity: observation, reward, estimator target) is the base
    COM's velocity in the base frame. Checked against MuJoCo's own spatial velocity at the COM (cvel), with the
    COM randomized per world."""
    from faultloco.envs.math import quat_rotate_inverse

    env = rough_env
    g = torch.Generator().manual_seed(3)
    for _ in range(3):
        env.step(torch.randn(env.num_envs, 12, generator=g))
    s, sim = env.state, env.sim
    com_w = sim.xipos[:, env._base]
    at_com = quat_rotate_inverse(s.base_quat_w, env._point_velocity([env._base], com_w[:, None])[:, 0])
    torch.testing.assert_close(s.base_lin_vel_b, at_com, atol=1e-5, rtol=1e-4)
    origin = quat_rotate_inverse(s.base_quat_w, sim.qvel[:, 0:3])
    assert (s.base_lin_vel_b - origin).norm(dim=-1).max() > 1e-4  # the COM offset matters where the base turns


def test_every_robot_collider_takes_its_own_friction_on_the_ground():
    """The reference multiplies each body's drawn friction by the ground's 1.0, so a contact has the robot's value.
    MuJoCo takes the higher-priority geom's friction (and the larger one at equal priority), so every Go2 collider
    outranks the terrain: a knee or the base on the ground gets its drawn 0.3, not the ground's 1.0."""
    import mujoco
    import numpy as np

    from faultloco.envs import robot as go2
    from faultloco.envs.terrain import Terrain, TerrainCfg

    spec = go2.load_go2_spec()
    Terrain(TerrainCfg.from_dict({"kind": "plane"})).add_to_spec(spec)
    m = spec.compile()
    ix = go2.RobotIndex.from_model(m)
    m.geom_friction[ix.collision_geom_ids, 0] = 0.3
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.qpos[2], d.qpos[7:] = 0.12, np.tile([0.0, 1.4, -2.7], 4)  # belly down: base, thighs, knees and feet touch
    for _ in range(100):
        mujoco.mj_step(m, d)
    robot = set(int(g) for g in ix.collision_geom_ids)
    touching = [c for c in d.contact[: d.ncon] if {int(c.geom1), int(c.geom2)} & robot]
    assert len({int(c.geom1) if int(c.geom1) in robot else int(c.geom2) for c in touching}) > len(ix.foot_geom_ids)
    assert all(c.dim == 3 and abs(c.friction[0] - 0.3) < 1e-9 for c in touching)


def test_robots_spawn_at_their_tile_centre(rough_env):
    """The reference resets the base to its terrain origin (the tile centre), at the init height above the ground
    there, with a random yaw and no xy offset."""
    env = rough_env
    env.reset()
    origin = env.terrain.tile_origins_t[env.curriculum.levels, env.curriculum.cols][:, :2]
    torch.testing.assert_close(env.sim.qpos[:, :2], origin)
    torch.testing.assert_close(env.spawn_xy, origin)
    # at the terrain's height under them (the spawn lookup is the Warp sampler; height_at is the torch reference)
    ground = env.terrain.height_at(origin.double()).float()
    torch.testing.assert_close(env.sim.qpos[:, 2], ground + env.init_height, atol=1e-5, rtol=0)


def test_heightfield_blocks_pass_fewer_pairs_and_leave_the_physics_alone():
    """terrain.hfield_block_tiles=1: MuJoCo-Warp's broadphase passes only the spheres that can reach the blocks
    under them (a standing robot's feet, not its body), and robots standing away from the seams move exactly as
    on the one heightfield."""
    import warp as wp

    cfg = {**STIFF, **SMALL_ROUGH, **MUJOCO_CONTACTS}  # the blocks are for MuJoCo-Warp's broadphase
    one, blocks = (make_env("go2_rough", 3, "cpu", **cfg, **{"terrain.hfield_block_tiles": k}) for k in (0, 1))
    assert blocks.sim.mjm.nhfield == 12 and one.sim.mjm.nhfield == 1
    for env in (one, blocks):
        env.reset()
        _stand(env, seconds=0.5)
    pairs = {name: int(wp.to_torch(env.sim.data.ncollision)[0]) / env.num_envs
             for name, env in (("one", one), ("blocks", blocks))}
    # the small terrain's one heightfield reaches 0.1 m (its box grid), so it passes the knees too; the blocks
    # under the robots pass only what reaches their own tops (at least a standing robot's four feet)
    assert 4 <= pairs["blocks"] < pairs["one"], pairs
    assert torch.allclose(one.sim.qpos, blocks.sim.qpos, atol=1e-4), (one.sim.qpos - blocks.sim.qpos).abs().max()
