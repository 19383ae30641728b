"""faultloco-train: train a policy with FaultLocoRunner (rsl-rl's learn loop) and write a run directory.

    faultloco-train --task go2_rough --agent moe_large --num-envs 4096 --max-iterations 3000 --max-minutes 120
    faultloco-train --resume logs/go2_rough/2026-01-01_12-00-00_moe_large --max-minutes 120

Multi-GPU (one env per GPU, rsl-rl's torch.distributed support)::

    torchrun --nproc-per-node 2 -m faultloco.cli.train --task go2_rough --agent moe_large --num-envs 8192

Each rank builds its own env on ``cuda:<LOCAL_RANK>`` with seed ``seed + RANK``; rank 0 alone writes the run
directory, logs and checkpoints; ``--num-envs`` is per GPU. With ``--device cpu`` every rank runs on the CPU and
the ranks talk through gloo instead of NCCL (the same code path, for machines without GPUs).

``--max-iterations`` is the run's total iteration count (iterations 0 .. K-1), so the same command resumes a run
until it is complete. Everything (names, overrides, checkpoint, env) is validated and the env is built before the
run directory is created or touched.
"""

from __future__ import annotations

import argparse
import copy
import os
import random
import time
from pathlib import Path

from faultloco.cli.common import (
    CLIError,
    build_env,
    check_device,
    check_num_envs,
    command_line,
    default_device,
    device_name,
    find_checkpoint,
    git_revision,
    load_policy_checkpoint,
    load_run,
    new_run_dir,
    read_checkpoint,
    resolve_agent_cfg,
    resolve_task_cfg,
    run_cli,
    split_overrides,
    timestamp,
    versions,
    write_json,
    write_yaml,
)

PROG = "faultloco-train"
DEFAULT_NUM_ENVS = 4096
DEFAULT_MAX_ITERATIONS = 3000


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--task", help="task name (configs/tasks), e.g. go2_rough, go2_flat")
    p.add_argument("--agent", help="agent name (configs/agents), e.g. moe_large, mlp_small")
    p.add_argument("--num-envs", type=int, help=f"parallel envs (default {DEFAULT_NUM_ENVS}, resume: the run's)")
    p.add_argument("--device", help="cuda:0 | cpu (default: cuda:0 if available)")
    p.add_argument("--max-iterations", type=int,
                   help=f"total iterations of the run (default {DEFAULT_MAX_ITERATIONS}, resume: the run's)")
    p.add_argument("--max-minutes", type=float, help="stop after the iteration in which M minutes have passed")
    p.add_argument("--seed", type=int, help="seed of the env and of torch (default 42, resume: the run's)")
    p.add_argument("--resume", metavar="RUN", help="continue this run directory")
    p.add_argument("--checkpoint", type=int, metavar="K", help="with --resume: model_K.pt (default: latest)")
    p.add_argument("--log-dir", default="logs", help="root of the run directories (default ./logs)")
    p.add_argument("--run-name", help="suffix of the run directory name")
    p.add_argument("--logger", choices=["tensorboard", "wandb"], help="default: the agent config's (tensorboard)")
    p.add_argument("--wandb-project", default="faultloco")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="task.<key>=v or agent.<key>=v")
    return p


def _seed_everything(seed: int) -> None:
    import numpy as np
    import torch

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _logger_cfg(kind: str | None, project: str, agent_cfg: dict):
    if kind is None:
        return agent_cfg.get("logger", "tensorboard")
    if kind == "tensorboard":
        return "tensorboard"
    try:
        import wandb  # noqa: F401
    except ImportError:
        raise CLIError("--logger wandb needs the wandb package (pip install wandb)") from None
    return {"class_name": "WandbLogWriter", "project_name": project}


def distributed_rank() -> tuple[int, int, int]:
    """(world size, global rank, local rank) from torchrun's environment; (1, 0, 0) when not distributed."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return world, int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))


def _rank_device(device: str | None) -> str | None:
    """rsl-rl requires each rank's device to be cuda:<LOCAL_RANK> (or cpu for every rank: gloo)."""
    world, _, local = distributed_rank()
    if world == 1 or device == "cpu":
        return device
    wanted = f"cuda:{local}"
    if device not in (None, wanted):
        raise CLIError(f"multi-GPU run: rank {local} must use --device {wanted} (got {device}); leave --device out "
                       "(or --device cpu on every rank)")
    return wanted


