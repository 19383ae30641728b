"""Termination terms and manager (faultloco/envs/terminations.py)."""

import math
from types import SimpleNamespace

import pytest
import torch

from faultloco.envs.terminations import TerminationManager, bad_orientation, base_too_low, illegal_contact, time_out

BASE, HIP = 0, {"FL": 1, "FR": 2, "RL": 3, "RR": 4}
THIGH_FL, CALF_RR = 5, 12


def state(contacts, legs_down):
    """One env per (contact bodies, failed legs) case."""
    n = len(contacts)
    body = torch.zeros(n, 13, dtype=torch.bool)
    for i, idx in enumerate(contacts):
        body[i, list(idx)] = True
    leg_ok = torch.ones(n, 4, dtype=torch.bool)
    for i, legs in enumerate(legs_down):
        leg_ok[i, [("FL", "FR", "RL", "RR").index(leg) for leg in legs]] = False
    return SimpleNamespace(
        body_contact=body,
        leg_ok=leg_ok,
        num_legs_down=(~leg_ok).sum(dim=1),
        projected_gravity_b=torch.tensor([[0.0, 0.0, -1.0]]).expand(n, 3),
        base_pos_w=torch.zeros(n, 3),
        pose_scan_h=torch.zeros(n, 16),
    )


def test_illegal_contact_healthy_and_single_leg():
    cases = [
        ((BASE,), ()), ((HIP["RL"],), ()), ((THIGH_FL,), ()), ((CALF_RR,), ()), ((), ()),
        ((BASE,), ("FL",)), ((HIP["FL"],), ("FL",)), ((HIP["RR"],), ("RL",)), ((THIGH_FL,), ("FL",)),
    ]
    s = state([c for c, _ in cases], [d for _, d in cases])
    assert illegal_contact(s).tolist() == [True, True, False, False, False, True, True, True, False]


def test_illegal_contact_rear_pair_only_front_hips():
    cases = [((BASE,), ()), ((HIP["RL"],), ()), ((HIP["RR"], BASE), ()), ((HIP["FL"],), ()), ((HIP["FR"],), ())]
    s = state([c for c, _ in cases], [("RL", "RR")] * len(cases))
    assert illegal_contact(s).tolist() == [False, False, False, True, True]
    assert illegal_contact(s, gated_hips="front").tolist() == [False, False, False, True, True]


def test_illegal_contact_front_pair_gates_on_healthy_hips():
    cases = [((BASE,), ()), ((HIP["FL"],), ()), ((HIP["RL"],), ())]
    s = state([c for c, _ in cases], [("FL", "FR")] * 3)
    assert illegal_contact(s).tolist() == [False, False, True]
    assert illegal_contact(s, gated_hips="front").tolist() == [False, True, False]
    with pytest.raises(ValueError):
        illegal_contact(s, gated_hips="rear")


def test_bad_orientation_and_base_too_low():
    s = state([(), ()], [(), ()])
    tilt = 1.2
    s.projected_gravity_b = torch.tensor([[0.0, 0.0, -1.0], [math.sin(tilt), 0.0, -math.cos(tilt)]])
    assert bad_orientation(s, limit_angle=1.0).tolist() == [False, True]
    s.base_pos_w = torch.tensor([[0.0, 0.0, 0.30], [0.0, 0.0, 0.33]])
    s.pose_scan_h = torch.tensor([[0.0] * 16, [0.30] * 16])
    assert base_too_low(s, min_height=0.1).tolist() == [False, True]
    assert base_too_low(s, min_height=0.1, relative_to_terrain=False).tolist() == [False, False]


def test_manager_defaults_and_flags():
    tm = TerminationManager({})
    assert tm.names == ["illegal_contact"]
    s = state([(BASE,), ()], [(), ()])
    done, flags = tm(s)
    assert done.tolist() == [True, False]
    assert set(flags) == {"illegal_contact"}
    log = tm.log(flags, torch.tensor([True, True]))
    assert int(log["Episode_Termination/illegal_contact"]) == 1


def test_manager_enables_terms_from_config():
    cfg = {"terms": {"bad_orientation": {"enabled": True, "params": {"limit_angle": 0.5}},
                     "illegal_contact": {"enabled": False}}}
    tm = TerminationManager(cfg)
    assert tm.names == ["bad_orientation"]
    s = state([(BASE,)], [()])
    s.projected_gravity_b = torch.tensor([[math.sin(0.6), 0.0, -math.cos(0.6)]])
    done, flags = tm.compute(s)
    assert done.tolist() == [True] and flags["bad_orientation"].tolist() == [True]


def test_unknown_names_and_params():
    with pytest.raises(ValueError, match="unknown termination term 'flipped'"):
        TerminationManager({"terms": {"flipped": {}}})
    with pytest.raises(ValueError, match="limit"):
        TerminationManager({"terms": {"bad_orientation": {"enabled": True, "params": {"limit": 1.0}}}})
    with pytest.raises(ValueError):
        TerminationManager({"term": {}})


def test_time_out_rule():
    assert time_out(torch.tensor([998, 999, 1000]), 1000).tolist() == [False, True, True]
