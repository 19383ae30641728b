"""A thin VecEnv wrapper that bins finished episodes by their fault class, for per-mode progress: return,
survival (the episode ran to its time-out) and RMS base-velocity tracking error (as ``faultloco-play`` measures it:
commanded minus actual planar base velocity, over the episode's steps before its reset).

The env resets done envs inside ``step()``, so the class of an ending episode must be read *before* the step
(``faults.pattern``: the episode's pattern, also before a mid-episode onset). Per step everything stays on the
device (a clone and a few element-wise ops, no host sync); ``pop_finished()`` moves the step records to the host
once per iteration.
"""

from __future__ import annotations

from collections import deque

import torch
from rsl_rl.env import VecEnv

from faultloco.eval.rollout import tracking_errors_sq


class EpisodeReturnsByClass(VecEnv):
    """Forwards everything to ``env``; additionally records class, return, survival and tracking error of every
    finished episode."""

    def __init__(self, env: VecEnv, window: int = 100) -> None:
        self.env = env
        self.num_envs, self.num_actions, self.device = env.num_envs, env.num_actions, env.device
        self.max_episode_length = env.max_episode_length
        self.cfg = env.cfg
        self.class_names = list(env.fault_class_names)
        self._returns = torch.zeros(env.num_envs, device=env.device)
        self._err_sq = torch.zeros(env.num_envs, device=env.device)  # episode sum of |v_cmd - v|^2 (xy)
        self._err_steps = torch.zeros(env.num_envs, device=env.device)
        self._steps: list[tuple[torch.Tensor, ...]] = []
        # per class: (return, survived, error sum, error steps) of the last `window` finished episodes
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
        # a done env's state is already its next episode's: its last step does not count (as in faultloco-play)
        live = (~done).float()
        self._err_sq += tracking_errors_sq(self.env)[0] * live
        self._err_steps += live
        survived = extras["time_outs"].bool() & done
        self._steps.append((done, self._returns.clone(), cls, survived, self._err_sq.clone(), self._err_steps.clone()))
        for buf in (self._returns, self._err_sq, self._err_steps):
            buf.masked_fill_(done, 0.0)
        return obs, rewards, dones, extras

    def get_sim_state(self) -> dict:
        """The env's simulation state plus the running episode sums, so a resumed run's first episodes count whole."""
        state = dict(self.env.get_sim_state())
        state["episode_stats"] = {"returns": self._returns.clone(), "err_sq": self._err_sq.clone(),
                                  "err_steps": self._err_steps.clone()}
        return state

    def set_sim_state(self, state: dict) -> None:
        state = dict(state)
        stats = state.pop("episode_stats")
        self.env.set_sim_state(state)
        for key, buf in (("returns", self._returns), ("err_sq", self._err_sq), ("err_steps", self._err_steps)):
            buf.copy_(stats[key])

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
        done, ret, cls, survived, err, steps = (torch.stack(x) for x in zip(*self._steps))
        self._steps.clear()
        rows = torch.stack([cls[done].to(ret.dtype), ret[done], survived[done].to(ret.dtype), err[done], steps[done]],
                           dim=-1).cpu().tolist()
        for c, r, alive, e, k in rows:
            name = self.class_names[int(c)]
            out[name].append(r)
            self.window[name].append((r, alive, e, k))
        return out

    def mean_returns(self) -> dict[str, float | None]:
        """Mean return of the last ``window`` finished episodes per class (None before the first one)."""
        return {k: (sum(e[0] for e in v) / len(v) if v else None) for k, v in self.window.items()}

    def survival(self) -> dict[str, float | None]:
        """Share of the last ``window`` finished episodes per class that ran to their time-out."""
        return {k: (sum(e[1] for e in v) / len(v) if v else None) for k, v in self.window.items()}

    def vel_rms(self) -> dict[str, float | None]:
        """RMS planar velocity-tracking error (m/s) over the steps of the last ``window`` episodes per class."""
        out: dict[str, float | None] = {}
        for k, v in self.window.items():
            steps = sum(e[3] for e in v)
            out[k] = (sum(e[2] for e in v) / steps) ** 0.5 if steps > 0 else None
        return out
