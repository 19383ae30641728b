"""MuJoCo sim-to-sim (faultloco.deploy): schedules, actuator, observation parity with the training env, and an
end-to-end run of an exported (untrained) MoE policy with a mid-run fault, video and metrics."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

from faultloco.deploy.actuator import PDDCMotor  # noqa: E402
from faultloco.deploy.obs import ObservationBuilder, scan_grid  # noqa: E402
from faultloco.deploy.policy import OnnxPolicy, PolicyOutput  # noqa: E402
from faultloco.deploy.schedule import CommandSchedule, FaultSchedule, load_script, parse_commands, parse_faults  # noqa: E402
from faultloco.deploy.sim2sim import Deployment, main  # noqa: E402
from faultloco.deploy.world import build_world  # noqa: E402
from faultloco.envs import make_env  # noqa: E402
from faultloco.envs.faults import get_pattern  # noqa: E402
from faultloco.envs.observations import height_scan_points  # noqa: E402
from faultloco.paths import config_file  # noqa: E402

CLEAN = {
    "randomization.enabled": False,
    "observations.groups.policy.noise": False,
    "observations.groups.estimator.noise": False,
}


def make_env_cfg() -> dict:
    """The go2_flat task config (the numbers the deployment reads)."""
    from faultloco.envs import make_task_cfg

    return make_task_cfg("go2_flat")


class ZeroPolicy:
    """Stands in for an ONNX policy: always the default pose (action 0)."""

    policy_dim, estimator_dim, proprio_dim, is_mlp = 216, 240, 216, False

    def __call__(self, pol, est, override=-1):  # noqa: ANN001, ANN204
        return PolicyOutput(np.zeros(12), None, None, None)


# ------------------------------------------------------------------ schedules and actuator
def test_schedules_parse_hold_and_script(tmp_path) -> None:  # noqa: ANN001
    f = parse_faults("0:no_fail,3:LF,7:no_fail")
    assert [f.at(t) for t in (0.0, 2.99, 3.0, 6.5, 7.0, 99.0)] == ["no_fail", "no_fail", "LF", "LF", "no_fail", "no_fail"]
    assert f.mask_at(4.0).tolist() == list(get_pattern("LF").mask) and f.mask_at(4.0).sum() == 3
    assert parse_faults("2:RL+RR").at(0.0) == "no_fail" and parse_faults("2:RL+RR").at(2.0) == "LH+RH"  # alias
    c = parse_commands("0:0.3,0,0;5:0,0,0.3")
    assert c.at(4.9) == (0.3, 0.0, 0.0) and c.at(5.0) == (0.0, 0.0, 0.3)
    with pytest.raises(ValueError):
        parse_commands("1:0.3,0")
    with pytest.raises(ValueError):
        parse_faults("1:not_a_pattern")
    script = tmp_path / "s.yaml"
    script.write_text(yaml.safe_dump({"commands": [{"t": 1, "cmd": [0.2, 0.1, 0]}], "faults": [{"t": 2, "pattern": "RH"}]}))
    cmds, faults = load_script(script)
    assert cmds.at(0.5) == (0.0, 0.0, 0.0) and cmds.at(1.5) == (0.2, 0.1, 0.0) and faults.at(2.5) == "RH"


def test_actuator_pd_dc_clip_fault_and_delay() -> None:
    m = PDDCMotor(kp=20.0, kd=1.5)
    q, qd, target = np.zeros(12), np.zeros(12), np.full(12, 0.1)
    assert np.allclose(m(target, q, qd), 2.0)  # 20 * 0.1
    big = m(np.full(12, 10.0), q, qd)
    assert np.allclose(big, m.effort_limit)  # capped at 23.7 / 45.43
    fast = m(np.full(12, 10.0), q, m.velocity_limit.copy())  # at v_max no more torque in the direction of motion
    assert np.allclose(fast, 0.0)
    braking = m(np.full(12, -10.0), q, m.velocity_limit.copy())  # braking against the motion keeps the full limit
    assert np.allclose(braking, -m.effort_limit)
    m.set_failed(np.array(get_pattern("LF").mask))
    out = m(target, q, np.ones(12))
    assert np.all(out[np.array(get_pattern("LF").mask)] == 0.0) and np.all(out[~np.array(get_pattern("LF").mask)] != 0)
    d = PDDCMotor(delay_steps=2)
    outs = [d(np.full(12, x), q, qd)[0] for x in (0.1, 0.2, 0.3, 0.4)]
    assert np.allclose(outs, [2.0, 2.0, 2.0, 4.0])  # two physics steps late; the first torque fills the line
    d.reset()
    assert np.allclose(d(np.full(12, 0.3), q, qd), 6.0)


def test_scan_grid_and_flat_height_scan() -> None:
    assert np.allclose(scan_grid(), height_scan_points().numpy(), atol=1e-6)  # same 13 x 13 order: x fastest, back to front
    world = build_world(make_env_cfg(), 0.002)
    obs = ObservationBuilder(world.model, world.index, height_scan=True, height_fn=world.height_at)
    d = world.data
    d.qpos[2] = 0.30
    mujoco.mj_forward(world.model, d)
    pol, _ = obs.compute(d, np.zeros(3), np.zeros(12))
    assert pol.shape == (385,) and np.allclose(pol[216:], -0.2)  # base 0.30 m over a plane: 0.30 - 0 - 0.5


# ------------------------------------------------------------------ observation parity with training
@pytest.fixture(scope="module")
def clean_env():  # noqa: ANN201
    return make_env("go2_flat", 1, "cpu", **CLEAN)


def test_observations_match_training_env(clean_env) -> None:  # noqa: ANN001
    """Same state -> same vectors. t = 0: exact (history filled with the current frame; spawned in the air, the
    IMU reads ~0 in both). Then policy steps with identical zero actions, the same LF fault and the training
    physics step until training's episode ends (fall, touch-down, collapse on three legs): MuJoCo C and
    MuJoCo-Warp agree closely, so the IMU (which depends on the last physics step) is compared there too."""
    env = clean_env
    env.faults.fix_pattern("LF")  # a zero-torque fault from the first physics step, in both sims
    env.reset()
    world = build_world(env.cfg, 0.005)  # training's physics step for the step-by-step comparison
    cmd = env.commands.command[0].numpy().astype(np.float64)
    fault = env.faults.class_names[int(env.faults.pattern[0])]
    assert fault == "LF" and env.state.joint_health[0].sum() == 9
    dep = Deployment(world, ZeroPolicy(), env.cfg, 0.005, 20.0, 1.5, 0, FaultSchedule([(0.0, fault)]),
                     CommandSchedule([(0.0, cmd)]), "auto", [])
    dep.reset()
    world.data.qpos[:] = env.sim.qpos[0].numpy()
    world.data.qvel[:] = env.sim.qvel[0].numpy()
    mujoco.mj_forward(world.model, world.data)
    obs = env.get_observations()
    worst_pol = worst_imu = worst_est = 0.0
    touched = False
    imu = np.r_[[np.arange(k * 48, k * 48 + 3) for k in range(5)]].ravel()
    not_imu = np.setdiff1d(np.arange(240), imu)
    for k in range(40):
        dep.step()
        pol, est = dep.last_obs
        ref_pol, ref_est = obs["policy"][0].numpy(), obs["estimator"][0].numpy()
        assert pol.shape == ref_pol.shape == (216,) and est.shape == ref_est.shape == (240,)
        if k == 0:
            np.testing.assert_allclose(pol, ref_pol, atol=1e-5)
            np.testing.assert_allclose(est, ref_est, atol=1e-5)
            frames = pol[3:213].reshape(5, 42)
            assert np.all(frames == frames[-1])  # every history slot holds the first frame
            assert np.allclose(pol[213:216], cmd) and np.allclose(pol[3 + 3 : 3 + 6], [0, 0, -1], atol=1e-6)
        worst_pol = max(worst_pol, float(np.abs(pol - ref_pol).max()))
        worst_est = max(worst_est, float(np.abs(est[not_imu] - ref_est[not_imu]).max()))
        worst_imu = max(worst_imu, float(np.abs(est[imu] - ref_est[imu]).max()))
        touched |= world.data.ncon > 0
        obs, _, done, _ = env.step(torch.zeros(1, 12))
        if bool(done[0]):  # the 3-legged robot collapses and training resets it: compare only one episode
            break
    assert k >= 12 and touched  # free fall, touch-down and contact phases were all compared
    assert worst_pol < 1e-3 and worst_est < 1e-3, (worst_pol, worst_est)
    assert worst_imu < 1e-2, worst_imu  # m/s^2, on readings of ~10


# ------------------------------------------------------------------ end to end with an exported MoE
@pytest.fixture(scope="module")
def onnx_policy(tmp_path_factory) -> str:
    from faultloco.runners import FaultLocoRunner

    torch.manual_seed(0)
    env = make_env("go2_flat", 4, "cpu")
    cfg = yaml.safe_load(config_file("agents", "moe_small.yaml").read_text())
    cfg["num_steps_per_env"] = 2
    cfg["logger"] = None
    runner = FaultLocoRunner(env, cfg, log_dir=None)
    return runner.export_policy_to_onnx(str(tmp_path_factory.mktemp("s2s")), "policy.onnx")


def test_run_with_fault_writes_video_and_metrics(onnx_policy, tmp_path) -> None:  # noqa: ANN001
    import imageio.v3 as iio

    video, out = tmp_path / "run.mp4", tmp_path / "metrics.json"
    rc = main(["--backend", "mujoco", "--onnx", onnx_policy, "--duration", "10", "--faults", "0:no_fail,5:LF",
               "--commands", "0:0.3,0,0;6:0,0,0.3", "--video", str(video), "--out", str(out),
               "--width", "320", "--height", "240"])
    assert rc == 0
    assert video.stat().st_size > 10_000
    frames = iio.imread(video)
    assert frames.shape[0] == 301 and frames.shape[1:] == (240, 320, 3) and frames.std() > 5  # 30 fps, not blank
    m = json.loads(out.read_text())
    s, series = m["summary"], m["series"]
    assert m["config"]["sim_dt"] == 0.002 and m["config"]["decimation"] == 10
    assert s["num_steps"] == len(series["t"]) == 500 and np.allclose(np.diff(series["t"]), 0.02)
    assert [e["to"] for e in s["fault_events"]] == ["LF"] and s["fault_events"][0]["t"] == 5.0
    assert [seg["fault"] for seg in s["segments"]] == ["no_fail", "LF"]
    assert all(seg["rms_lin_vel_error"] is not None for seg in s["segments"])
    active = np.array(series["fault_active"])
    assert not active[:250].any() and active[250:].all()
    assert series["command"][299] == [0.3, 0.0, 0.0] and series["command"][300] == [0.0, 0.0, 0.3]
    assert all(p in m["config"]["fault_classes"] for p in series["pred_fault"])
    assert len(series["est_lin_vel"][0]) == 3 and set(series["expert"]) <= {0, 1, 2, 3}
    assert isinstance(s["falls"], int)


def test_expert_override_label_routes_the_scheduled_fault(onnx_policy) -> None:  # noqa: ANN001
    world = build_world(make_env_cfg(), 0.002)
    sched = parse_faults("0:no_fail,0.5:LH+RH")
    dep = Deployment(world, OnnxPolicy(onnx_policy), make_env_cfg(), 0.002, 20.0, 1.5, 0, sched,
                     parse_commands("0:0,0,0"), "label", ["no_fail", "LF", "LH", "LH+RH"])
    dep.reset()
    for _ in range(50):
        dep.step()
    experts = dep.recorder.rows["expert"]
    assert set(experts[:25]) == {0} and set(experts[25:]) == {3}
    # the fault is in the physics too: the rear legs' motors produce no torque
    failed = np.array(get_pattern("LH+RH").mask)
    assert np.all(dep.motor(np.ones(12), np.zeros(12), np.zeros(12))[failed] == 0.0)


def test_mlp_baseline_gets_the_oracle_fault_one_hot(tmp_path) -> None:  # noqa: ANN001
    """An exported MLPModel ([policy, fault one-hot] input) runs too; its one-hot follows the fault schedule."""
    from faultloco.runners import FaultLocoRunner

    env = make_env("go2_flat", 2, "cpu")
    cfg = yaml.safe_load(config_file("agents", "mlp_small.yaml").read_text())
    cfg["logger"] = None
    runner = FaultLocoRunner(env, cfg, log_dir=None)
    path = runner.export_policy_to_onnx(str(tmp_path), "mlp.onnx")
    policy = OnnxPolicy(path)
    assert policy.is_mlp and policy.policy_dim == 220 and policy.proprio_dim == 216
    seen = []
    original = policy.__call__

    class Spy:
        is_mlp, policy_dim, proprio_dim, estimator_dim = True, 220, 216, 0
        num_fault_classes, metadata, has_override = 0, {}, False

        def __call__(self, obs, est=None, override=-1):
            seen.append(obs[216:].copy())
            return original(obs)

    world = build_world(make_env_cfg(), 0.002)
    dep = Deployment(world, Spy(), make_env_cfg(), 0.002, 20.0, 1.5, 0, parse_faults("0:no_fail,0.1:LH+RH"),
                     parse_commands("0:0,0,0"), "auto", ["no_fail", "LF", "LH", "LH+RH"])
    dep.reset()
    for _ in range(10):
        dep.step()
    assert np.array_equal(seen[0], [1, 0, 0, 0]) and np.array_equal(seen[-1], [0, 0, 0, 1])
