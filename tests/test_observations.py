"""Observation groups: layouts against docs/observations.md, history order, noise and bias, labels, config errors."""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import pytest
import torch
import yaml

from faultloco.envs import observations as O
from faultloco.envs.math import terrain_pitch
from faultloco.envs.observations import ObservationManager, height_scan_points, pose_scan_points
from faultloco.envs.state import StepState

ROOT = Path(__file__).resolve().parents[1]


def obs_cfg(rough: bool = True) -> dict:
    cfg = yaml.safe_load((ROOT / "configs/tasks/observations.yaml").read_text())["observations"]
    cfg["height_scan"]["enabled"] = rough
    return cfg


def manager(n: int = 2, rough: bool = True, cfg: dict | None = None, **kw) -> ObservationManager:
    return ObservationManager(cfg or obs_cfg(rough), n, "cpu", num_experts=4, **kw)


def state_for(m: ObservationManager, n: int = 2) -> StepState:
    return StepState.zeros(n, height_scan_dim=m.height_scan_dim)


def varied_state(m: ObservationManager, n: int = 2, seed: int = 1) -> StepState:
    """A state whose float fields are all distinct random values (so misplaced slices show)."""
    g = torch.Generator().manual_seed(seed)
    s = state_for(m, n)
    for name, t in s.tensor_fields().items():
        if t.is_floating_point() and name != "default_joint_pos":
            t.copy_(torch.rand(t.shape, generator=g))
    return s


# ---------------------------------------------------------------- layouts vs docs


def doc_tables() -> dict[tuple[str, str], tuple[int, list[tuple[str, int, int]]]]:
    """{(group, 'flat' | 'rough adds'): (dim in heading, rows)} parsed from docs/observations.md."""
    text = (ROOT / "docs/observations.md").read_text()
    tables = {}
    for part in re.split(r"^### ", text, flags=re.M)[1:]:
        head = re.match(r"`(\w+)` — (flat|rough adds) \((\d+)\)", part)
        if not head:
            continue
        rows = [(t, int(a), int(b)) for t, a, b in re.findall(r"^\| `([^`]+)` \| (\d+) \| (\d+) \|", part, re.M)]
        tables[(head[1], head[2])] = (int(head[3]), rows)
    return tables


@pytest.mark.parametrize("group", ["policy", "estimator", "critic"])
def test_layout_matches_docs(group):
    tables = doc_tables()
    flat, rough = manager(rough=False), manager(rough=True)
    flat_dim, flat_rows = tables[(group, "flat")]
    rough_dim, extra_rows = tables[(group, "rough adds")]
    assert flat.group_layout(group) == flat_rows
    assert rough.group_layout(group) == flat_rows + extra_rows
    assert (flat.dims[group], rough.dims[group]) == (flat_dim, rough_dim)


def test_group_dims():
    flat, rough = manager(rough=False), manager(rough=True)
    groups = ("policy", "estimator", "critic")
    assert [flat.dims[k] for k in groups] == [216, 240, 286]
    assert [rough.dims[k] for k in groups] == [385, 240, 455]
    td = rough.compute(state_for(rough))
    assert td["policy"].shape == (2, 385) and td["critic"].shape == (2, 455) and td["estimator"].shape == (2, 240)
    assert flat.height_scan_dim == 0 and rough.height_scan_dim == 169


def test_layout_slices_hold_their_terms():
    m = manager(noise_enabled=False)
    s = varied_state(m)
    td = m.compute(s)
    clean = {name: fn(s, **m._params.get(name, {})) for name, fn in O.OBS_TERMS.items()}
    for group in ("policy", "estimator", "critic"):
        for label, a, b in m.group_layout(group):
            # right after construction every history slot holds the current frame
            torch.testing.assert_close(td[group][:, a:b], clean[label.split("[")[0]], msg=f"{group}:{label}")


# ---------------------------------------------------------------- history


def test_history_is_oldest_first_and_filled_at_reset():
    m = manager(noise_enabled=False)
    s = state_for(m)
    layout = {t: (a, b) for t, a, b in m.group_layout("policy")}
    lags = [f"base_ang_vel[t-{k}]" for k in (4, 3, 2, 1)] + ["base_ang_vel[t]"]

    def slots(td, env):
        return [td["policy"][env, layout[k][0]].item() for k in lags]

    for step in range(1, 7):
        s.base_ang_vel_b[:, 0] = float(step)
        td = m.compute(s)
    assert slots(td, 0) == [2.0, 3.0, 4.0, 5.0, 6.0]
    m.reset(torch.tensor([True, False]))
    s.base_ang_vel_b[:, 0] = 7.0
    td = m.compute(s)
    assert slots(td, 0) == [7.0] * 5  # refilled with the first frame of the new episode
    assert slots(td, 1) == [3.0, 4.0, 5.0, 6.0, 7.0]
    s.base_ang_vel_b[:, 0] = 8.0
    assert slots(m.compute(s), 0) == [7.0, 7.0, 7.0, 7.0, 8.0]


