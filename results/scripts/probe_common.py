"""What the probe scripts share: their arguments, the evaluation task of a run, and its inference policy."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import torch

from faultloco.cli.common import (
    build_env,
    find_checkpoint,
    load_policy_checkpoint,
    load_run,
    resolve_task_cfg,
    split_overrides,
    write_json,
)
from faultloco.runners import FaultLocoRunner


def parse_probe_args(doc: str, argv: list[str] | None, num_envs: int, steps: int,
                     add_args: Callable[[argparse.ArgumentParser], None] | None = None) -> argparse.Namespace:
    """--run, --checkpoint, --num-envs, --steps, --skip, --device, --seed, --out, the probe's own (``add_args``)
    and task.* overrides (``args.task_overrides``); an agent override is an error."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    if add_args is not None:
        add_args(p)
    p.add_argument("--run", required=True)
    p.add_argument("--checkpoint", type=int)
    p.add_argument("--num-envs", type=int, default=num_envs)
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--skip", type=int, default=10, help="first steps after each reset left out")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path)
    p.add_argument("overrides", nargs="*", metavar="task.key=value")
    args = p.parse_args(argv)
    args.task_overrides, agent_ovr = split_overrides(args.overrides)
    if agent_ovr:
        raise SystemExit("task.* overrides only (the agent is the run's)")
    args.run_info = load_run(args.run)
    return args


def probe_task_cfg(args: argparse.Namespace) -> dict:
    """The run's task with fixed per-env patterns, faults from reset and the probe's seed (torch seeded too)."""
    torch.manual_seed(args.seed)
    return resolve_task_cfg(args.run_info.task_cfg, ["faults.resample_on_reset=false", "faults.onset.mode=reset",
                                                     f"env.seed={args.seed}"] + args.task_overrides,
                            shipped=args.run_info.task)


def probe_env(args: argparse.Namespace):
    """The probe's env (:func:`probe_task_cfg`) with the fault set's modes spread evenly over the robots, robot n
    in mode n % M, as ``faultloco-play`` does; returns ``(env, mode_of_env)``. (Without the assignment every robot
    keeps the healthy pattern it is built with: the thirteenth and fourteenth sessions' probes ran that way.)"""
    from faultloco.eval.rollout import assign_modes

    env = build_env(probe_task_cfg(args), args.num_envs, args.device)
    return env, assign_modes(env, list(env.fault_class_names))


def probe_policy(env, args: argparse.Namespace, oracle_inputs: bool = False):
    """The run's inference policy (its checkpoint loaded) on ``env``; ``oracle_inputs``: a MoE routed by the
    fault label and fed the true velocity (the paper's inputs), so the probe sees the policy, not its estimators."""
    run = args.run_info
    runner = FaultLocoRunner(env, run.inference_agent_cfg(), log_dir=None, device=args.device)
    load_policy_checkpoint(runner, find_checkpoint(run.path, args.checkpoint), critic=False, optimizer=False,
                           env_state=False)
    policy = runner.get_inference_policy(args.device)
    if oracle_inputs:
        for name, value in (("eval_routing", "label"), ("eval_velocity_input", "true")):
            if hasattr(policy, name):
                setattr(policy, name, value)
    return policy


def write_probe_result(args: argparse.Namespace, result: dict) -> None:
    """``result`` as JSON to ``--out`` if given (atomically, as the CLIs write)."""
    if args.out:
        write_json(args.out, result)
