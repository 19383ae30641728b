"""The Go2 MJCF and the index bookkeeping of faultloco.envs.robot (classic MuJoCo, CPU)."""

import mujoco
import numpy as np
import pytest
import torch

from faultloco.envs import robot
from faultloco.envs.robot import (
    DEFAULT_JOINT_POS_TYPE_MAJOR,
    JOINT_NAMES_TYPE_MAJOR,
    LEG_MAJOR_FROM_TYPE_MAJOR,
    LEGS,
    TYPE_MAJOR_FROM_LEG_MAJOR,
    RobotIndex,
    load_go2_spec,
)


def _model_on_plane() -> mujoco.MjModel:
    spec = load_go2_spec()
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05])
    return spec.compile()


@pytest.fixture(scope="module")
def model():
    return _model_on_plane()


def test_compiles_and_mass(model):
    assert (model.nq, model.nv, model.nu) == (19, 18, 12)
    assert model.body_subtreemass[model.body("base").id] == pytest.approx(15.206408, abs=1e-6)
    assert model.body("base").mass[0] == pytest.approx(6.921)
    for leg in LEGS:
        assert model.body(f"{leg}_foot").mass[0] == 0.0  # massless welded foot body
    assert model.opt.timestep == pytest.approx(0.005)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL


def test_order_constants():
    lm = torch.arange(12)
    tm = lm[TYPE_MAJOR_FROM_LEG_MAJOR]
    assert tm.tolist() == [0, 3, 6, 9, 1, 4, 7, 10, 2, 5, 8, 11]
    assert torch.equal(tm[LEG_MAJOR_FROM_TYPE_MAJOR], lm)
    assert JOINT_NAMES_TYPE_MAJOR[:4] == ("FL_hip_joint", "FR_hip_joint", "RL_hip_joint", "RR_hip_joint")
    assert JOINT_NAMES_TYPE_MAJOR[-1] == "RR_calf_joint"
    assert DEFAULT_JOINT_POS_TYPE_MAJOR.tolist() == pytest.approx([0.0] * 4 + [0.9] * 4 + [-1.8] * 4)
    assert robot.TORQUE_LIMITS_TYPE_MAJOR.tolist() == pytest.approx([23.7] * 8 + [45.43] * 4)
    assert robot.VELOCITY_LIMITS_TYPE_MAJOR.tolist() == pytest.approx([30.1] * 8 + [15.7] * 4)


def test_actuators_and_joints(model):
    idx = RobotIndex.from_model(model)
    # actuators in MuJoCo are leg-major and match the qpos order
    assert [model.actuator(i).name for i in range(12)] == [f"{l}_{t}" for l in LEGS for t in robot.JOINT_TYPES]
    assert np.array_equal(model.actuator_trnid[:, 0], np.arange(1, 13))
    assert np.array_equal(idx.actuator_ids, TYPE_MAJOR_FROM_LEG_MAJOR.numpy())
    assert np.array_equal(idx.qpos_adr, 7 + TYPE_MAJOR_FROM_LEG_MAJOR.numpy())
    assert np.array_equal(idx.qvel_adr, 6 + TYPE_MAJOR_FROM_LEG_MAJOR.numpy())
    assert (idx.free_qpos_adr, idx.free_qvel_adr) == (0, 0)
    ctrl = model.actuator_ctrlrange[idx.actuator_ids]
    assert np.allclose(ctrl[:, 1], robot.TORQUE_LIMITS_TYPE_MAJOR.numpy()) and np.allclose(ctrl[:, 0], -ctrl[:, 1])
    assert np.all(model.actuator_ctrllimited == 1) and np.all(model.actuator_gear[:, 0] == 1)
    rng = model.jnt_range[idx.joint_ids]
    assert np.allclose(rng[0:4], [-1.0472, 1.0472])
    assert np.allclose(rng[4:6], [-1.5708, 3.4907])
    assert np.allclose(rng[6:8], [-0.5236, 4.5379])  # rear thighs
    assert np.allclose(rng[8:12], [-2.7227, -0.83776])
    assert np.all(model.jnt_limited[idx.joint_ids] == 1)
    # identified joint physics, e.g. FL calf and RR hip (reference.md §1)
    fl_calf = idx.qvel_adr[8]
    assert model.dof_armature[fl_calf] == pytest.approx(0.037326)
    assert model.dof_frictionloss[fl_calf] == pytest.approx(0.99288)
    assert model.dof_damping[fl_calf] == pytest.approx(0.23435)
    rr_hip = idx.qvel_adr[3]
    assert model.dof_armature[rr_hip] == pytest.approx(0.021125)
    assert model.dof_frictionloss[rr_hip] == pytest.approx(0.27570)
    assert model.dof_damping[rr_hip] == pytest.approx(0.29486)


