"""Velocity commands (vx, vy, wz) in the base frame and their fixed in-episode schedule (reference.md §4).

Schedule, keyed on the episode step t (steps since reset, the value passed to ``update``):
new command at reset; resample at each step of ``resample_steps`` (550, 800); zero for
``stand_steps[0] <= t < stand_steps[1]`` (700..799). A fixed share of envs, chosen at construction,
is commanded to stand for the whole run (reference: 500 of 10240).
"""

from __future__ import annotations


import torch

from faultloco.config import merge_defaults as _merge
from faultloco.envs.inplace import masked_assign
from faultloco.envs.saved_state import load_tensor_state, tensor_state
from faultloco.envs.step_random import StepRandom

_DEFAULTS = {
    "ranges": {"lin_vel_x": [-0.3, 0.3], "lin_vel_y": [-0.25, 0.25], "ang_vel_z": [-0.3, 0.3]},
    "resample_steps": [550, 800],
    "stand_steps": [700, 800],
    "standing_fraction": 500 / 10240,
    "num_standing_envs": None,
    "move_threshold": 0.01,
}


class CommandManager:
    """Samples and schedules per-env velocity commands; ``commands`` [N,3] is updated in place."""

    def __init__(self, cfg: dict | None, num_envs: int, device: torch.device | str,
                 generator: torch.Generator | StepRandom):
        self.cfg = _merge(_DEFAULTS, cfg, "commands")
        self.num_envs = num_envs
        self.device = torch.device(device)
        self.random = StepRandom.wrap(generator, device)
        r = self.cfg["ranges"]
        lows_highs = [r["lin_vel_x"], r["lin_vel_y"], r["ang_vel_z"]]
        self.low = torch.tensor([lh[0] for lh in lows_highs], dtype=torch.float, device=self.device)
        self.high = torch.tensor([lh[1] for lh in lows_highs], dtype=torch.float, device=self.device)
        self.resample_steps = torch.tensor(list(self.cfg["resample_steps"]), dtype=torch.long, device=self.device)
        self.stand_start, self.stand_end = (int(x) for x in self.cfg["stand_steps"])
        self.move_threshold = float(self.cfg["move_threshold"])
        self.sampled = torch.zeros(num_envs, 3, device=self.device)  # last draw, before the stand gates
        self.commands = torch.zeros(num_envs, 3, device=self.device)
        self.should_move = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.standing_env = self._choose_standing_envs()
        self.reset(torch.ones(num_envs, dtype=torch.bool, device=self.device))

    @property
    def command(self) -> torch.Tensor:
        """Alias of ``commands`` [N,3]."""
        return self.commands

    def _choose_standing_envs(self) -> torch.Tensor:
        """Bool [N]: envs always commanded to stand (random ids, fixed for the run)."""
        count = self.cfg["num_standing_envs"]
        if count is None:
            count = round(float(self.cfg["standing_fraction"]) * self.num_envs)
        count = min(max(int(count), 0), self.num_envs)
        ids = torch.randperm(self.num_envs, device=self.device, generator=self.random.generator)[:count]
        standing = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        standing[ids] = True
        return standing

    def _sample(self) -> torch.Tensor:
        """A fresh command for every env, U(low, high) per component."""
        u = self.random.rand(self.num_envs, 3)
        return self.low + (self.high - self.low) * u

    def _publish(self, standing: torch.Tensor, envs: torch.Tensor | None = None) -> None:
        """commands = sampled, zeroed where standing, for ``envs`` (all if None); should_move from its norm."""
        zero = standing | self.standing_env
        fresh = torch.where(zero[:, None], torch.zeros_like(self.sampled), self.sampled)
        self.commands.copy_(fresh if envs is None else torch.where(envs[:, None], fresh, self.commands))
        self.should_move.copy_(self.commands.norm(dim=1) > self.move_threshold)

    def reset(self, mask: torch.Tensor) -> None:
        """New command for the masked envs (episode start); the others keep theirs, stand window included (the
        env resets a mask every step, so touching unmasked envs here would undo the window)."""
        mask = mask.to(self.device)
        masked_assign(self.sampled, mask[:, None], self._sample())
        self._publish(torch.zeros_like(mask), envs=mask)

    def update(self, episode_length: torch.Tensor) -> torch.Tensor:
        """Advance the schedule at episode step t [N]; returns ``commands``."""
        t = episode_length.to(self.device)
        due = (t[:, None] == self.resample_steps).any(dim=1)
        masked_assign(self.sampled, due[:, None], self._sample())
        self._publish((t >= self.stand_start) & (t < self.stand_end))
        return self.commands

    _STATE = ("sampled", "commands", "standing_env")

    def get_state(self) -> dict[str, torch.Tensor]:
        """Command state, for exact resume."""
        return tensor_state(self, self._STATE)

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore get_state() output."""
        load_tensor_state(self, self._STATE, state)
        self.should_move.copy_(self.commands.norm(dim=1) > self.move_threshold)
