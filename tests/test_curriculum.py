"""Terrain curriculum (faultloco/envs/curriculum.py)."""

import math

import pytest
import torch

from faultloco.envs.curriculum import TerrainCurriculum


def make(n=8, rows=10, cols=20, seed=0, **cfg):
    return TerrainCurriculum(cfg, n, rows, cols, "cpu", torch.Generator().manual_seed(seed), tile_size=8.0)


def zeros(n):
    return torch.zeros(n, dtype=torch.long)


def test_columns_even_split_and_initial_levels():
    tc = make(n=4000)
    assert tc.cols.tolist()[:200] == [0] * 200 and tc.cols.tolist()[-200:] == [19] * 200
    assert torch.equal(torch.bincount(tc.cols), torch.full((20,), 200))
    assert tc.levels.min() == 0 and tc.levels.max() == 5
    assert len(tc.levels.unique()) == 6
    tc = make(n=4000, max_init_level=None)
    assert tc.levels.max() == 9


def test_promote_and_demote():
    tc = make(n=4, mode="game")
    tc.levels.copy_(torch.tensor([3, 3, 3, 0]))
    distance = torch.tensor([4.5, 2.0, 0.5, 0.1])
    speed = torch.tensor([0.3, 0.3, 0.3, 0.3])  # demote below 0.5 * 0.3 * 20 = 3 m
    out = tc.update(torch.ones(4, dtype=torch.bool), distance, speed, 20.0, zeros(4))
    assert out.tolist() == [4, 2, 2, 0]  # promoted, demoted, demoted, floor at 0


def test_demote_uses_command_and_episode_length():
    tc = make(n=3)
    tc.levels.copy_(torch.tensor([3, 3, 3]))
    distance = torch.tensor([1.0, 1.0, 1.0])
    speed = torch.tensor([0.0, 0.3, 0.3])
    time = torch.tensor([20.0, 20.0, 5.0])  # required 0, 3, 0.75 m
    assert tc.update(torch.ones(3, dtype=torch.bool), distance, speed, time, zeros(3)).tolist() == [3, 2, 3]


def test_only_masked_envs_change():
    tc = make(n=4)
    tc.levels.copy_(torch.tensor([3, 3, 3, 3]))
    mask = torch.tensor([True, False, True, False])
    tc.update(mask, torch.full((4,), 5.0), torch.zeros(4), 20.0, zeros(4))
    assert tc.levels.tolist() == [4, 3, 4, 3]


def test_caps_per_expert_and_redraw_beyond_top():
    tc = make(n=3000, seed=1)
    tc.levels.copy_(torch.tensor([9, 4, 1]).repeat(1000))
    expert = torch.tensor([0, 1, 3]).repeat(1000)
    tc.update(torch.ones(3000, dtype=torch.bool), torch.full((3000,), 10.0), torch.zeros(3000), 20.0, expert)
    lv = tc.levels.view(1000, 3)
    assert lv[:, 0].max() == 9 and lv[:, 0].min() == 0 and len(lv[:, 0].unique()) == 10
    assert lv[:, 1].max() == 4 and len(lv[:, 1].unique()) == 5
    assert set(lv[:, 2].tolist()) == {0, 1}


def test_stay_at_top():
    tc = make(n=3, beyond_top="stay")
    tc.levels.copy_(torch.tensor([9, 4, 1]))
    tc.update(torch.ones(3, dtype=torch.bool), torch.full((3,), 10.0), torch.zeros(3), 20.0, torch.tensor([0, 2, 3]))
    assert tc.levels.tolist() == [9, 4, 1]


def test_new_fault_with_lower_cap_pulls_level_down():
    tc = make(n=200, beyond_top="stay")
    tc.levels.fill_(7)
    tc.update(torch.ones(200, dtype=torch.bool), torch.full((200,), 2.0), torch.zeros(200), 20.0, torch.full((200,), 3))
    assert torch.all(tc.levels == 1)


def test_random_capped_reproduces_reference():
    tc = make(n=6000, mode="random_capped", seed=2)
    expert = torch.tensor([0, 1, 2, 3]).repeat(1500)
    tc.update(torch.ones(6000, dtype=torch.bool), torch.zeros(6000), torch.zeros(6000), 20.0, expert)
    lv = tc.levels.view(1500, 4)
    for e, cap in enumerate([9, 4, 4, 1]):
        counts = torch.bincount(lv[:, e], minlength=cap + 1).float()
        assert lv[:, e].max() == cap and len(counts) == cap + 1
        assert torch.all((counts / 1500 - 1 / (cap + 1)).abs() < 0.05)
    caps = {name: 1 for name in ["healthy", "front_leg", "rear_leg", "rear_pair"]}
    moe = make(n=500, mode="random_capped", level_caps=caps)
    moe.update(torch.ones(500, dtype=torch.bool), torch.zeros(500), torch.zeros(500), 20.0, torch.arange(500) % 4)
    assert set(moe.levels.tolist()) == {0, 1}


