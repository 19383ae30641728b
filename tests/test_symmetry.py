"""The left-right mirror: checked against the Go2 model's kinematics (MuJoCo) and the env's observation terms."""

from __future__ import annotations

import copy
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from faultloco.envs.math import quat_rotate_inverse
from faultloco.envs.observations import OBS_TERMS, ObservationManager, height_scan_points, obs_term, pose_scan_points
from faultloco.envs.robot import JOINT_NAMES_TYPE_MAJOR, LEGS
from faultloco.envs.state import StepState
from faultloco.envs.symmetry import (
    COMMAND,
    PSEUDO_VECTOR,
    VECTOR,
    ObservationMirror,
    class_mirror,
    grid_mirror,
    joint_mirror,
    leg_mirror,
    mirror_pattern_name,
)

GO2_XML = Path(__file__).resolve().parents[1] / "robots" / "go2" / "go2.xml"


def _signed(x: np.ndarray, sp) -> np.ndarray:
    perm, sign = sp
    return x[..., perm] * np.asarray(sign)


def _mirror_quat(q: np.ndarray) -> np.ndarray:
    """The base orientation seen in the x-z mirror: R' = S R S with S = diag(1, -1, 1)."""
    return q * np.array([1.0, -1.0, 1.0, -1.0])


@pytest.fixture(scope="module")
def go2():
    m = mujoco.MjModel.from_xml_path(str(GO2_XML))
    qadr = np.array([m.joint(n).qposadr[0] for n in JOINT_NAMES_TYPE_MAJOR])
    vadr = np.array([m.joint(n).dofadr[0] for n in JOINT_NAMES_TYPE_MAJOR])
    feet = [m.site(f"{leg}_foot").id for leg in LEGS]
    return m, qadr, vadr, feet


def _random_config(m, qadr, rng):
    qpos = m.qpos0.copy()
    qpos[0:3] = rng.uniform(-1, 1, 3)
    q = rng.normal(size=4)
    qpos[3:7] = q / np.linalg.norm(q)
    lo, hi = m.jnt_range[[m.joint(n).id for n in JOINT_NAMES_TYPE_MAJOR]].T
    qpos[qadr] = rng.uniform(lo, hi)
    return qpos


def _mirror_config(qpos, qadr):
    out = qpos.copy()
    out[0:3] = qpos[0:3] * np.array(VECTOR)
    out[3:7] = _mirror_quat(qpos[3:7])
    out[qadr] = _signed(qpos[qadr], joint_mirror(angular=True))
    return out


def _feet(m, qpos, feet):
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[feet].copy()


def test_joint_mirror_mirrors_the_go2_feet(go2):
    """Mirrored joints (legs swapped, hips negated) and base pose put each foot at its twin's mirror image."""
    m, qadr, _, feet = go2
    rng = np.random.default_rng(0)
    for _ in range(5):
        qpos = _random_config(m, qadr, rng)
        mirrored = _feet(m, _mirror_config(qpos, qadr), feet)
        expected = _feet(m, qpos, feet)[leg_mirror()[0]] * np.array(VECTOR)
        np.testing.assert_allclose(mirrored, expected, atol=1e-6)
    # negating thighs as well would be wrong: the check above can fail
    qpos = _random_config(m, qadr, rng)
    wrong = _mirror_config(qpos, qadr)
    wrong[qadr[4:8]] *= -1
    assert not np.allclose(_feet(m, wrong, feet), _feet(m, qpos, feet)[leg_mirror()[0]] * np.array(VECTOR), atol=1e-3)