def test_groups_sharing_a_history_block_see_what_each_would_see_alone():
    """The policy's and the critic's proprioceptive history is one buffer, pushed once per step: each group still
    gets exactly what a manager of that group alone gives, across steps and a reset."""
    cfg = obs_cfg()
    full = manager(cfg=cfg, noise_enabled=False)
    assert full.groups["policy"].blocks[1].buffer is full.groups["critic"].blocks[1].buffer
    alone = {g: manager(cfg={**cfg, "groups": {g: cfg["groups"][g]}}, noise_enabled=False)
             for g in ("policy", "critic")}
    for step in range(7):
        if step == 4:
            for m in (full, *alone.values()):
                m.reset(torch.tensor([True, False]))
        s = varied_state(full, seed=step)
        td = full.compute(s)
        for g, m in alone.items():
            torch.testing.assert_close(td[g], m.compute(s)[g], rtol=0, atol=0)


def test_first_compute_fills_history_with_current_frame():
    m = manager(noise_enabled=False)
    s = state_for(m)
    s.projected_gravity_b[:] = torch.tensor([0.0, 0.0, -1.0])
    td = m.compute(s)
    grav = [a for t, a, _ in m.group_layout("estimator") if t.startswith("projected_gravity")]
    assert all(td["estimator"][0, a + 2].item() == -1.0 for a in grav)


# ---------------------------------------------------------------- noise


def test_noise_only_on_noisy_groups():
    quiet = manager(noise_enabled=False)
    m = manager()
    s = varied_state(m)
    clean, noisy = quiet.compute(s), m.compute(s)
    for g in ("critic", "base_lin_vel", "fault_class", "expert", "joint_health", "fault_onehot"):
        torch.testing.assert_close(noisy[g], clean[g])
    for g in ("policy", "estimator"):
        assert (noisy[g] - clean[g]).abs().max() > 1e-3


def test_noise_off_gives_policy_equal_to_clean_critic_prefix():
    m = manager(noise_enabled=False)
    s = varied_state(m)
    td = m.compute(s)
    torch.testing.assert_close(td["policy"][:, :216], td["critic"][:, :216])
    m.noise_enabled = True
    assert not torch.allclose(m.compute(s)["policy"][:, :216], td["critic"][:, :216])


def test_noise_std_per_term_and_zero_on_joint_health():
    n = 8000
    m = manager(n)
    s = state_for(m, n)
    a, b = m.compute(s)["policy"], m.compute(s)["policy"]
    diff_std = ((a - b) / math.sqrt(2.0)).std(0)  # the bias cancels: pure white noise per component
    layout = dict((t, (lo, hi)) for t, lo, hi in m.group_layout("policy"))
    for term, std in [("joint_vel[t-4]", 0.10), ("joint_vel[t]", 0.10), ("base_lin_vel", 0.05), ("commands", 0.01)]:
        lo, hi = layout[term]
        assert diff_std[lo:hi].mean().item() == pytest.approx(std, rel=0.05), term
    critic = m.compute(s)["critic"]
    lo, hi = dict((t, (x, y)) for t, x, y in m.group_layout("critic"))["joint_health"]
    assert (critic[:, lo:hi] == 1.0).all()


def bias_only_cfg() -> dict:
    cfg = obs_cfg(rough=False)
    cfg["noise"] = {"base_ang_vel": {"std": 0.0, "bias_std": 0.5}, "joint_vel": {"std": 0.0, "bias_std": 0.5}}
    return cfg


def test_bias_constant_within_episode_and_redrawn_at_reset():
    m = manager(3, cfg=bias_only_cfg())
    s = state_for(m, 3)
    first = m.compute(s)["policy"].clone()
    for _ in range(3):
        torch.testing.assert_close(m.compute(s)["policy"], first)
    m.reset(torch.tensor([True, False, False]))
    after = m.compute(s)["policy"]
    assert not torch.allclose(after[0], first[0])
    torch.testing.assert_close(after[1:], first[1:])


def test_bias_same_in_every_history_slot_and_only_on_its_terms():
    m = manager(1, cfg=bias_only_cfg())
    td = m.compute(state_for(m, 1))
    layout = m.group_layout("policy")
    ang = [td["policy"][0, a:b] for t, a, b in layout if t.startswith("base_ang_vel")]
    assert all(torch.equal(x, ang[0]) for x in ang) and ang[0].abs().sum() > 0
    grav = [td["policy"][0, a:b] for t, a, b in layout if t.startswith("projected_gravity")]
    assert all(torch.equal(x, torch.tensor([0.0, 0.0, -1.0])) for x in grav)


