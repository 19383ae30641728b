"""Reward terms on hand-built states with known values, and the manager's weighting, gating and logging."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from faultloco.envs import rewards as R
from faultloco.envs.rewards import REWARD_TERMS, RewardManager
from faultloco.envs.state import StepState

ROOT = Path(__file__).resolve().parents[1]
DT = 0.02


def released_cfg() -> dict:
    return yaml.safe_load((ROOT / "configs/tasks/rewards.yaml").read_text())["rewards"]


def state(n: int = 1) -> StepState:
    return StepState.zeros(n)


def fail_legs(s: StepState, env: int, legs: list[int]) -> None:
    """Mark whole legs of one env as failed (joint health, leg_ok, num_legs_down)."""
    for leg in legs:
        s.joint_health[env, [leg, 4 + leg, 8 + leg]] = 0.0
        s.leg_ok[env, leg] = False
    s.num_legs_down[env] = len(legs)


def pitch_quat(pitch: float, roll: float = 0.0) -> torch.Tensor:
    """Quaternion of roll about x then pitch about y (q = q_y * q_x)."""
    cp, sp, cr, sr = math.cos(pitch / 2), math.sin(pitch / 2), math.cos(roll / 2), math.sin(roll / 2)
    return torch.tensor([cp * cr, cp * sr, sp * cr, -sp * sr])


def orient(s: StepState, env: int, pitch: float, roll: float = 0.0) -> None:
    """Set the base orientation of one env: its quaternion and the projected gravity the env derives from it."""
    from faultloco.envs.math import quat_rotate_inverse

    q = pitch_quat(pitch, roll)
    s.base_quat_w[env] = q
    s.projected_gravity_b[env] = quat_rotate_inverse(q[None], torch.tensor([[0.0, 0.0, -1.0]]))[0]


# ---------------------------------------------------------------- tracking


def test_track_lin_vel_xy_exp():
    s = state()
    s.commands[0] = torch.tensor([0.3, 0.0, 0.0])
    s.base_lin_vel_b[0] = torch.tensor([0.1, 0.1, 5.0])  # z ignored; err^2 = 0.04 + 0.01
    assert R.track_lin_vel_xy_exp(s).item() == pytest.approx(math.exp(-1.0))


def test_track_ang_vel_z_exp():
    s = state()
    s.commands[0, 2] = 0.5
    assert R.track_ang_vel_z_exp(s).item() == pytest.approx(math.exp(-1.0))


def test_track_height_is_terrain_relative():
    s = state(2)
    s.pose_scan_h[:] = 0.1
    s.base_pos_w[:, 2] = torch.tensor([0.4, 0.5])
    assert R.track_height_exp(s).tolist() == pytest.approx([1.0, math.exp(-1.0)])


def test_two_legs_track_height_uses_front_half_and_front_hips():
    s = state()
    s.pose_scan_h[0] = torch.tensor([9.0, 9.0, 0.1, 0.1] * 4)  # back half ignored
    s.hip_pos_w[0, :, 2] = torch.tensor([0.35, 0.40, 7.0, 7.0])  # rear hips ignored
    # err^2 = 0 + 0.05^2 = 0.0025 -> exp(-0.25)
    assert R.two_legs_track_height_exp(s).item() == pytest.approx(math.exp(-0.25))
    fail_legs(s, 0, [2, 3])  # the rear pair (the reference's case): the same
    assert R.two_legs_track_height_exp(s).item() == pytest.approx(math.exp(-0.25))


def test_two_legs_track_height_uses_the_rear_hips_when_the_front_pair_is_down():
    """The mirrored set's front pair: the failed front hips rest on the ground, the healthy rear hips carry."""
    s = state()
    fail_legs(s, 0, [0, 1])
    s.pose_scan_h[0] = torch.tensor([0.1, 0.1, 9.0, 9.0] * 4)  # front half ignored
    s.hip_pos_w[0, :, 2] = torch.tensor([0.0, 0.0, 0.35, 0.40])  # front hips ignored
    assert R.two_legs_track_height_exp(s).item() == pytest.approx(math.exp(-0.25))


def test_lin_vel_z_and_ang_vel_xy_l2():
    s = state()
    s.base_lin_vel_b[0] = torch.tensor([1.0, 1.0, 0.5])
    s.base_ang_vel_b[0] = torch.tensor([0.3, 0.4, 9.0])
    assert R.track_lin_vel_z_l2(s).item() == pytest.approx(0.25)
    assert R.track_ang_vel_xy_l2(s).item() == pytest.approx(0.25)


