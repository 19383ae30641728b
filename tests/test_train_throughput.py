"""benchmarks/train_throughput.py: its overrides reach the task and the agent (the timing itself needs a GPU)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from faultloco.config import ConfigError, apply_overrides, load_named
from faultloco.envs import make_task_cfg

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from train_throughput import split_overrides  # noqa: E402


def test_task_overrides_go_to_the_task_and_the_rest_to_the_agent() -> None:
    task, agent = split_overrides(["task.sim.solver_iterations=10", "algorithm.cuda_graph_update=true",
                                   "agent.algorithm.aux_batch_fraction=0.125"])
    assert task == {"sim.solver_iterations": 10}
    assert agent == ["algorithm.cuda_graph_update=true", "algorithm.aux_batch_fraction=0.125"]
    assert make_task_cfg("go2_rough", task)["sim"]["solver_iterations"] == 10
    cfg = apply_overrides(load_named("agent", "moe_large"), agent, source="moe_large")
    assert cfg["algorithm"]["cuda_graph_update"] is True and cfg["algorithm"]["aux_batch_fraction"] == 0.125


def test_an_unknown_task_key_is_named() -> None:
    task, _ = split_overrides(["task.sim.solver_iters=6"])
    with pytest.raises(ConfigError, match="solver_iters"):
        make_task_cfg("go2_rough", task)
