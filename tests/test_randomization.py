"""Domain randomisation samplers (faultloco/envs/randomization.py)."""

import pytest
import torch

from faultloco.envs.randomization import DomainRandomizer, preset

N = 4000
NOMINAL = {
    "friction": 0.8,
    "body_mass": torch.tensor([6.921, 0.678, 1.152, 0.241]),
    "base_body_index": 0,
    "base_com": torch.tensor([0.02, 0.0, -0.005]),
    "joint_frictionloss": torch.linspace(0.2, 1.0, 12),
    "joint_damping": torch.linspace(0.2, 0.5, 12),
    "joint_armature": torch.linspace(0.017, 0.038, 12),
    "kp": torch.full((12,), 20.0),
    "kd": torch.full((12,), 1.5),
    "torque_delay": 1,
}


def make(cfg=None, n=N, seed=0):
    return DomainRandomizer(cfg, n, "cpu", torch.Generator().manual_seed(seed), NOMINAL)


def in_range(x, lo, hi, spread=0.9):
    """All within [lo, hi] and covering most of it."""
    return bool(torch.all((x >= lo) & (x <= hi))) and float(x.max() - x.min()) > spread * (hi - lo)


def test_ranges_respected():
    v = make().values()
    assert in_range(v["body_friction"], 0.2, 1.25)
    assert torch.equal(v["foot_friction"], v["body_friction"][:, None].expand(N, 4))
    base = v["body_mass"][:, 0]
    assert in_range(base, (6.921 - 5) * 0.9, (6.921 + 5) * 1.1, spread=0.8)
    ratio = v["body_mass"][:, 1:] / NOMINAL["body_mass"][1:]
    assert in_range(ratio, 0.9 - 1e-6, 1.1 + 1e-6)
    assert torch.allclose(v["body_inertia_scale"], v["body_mass"] / NOMINAL["body_mass"])
    assert in_range(v["base_com_offset"], -0.03, 0.03)
    assert torch.allclose(v["base_com"], NOMINAL["base_com"] + v["base_com_offset"])
    for key, nom in (("joint_frictionloss", "joint_frictionloss"), ("joint_damping", "joint_damping"),
                     ("joint_armature", "joint_armature"), ("kp", "kp"), ("kd", "kd")):
        assert in_range(v[key] / NOMINAL[nom], 0.8 - 1e-6, 1.2 + 1e-6), key
    assert in_range(v["kp_scale"], 0.8, 1.2) and torch.allclose(v["kp"], 20.0 * v["kp_scale"])
    assert set(v["torque_delay"].tolist()) == {0, 1, 2}
    assert in_range(v["ext_force_b"], -5, 5) and in_range(v["ext_torque_b"], -5, 5)


def test_per_foot_friction():
    v = make({"friction": {"per": "foot"}}).values()
    assert in_range(v["foot_friction"], 0.2, 1.25)
    assert (v["foot_friction"][:, 0] != v["foot_friction"][:, 1]).all()


def test_off_switches_give_nominal_values():
    r = make(preset("eval"))
    for values in (r.values(), r.sample_reset(torch.ones(N, dtype=torch.bool))):
        assert torch.all(values["body_friction"] == 0.8) and torch.all(values["foot_friction"] == 0.8)
        assert torch.allclose(values["body_mass"], NOMINAL["body_mass"].expand(N, 4))
        assert torch.all(values["body_inertia_scale"] == 1)
        assert torch.allclose(values["base_com"], NOMINAL["base_com"].expand(N, 3))
        for key in ("joint_frictionloss", "joint_damping", "joint_armature", "kp", "kd"):
            assert torch.equal(values[key], NOMINAL[key].expand(N, 12)), key
        assert torch.all(values["torque_delay"] == 1)
        assert torch.all(values["ext_force_b"] == 0) and torch.all(values["ext_torque_b"] == 0)
    a = torch.randn(N, 12)
    assert torch.equal(r.action_noise(a), a)
    due, delta = r.push_due(10.0**6)
    assert not due.any() and torch.all(delta == 0)
    # the master switch does the same
    v = make({"enabled": False}).values()
    assert torch.all(v["kp_scale"] == 1) and torch.all(v["body_friction"] == 0.8)


def test_single_switch_off():
    v = make({"kp": {"enabled": False}}).values()
    assert torch.all(v["kp"] == 20.0)
    assert not torch.all(v["kd"] == 1.5)


def test_startup_terms_stay_and_reset_terms_redraw():
    r = make(n=100)
    before = {k: t.clone() for k, t in r.values().items()}
    mask = torch.arange(100) < 50
    after = r.sample_reset(mask)
    for key in ("body_friction", "body_mass", "base_com_offset"):  # startup mode
        assert torch.equal(after[key], before[key]), key
    for key in ("kp", "joint_damping", "ext_force_b"):  # reset mode, masked envs only
        assert torch.equal(after[key][~mask], before[key][~mask]), key
        assert (after[key][mask] != before[key][mask]).any(dim=-1).all(), key
    r2 = make({"friction": {"mode": "reset"}}, n=100)
    f0 = r2.values()["body_friction"].clone()
    assert (r2.sample_reset(mask)["body_friction"][mask] != f0[mask]).all()


def test_reset_values_are_the_full_values_without_the_startup_fields():
    """values(include_startup=False), what the env's per-step resets read: every field of values() except the
    masses, inertia scales and COM, which only the startup writes into the model; the same tensors' values."""
    r = make(n=100)
    r.redraw_reset(torch.arange(100) < 30)
    full, reset = r.values(), r.values(include_startup=False)
    assert set(full) - set(reset) == {"body_mass", "body_inertia_scale", "base_com"}
    assert all(torch.equal(reset[k], full[k]) for k in reset)


