"""Velocity command sampling and schedule (faultloco/envs/commands.py)."""

import pytest
import torch

from faultloco.envs.commands import CommandManager


def make(n=4096, seed=0, **cfg):
    return CommandManager(cfg, n, "cpu", torch.Generator().manual_seed(seed))


def test_ranges():
    cm = make(num_standing_envs=0)
    c = cm.commands
    limits = torch.tensor([0.3, 0.25, 0.3])
    assert torch.all(c.abs() <= limits)
    assert torch.all(c.abs().amax(dim=0) > 0.95 * limits)  # the range is used
    assert torch.all(c.mean(dim=0).abs() < 0.02)


def test_custom_ranges():
    cm = make(num_standing_envs=0, ranges={"lin_vel_x": [0.5, 1.0]})
    assert torch.all((cm.commands[:, 0] >= 0.5) & (cm.commands[:, 0] <= 1.0))
    assert torch.all(cm.commands[:, 1].abs() <= 0.25)


def test_schedule_steps():
    n = 256
    cm = make(n, num_standing_envs=0)
    history = []
    for t in range(1000):
        history.append(cm.update(torch.full((n,), t)).clone())
    h = torch.stack(history)  # [T, N, 3]
    changed = (h[1:] != h[:-1]).any(dim=2).all(dim=1)  # all envs change at the same steps
    changes = (torch.nonzero(changed).flatten() + 1).tolist()
    assert changes == [550, 700, 800]
    assert torch.all(h[700:800] == 0)
    assert torch.all(h[:550] == h[0])
    assert not torch.equal(h[549], h[550])
    assert torch.all(h[800:] == h[800])
    assert torch.all(h[800].norm(dim=1) > 0)


def test_reset_draws_new_command_for_masked_envs():
    cm = make(100, num_standing_envs=0)
    before = cm.commands.clone()
    mask = torch.arange(100) < 30
    cm.reset(mask)
    assert torch.equal(cm.commands[~mask], before[~mask])
    assert (cm.commands[mask] != before[mask]).all()


def test_standing_envs_always_zero():
    n = 10240
    cm = make(n)
    assert int(cm.standing_env.sum()) == 500
    for t in (0, 1, 549, 550, 700, 800, 999):
        cm.update(torch.full((n,), t))
        assert torch.all(cm.commands[cm.standing_env] == 0)
        assert not cm.should_move[cm.standing_env].any()
    cm.reset(torch.ones(n, dtype=torch.bool))
    assert torch.all(cm.commands[cm.standing_env] == 0)
    assert int(make(200, num_standing_envs=7).standing_env.sum()) == 7


def test_should_move():
    cm = make(4, num_standing_envs=0)
    cm.sampled.copy_(torch.tensor([[0.0, 0.0, 0.0], [0.005, 0.005, 0.005], [0.006, 0.006, 0.006], [0.2, 0.0, 0.0]]))
    cm.update(torch.zeros(4, dtype=torch.long))
    assert cm.should_move.tolist() == [False, False, True, True]  # |cmd| = 0, 0.0087, 0.0104, 0.2
    cm.update(torch.full((4,), 750))
    assert not cm.should_move.any()


def test_unknown_key():
    with pytest.raises(ValueError, match="commands.range"):
        make(range=[1, 2])


def test_state_round_trip_and_determinism():
    a, b = make(64, seed=3), make(64, seed=3)
    assert torch.equal(a.commands, b.commands) and torch.equal(a.standing_env, b.standing_env)
    c = make(64, seed=9)
    c.set_state(a.get_state())
    assert torch.equal(c.commands, a.commands) and torch.equal(c.standing_env, a.standing_env)
    assert torch.equal(c.should_move, a.should_move)


def test_reset_of_other_envs_keeps_the_stand_window():
    """The env resets a mask every step; envs outside it must keep their zero command in [700, 800)."""
    n = 64
    cm = make(n, num_standing_envs=0)
    cm.update(torch.full((n,), 750))
    assert torch.all(cm.commands == 0) and not cm.should_move.any()
    mask = torch.arange(n) < 8
    cm.reset(mask)
    assert torch.all(cm.commands[~mask] == 0) and not cm.should_move[~mask].any()
    assert torch.all(cm.commands[mask].norm(dim=1) > 0) and cm.should_move[mask].all()