def _plan(args: argparse.Namespace) -> dict:
    """Validate every input and resolve configs; nothing is built or written."""
    task_ovr, agent_ovr = split_overrides(args.overrides)
    check_num_envs(args.num_envs)
    args.device = _rank_device(args.device)
    if args.max_iterations is not None and args.max_iterations <= 0:
        raise CLIError(f"--max-iterations must be positive, got {args.max_iterations}")
    if args.max_minutes is not None and args.max_minutes <= 0:
        raise CLIError(f"--max-minutes must be positive, got {args.max_minutes}")
    device = args.device or default_device()
    check_device(device)
    plan = {"device": device, "task_overrides": task_ovr, "agent_overrides": agent_ovr}
    if args.resume:
        run = load_run(args.resume)
        for flag, value, saved in (("--task", args.task, run.task), ("--agent", args.agent, run.agent)):
            if value is not None and value != saved:
                raise CLIError(f"--resume: run {str(run.path)!r} was trained with {flag[2:]} {saved!r}, not {value!r}")
        if args.run_name is not None:
            raise CLIError("--run-name cannot be combined with --resume (the run keeps its directory)")
        ckpt_path = find_checkpoint(run.path, args.checkpoint)
        ckpt = read_checkpoint(ckpt_path)
        meta = run.meta
        plan.update(
            run=run, run_dir=run.path, ckpt_path=ckpt_path, ckpt=ckpt, task=run.task, agent=run.agent,
            task_cfg=resolve_task_cfg(copy.deepcopy(run.task_cfg), task_ovr, shipped=run.task),
            agent_cfg=resolve_agent_cfg(copy.deepcopy(run.agent_cfg), agent_ovr, shipped=run.agent),
            num_envs=args.num_envs or int(meta.get("num_envs", DEFAULT_NUM_ENVS)),
            seed=args.seed if args.seed is not None else int(meta.get("seed", 42)),
            max_iterations=args.max_iterations or int(meta.get("max_iterations", DEFAULT_MAX_ITERATIONS)),
            start_iteration=int(ckpt["iter"]) + 1,
        )
        if plan["start_iteration"] >= plan["max_iterations"]:
            raise CLIError(
                f"run {str(run.path)!r} checkpoint {ckpt_path.name} already completed iteration {ckpt['iter']} of "
                f"{plan['max_iterations']}; pass a larger --max-iterations to continue"
            )
    else:
        if args.checkpoint is not None:
            raise CLIError("--checkpoint needs --resume RUN")
        if not args.task or not args.agent:
            raise CLIError("--task and --agent are required (or --resume RUN)")
        plan.update(
            task=args.task, agent=args.agent,
            task_cfg=resolve_task_cfg(args.task, task_ovr), agent_cfg=resolve_agent_cfg(args.agent, agent_ovr),
            num_envs=args.num_envs or DEFAULT_NUM_ENVS,
            seed=args.seed if args.seed is not None else 42,
            max_iterations=args.max_iterations or DEFAULT_MAX_ITERATIONS, start_iteration=0,
        )
        plan["run_dir"] = new_run_dir(args.log_dir, args.task, args.agent, args.run_name)
    world, rank, _ = distributed_rank()
    plan["rank"], plan["world_size"] = rank, world
    # rsl-rl logs and saves on rank 0 only; other ranks neither create nor touch the run dir (see train())
    plan["task_cfg"].setdefault("env", {})["seed"] = plan["seed"] + rank
    agent_cfg = plan["agent_cfg"]
    agent_cfg["logger"] = _logger_cfg(args.logger, args.wandb_project, agent_cfg)
    agent_cfg["seed"] = plan["seed"]
    agent_cfg["run_name"] = Path(plan["run_dir"]).name
    for key in ("num_steps_per_env", "save_interval"):
        if not isinstance(agent_cfg.get(key), int) or agent_cfg[key] <= 0:
            raise CLIError(f"agent config {key} must be a positive integer, got {agent_cfg.get(key)!r}")
    for note in schedule_notes(agent_cfg.get("actor") or {}, plan["max_iterations"]):
        print(f"[{PROG}] note: {note}")
    return plan


def schedule_notes(actor_cfg: dict, max_iterations: int) -> list[str]:
    """A scheduled routing / velocity ramp that starts at or after the run's last iteration never moves off 0."""
    notes = []
    for key, schedule in (("routing", "routing_schedule"), ("velocity_input", "velocity_schedule")):
        ramp = actor_cfg.get(schedule)
        if actor_cfg.get(key) == "scheduled" and ramp and int(ramp[0]) >= max_iterations - 1:
            notes.append(f"actor.{key}=scheduled but actor.{schedule} starts at update {ramp[0]}, not before the "
                         f"run's last iteration {max_iterations - 1}: its share stays 0")
    return notes


