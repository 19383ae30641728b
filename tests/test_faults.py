"""Fault catalogue, labels, kinds, onset, sampling and state (faultloco/envs/faults.py)."""

import pytest
import torch

from faultloco.envs.faults import (
    CATALOGUE,
    REFERENCE_FAULT_TYPES,
    FaultManager,
    canonical_name,
    get_pattern,
    joint_index,
    load_fault_set,
)

ALL = torch.ones(1, dtype=torch.bool)


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def single(pattern, n=4, **cfg):
    """A manager whose set holds only this pattern (plus what cfg adds)."""
    return FaultManager({"set": [{"pattern": pattern, "weight": 1.0}], **cfg}, n, "cpu", gen())


def expected_mask(pattern_name):
    """Type-major failed-joint mask computed independently of the catalogue code."""
    legs = {"LF": 0, "RF": 1, "LH": 2, "RH": 3}
    types = {"hip": 0, "thigh": 1, "calf": 2}
    mask = torch.zeros(12, dtype=torch.bool)
    if pattern_name == "no_fail":
        return mask
    for part in pattern_name.split("+"):
        leg, _, joints = part.partition("_")
        names = joints.split("_") if joints else list(types)
        for j in names:
            mask[types[j] * 4 + legs[leg]] = True
    return mask


@pytest.mark.parametrize("name", list(CATALOGUE))
def test_zero_torque_masks_exactly_the_named_joints(name):
    fm = single(name)
    want = expected_mask(name).expand(4, 12)
    assert torch.equal(fm.kp_mult == 0, want)
    assert torch.equal(fm.kd_mult == 0, want)
    assert torch.equal(fm.kp_mult[~want], torch.ones(int((~want).sum())))
    assert torch.equal(fm.kd_mult[~want], torch.ones(int((~want).sum())))
    assert torch.equal(fm.torque_mult, torch.ones(4, 12))
    assert torch.equal(fm.joint_health, (~want).float())
    assert not fm.lock_mask.any()


def test_type_major_index():
    assert joint_index("FL", "hip") == 0
    assert joint_index("RR", "hip") == 3
    assert joint_index("FR", "thigh") == 5
    assert joint_index("RL", "calf") == 10


@pytest.mark.parametrize(
    "alias, canon",
    [
        ("FL", "LF"), ("FR", "RF"), ("RL", "LH"), ("RR", "RH"),
        ("RL+RR", "LH+RH"), ("RR+RL", "LH+RH"), ("RH+LH", "LH+RH"), ("FL+FR", "LF+RF"),
        ("FL_hip", "LF_hip"), ("RR_calf", "RH_calf"), ("fl_thigh_calf_failed", "LF_thigh_calf"),
        ("rl_rr_all_failed", "LH+RH"), ("rr_all_failed", "RH"), ("all_fine", "no_fail"), ("LF_all", "LF"),
        ("lh", "LH"),
    ],
)
def test_aliases(alias, canon):
    assert canonical_name(alias) == canon


def test_mirrors_fail_the_mirrored_joints():
    # RF is LF mirrored left-right: same joint types, leg index 1 instead of 0.
    lf, rf = torch.tensor(get_pattern("LF").mask), torch.tensor(get_pattern("RF").mask)
    assert torch.equal(lf.view(3, 4)[:, [1, 0, 3, 2]], rf.view(3, 4))
    lh, rh = torch.tensor(get_pattern("LH").mask), torch.tensor(get_pattern("RH").mask)
    assert torch.equal(lh.view(3, 4)[:, [1, 0, 3, 2]], rh.view(3, 4))
    assert torch.equal(torch.tensor(get_pattern("RL").mask), lh)


@pytest.mark.parametrize(
    "name, expert, legs_down",
    [
        ("no_fail", 0, 0), ("LF", 1, 1), ("RF", 1, 1), ("LH", 2, 1), ("RH", 2, 1), ("LH+RH", 3, 2),
        ("LF+RF", 4, 2), ("LF_calf", 1, 1), ("RH_hip_thigh", 2, 1), ("LH_thigh_calf", 2, 1),
    ],
)
def test_expert_and_legs_down(name, expert, legs_down):
    fm = single(name)
    assert (fm.expert == expert).all()
    assert (fm.num_legs_down == legs_down).all()
    assert get_pattern(name).expert == expert


