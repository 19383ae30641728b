"""Per-fault-class episode statistics of faultloco-train: returns, survival, velocity-tracking error."""

import math
from types import SimpleNamespace

import torch

from faultloco.cli.episode_stats import EpisodeReturnsByClass


class ScriptedEnv:
    """Two envs of classes 0 and 1; each step's reward, done, time-out and velocity error are given."""

    num_envs, num_actions, max_episode_length, device, cfg = 2, 1, 100, torch.device("cpu"), {}
    fault_class_names = ["no_fail", "LF"]

    def __init__(self, script):
        self.script = list(script)
        self.faults = SimpleNamespace(pattern=torch.tensor([0, 1]))
        self.commands = SimpleNamespace(command=torch.zeros(2, 3))
        self.state = SimpleNamespace(base_lin_vel_b=torch.zeros(2, 3), base_ang_vel_b=torch.zeros(2, 3))

    def step(self, actions):
        reward, done, time_out, vel_x = self.script.pop(0)
        self.state.base_lin_vel_b = torch.tensor([[vel_x[0], 0.0, 0.0], [vel_x[1], 0.0, 0.0]])
        extras = {"time_outs": torch.tensor(time_out)}
        return None, torch.tensor(reward), torch.tensor(done).long(), extras


def test_survival_and_tracking_error_per_class():
    script = [
        ([1.0, 2.0], [False, False], [False, False], [0.3, 0.1]),
        ([1.0, 2.0], [False, True], [False, False], [0.4, 9.0]),   # LF env falls (its post-reset state ignored)
        ([1.0, 2.0], [True, False], [True, False], [9.0, 0.2]),    # no_fail env reaches its time-out
    ]
    stats = EpisodeReturnsByClass(ScriptedEnv(script))
    for _ in script:
        stats.step(torch.zeros(2, 1))
    finished = stats.pop_finished()
    assert finished == {"no_fail": [3.0], "LF": [4.0]}
    assert stats.survival() == {"no_fail": 1.0, "LF": 0.0}
    rms = stats.vel_rms()
    assert math.isclose(rms["no_fail"], math.sqrt((0.3**2 + 0.4**2) / 2), rel_tol=1e-6)
    assert math.isclose(rms["LF"], 0.1, rel_tol=1e-6)
    assert stats.mean_returns() == {"no_fail": 3.0, "LF": 4.0}
    # the LF env's next episode started from zero: one more step of error 0.2 is all it has
    assert stats._err_steps.tolist() == [0.0, 1.0] and math.isclose(float(stats._err_sq[1]), 0.04, rel_tol=1e-6)