# ---------------------------------------------------------------- orientation (note A)


def test_orientation_pitch_targets_by_fault():
    s = state(5)
    orient(s, 0, 0.1)  # healthy: target 0 -> 0.01
    fail_legs(s, 1, [0])  # FL down: target -0.05
    orient(s, 1, -0.05)
    fail_legs(s, 2, [2])  # RL down: target +0.05
    orient(s, 2, 0.05)
    fail_legs(s, 3, [2, 3])  # rear pair: pitch ignored, roll counts
    orient(s, 3, 0.3, roll=0.2)
    fail_legs(s, 4, [1])  # FR down (front): target -0.05; pitch 0 -> 0.0025
    assert R.track_orientation_l2(s).tolist() == pytest.approx([0.01, 0.0, 0.0, 0.04, 0.0025], abs=1e-6)


def test_orientation_follows_terrain_pitch():
    s = state(2)
    # front half 0.04 m higher than the back half -> terrain pitch -atan(0.1) (nose up)
    s.pose_scan_h[:] = torch.tensor([0.0, 0.0, 0.04, 0.04] * 4)
    theta = -math.atan(0.1)
    orient(s, 0, theta)
    assert R.track_orientation_l2(s).tolist() == pytest.approx([0.0, theta**2], abs=1e-6)


# ---------------------------------------------------------------- contacts (notes B, H)


def test_undesired_contacts_masks_base_and_failed_legs():
    s = state(3)
    s.body_contact[:] = True
    fail_legs(s, 1, [0])  # FL: its hip, thigh, calf masked
    fail_legs(s, 2, [2, 3])  # base and 6 rear bodies masked
    assert R.undesired_contacts(s).tolist() == [13.0, 10.0, 6.0]


def test_undesired_contacts_body_order():
    s = state()
    fail_legs(s, 0, [1])  # FR down
    s.body_contact[0, [2, 6, 10]] = True  # FR hip, thigh, calf
    assert R.undesired_contacts(s).item() == 0.0
    s.body_contact[0, [0, 1]] = True  # base, FL hip
    assert R.undesired_contacts(s).item() == 2.0


def test_feet_vertical_surface_contacts():
    s = state(4)
    s.foot_force_w[0, 0] = torch.tensor([10.0, 0.0, 1.0])  # sideways, upright -> 1
    s.foot_force_w[1, 0] = torch.tensor([0.0, 10.0, 1.0])
    s.projected_gravity_b[1] = torch.tensor([0.0, 0.0, -0.35])  # tilt scale 0.5
    s.foot_force_w[2, 0] = torch.tensor([3.0, 0.0, 1.0])  # 3 < 4 -> 0
    s.foot_force_w[3, 0] = torch.tensor([10.0, 0.0, 1.0])
    fail_legs(s, 3, [0])  # failed foot ignored
    assert R.feet_vertical_surface_contacts(s).tolist() == pytest.approx([1.0, 0.5, 0.0, 0.0])


def test_stance_contact_suggestion():
    s = state(3)
    s.foot_contact[:, :3] = True
    fail_legs(s, 1, [0])
    s.should_move[2] = True
    assert R.stance_contact_suggestion(s).tolist() == pytest.approx([0.75, 0.5, 0.0])


# ---------------------------------------------------------------- actions and joints


def test_action_rate_and_smoothness_exclude_failed_joints():
    s = state(2)
    s.actions[:] = 1.0
    s.prev_prev_actions[:] = 1.0
    fail_legs(s, 1, [0])
    assert R.action_rate_l2(s).tolist() == pytest.approx([12.0, 9.0])
    assert R.action_smoothness_l2(s).tolist() == pytest.approx([48.0, 36.0])  # (1 - 0 + 1)^2 per joint


def test_joint_type_pos_terms():
    s = state()
    s.joint_pos[0, 0:4] += 0.1  # hips
    s.joint_pos[0, 8:12] -= 0.2  # calves
    assert R.joints_hip_pos_l2(s).item() == pytest.approx(0.04)
    assert R.joints_thigh_pos_l2(s).item() == pytest.approx(0.0)
    assert R.joints_calf_pos_l2(s).item() == pytest.approx(0.16)


def test_joint_acc_torque_energy():
    s = state(2)
    s.joint_acc[:] = 2.0
    s.joint_torque[:] = -3.0
    s.joint_vel[:] = 0.5
    fail_legs(s, 1, [2, 3])
    assert R.joints_acc_l2(s).tolist() == pytest.approx([48.0, 24.0])
    assert R.joints_torques_l2(s).tolist() == pytest.approx([108.0, 54.0])
    assert R.joints_energy_l1(s).tolist() == pytest.approx([18.0, 9.0])