def test_leg_ok():
    fm = single("LH_calf")
    assert torch.equal(fm.leg_ok[0], torch.tensor([True, True, False, True]))


def test_reference_catalogue_is_complete():
    assert len(REFERENCE_FAULT_TYPES) == 30
    assert len(set(REFERENCE_FAULT_TYPES)) == 30
    assert all(n in CATALOGUE for n in REFERENCE_FAULT_TYPES)
    assert len(load_fault_set("reference30")) == 30


def test_paper_set_labels():
    fm = FaultManager({"set": "paper"}, 64, "cpu", gen())
    assert fm.class_names == ["no_fail", "LF", "LH", "LH+RH"]
    assert fm.num_fault_classes == 4
    assert fm.num_experts == 4
    assert fm.expert_names == ["healthy", "front_leg", "rear_leg", "rear_pair"]
    assert torch.equal(fm.fault_class, fm.pattern)
    assert torch.equal(fm.expert, fm.class_experts[fm.pattern])
    assert fm.class_experts.tolist() == [0, 1, 2, 3]


def test_mirrored_set_has_five_experts():
    fm = FaultManager({"set": "mirrored", "num_experts": 1}, 8, "cpu", gen())
    assert fm.num_experts == 5
    assert fm.num_fault_classes == 7
    assert FaultManager({"set": "single_joint", "num_experts": 4}, 8, "cpu", gen()).num_experts == 4


def test_unknown_pattern_names_the_bad_name_and_valid_ones():
    with pytest.raises(ValueError, match=r"'LF_knee'.*valid patterns: no_fail, LF"):
        FaultManager({"set": [{"pattern": "LF_knee", "weight": 1}]}, 2, "cpu", gen())
    with pytest.raises(ValueError, match="LF\\+RH"):
        canonical_name("LF+RH")


def test_bad_config_errors():
    with pytest.raises(ValueError, match="unknown key faults.kindd"):
        FaultManager({"kindd": "locked"}, 2, "cpu", gen())
    with pytest.raises(ValueError, match="unknown kind"):
        FaultManager({"set": [{"pattern": "LF", "kind": "melted"}]}, 2, "cpu", gen())
    with pytest.raises(ValueError, match="twice"):
        FaultManager({"set": ["LF", "FL"]}, 2, "cpu", gen())
    with pytest.raises(ValueError, match="known sets"):
        FaultManager({"set": "nope"}, 2, "cpu", gen())


def test_locked_fault_brakes_at_onset_position():
    fm = FaultManager({"set": [{"pattern": "LF_calf", "kind": "locked"}]}, 3, "cpu", gen())
    j = joint_index("FL", "calf")
    want = torch.zeros(3, 12, dtype=torch.bool)
    want[:, j] = True
    assert torch.equal(fm.lock_mask, want)
    assert torch.equal(fm.kp_mult == 0, want) and torch.equal(fm.kd_mult == 0, want)
    assert torch.equal(fm.joint_health, (~want).float())
    assert torch.allclose(fm.lock_pos[:, j], torch.full((3,), -1.8))  # default pose at reset
    pose = torch.randn(3, 12)
    fm.reset(torch.ones(3, dtype=torch.bool), joint_pos=pose)
    assert torch.equal(fm.lock_pos, pose)
    kp, kd, target, limit = fm.apply_actuator(
        torch.full((3, 12), 20.0), torch.full((3, 12), 1.5), torch.zeros(3, 12), torch.full((3, 12), 23.7)
    )
    assert torch.all(kp[:, j] == fm.lock_kp) and torch.all(kd[:, j] == fm.lock_kd)
    assert torch.equal(target[:, j], pose[:, j]) and torch.all(limit[:, j] == fm.lock_torque_limit)
    others = ~want
    assert torch.all(kp[others] == 20.0) and torch.all(target[others] == 0) and torch.all(limit[others] == 23.7)


