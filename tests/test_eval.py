"""Evaluation metrics on hand-made rollouts, the exact fault-mode split on the real env, and the violin plot."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from faultloco.eval.metrics import detection_delays, per_env_metrics, summarize_modes
from faultloco.eval.plots import violin_compare
from faultloco.eval.rollout import assign_modes, record_rollout, resolve_modes

H = 0  # healthy class


def test_detection_delay_counts_from_onset_to_a_stable_correct_prediction():
    # env 0: onset at t=3 (class 2); pred correct at 4, wrong at 5, correct from 6 on -> k=3 run starts at 6
    label = np.array([[0, 0, 0, 2, 2, 2, 2, 2, 2, 2]]).T
    pred = np.array([[0, 0, 0, 0, 2, 1, 2, 2, 2, 2]]).T
    done = np.zeros_like(label, dtype=bool)
    assert detection_delays(label, pred, done, H, k=3) == [{"env": 0, "onset_step": 3, "delay": 3}]
    assert detection_delays(label, pred, done, H, k=1) == [{"env": 0, "onset_step": 3, "delay": 1}]
    # never stable for 5 steps before the window ends -> undetected
    assert detection_delays(label, pred, done, H, k=5) == [{"env": 0, "onset_step": 3, "delay": None}]


def test_detection_ignores_reset_faults_and_stops_at_episode_end():
    # env 0: faulty from reset after a done at t=1 (no onset), env 1: onset at t=2, episode ends at t=3
    label = np.array([[0, 0, 1, 1, 1, 1], [0, 0, 3, 3, 0, 0]]).T
    pred = np.array([[0, 0, 1, 1, 1, 1], [0, 0, 0, 3, 3, 3]]).T
    done = np.zeros_like(label, dtype=bool)
    done[1, 0] = True
    done[3, 1] = True
    assert detection_delays(label, pred, done, H, k=2) == [{"env": 1, "onset_step": 2, "delay": None}]


def test_per_env_and_mode_metrics():
    T, N = 4, 3
    reward = np.arange(T * N, dtype=np.float32).reshape(T, N)
    done = np.zeros((T, N), bool)
    time_out = np.zeros((T, N), bool)
    done[1, 0] = True                      # env 0: a fall
    done[2, 1] = time_out[2, 1] = True     # env 1: a time-out
    vel = np.full((T, N), 4.0)
    yaw = np.full((T, N), 1.0)
    vel[1, 0] = 1e6                        # the reset step's state is not counted
    valid = ~done
    label = np.zeros((T, N), int)
    pred = np.array([[0, 0, 0], [0, 1, 0], [1, 1, 0], [0, 1, 0]])
    m = per_env_metrics(reward, done, time_out, vel, yaw, valid, label, pred)
    np.testing.assert_allclose(m["total_reward"], reward.sum(0))
    np.testing.assert_array_equal(m["episodes"], [2, 2, 1])
    np.testing.assert_array_equal(m["survived"], [False, True, True])
    np.testing.assert_allclose(m["vel_rms_xy"], [2.0, 2.0, 2.0])
    np.testing.assert_allclose(m["cls_acc"], [0.75, 0.25, 1.0])
    s = summarize_modes(["A", "B", "A"], m, vel, yaw, valid, step_dt=0.02)
    assert list(s) == ["A", "B"]
    assert s["A"]["num_envs"] == 2 and s["A"]["episodes"] == 3 and s["A"]["failures"] == 1
    assert s["A"]["survival_rate"] == pytest.approx(2 / 3) and s["B"]["survival_rate"] == 1.0
    assert s["A"]["total_reward"]["mean"] == pytest.approx(reward.sum(0)[[0, 2]].mean())
    assert s["A"]["classification_accuracy"] == pytest.approx(0.875)
    assert s["A"]["vel_rms_xy"] == pytest.approx(2.0) and s["A"]["yaw_rms"] == pytest.approx(1.0)


def test_mode_detection_summary():
    m = {"total_reward": np.zeros(2), "mean_step_reward": np.zeros(2), "episodes": np.ones(2, int),
         "failures": np.zeros(2, int), "survived": np.ones(2, bool)}
    z = np.zeros((3, 2))
    events = [{"env": 0, "onset_step": 1, "delay": 4}, {"env": 1, "onset_step": 1, "delay": None},
              {"env": 0, "onset_step": 9, "delay": 2}]
    d = summarize_modes(["LF", "LF"], m, z, z, np.ones((3, 2), bool), 0.02, events)["LF"]["detection"]
    assert d["onsets"] == 3 and d["detected"] == 2 and d["undetected_fraction"] == pytest.approx(1 / 3)
    assert d["median_delay_steps"] == 3.0 and d["mean_delay_s"] == pytest.approx(0.06)


def test_resolve_modes_checks_names_and_the_fault_set():
    names = ["no_fail", "LF", "LH", "LH+RH"]
    assert resolve_modes(None, names) == names
    assert resolve_modes(["fl", "RL+RR", "LF"], names) == ["LF", "LH+RH"]  # aliases, duplicates dropped
    with pytest.raises(ValueError, match="unknown fault pattern"):
        resolve_modes(["LQ"], names)
    with pytest.raises(ValueError, match="not in the policy's fault set"):
        resolve_modes(["RF"], names)


def test_assign_modes_splits_envs_exactly_and_keeps_them_over_resets():
    from faultloco.envs import make_env

    env = make_env("go2_flat", 6, "cpu", **{"faults.resample_on_reset": False, "env.episode_length_s": 0.1})
    modes = assign_modes(env, ["LF", "LH+RH", "no_fail"])
    assert modes == ["LF", "LH+RH", "no_fail"] * 2
    expected = torch.tensor([env.fault_class_names.index(m) for m in modes])
    assert torch.equal(env.faults.pattern.cpu(), expected)
    zero = lambda obs: torch.zeros(env.num_envs, 12)  # noqa: E731
    rec = record_rollout(env, zero, 12, video_envs=[2])  # 5-step episodes: two resets of every env
    assert rec.done.sum(0).min() >= 2 and torch.equal(env.faults.pattern.cpu(), expected)
    assert (rec.label == expected.numpy()[None]).all() and rec.pred is None
    assert rec.qpos[2].shape == (13, env.mjm.nq)


def test_assign_modes_needs_fixed_patterns(flat_env):
    with pytest.raises(ValueError, match="resample_on_reset=false"):
        assign_modes(flat_env, ["LF"])


def test_violin_compare_writes_a_png(tmp_path):
    rng = np.random.default_rng(0)
    groups = {"moe": {"no_fail": rng.normal(size=20), "LF": rng.normal(size=20)},
              "mlp": {"no_fail": rng.normal(size=20), "LF": rng.normal(size=20)}}
    path = violin_compare(groups, tmp_path / "v.png", title="t")
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_custom_env_example_trains_on_its_own_vecenv():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "custom_env_moe.py"
    spec = importlib.util.spec_from_file_location("custom_env_moe", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    acc = mod.main(iterations=3)
    assert 0.0 <= acc <= 1.0