def test_pattern_caps_override_expert_caps():
    tc = make(n=2, beyond_top="stay", pattern_caps={"FL_calf": 7})
    tc.bind_fault_classes(["no_fail", "LF", "LF_calf"])
    tc.levels.copy_(torch.tensor([9, 9]))
    tc.update(torch.ones(2, dtype=torch.bool), torch.full((2,), 10.0), torch.zeros(2), 20.0,
              torch.tensor([1, 1]), fault_class=torch.tensor([1, 2]))
    assert tc.levels.tolist() == [4, 7]


def test_reset_levels_respects_caps():
    tc = make(n=1000, max_init_level=5)
    tc.reset_levels(torch.ones(1000, dtype=torch.bool), torch.tensor([0, 3]).repeat(500))
    assert tc.levels.view(500, 2)[:, 0].max() == 5
    assert tc.levels.view(500, 2)[:, 1].max() == 1


def test_fixed_mode_and_mean_level():
    tc = make(n=4, mode="fixed")
    tc.levels.copy_(torch.tensor([2, 2, 4, 4]))
    tc.update(torch.ones(4, dtype=torch.bool), torch.full((4,), 10.0), torch.zeros(4), 20.0, zeros(4))
    assert tc.levels.tolist() == [2, 2, 4, 4]
    assert tc.mean_level.dim() == 0 and float(tc.mean_level) == 3.0


def test_state_round_trip():
    a, b = make(n=64, seed=1), make(n=64, seed=2)
    a.update(torch.ones(64, dtype=torch.bool), torch.rand(64) * 8, torch.rand(64), 20.0, torch.arange(64) % 4)
    b.set_state(a.get_state())
    assert torch.equal(a.levels, b.levels) and torch.equal(a.cols, b.cols)


def test_bad_config():
    with pytest.raises(ValueError, match="curriculum.mode"):
        make(mode="ladder")
    with pytest.raises(ValueError, match="unknown experts"):
        make(level_caps={"three_legs": 3})
    with pytest.raises(ValueError, match="unknown key curriculum.caps"):
        make(caps={})


def test_tracking_paths_follow_the_commanded_twist():
    tc = make(n=2, mode="tracking")
    tc.start_paths(torch.ones(2, dtype=torch.bool), torch.tensor([0.0, math.pi / 2]))
    command = torch.tensor([[0.3, 0.0, 0.3], [0.2, 0.0, 0.0]])
    for _ in range(500):  # 10 s at 50 Hz
        tc.advance_paths(command, 0.02)
    # a circle of radius v / w = 1 m turned by 3 rad: chord 2 r sin(1.5); straight ahead along +y: 2 m
    assert tc.path_length[0].item() == pytest.approx(2 * math.sin(1.5), rel=1e-2)
    assert tc.path_xy[1].tolist() == pytest.approx([0.0, 2.0], abs=1e-4)
    tc.start_paths(torch.tensor([True, False]), torch.zeros(2))
    assert tc.path_length[0] == 0.0 and tc.path_length[1] > 1.9


def test_tracking_promotes_good_trackers_and_demotes_short_or_fallen_episodes():
    tc = make(n=5, mode="tracking")
    tc.levels.copy_(torch.full((5,), 3))
    tc.path_xy.copy_(torch.tensor([[2.0, 0.0], [2.0, 0.0], [2.0, 0.0], [0.5, 0.0], [2.0, 0.0]]))
    distance = torch.tensor([1.9, 1.2, 0.8, 0.5, 1.9])  # promote at >= 1.6 m, demote below 1.0 m
    time_out = torch.tensor([True, True, True, True, False])
    out = tc.update(torch.ones(5, dtype=torch.bool), distance, torch.zeros(5), 20.0, zeros(5), time_out=time_out)
    # tracked; in between; too short; path under min_path_for_promotion (kept); terminated (a fall)
    assert out.tolist() == [4, 3, 2, 3, 2]