def test_weak_fault_scales_torque_within_range():
    fm = FaultManager(
        {"set": [{"pattern": "LH", "weight": 1.0}], "kind": "weak", "weak": {"range": [0.2, 0.6]}}, 500, "cpu", gen()
    )
    mask = torch.tensor(get_pattern("LH").mask)
    f = fm.torque_mult[:, mask]
    assert torch.all((f >= 0.2) & (f <= 0.6))
    assert torch.all(f == f[:, :1])  # one factor per env and episode
    assert f[:, 0].std() > 0.05  # drawn per env
    assert torch.equal(fm.kp_mult, fm.torque_mult) and torch.equal(fm.kd_mult, fm.torque_mult)
    assert torch.all(fm.torque_mult[:, ~mask] == 1)
    assert not fm.lock_mask.any()
    assert torch.all(fm.joint_health[:, mask] == 0)
    before = fm.weak_factor.clone()
    fm.reset(torch.ones(500, dtype=torch.bool))
    assert not torch.equal(before, fm.weak_factor)


def test_kind_per_entry_overrides_set_kind():
    cfg = {"set": [{"pattern": "LF_hip", "kind": "locked"}, {"pattern": "LH_hip"}], "kind": "weak"}
    fm = FaultManager(cfg, 2, "cpu", gen())
    assert fm.class_kinds == ["locked", "weak"]


def test_random_onset_switches_labels_exactly_at_its_step():
    cfg = {"set": ["no_fail", "LF"], "onset": {"mode": "random", "min_s": 0.1, "max_s": 0.5, "probability": 1.0}}
    n = 64
    fm = FaultManager(cfg, n, "cpu", gen(3), step_dt=0.02)
    fm.fix_pattern("LF")
    fm.reset(torch.ones(n, dtype=torch.bool))
    onset = fm.onset_step.clone()
    assert torch.all((onset >= 5) & (onset <= 25))
    assert len(onset.unique()) > 5
    lf = torch.tensor(get_pattern("LF").mask)
    for t in range(30):
        pose = torch.full((n, 12), float(t))
        newly = fm.step(torch.full((n,), t), pose)
        active = t >= onset
        assert torch.equal(newly, t == onset)
        assert torch.equal(fm.fault_class, torch.where(active, 1, 0))
        assert torch.equal(fm.expert, torch.where(active, 1, 0))
        assert torch.equal(fm.episode_expert, torch.ones(n, dtype=torch.long))
        assert torch.equal(fm.joint_health[:, lf] == 0, active[:, None].expand(n, 3))
        assert torch.equal(fm.kp_mult[:, lf] == 0, active[:, None].expand(n, 3))
    # lock position recorded at the onset step (joint_pos was t there)
    assert torch.equal(fm.lock_pos[:, 0], onset.float())


def test_random_onset_probability_and_healthy_episodes():
    cfg = {"set": "paper", "onset": {"mode": "random", "min_s": 1.0, "max_s": 2.0, "probability": 0.3}}
    fm = FaultManager(cfg, 20000, "cpu", gen(1))
    faulty = fm.pattern != 0
    late = fm.onset_step > 0
    assert not late[~faulty].any()
    share = late[faulty].float().mean().item()
    assert abs(share - 0.3) < 0.02
    assert torch.equal(fm.fault_class[late], torch.zeros(int(late.sum()), dtype=torch.long))
    assert torch.equal(fm.fault_class[~late], fm.pattern[~late])


def test_random_onset_without_no_fail_adds_a_healthy_class():
    cfg = {"set": ["LF", "LH"], "onset": {"mode": "random", "probability": 1.0}}
    fm = FaultManager(cfg, 100, "cpu", gen())
    assert fm.class_names == ["LF", "LH", "no_fail"]
    assert torch.all(fm.pattern < 2)  # weight 0
    assert torch.all(fm.fault_class == 2)  # healthy until onset