def test_bodies_sites_sensors(model):
    idx = RobotIndex.from_model(model)
    for leg, foot_body, calf, site, geom in zip(
        LEGS, idx.foot_body_ids, idx.calf_body_ids, idx.foot_site_ids, idx.foot_geom_ids
    ):
        assert model.body_parentid[foot_body] == calf
        assert model.body_jntnum[foot_body] == 0
        assert np.allclose(model.body_pos[foot_body], [-0.002, 0, -0.213])
        assert model.site_bodyid[site] == foot_body and np.allclose(model.site_pos[site], 0)
        assert model.geom_bodyid[geom] == foot_body
        assert model.geom_size[geom, 0] == pytest.approx(0.0175)
        assert model.geom_priority[geom] == 1 and model.geom_condim[geom] == 3
        assert np.allclose(model.geom_friction[geom], [1.0, 0.02, 0.01])
    assert len(idx.collision_geom_ids) == 23
    # every collider outranks the terrain (priority 0), so contacts take its own (drawn) friction
    colliders = idx.collision_geom_ids
    assert np.all(model.geom_priority[colliders] == 1) and np.all(model.geom_condim[colliders] == 3)
    assert np.all(model.geom_conaffinity[idx.collision_geom_ids] == 0)  # no self-collision
    assert np.allclose(model.site_pos[idx.imu_site_id], [-0.02557, 0, 0.04232])
    assert model.sensor("imu_acc").type == mujoco.mjtSensor.mjSENS_ACCELEROMETER
    assert model.sensor("imu_gyro").type == mujoco.mjtSensor.mjSENS_GYRO
    assert {idx.imu_acc_adr, idx.imu_gyro_adr} == {0, 3}
    assert len(idx.body_contact_ids) == 13
    key = model.key(idx.home_key_id)
    assert key.qpos[2] == pytest.approx(0.30)
    assert np.allclose(key.qpos[7:], np.tile([0, 0.9, -1.8], 4)) and np.allclose(key.ctrl, 0)


def _stand(kp: float, kd: float, failed_leg: int | None = None, seconds: float = 2.0):
    """PD in Python at the default pose, torque to ctrl every 5 ms step; returns (model, data)."""
    m = _model_on_plane()
    d = mujoco.MjData(m)
    idx = RobotIndex.from_model(m)
    mujoco.mj_resetDataKeyframe(m, d, idx.home_key_id)
    q0 = DEFAULT_JOINT_POS_TYPE_MAJOR.double().numpy()
    mask = np.ones(12)
    if failed_leg is not None:
        mask[[failed_leg, 4 + failed_leg, 8 + failed_leg]] = 0.0
    for _ in range(int(round(seconds / m.opt.timestep))):
        tau = kp * (q0 - d.qpos[idx.qpos_adr]) - kd * d.qvel[idx.qvel_adr]
        d.ctrl[idx.actuator_ids] = tau * mask
        mujoco.mj_step(m, d)
    return m, d, idx


def _roll_pitch(q):
    w, x, y, z = q
    return np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)), np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))


@pytest.fixture(scope="module")
def stiff():
    return _stand(80.0, 2.0)


def test_stands_with_stiff_pd(stiff):
    m, d, idx = stiff
    assert d.qpos[2] == pytest.approx(0.25, abs=0.03)
    roll, pitch = _roll_pitch(d.qpos[3:7])
    assert abs(roll) < 0.05 and abs(pitch) < 0.05
    assert np.abs(d.qvel).max() < 0.05  # settled
    # feet carry the weight, through the foot bodies (not the calves)
    fz = d.cfrc_ext[idx.foot_body_ids, 5]
    assert np.all(fz > 20) and fz.sum() == pytest.approx(15.206408 * 9.81, rel=0.05)
    assert np.allclose(d.cfrc_ext[idx.calf_body_ids], 0)
    # the foot spheres rest on the floor with a few mm of penetration at most
    foot_z = d.site_xpos[idx.foot_site_ids, 2]
    assert np.all(np.abs(foot_z - robot.FOOT_RADIUS) < 0.005)


def test_soft_pd_sags(stiff):
    z_stiff = stiff[1].qpos[2]
    _, d, _ = _stand(20.0, 1.5)
    assert 0.10 < d.qpos[2] < z_stiff - 0.04


def test_failed_leg_tilts(stiff):
    _, d_ok, idx = stiff
    _, d, _ = _stand(80.0, 2.0, failed_leg=0)  # FL limp
    roll, pitch = _roll_pitch(d.qpos[3:7])
    assert max(abs(roll), abs(pitch)) > 0.15
    assert d.qpos[2] < d_ok.qpos[2] - 0.03
    # the limp FL knee folds to its limit
    assert d.qpos[idx.qpos_adr[8]] < -2.6