def _build_runner(plan: dict):
    """Env (wrapped for per-class returns) and runner; the checkpoint is loaded on resume. Writes nothing."""
    from faultloco.cli.episode_stats import EpisodeReturnsByClass
    from faultloco.runners import FaultLocoRunner
    from faultloco.runners.runner import SIM_STATE_FILE

    _seed_everything(plan["seed"] + plan.get("rank", 0))
    env = build_env(plan["task_cfg"], plan["num_envs"], plan["device"])
    stats = EpisodeReturnsByClass(env)
    try:
        log_dir = None if plan.get("rank", 0) > 0 else str(plan["run_dir"])
        runner = FaultLocoRunner(stats, copy.deepcopy(plan["agent_cfg"]), log_dir=log_dir, device=plan["device"])
    except (ValueError, TypeError, KeyError) as e:
        raise CLIError(f"agent config rejected: {e}") from None
    plan["exact_resume"] = False
    if "ckpt" in plan:
        env_state = (plan["ckpt"].get("infos") or {}).get("env_state")
        same_size = env_state is not None and int(env_state["faults"]["pattern"].shape[0]) == plan["num_envs"]
        if env_state is not None and not same_size:
            print(f"[{PROG}] num_envs differs from the checkpoint's: env state (curriculum, faults, commands) "
                  "is not restored")
        # only rank 0 saves, so its env state (and random streams) are rank 0's: the other ranks start afresh
        restore = same_size and plan.get("rank", 0) == 0
        load_policy_checkpoint(runner, plan["ckpt_path"], env_state=restore)
        plan["exact_resume"] = runner.restored_simulation
        if restore and not plan["exact_resume"]:
            print(f"[{PROG}] no {SIM_STATE_FILE} of {plan['ckpt_path'].name} in the run (an older checkpoint, or a "
                  "run from before the simulation was saved): every robot restarts at its spawn, episode phases "
                  "spread again")
        # rsl-rl stores the last *completed* iteration; continue with the next one, as a single run would
        runner.current_learning_iteration = plan["start_iteration"]
        # the adaptive schedule starts from alg.learning_rate, which rsl-rl does not restore from the optimizer
        runner.alg.learning_rate = runner.alg.optimizer.param_groups[0]["lr"]
    return env, stats, runner


def _write_run_files(plan: dict, argv: list[str] | None) -> None:
    run_dir = Path(plan["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=bool(plan.get("run")))
    write_yaml(run_dir / "resolved_task.yaml", plan["task_cfg"])
    write_yaml(run_dir / "resolved_agent.yaml", plan["agent_cfg"])
    session = {
        "command": command_line(PROG, argv),
        "started": timestamp(),
        "start_iteration": plan["start_iteration"],
        "resumed_from": plan["ckpt_path"].name if "ckpt_path" in plan else None,
        "task_overrides": plan["task_overrides"],
        "agent_overrides": plan["agent_overrides"],
        "num_envs": plan["num_envs"],
        "device": plan["device"],
        "device_name": device_name(plan["device"]),
        "git_rev": git_revision(),
        "host": os.uname().nodename if hasattr(os, "uname") else None,
    }
    meta = dict(plan["run"].meta) if plan.get("run") else {
        "task": plan["task"], "agent": plan["agent"], "created": session["started"], "sessions": [],
    }
    meta.update(command=session["command"], seed=plan["seed"], num_envs=plan["num_envs"],
                max_iterations=plan["max_iterations"], git_rev=session["git_rev"], versions=versions())
    meta.setdefault("sessions", []).append(session)
    write_json(run_dir / "run.json", meta)


def train(args: argparse.Namespace, argv: list[str] | None) -> int:
    from faultloco.cli.progress import ProgressHook, TimeBudgetReached

    started = time.time()
    plan = _plan(args)
    env, stats, runner = _build_runner(plan)
    if plan.get("rank", 0) == 0:
        _write_run_files(plan, argv)  # first write: everything before this point only validates and builds
    todo = plan["max_iterations"] - plan["start_iteration"]
    hook = ProgressHook(runner, stats, plan["max_iterations"] - 1, started, args.max_minutes)
    print(f"[{PROG}] run dir {plan['run_dir']} | iterations {plan['start_iteration']}..{plan['max_iterations'] - 1}")
    try:
        # random episode phases on a fresh start (and on a resume without the simulation's state, whose robots all
        # restart at their spawns); an exact resume continues every episode where it was
        runner.learn(todo, init_at_random_ep_len=not plan["exact_resume"])
    except TimeBudgetReached as stop:
        if plan.get("rank", 0) > 0:
            return 0
        runner.save(os.path.join(str(plan["run_dir"]), f"model_{stop.iteration}.pt"))
        runner.logger.stop_logging_writer()
        print(f"[{PROG}] --max-minutes {args.max_minutes} reached after iteration {stop.iteration}; saved "
              f"model_{stop.iteration}.pt. Continue with: {PROG} --resume {plan['run_dir']}")
    finally:
        env.close()
    del hook
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(PROG, lambda: train(args, argv))


if __name__ == "__main__":
    raise SystemExit(main())