def test_noise_is_reproducible_from_the_generator():
    outs = []
    for _ in range(2):
        m = manager(generator=torch.Generator().manual_seed(123))
        s = state_for(m)
        outs.append(torch.cat([m.compute(s)["policy"] for _ in range(3)]))
    torch.testing.assert_close(outs[0], outs[1])


# ---------------------------------------------------------------- labels and terms


def test_label_groups_dtypes_and_shapes():
    m = manager(3)
    s = state_for(m, 3)
    s.expert[:] = torch.tensor([0, 2, 3])
    s.fault_class[:] = torch.tensor([1, 0, 5])
    s.base_lin_vel_b[:] = 0.3
    td = m.compute(s)
    assert td["expert"].dtype == torch.int64 and td["expert"].shape == (3,)
    assert td["fault_class"].dtype == torch.int64 and td["fault_class"].tolist() == [1, 0, 5]
    assert td["fault_onehot"].dtype == torch.float32
    assert td["fault_onehot"].tolist() == [[1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    assert td["base_lin_vel"].shape == (3, 3) and td["joint_health"].shape == (3, 12)
    s.base_lin_vel_b[:] = 9.0  # labels do not alias the state
    assert td["base_lin_vel"][0, 0].item() == pytest.approx(0.3)
    assert td.batch_size == torch.Size([3])


def test_scan_grids():
    hs = height_scan_points()
    assert hs.shape == (169, 2)
    torch.testing.assert_close(hs[:2], torch.tensor([[-0.6, -0.6], [-0.5, -0.6]]))  # x fastest
    torch.testing.assert_close(hs[-1], torch.tensor([0.6, 0.6]))
    ps = pose_scan_points()
    assert ps.shape == (16, 2)
    torch.testing.assert_close(ps[:4, 0], torch.tensor([-0.3, -0.1, 0.1, 0.3]))  # back to front
    assert torch.allclose(ps[:4, 1], torch.tensor(-0.3))


def test_height_scan_values():
    m = manager(1)
    s = state_for(m, 1)
    s.base_pos_w[0, 2] = 0.5
    s.height_scan_h[0, 0] = -2.0  # far below: clip +1
    s.height_scan_h[0, 1] = float("nan")
    s.height_scan_h[0, 2] = float("-inf")  # bottomless: +1
    s.height_scan_h[0, 3] = 0.3  # 0.5 - 0.3 - 0.5 = -0.3
    out = O.height_scan(s)
    assert out[0, :5].tolist() == pytest.approx([1.0, 0.0, 1.0, -0.3, 0.0])


def test_privileged_terms():
    s = StepState.zeros(1)
    s.pose_scan_h[0] = torch.tensor([0.0, 0.0, 0.04, 0.04] * 4)
    s.base_pos_w[0, 2] = 0.5
    assert O.base_height_error(s).item() == pytest.approx(abs(0.30 + 0.02 - 0.5))
    assert O.terrain_pitch(s).item() == pytest.approx(terrain_pitch(s.pose_scan_h).item())
    assert O.terrain_pitch(s).item() == pytest.approx(-math.atan(0.1))
    s.foot_air_time[0] = torch.tensor([0.5, 2.0, 0.1, 0.1])
    s.leg_ok[0, 2] = False
    assert O.foot_air_time(s).tolist() == [[0.5, 1.0, 0.0, pytest.approx(0.1)]]
    s.foot_terrain_h[0] = 0.1
    s.foot_pos_w[0, :, 2] = 0.2
    assert O.foot_height_error(s)[0].tolist() == pytest.approx([0.05, 0.05, 0.0, 0.05])


# ---------------------------------------------------------------- config errors


def mutate(fn) -> dict:
    cfg = copy.deepcopy(obs_cfg())
    fn(cfg)
    return cfg


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda c: c["groups"]["policy"]["blocks"][0]["terms"].append("base_lin_vell"), "base_lin_vell"),
        (lambda c: c["groups"]["policy"]["blocks"][0].update(histroy=3), "histroy"),
        (lambda c: c["groups"]["policy"].update(noisy=True), "noisy"),
        (lambda c: c.update(extra=1), "extra"),
        (lambda c: c["noise"].update(no_term={"std": 1.0}), "no_term"),
        (lambda c: c["noise"]["joint_vel"].update(sigma=1.0), "sigma"),
        (lambda c: c["params"].update(height_scan={"ofset": 0.5}), "ofset"),
        (lambda c: c["height_scan"].update(res=0.1), "res"),
        (lambda c: c["groups"].update(bad={"label": "nothing"}), "nothing"),
        (lambda c: c["groups"]["policy"]["blocks"][1].update(history=0), "history"),
    ],
)
def test_bad_config_raises_naming_it(edit, needle):
    with pytest.raises(ValueError, match=needle):
        manager(cfg=mutate(edit))