# ---------------------------------------------------------------- feet (notes C, D, E, F)


def test_feet_air_time_target_met_is_one_per_foot():
    s = state(2)
    s.should_move[:] = True
    s.foot_contact[:, 0] = True
    s.foot_contact_time[:, 0] = 0.47
    s.foot_air_time[:, 1:] = 0.25
    fail_legs(s, 1, [3])
    assert R.feet_air_time(s).tolist() == pytest.approx([4.0, 3.0])


def test_feet_air_time_takes_the_phase_from_the_timers_not_the_contact_history():
    # the foot lifted off in the last physics step: the 15 ms contact flag still says contact, the timers say air
    s = state(1)
    s.should_move[:] = True
    s.foot_contact[:] = True
    s.foot_air_time[:] = 0.125  # half the air target on every foot
    assert R.feet_air_time(s).tolist() == pytest.approx([2.0])


def test_feet_air_time_overshoot_undershoot_and_standing():
    s = state(3)
    s.should_move[:2] = True
    s.foot_air_time[0] = 0.375  # 1.5 T -> 1 - (e - 1)
    s.foot_air_time[1] = 0.125  # T / 2 -> 0.5
    s.foot_air_time[2] = 0.25  # met, but commanded to stand
    assert R.feet_air_time(s).tolist() == pytest.approx([4 * (2 - math.e), 2.0, 0.0], rel=1e-5)
    s.foot_air_time[0] = 10.0  # far overshoot clips at -1 per foot
    assert R.feet_air_time(s)[0].item() == pytest.approx(-4.0)


def test_feet_air_time_variance():
    s = state(2)
    s.last_air_time[:] = torch.tensor([0.1, 0.3, 0.1, 0.3])
    s.last_contact_time[:] = 0.2
    s.last_air_time[1, 3] = 0.9  # clipped to 0.5 ...
    fail_legs(s, 1, [3])  # ... and its leg is failed anyway
    # env 0: air mean 0.2, Σdev^2 = 0.04, / (4-1); env 1: air [0.1,0.3,0.1] mean 1/6
    env1 = sum((x - 0.5 / 3) ** 2 for x in (0.1, 0.3, 0.1)) / 2
    assert R.feet_air_time_variance(s).tolist() == pytest.approx([0.04 / 3, env1], rel=1e-5)


def test_feet_height_clearance():
    s = state(5)
    s.should_move[:4] = True
    s.foot_terrain_h[:] = 0.1
    peaks = [0.15, 0.13, 0.19, -1.0, 0.15]  # on target, 2 cm low, 4 cm high (x0.5), far low (cap), standing
    s.foot_swing_peak_z[:] = torch.tensor(peaks)[:, None]
    expected = [4.0, 4 * math.exp(-2.0), 4 * math.exp(-2.0), 4 * math.exp(-5.0), 0.0]
    assert R.feet_height_clearance(s).tolist() == pytest.approx(expected, rel=1e-4)


def test_feet_slide_is_contact_speed_of_healthy_feet():
    s = state()
    s.foot_vel_w[0, 0] = torch.tensor([0.3, 0.4, 1.0])  # in contact: 0.5 (z ignored)
    s.foot_vel_w[0, 1] = torch.tensor([1.0, 0.0, 0.0])  # in air
    s.foot_vel_w[0, 2] = torch.tensor([1.0, 0.0, 0.0])  # in contact but failed
    s.foot_contact[0] = torch.tensor([True, False, True, False])
    fail_legs(s, 0, [2])
    assert R.feet_slide(s).item() == pytest.approx(0.5)