def test_velocity_mirrors_match_integration(go2):
    """Base linear velocity mirrors as a vector, the body-frame angular velocity as a pseudo-vector and joint
    velocities like joint angles: integrating the mirrored state gives the mirror of the integrated state."""
    m, qadr, vadr, feet = go2
    rng = np.random.default_rng(1)
    qpos = _random_config(m, qadr, rng)
    qvel = rng.normal(size=m.nv)
    qvel_m = qvel.copy()
    qvel_m[0:3] = qvel[0:3] * np.array(VECTOR)
    qvel_m[3:6] = qvel[3:6] * np.array(PSEUDO_VECTOR)
    qvel_m[vadr] = _signed(qvel[vadr], joint_mirror(angular=True))
    nxt, nxt_m = qpos.copy(), _mirror_config(qpos, qadr)
    mujoco.mj_integratePos(m, nxt, qvel, 0.05)
    mujoco.mj_integratePos(m, nxt_m, qvel_m, 0.05)
    np.testing.assert_allclose(nxt_m, _mirror_config(nxt, qadr), atol=1e-9)
    np.testing.assert_allclose(_feet(m, nxt_m, feet), _feet(m, nxt, feet)[leg_mirror()[0]] * np.array(VECTOR),
                               atol=1e-6)


def test_body_frame_vectors_mirror_as_vectors():
    """Gravity and velocity in the base frame of a mirrored robot are the mirrored base-frame vectors."""
    g = torch.Generator().manual_seed(2)
    q = torch.randn(64, 4, generator=g)
    q = q / q.norm(dim=-1, keepdim=True)
    v = torch.randn(64, 3, generator=g)
    s = torch.tensor(VECTOR)
    q_m = q * torch.tensor([1.0, -1.0, 1.0, -1.0])
    torch.testing.assert_close(quat_rotate_inverse(q_m, v * s), quat_rotate_inverse(q, v) * s)


def test_grid_mirror_flips_y():
    pts = height_scan_points()
    perm, sign = grid_mirror(pts)
    torch.testing.assert_close(pts[perm], pts * torch.tensor([1.0, -1.0]))
    assert sorted(perm) == list(range(len(pts))) and set(sign) == {1.0}
    with pytest.raises(ValueError, match="not symmetric"):
        grid_mirror(pts + torch.tensor([0.0, 0.05]))


def test_fault_pattern_mirrors():
    assert mirror_pattern_name("LF") == "RF" and mirror_pattern_name("rr") == "LH"
    assert mirror_pattern_name("LH_calf") == "RH_calf" and mirror_pattern_name("LH+RH") == "LH+RH"
    assert mirror_pattern_name("no_fail") == "no_fail"
    assert class_mirror(["no_fail", "LF", "LH", "LH+RH", "RF"]) == [0, 4, -1, 3, 1]


def _mirror_state(s: StepState) -> StepState:
    """The physical mirror image of a state: every field transformed by what it is (tested above against MuJoCo)."""
    t = copy.copy(s)
    vec, pseudo, cmd = (torch.tensor(x) for x in (VECTOR, PSEUDO_VECTOR, COMMAND))
    joints, legs = joint_mirror(angular=True), leg_mirror()[0]
    jperm, jsign = torch.tensor(joints[0]), torch.tensor(joints[1])
    t.base_pos_w = s.base_pos_w * vec
    t.base_lin_vel_b, t.projected_gravity_b, t.imu_lin_acc_b = (x * vec for x in (
        s.base_lin_vel_b, s.projected_gravity_b, s.imu_lin_acc_b))
    t.base_ang_vel_b = s.base_ang_vel_b * pseudo
    t.commands = s.commands * cmd
    t.joint_pos = s.default_joint_pos + (s.joint_pos - s.default_joint_pos)[:, jperm] * jsign
    t.joint_vel, t.actions = s.joint_vel[:, jperm] * jsign, s.actions[:, jperm] * jsign
    t.joint_health, t.kp_scale, t.kd_scale = (x[:, jperm] for x in (s.joint_health, s.kp_scale, s.kd_scale))
    for name in ("foot_contact", "foot_air_time", "foot_contact_time", "foot_terrain_h", "leg_ok"):
        setattr(t, name, getattr(s, name)[:, legs])
    t.foot_pos_w = s.foot_pos_w[:, legs] * vec
    t.height_scan_h = s.height_scan_h[:, grid_mirror(height_scan_points())[0]]
    t.pose_scan_h = s.pose_scan_h[:, grid_mirror(pose_scan_points())[0]]
    return t


