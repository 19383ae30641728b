"""Go2 fault-locomotion environments on MuJoCo-Warp, exposed as rsl-rl VecEnvs."""

from __future__ import annotations

from typing import Any

import torch

from faultloco.config import apply_overrides, load_named, task_names


def make_task_cfg(task: str, overrides: dict[str, Any] | list[str] | None = None) -> dict:
    """The resolved task config: ``configs/tasks/<task>.yaml`` with its inherit chain and overrides."""
    cfg = load_named("task", task)
    if overrides:
        cfg = apply_overrides(cfg, overrides, source=f"task {task!r}")
    cfg["name"] = task
    return cfg


def make_env(task: str, num_envs: int, device: str | torch.device = "cpu", **overrides: Any):
    """Build a FaultLocoEnv for a named task (``go2_flat``, ``go2_rough``).

    Overrides use dotted keys, e.g. ``make_env("go2_rough", 64, "cuda:0", **{"sim.njmax": 200})``;
    an unknown key is an error that names it.
    """
    from faultloco.envs.go2_env import FaultLocoEnv

    cfg = make_task_cfg(task, overrides)
    return FaultLocoEnv(cfg, num_envs, device)


__all__ = ["make_env", "make_task_cfg", "task_names"]