def test_feet_to_hip_distance_zero_at_target_any_yaw():
    s = state(2)
    s.hip_pos_w[:] = torch.tensor([[0.2, 0.05, 0.3], [0.2, -0.05, 0.3], [-0.2, 0.05, 0.3], [-0.2, -0.05, 0.3]])
    outward = torch.tensor([[0.0, 0.095], [0.0, -0.095], [0.0, 0.095], [0.0, -0.095]])
    s.foot_pos_w[0, :, :2] = s.hip_pos_w[0, :, :2] + outward
    yaw = math.pi / 2  # env 1: heading +y, so body +y is world -x
    s.base_quat_w[1] = torch.tensor([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    s.base_yaw[1] = yaw
    s.foot_pos_w[1, :, :2] = s.hip_pos_w[1, :, :2] + torch.stack((-outward[:, 1], outward[:, 0]), -1)
    assert R.feet_to_hip_distance(s).tolist() == pytest.approx([0.0, 0.0], abs=1e-6)
    s.foot_pos_w[0, 0, :2] = s.hip_pos_w[0, 0, :2]  # FL right under its hip: 0.095 off
    fail_legs(s, 0, [3])
    s.foot_pos_w[0, 3, :2] += 5.0  # failed leg ignored
    assert R.feet_to_hip_distance(s)[0].item() == pytest.approx(-0.095)


# ---------------------------------------------------------------- CoM support (note G)


def com_state(com_xy: list[tuple[float, float]]) -> StepState:
    """FL down; healthy feet RR (0,0), FR (0.4,0), RL (0,0.4): hypotenuse x + y = 0.4."""
    s = state(len(com_xy))
    for i in range(len(com_xy)):
        fail_legs(s, i, [0])
    s.foot_pos_w[:, :, :2] = torch.tensor([[9.0, 9.0], [0.4, 0.0], [0.0, 0.4], [0.0, 0.0]])
    s.com_pos_w[:, :2] = torch.tensor(com_xy)
    return s


def test_com_support_inside_outside_and_margin():
    s = com_state([(0.1, 0.1), (0.02, 0.1), (-0.05, 0.1), (0.18, 0.18), (0.5, 0.5)])
    # inside with 0.1 m to every edge; inside but 2 cm from x=0; outside; 2.8 cm from hypotenuse; outside
    assert R.com_support_polygon(s).tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]
    assert R.com_support_polygon(s, margin=0.0).tolist() == [1.0, 1.0, 0.0, 1.0, 0.0]


def test_com_support_picks_the_healthy_triangle_and_needs_one_leg_down():
    s = com_state([(0.1, 0.1)] * 3)
    s.leg_ok[1] = torch.tensor([True, True, False, True])  # env 1: RL down instead; FL foot now counts
    s.foot_pos_w[1, 0, :2] = torch.tensor([0.0, 0.4])
    s.foot_pos_w[1, 2, :2] = torch.tensor([9.0, 9.0])
    s.leg_ok[2] = True  # env 2 healthy: term undefined -> 0
    s.num_legs_down[2] = 0
    assert R.com_support_polygon(s).tolist() == [1.0, 1.0, 0.0]


def test_com_support_degenerate_triangle_is_zero():
    s = com_state([(0.1, 0.0)])
    s.foot_pos_w[0, 1:, :2] = torch.tensor([[0.0, 0.0], [0.2, 0.0], [0.4, 0.0]])  # collinear
    assert R.com_support_polygon(s).item() == 0.0
    assert R.com_support_polygon(s, margin=0.0).item() == 0.0  # on the line: still no support
    s.com_pos_w[0, :2] = torch.tensor([0.1, 0.1])
    assert R.com_support_polygon(s, margin=-1.0).item() == 0.0  # any margin: a line holds no CoM


# ---------------------------------------------------------------- every term


def test_every_term_is_configured_and_returns_n():
    cfg = released_cfg()
    assert set(cfg) == set(REWARD_TERMS)
    s = state(3)
    for name, fn in REWARD_TERMS.items():
        out = fn(s, **(cfg[name].get("params") or {}))
        assert out.shape == (3,), name
        assert torch.isfinite(out).all(), name


# ---------------------------------------------------------------- manager


def test_manager_weight_times_dt():
    m = RewardManager({"track_ang_vel_xy_l2": {"weight": -0.25}}, 2, "cpu", DT)
    s = state(2)
    s.base_ang_vel_b[0, :2] = 1.0
    assert m.compute(s).tolist() == pytest.approx([-0.25 * 2 * DT, 0.0])


def gated(name: str, legs_down: list[list[int]], setup=None) -> list[float]:
    """Reward per env of the released config's term `name`, one env per list of failed legs."""
    s = state(len(legs_down))
    for i, legs in enumerate(legs_down):
        fail_legs(s, i, legs)
    if setup:
        setup(s)
    return RewardManager({name: released_cfg()[name]}, len(legs_down), "cpu", DT).compute(s).tolist()


REGIMES = [[], [0], [2, 3]]  # healthy, FL down, rear pair down


def test_tracking_scaled_by_regime():
    assert gated("track_lin_vel_xy_exp", REGIMES) == pytest.approx([2.0 * DT, 3.0 * DT, 4.0 * DT])
    assert gated("track_ang_vel_z_exp", REGIMES) == pytest.approx([0.5 * DT, 0.75 * DT, 1.0 * DT])


def test_height_terms_swap_at_two_legs_down():
    def at_height(s):
        s.base_pos_w[:, 2] = 0.30
        s.hip_pos_w[:, :, 2] = 0.25

    assert gated("track_height_exp", REGIMES, at_height) == pytest.approx([DT, DT, 0.0])
    assert gated("two_legs_track_height_exp", REGIMES, at_height) == pytest.approx([0.0, 0.0, DT])


def test_vertical_velocity_off_at_two_legs_down():
    def moving(s):
        s.base_lin_vel_b[:, 2] = 1.0

    assert gated("track_lin_vel_z_l2", REGIMES, moving) == pytest.approx([-2 * DT, -2 * DT, 0.0])


def test_com_support_only_with_one_leg_down():
    def balanced(s):
        s.foot_pos_w[:, :, :2] = torch.tensor([[0.4, 0.4], [0.4, 0.0], [0.0, 0.4], [0.0, 0.0]])
        s.com_pos_w[:, :2] = 0.1

    assert gated("com_support_polygon", REGIMES, balanced) == pytest.approx([0.0, DT, 0.0])


def test_dead_joint_terms_never_fire_in_trained_modes():
    def off_pose(s):
        s.joint_pos += 1.0

    for name in ("joints_hip_pos_l2", "joints_thigh_pos_l2", "joints_calf_pos_l2"):
        assert gated(name, REGIMES, off_pose) == [0.0, 0.0, 0.0]


def test_nonfinite_entries_zeroed_and_counted():
    cfg = {"track_lin_vel_z_l2": {"weight": -2.0}, "track_ang_vel_xy_l2": {"weight": -1.0}}
    m = RewardManager(cfg, 2, "cpu", DT)
    s = state(2)
    s.base_lin_vel_b[0, 2] = float("nan")
    s.base_ang_vel_b[:, 0] = 1.0
    r = m.compute(s)
    assert r.tolist() == pytest.approx([-DT, -DT])  # env 0 keeps its finite term
    assert m.nonfinite_count.item() == 1
    s.base_lin_vel_b[1, 2] = float("inf")
    m.compute(s)
    assert m.nonfinite_count.item() == 3


def test_gated_nan_is_zero_not_nan():
    m = RewardManager({"track_height_exp": released_cfg()["track_height_exp"]}, 1, "cpu", DT)
    s = state()
    fail_legs(s, 0, [2, 3])
    s.base_pos_w[0, 2] = float("nan")
    assert m.compute(s).item() == 0.0


def test_episode_sums_and_reset():
    cfg = {"track_ang_vel_xy_l2": {"weight": -1.0}, "stance_contact_suggestion": {"weight": 0.5}}
    m = RewardManager(cfg, 3, "cpu", DT, episode_length_s=20.0)
    s = state(3)
    s.base_ang_vel_b[:, 0] = torch.tensor([1.0, 2.0, 3.0])
    for _ in range(4):
        m.compute(s)
    log = m.reset(torch.tensor([True, True, False]))
    assert set(log) == {"Episode_Reward/track_ang_vel_xy_l2", "Episode_Reward/stance_contact_suggestion"}
    ang = log["Episode_Reward/track_ang_vel_xy_l2"]
    assert ang.dim() == 0
    assert ang.item() == pytest.approx(-4 * DT * (1.0 + 4.0) / 2 / 20.0)
    assert log["Episode_Reward/stance_contact_suggestion"].item() == 0.0
    assert m.episode_sums[:2].abs().sum().item() == 0.0
    assert m.episode_sums[2, 0].item() == pytest.approx(-4 * DT * 9.0)
    empty = m.reset(torch.zeros(3, dtype=torch.bool))
    assert empty["Episode_Reward/track_ang_vel_xy_l2"].item() == 0.0


def test_zero_weight_terms_are_not_evaluated(monkeypatch):
    def boom(s):
        raise AssertionError("evaluated")

    monkeypatch.setitem(REWARD_TERMS, "feet_slide", boom)
    m = RewardManager({"feet_slide": {"weight": 0.0}, "track_lin_vel_z_l2": {"weight": -1.0}}, 1, "cpu", DT)
    m.compute(state())
    assert m.names == ["track_lin_vel_z_l2"]
    assert "Episode_Reward/feet_slide" not in m.reset(torch.ones(1, dtype=torch.bool))


def test_released_config_loads():
    m = RewardManager(released_cfg(), 4, "cpu", DT)
    assert len(m.names) == len(REWARD_TERMS)
    assert m.compute(state(4)).shape == (4,)


@pytest.mark.parametrize(
    "cfg, needle",
    [
        ({"no_such_term": {"weight": 1.0}}, "no_such_term"),
        ({"feet_slide": {"weight": 1.0, "gain": 2}}, "gain"),
        ({"feet_slide": {"weight": 1.0, "params": {"sigma": 1}}}, "sigma"),
        ({"feet_slide": {"weight": 1.0, "legs_down": [5]}}, "5"),
        ({"feet_slide": {"weight": 1.0, "legs_down_scale": {7: 2.0}}}, "7"),
        ({"feet_slide": {"params": {}}}, "weight"),
    ],
)
def test_bad_config_raises_naming_it(cfg, needle):
    with pytest.raises(ValueError, match=needle):
        RewardManager(cfg, 1, "cpu", DT)


def test_unknown_term_error_lists_valid_names():
    with pytest.raises(ValueError, match="feet_slide"):
        RewardManager({"feet_slid": {"weight": 1.0}}, 1, "cpu", DT)


def test_roll_pitch_from_gravity_matches_quaternion_angles():
    """track_orientation_l2 reads roll and pitch off the projected gravity: the same angles as the quaternion's."""
    from faultloco.envs.math import quat_rotate_inverse, roll_pitch_from_gravity, roll_pitch_yaw

    q = torch.nn.functional.normalize(torch.randn(4096, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    g = quat_rotate_inverse(q, torch.tensor([0.0, 0.0, -1.0]).expand(4096, 3))
    roll, pitch = roll_pitch_from_gravity(g)
    roll_q, pitch_q, _ = roll_pitch_yaw(q)
    wrap = torch.atan2(torch.sin(roll - roll_q), torch.cos(roll - roll_q))  # +pi and -pi are the same roll
    assert wrap.abs().max() < 1e-4
    assert (pitch - pitch_q).abs().max() < 2e-3  # asin is steep near +-pi/2: compare away from float rounding
    assert (pitch - pitch_q).abs().median() < 1e-6


@pytest.mark.skipif(not (shutil.which("c++") or shutil.which("g++")), reason="torch.compile on CPU needs a C++ compiler")
def test_compiled_terms_match_eager(rough_env):
    """env.compile_rewards: the compiled weighted terms equal the eager ones on a real rough-terrain state."""
    from faultloco.config import load_named

    cfg = load_named("task", "go2_rough")["rewards"]
    gen = torch.Generator().manual_seed(4)
    for _ in range(3):
        rough_env.step(0.5 * torch.randn(rough_env.num_envs, 12, generator=gen))
    n, dt = rough_env.num_envs, rough_env.step_dt
    eager = RewardManager(cfg, n, "cpu", dt)
    compiled = RewardManager(cfg, n, "cpu", dt, compile_terms=True)
    for _ in range(2):  # the second call runs the cached compiled graph
        r_eager, r_compiled = eager.compute(rough_env.state), compiled.compute(rough_env.state)
        torch.testing.assert_close(r_compiled, r_eager, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(compiled.step_terms, eager.step_terms, rtol=1e-5, atol=1e-5)
    assert compiled.names == eager.names


def test_a_failed_compile_falls_back_to_eager_only_when_asked(rough_env, monkeypatch):
    """env.compile_rewards: auto warns and evaluates the terms eagerly if torch.compile fails; true raises."""
    from faultloco.config import load_named

    def broken_compile(fn, **kwargs):
        def run(*a, **k):
            raise RuntimeError("no compiler here")
        return run

    monkeypatch.setattr(torch, "compile", broken_compile)
    cfg = load_named("task", "go2_rough")["rewards"]
    n, dt = rough_env.num_envs, rough_env.step_dt
    eager = RewardManager(cfg, n, "cpu", dt)
    auto = RewardManager(cfg, n, "cpu", dt, compile_terms=True, compile_fallback=True)
    with pytest.warns(UserWarning, match="no compiler here"):
        r_auto = auto.compute(rough_env.state)
    assert not auto.compiled
    torch.testing.assert_close(r_auto, eager.compute(rough_env.state), rtol=0, atol=0)
    strict = RewardManager(cfg, n, "cpu", dt, compile_terms=True)
    with pytest.raises(RuntimeError, match="no compiler here"):
        strict.compute(rough_env.state)