def _random_state(n: int, seed: int) -> StepState:
    g = torch.Generator().manual_seed(seed)
    s = StepState.zeros(n, height_scan_dim=len(height_scan_points()))
    r = lambda *shape: torch.randn(*shape, generator=g)  # noqa: E731
    s.base_pos_w = r(n, 3) * 0.1 + torch.tensor([0.0, 0.0, 0.3])
    for name in ("base_lin_vel_b", "base_ang_vel_b", "projected_gravity_b", "imu_lin_acc_b", "commands"):
        setattr(s, name, r(n, 3))
    s.joint_pos = s.default_joint_pos + r(n, 12) * 0.3
    s.joint_vel, s.actions = r(n, 12), r(n, 12)
    s.joint_health = (r(n, 12) > 0).float()
    s.kp_scale, s.kd_scale = s.joint_health * 0.9, s.joint_health * 1.1
    s.leg_ok = r(n, 4) > 0
    s.foot_contact = r(n, 4) > 0
    s.foot_air_time, s.foot_contact_time = r(n, 4).abs(), r(n, 4).abs()
    s.foot_pos_w, s.foot_terrain_h = r(n, 4, 3) * 0.1, r(n, 4) * 0.05
    s.height_scan_h, s.pose_scan_h = r(n, s.height_scan_h.shape[1]) * 0.1, r(n, 16) * 0.1
    return s


def test_observation_mirror_matches_the_mirrored_state(rough_env):
    """Every group of the env's observation config, history included: the mirror of the observation of a state is
    the observation of the mirrored state; mirroring twice is the identity; unmasked rows are left alone."""
    cfg = rough_env.cfg["observations"]
    mgr = ObservationManager(cfg, 4, "cpu", num_experts=4, noise_enabled=False)
    mirror = ObservationMirror(mgr, [0, 1, 2, 3], "cpu")
    states = [_random_state(4, seed) for seed in range(5)]
    for s in states[:-1]:
        mgr.compute(s)
    obs = mgr.compute(states[-1])
    mgr_m = ObservationManager(cfg, 4, "cpu", num_experts=4, noise_enabled=False)
    for s in states[:-1]:
        mgr_m.compute(_mirror_state(s))
    obs_m = mgr_m.compute(_mirror_state(states[-1]))
    mirrored = mirror.observations(obs)  # every row
    torch.testing.assert_close(mirrored["critic"], mirror.observations(obs, torch.ones(4, dtype=torch.bool))["critic"])
    for key in obs.keys():
        torch.testing.assert_close(mirrored[key], obs_m[key], msg=key)
        torch.testing.assert_close(mirror.observations(mirrored)[key], obs[key])
    assert not torch.equal(mirrored["policy"], obs["policy"])
    some = torch.tensor([True, False, False, True])
    part = mirror.observations(obs, some)
    assert torch.equal(part["critic"][1:3], obs["critic"][1:3])
    torch.testing.assert_close(part["critic"][[0, 3]], obs_m["critic"][[0, 3]])


def test_observation_mirror_maps_class_labels_and_actions(rough_env):
    mgr = rough_env.observations
    mirror = ObservationMirror(mgr, [0, 4, 5, 3, 1, 2], "cpu")
    obs = rough_env.get_observations().clone()
    obs["fault_class"] = torch.tensor([0, 1, 2, 3, 4, 5])
    out = mirror.observations(obs, torch.tensor([True, True, True, True, True, False]))
    assert out["fault_class"].tolist() == [0, 4, 5, 3, 1, 5]
    assert torch.equal(out["expert"], obs["expert"])  # expert indices are side-free
    a = torch.arange(24.0).reshape(2, 12)
    back = mirror.actions(a, torch.tensor([True, False]))
    assert back[0].tolist() == [-1.0, -0.0, -3.0, -2.0, 5.0, 4.0, 7.0, 6.0, 9.0, 8.0, 11.0, 10.0]
    assert torch.equal(back[1], a[1])
    torch.testing.assert_close(mirror.actions(back, torch.tensor([True, False])), a)


