"""MirroredPolicy: which robots it runs in the mirror, what it feeds the policy, what it returns."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from faultloco.eval.mirror import MirroredPolicy, PolicyClassView, extend_fault_set, policy_class_names
from faultloco.envs.symmetry import ObservationMirror

CLASSES = ["no_fail", "LF", "LH", "LH+RH", "RF", "RH"]
JOINT_POS = slice(9, 21)  # critic: base_lin_vel (3), then the oldest frame's base_ang_vel, gravity, joint_pos_rel


class _Probe:
    """A stand-in policy: its classifier is sure of class 1 ('LF') where the base moves to +y, unsure elsewhere;
    its action is the observation's joint-position slice, so a mirrored input is visible in the output."""

    classifier = object()

    def __init__(self):
        self.seen = []

    def fault_logits(self, obs):
        vy = obs["policy"][:, 1]
        logits = torch.zeros(vy.shape[0], 4)
        logits[:, 1] = 10.0 * vy.clamp(min=0)
        return logits

    def __call__(self, obs):
        self.seen.append(obs)
        return obs["critic"][:, JOINT_POS].clone()


@pytest.fixture()
def env6(rough_env):
    return SimpleNamespace(fault_class_names=CLASSES, observations=rough_env.observations, device="cpu")


def _obs(rough_env, classes, vy):
    obs = rough_env.get_observations().clone()
    obs["fault_class"] = torch.tensor(classes)
    obs["policy"][:, 1] = torch.tensor(vy)
    obs["critic"][:, 1] = torch.tensor(vy)
    obs["critic"][:, JOINT_POS] = torch.randn(len(classes), 12, generator=torch.Generator().manual_seed(0))
    return obs


def test_label_frame_mirrors_the_classes_the_policy_lacks(env6, rough_env):
    probe = _Probe()
    wrapped = MirroredPolicy(probe, env6, 4, "label")
    obs = _obs(rough_env, [0, 1, 4, 5, 3, 2], [0.1] * 6)
    actions = wrapped(obs)
    rows = torch.tensor([False, False, True, True, False, False])
    assert torch.equal(wrapped.mirrored_rows(obs), rows)
    fed = probe.seen[-1]
    assert fed["fault_class"].tolist() == [0, 1, 1, 2, 3, 2]  # RF -> LF, RH -> LH for the mirrored robots
    mirror = ObservationMirror(env6.observations, [0, 4, 5, 3, 1, 2], "cpu")
    torch.testing.assert_close(fed["policy"][rows], mirror.observations(obs, rows)["policy"][rows])
    assert not torch.allclose(fed["critic"][rows, JOINT_POS], obs["critic"][rows, JOINT_POS])
    # the mirrored robots' actions are mirrored back: every robot receives its own joint positions again
    torch.testing.assert_close(actions, obs["critic"][:, JOINT_POS])
    assert wrapped.frame_counts.tolist() == [4, 2]
    wrapped(obs)  # the same observation again: the frame is decided once, the policy runs again
    assert wrapped.frame_counts.tolist() == [8, 4] and len(probe.seen) == 2


def test_classifier_frame_follows_the_more_confident_frame(env6, rough_env):
    wrapped = MirroredPolicy(_Probe(), env6, 4, "classifier", rule="side")
    calls = []
    inner = wrapped.policy.fault_logits
    wrapped.policy.fault_logits = lambda o: calls.append(1) or inner(o)
    obs = _obs(rough_env, [1, 4, 1, 4, 0, 0], [0.5, -0.5, 0.5, -0.5, 0.0, -0.5])
    assert wrapped.mirrored_rows(obs).tolist() == [False, True, False, True, False, True]
    pred = wrapped.fault_logits(obs).argmax(-1)
    assert pred.tolist()[:4] == [1, 4, 1, 4]  # "LF" seen in the mirror is the robot's RF
    assert wrapped.fault_logits(obs).shape == (6, 6)
    wrapped(obs)
    assert len(calls) == 2  # one classifier pass per frame serves the frame, the logits and the actions


def test_frame_rules_differ_where_the_mirror_is_sure_of_a_side_free_class():
    """An LF robot seen in the mirror looks like an RF robot, which the classifier never saw; if it calls that
    LH+RH with confidence, the confidence rule mirrors the robot, the side rule keeps it as it is; the margin keeps
    a healthy robot from flipping frames on a small difference."""
    from faultloco.eval.mirror import FRAME_RULES

    side = torch.tensor([0.0, 1.0, 1.0, 0.0])  # no_fail, LF, LH, LH+RH
    # an LF robot; an RF robot; a healthy robot whose one-sided share is a little higher in the mirror
    p_raw = torch.tensor([[0.1, 0.8, 0.05, 0.05], [0.1, 0.1, 0.1, 0.7], [0.95, 0.02, 0.01, 0.02]])
    p_mir = torch.tensor([[0.0, 0.02, 0.02, 0.96], [0.1, 0.8, 0.05, 0.05], [0.9, 0.05, 0.03, 0.02]])
    assert FRAME_RULES["confidence"](p_raw, p_mir, side).tolist() == [True, True, False]
    assert FRAME_RULES["side"](p_raw, p_mir, side).tolist() == [False, True, True]
    assert FRAME_RULES["side_margin"](p_raw, p_mir, side).tolist() == [False, True, False]


def test_classifier_frame_needs_a_classifier(env6):
    with pytest.raises(ValueError, match="needs a policy with a fault classifier"):
        MirroredPolicy(SimpleNamespace(classifier=None), env6, 4, "classifier")
    with pytest.raises(ValueError, match="mirror frame must be one of"):
        MirroredPolicy(_Probe(), env6, 4, "both")
    with pytest.raises(ValueError, match="mirror rule must be one of"):
        MirroredPolicy(_Probe(), env6, 4, "classifier", rule="vote")


def test_extend_fault_set_appends_after_the_policy_classes():
    cfg = {"faults": {"set": "paper", "onset": {"mode": "reset"}}}
    classes = policy_class_names(cfg)
    assert classes == CLASSES[:4]
    out, added = extend_fault_set(cfg, classes, ["RH", "LF", "RF", "RH"])
    assert added == ["RH", "RF"] and cfg["faults"]["set"] == "paper"
    assert [e["pattern"] for e in out["faults"]["set"]] == CLASSES[:4] + ["RH", "RF"]
    assert [e["weight"] for e in out["faults"]["set"]][4:] == [0.0, 0.0]
    with pytest.raises(ValueError, match="nor is its mirror image 'LF\\+RF'"):
        extend_fault_set(cfg, classes, ["LF+RF"])
    onset = {"faults": {"set": ["LF", "LH"], "onset": {"mode": "random", "probability": 0.5}}}
    assert policy_class_names(onset) == ["LF", "LH", "no_fail"]
    assert [e["pattern"] for e in extend_fault_set(onset, ["LF", "LH", "no_fail"], ["RF"])[0]["faults"]["set"]] == [
        "LF", "LH", "no_fail", "RF"]


def test_policy_class_view_hides_the_added_classes(env6):
    env6.fault_class_experts = [0, 1, 2, 3, 1, 2]
    env6.fault_class_failed_joints = [[], [0], [2], [2, 3], [1], [3]]
    env6.num_envs = 6
    view = PolicyClassView(env6, 4)
    assert view.fault_class_names == CLASSES[:4] and view.num_fault_classes == 4
    assert view.fault_class_experts == [0, 1, 2, 3] and view.num_envs == 6