def test_sampling_weights_respected():
    cfg = {"set": [{"pattern": "no_fail", "weight": 0.1}, {"pattern": "LF", "weight": 0.2},
                   {"pattern": "LH", "weight": 0.3}, {"pattern": "LH+RH", "weight": 0.4}]}
    fm = FaultManager(cfg, 20000, "cpu", gen(7))
    share = torch.bincount(fm.pattern, minlength=4).float() / 20000
    assert torch.allclose(share, torch.tensor([0.1, 0.2, 0.3, 0.4]), atol=0.02)
    fm.reset(torch.ones(20000, dtype=torch.bool))
    share = torch.bincount(fm.pattern, minlength=4).float() / 20000
    assert torch.allclose(share, torch.tensor([0.1, 0.2, 0.3, 0.4]), atol=0.02)


def test_reset_resamples_only_masked_envs():
    fm = FaultManager({"set": "paper"}, 1000, "cpu", gen())
    before = fm.pattern.clone()
    mask = torch.arange(1000) < 500
    fm.reset(mask)
    assert torch.equal(fm.pattern[~mask], before[~mask])
    assert not torch.equal(fm.pattern[mask], before[mask])


def test_resample_on_reset_false_keeps_the_pattern():
    fm = FaultManager({"set": "paper", "resample_on_reset": False}, 1000, "cpu", gen())
    before = fm.pattern.clone()
    for _ in range(3):
        fm.reset(torch.ones(1000, dtype=torch.bool))
    assert torch.equal(fm.pattern, before)


def test_fix_pattern_for_evaluation():
    fm = FaultManager({"set": "paper"}, 100, "cpu", gen())
    fm.fix_pattern("RL")  # alias of LH
    fm.reset(torch.ones(100, dtype=torch.bool))
    assert torch.all(fm.fault_class == 2)
    with pytest.raises(ValueError, match="not in the active set"):
        fm.fix_pattern("RF")
    fm.fix_pattern(None)
    fm.reset(torch.ones(100, dtype=torch.bool))
    assert len(fm.pattern.unique()) == 4


def test_state_round_trip():
    cfg = {"set": "degraded", "onset": {"mode": "random", "probability": 0.5}}
    a = FaultManager(cfg, 256, "cpu", gen(1))
    a.step(torch.full((256,), 120), torch.randn(256, 12))
    b = FaultManager(cfg, 256, "cpu", gen(2))
    b.set_state(a.get_state())
    for key in ("pattern", "fault_class", "expert", "joint_health", "kp_mult", "torque_mult", "lock_mask", "lock_pos"):
        assert torch.equal(getattr(a, key), getattr(b, key)), key


def test_determinism_for_a_seed():
    cfg = {"set": "degraded", "onset": {"mode": "random"}}
    a, b = FaultManager(cfg, 300, "cpu", gen(5)), FaultManager(cfg, 300, "cpu", gen(5))
    assert torch.equal(a.pattern, b.pattern) and torch.equal(a.onset_step, b.onset_step)
    assert torch.equal(a.weak_factor, b.weak_factor)


def test_outputs_are_updated_in_place():
    fm = FaultManager({"set": "paper"}, 50, "cpu", gen())
    ref = fm.joint_health
    fm.reset(torch.ones(50, dtype=torch.bool))
    assert fm.joint_health is ref


def test_zero_weight_classes_are_never_drawn():
    cfg = {"set": [{"pattern": "no_fail", "weight": 0.0}, {"pattern": "LF", "weight": 1.0},
                   {"pattern": "LH", "weight": 0.0}, {"pattern": "RH", "weight": 1.0}, {"pattern": "RF", "weight": 0}]}
    fm = FaultManager(cfg, 20000, "cpu", gen(11))
    counts = torch.bincount(fm.pattern, minlength=5)
    assert counts[0] == 0 and counts[2] == 0 and counts[4] == 0
    assert abs(int(counts[1]) - 10000) < 400
