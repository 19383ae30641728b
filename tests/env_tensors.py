"""Every tensor of an env's state and of a step's outputs by name, for the lockstep tests."""

from __future__ import annotations

import torch


def flatten(**groups) -> dict[str, torch.Tensor]:
    """The tensors inside nested dicts, keyed ``group/key/...``."""
    out: dict[str, torch.Tensor] = {}

    def walk(prefix, value):
        if isinstance(value, torch.Tensor):
            out[prefix] = value
        elif isinstance(value, dict):
            for key, item in value.items():
                walk(f"{prefix}/{key}", item)

    for name, value in groups.items():
        walk(name, value)
    return out


def step_tensors(env, obs, rewards, dones, **extra) -> dict[str, torch.Tensor]:
    """The env's whole state (its own and its simulation's), the step's outputs and any ``extra`` groups."""
    out = flatten(state=env.get_state(), sim=env.get_sim_state(), obs=dict(obs.items()), **extra)
    out["rewards"], out["dones"] = rewards, dones
    return out
