"""A thin VecEnv wrapper that bins finished episodes' returns by their fault class, for per-mode progress.

The env resets done envs inside ``step()``, so the class of an ending episode must be read *before* the step
(``faults.pattern``: the episode's pattern, also before a mid-episode onset). Per step everything stays on the
device (a clone and a few element-wise ops, no host sync); ``pop_finished()`` moves the step records to the host
once per iteration.
"""

from __future__ import annotations

from collections import deque

import torch
from rsl_rl.env import VecEnv


class EpisodeReturnsByClass(VecEnv):
    """Forwards everything to ``env``; additionally records (class, return) of every finished episode."""

    def __init__(self, env: VecEnv, window: int = 100) -> None:
        self.env = env
        self.num_envs, self.num_actions, self.device = env.num_envs, env.num_actions, env.device
        self.max_episode_length = env.max_episode_length
        self.cfg = env.cfg
        self.class_names = list(env.fault_class_names)
        self._returns = torch.zeros(env.num_envs, device=env.device)
        self._steps: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.window = {name: deque(maxlen=window) for name in self.class_names}

    # -- VecEnv --------------------------------------------------------------------------------------------
    @property
    def unwrapped(self) -> VecEnv:
        return getattr(self.env, "unwrapped", self.env)

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:  # rsl-rl assigns it (init_at_random_ep_len)
        self.env.episode_length_buf = value

    def get_observations(self):
        return self.env.get_observations()

    def step(self, actions: torch.Tensor):
        cls = self.env.faults.pattern.clone()
        obs, rewards, dones, extras = self.env.step(actions)
        self._returns += rewards
        done = dones.bool()
        self._steps.append((done, self._returns.clone(), cls))
        self._returns.masked_fill_(done, 0.0)
        return obs, rewards, dones, extras

    def __getattr__(self, name: str):
        # only called for attributes not found on the wrapper: get_state, faults, fault_class_names, ...
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    # -- statistics ----------------------------------------------------------------------------------------
    def pop_finished(self) -> dict[str, list[float]]:
        """Returns of the episodes finished since the last call, by class name (one host transfer)."""
        out: dict[str, list[float]] = {name: [] for name in self.class_names}
        if not self._steps:
            return out
        done = torch.stack([s[0] for s in self._steps]).cpu()
        ret = torch.stack([s[1] for s in self._steps]).cpu()
        cls = torch.stack([s[2] for s in self._steps]).cpu()
        self._steps.clear()
        for c, r in zip(cls[done].tolist(), ret[done].tolist()):
            out[self.class_names[c]].append(r)
        for name, values in out.items():
            self.window[name].extend(values)
        return out

    def mean_returns(self) -> dict[str, float | None]:
        """Mean return of the last ``window`` finished episodes per class (None before the first one)."""
        return {k: (sum(v) / len(v) if v else None) for k, v in self.window.items()}