def test_packed_reset_draws_keep_each_terms_own_range():
    """The reset-mode uniform terms are drawn into one buffer whose column views the draws are: each draw still
    spans its own range (distinct ranges here, so a misplaced column shows), and only the masked envs move."""
    r = make({"kp": {"scale": [0.5, 0.6]}, "kd": {"scale": [2.0, 3.0]},
              "external_wrench": {"force": [10.0, 20.0], "torque": [-3.0, -2.0]},
              "base_mass": {"mode": "reset", "add": [7.0, 8.0]}}, n=500)
    ranges = {"kp_scale": (0.5, 0.6), "kd_scale": (2.0, 3.0), "ext_force_b": (10.0, 20.0),
              "ext_torque_b": (-3.0, -2.0), "base_mass_add": (7.0, 8.0), "joint_damping_scale": (0.8, 1.2)}
    base = r.draws["kp_scale"]._base if r.draws["kp_scale"]._base is not None else r.draws["kp_scale"]
    for key, (lo, hi) in ranges.items():
        assert r.draws[key]._base is base, f"{key} is not a view of the packed buffer"
        assert in_range(r.draws[key], lo, hi, spread=0.8), key
    before = {k: r.draws[k].clone() for k in ranges}
    mask = torch.arange(500) % 3 == 0
    r.redraw_reset(mask)
    for key in ranges:
        assert torch.equal(r.draws[key][~mask], before[key][~mask]), key
        assert not torch.equal(r.draws[key][mask], before[key][mask]), key
        assert in_range(r.draws[key], *ranges[key], spread=0.8), key


def test_push_timer_fires_at_the_right_steps():
    n, dt = 500, 0.02
    r = make(n=n)
    first = r.push_time_left_s.clone()
    assert torch.all((first >= 10) & (first <= 15))
    fired = torch.full((n,), -1, dtype=torch.long)
    count = torch.zeros(n, dtype=torch.long)
    for t in range(1, 1001):
        due, delta = r.push_due(dt)
        assert torch.all(delta[~due] == 0)
        assert torch.all(delta[due].abs() <= 0.5) and (delta[due] != 0).all()
        fired = torch.where(due & (fired < 0), t, fired)
        count += due.long()
    # the first step whose accumulated time reaches the push time (float32 countdown, as the env's)
    left = first[:, None] - torch.arange(1, 1001, dtype=torch.float32)[None] * dt
    expect = (left < 1e-3).long().argmax(dim=1) + 1
    assert (fired - expect).abs().max() <= 1
    assert torch.all((count >= 1) & (count <= 2))  # 20 s, 10-15 s interval


def test_push_timer_runs_across_resets():
    """IsaacLab's interval events count down whatever the episodes do: a reset does not restart the timer, so a
    push can come early in an episode."""
    r = make(n=2)
    r.push_time_left_s.copy_(torch.tensor([0.01, 3.0]))
    r.sample_reset(torch.tensor([True, True]))
    assert r.push_time_left_s.tolist() == pytest.approx([0.01, 3.0])
    due, _ = r.push_due(0.02)
    assert due.tolist() == [True, False] and 10 <= r.push_time_left_s[0] <= 15
    assert r.push_time_left_s[1] == pytest.approx(2.98)


def test_an_older_state_reads_its_push_time_as_time_left():
    a = make(n=4)
    state = a.get_state()
    state["next_push_s"] = state.pop("push_time_left_s") + 1.0
    b = make(n=4, seed=9)
    b.set_state(state)
    torch.testing.assert_close(b.push_time_left_s, a.push_time_left_s + 1.0)


def test_action_noise_bias_per_episode():
    r = make(n=20000)
    a = torch.zeros(20000, 12)
    x = r.action_noise(a)
    assert abs(float(x.std()) - (0.05**2 + 0.015**2) ** 0.5) < 0.002
    assert abs(float(r.action_bias.std()) - 0.015) < 0.001
    bias = r.action_bias.clone()
    mask = torch.arange(20000) < 10000
    r.sample_reset(mask)
    assert torch.equal(r.action_bias[~mask], bias[~mask]) and not torch.equal(r.action_bias[mask], bias[mask])


def test_determinism_and_state_round_trip():
    a, b = make(n=64, seed=4), make(n=64, seed=4)
    va, vb = a.values(), b.values()
    assert all(torch.equal(va[k], vb[k]) for k in va)
    c = make(n=64, seed=5)
    c.set_state(a.get_state())
    vc = c.values()
    assert all(torch.equal(va[k], vc[k]) for k in va)
    assert torch.equal(c.push_time_left_s, a.push_time_left_s) and torch.equal(c.action_bias, a.action_bias)


def test_bad_config_and_nominal():
    with pytest.raises(ValueError, match="randomization.friction.rnge"):
        make({"friction": {"rnge": [0, 1]}})
    with pytest.raises(ValueError, match="mode"):
        make({"kp": {"mode": "interval"}})
    with pytest.raises(ValueError, match="nominal"):
        DomainRandomizer({}, 2, "cpu", torch.Generator(), {"geom_friction": torch.ones(3)})
    with pytest.raises(ValueError):
        preset("sim2real")


def test_without_nominal_tensors_gives_scales():
    r = DomainRandomizer({}, 8, "cpu", torch.Generator().manual_seed(0))
    v = r.values()
    assert v["kp_scale"].shape == (8, 12) and "kp" not in v and "body_mass" not in v