def test_tracking_needs_time_outs_and_other_modes_ignore_paths():
    tc = make(n=2, mode="tracking")
    with pytest.raises(ValueError, match="time_out"):
        tc.update(torch.ones(2, dtype=torch.bool), torch.zeros(2), torch.zeros(2), 20.0, zeros(2))
    game = make(n=2, mode="game")
    game.advance_paths(torch.ones(2, 3), 0.02)
    assert game.path_length.abs().sum() == 0.0


def test_perfect_tracker_is_never_demoted_by_tracking_but_often_by_game():
    import importlib.util
    from pathlib import Path

    script = Path(__file__).parents[1] / "results" / "scripts" / "curriculum_tracker.py"
    spec = importlib.util.spec_from_file_location("curriculum_tracker", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    report = module.main(["--episodes", "2000"])
    assert report["tracking"]["demoted"] == 0.0 and report["tracking"]["promoted"] > 0.5
    assert report["game"]["demoted"] > 0.3  # go2_rough's commands curve the path: the tile rule misjudges it


def test_env_integrates_the_commanded_path_in_tracking_mode(rough_env):
    env, tc = rough_env, rough_env.curriculum
    saved = tc.cfg["mode"]
    tc.cfg["mode"] = "tracking"  # advance_paths reads the mode at every step (eager on CPU)
    try:
        env.reset()
        assert tc.path_length.abs().max() == 0.0
        xy, yaw = torch.zeros(env.num_envs, 2), tc.path_yaw.clone()
        for _ in range(5):
            c = env.commands.command.clone()
            xy += torch.stack((torch.cos(yaw) * c[:, 0] - torch.sin(yaw) * c[:, 1],
                               torch.sin(yaw) * c[:, 0] + torch.cos(yaw) * c[:, 1]), dim=-1) * env.step_dt
            yaw += c[:, 2] * env.step_dt
            env.step(torch.zeros(env.num_envs, env.num_actions))
        kept = env.episode_length == 5  # envs that did not reset in between
        assert kept.any()
        torch.testing.assert_close(tc.path_xy[kept], xy[kept], atol=1e-5, rtol=1e-4)
    finally:
        tc.cfg["mode"] = saved
        env.reset()


def test_env_judges_an_early_fall_against_the_full_episode_length(rough_env, monkeypatch):
    """legged_gym's and IsaacLab's rule: demote below 0.5 x |cmd| x the episode length (20 s), whenever the episode
    ended, so a robot that falls after a few steps is demoted rather than spared by its short episode."""
    env, seen = rough_env, []
    update = env.curriculum.update

    def recording_update(mask, distance, speed, episode_length_s, *args, **kwargs):
        seen.append(episode_length_s)
        return update(mask, distance, speed, episode_length_s, *args, **kwargs)

    monkeypatch.setattr(env.curriculum, "update", recording_update)
    env.step(torch.zeros(env.num_envs, env.num_actions))
    env.reset(env_ids=[0])  # one step into its episode
    assert seen and float(seen[-1]) == pytest.approx(env.max_episode_length * env.step_dt) == pytest.approx(20.0)


def test_verdicts_change_nothing_and_judge_by_either_rule():
    tc = make(n=3, mode="tracking")
    tc.levels.copy_(torch.tensor([0, 3, 9]))
    tc.path_xy.copy_(torch.tensor([[2.0, 0.0]] * 3))
    state = tc.random.generator.get_state()
    distance, speed, time_out = torch.tensor([0.1, 1.9, 5.0]), torch.full((3,), 0.3), torch.ones(3, dtype=torch.bool)
    assert tc.verdicts(distance, speed, 20.0, time_out).tolist() == [-1, 1, 1]  # a demotion at level 0 counts too
    assert tc.verdicts(distance, speed, 20.0, time_out, mode="game").tolist() == [-1, -1, 1]  # 3 m needed, 4 m up
    assert tc.levels.tolist() == [0, 3, 9] and torch.equal(tc.random.generator.get_state(), state)
    with pytest.raises(ValueError, match="no promote/demote rule"):
        tc.verdicts(distance, speed, 20.0, time_out, mode="random_capped")


def test_release_task_keeps_every_fault_on_levels_0_and_1():
    from faultloco.config import load_named

    cfg = load_named("task", "go2_rough_release")["curriculum"]
    assert cfg["mode"] == "random_capped"
    tc = make(n=2000, seed=3, **cfg)
    assert set(tc.levels.tolist()) == {0, 1}
    expert = torch.arange(2000) % 4
    for _ in range(3):
        tc.update(torch.ones(2000, dtype=torch.bool), torch.full((2000,), 9.0), torch.zeros(2000), 20.0, expert)
        for e in range(4):
            assert set(tc.levels[expert == e].tolist()) == {0, 1}