def test_unmirrored_term_is_named(rough_env):
    @obs_term
    def lopsided_probe(s):
        return s.base_pos_w[:, :2]

    try:
        cfg = {"height_scan": {"enabled": False},
               "groups": {"policy": {"blocks": [{"terms": ["base_ang_vel", "lopsided_probe"]}]}}}
        mgr = ObservationManager(cfg, 2, "cpu")
        with pytest.raises(ValueError, match="'lopsided_probe'.*no left-right mirror"):
            ObservationMirror(mgr, [0], "cpu")
    finally:
        OBS_TERMS.pop("lopsided_probe")


def test_mirror_augmentation_needs_a_mirror_closed_fault_set(rough_env):
    from faultloco.envs.symmetry import mirror_augmentation

    with pytest.raises(ValueError, match=r"lacks the mirror images \['RF', 'RH'\]"):
        mirror_augmentation(rough_env, rough_env.get_observations(), None)


def test_mirror_augmentation_trains_the_moe_through_rsl_rl_symmetry():
    """rsl-rl's Symmetry extension with our augmentation: every PPO mini-batch is doubled with its mirror image
    (labels mapped, the MoE's recorded decisions carried along) and the mirror loss is reported."""
    from faultloco.config import load_named
    from faultloco.envs import make_env
    from faultloco.envs.symmetry import mirror_augmentation
    from faultloco.modules.moe import RECORD_VEL_KEY
    from faultloco.runners import FaultLocoRunner

    env = make_env("go2_flat", 7, "cpu", **{"faults.set": "mirrored", "faults.resample_on_reset": False})
    calls = []

    def spy(env, obs=None, actions=None):
        out = mirror_augmentation(env, obs, actions)
        calls.append((obs, actions, out))
        return out

    cfg = load_named("agent", "moe_small")
    cfg.update(num_steps_per_env=4)
    cfg["algorithm"].update(num_mini_batches=1, num_learning_epochs=1, symmetry_cfg={
        "use_data_augmentation": True, "use_mirror_loss": True, "mirror_loss_coeff": 0.5,
        "data_augmentation_func": spy})
    cfg["actor"].update(expert_output_joints=None, routing="scheduled", velocity_input="scheduled")
    runner = FaultLocoRunner(env, cfg, log_dir=None, device="cpu")
    losses, update = [], runner.alg.update
    runner.alg.update = lambda: losses.append(update()) or losses[-1]
    runner.learn(num_learning_iterations=1)
    assert losses and losses[0]["symmetry"] > 0.0
    obs, actions, (aug_obs, aug_act) = next(c for c in calls if c[1] is not None)
    n = obs.batch_size[0]
    assert n == 7 * 4 and aug_obs.batch_size[0] == 2 * n and aug_act.shape[0] == 2 * n
    names = env.fault_class_names
    mirrored_names = [names[c] for c in aug_obs["fault_class"][n:].tolist()]
    assert mirrored_names == [mirror_pattern_name(names[c]) for c in obs["fault_class"].tolist()]
    assert torch.equal(aug_obs["expert"][n:], obs["expert"])
    torch.testing.assert_close(aug_obs[RECORD_VEL_KEY][n:], obs[RECORD_VEL_KEY] * torch.tensor(VECTOR))
    torch.testing.assert_close(aug_act[n:, 0], -actions[:, 1])  # FL hip <- -FR hip
