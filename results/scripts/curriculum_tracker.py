"""How a terrain curriculum treats a perfect command tracker: the fraction of its episodes promoted and demoted.

    python results/scripts/curriculum_tracker.py [--episodes 20000] [--task go2_rough] [--out tracker.json]
    python results/scripts/curriculum_tracker.py --run RUN [--num-envs 64] [--device cpu]   # a trained policy

The robot is replaced by the commands it is given: go2_rough's CommandManager draws them (resamples, stand
phase, standing envs) and the base follows the commanded twist exactly from a random spawn heading for a whole
episode, ending by time-out. Each curriculum mode's own update rule (faultloco.envs.curriculum) then decides.
A curriculum that demotes a perfect tracker sinks its levels whatever the policy learns.

With ``--run`` a trained policy walks instead, in its own training task (faults and randomization as trained;
the run's curriculum mode switched to ``tracking`` so the commanded path is integrated), until every env has
ended one episode; at each env's first reset both rules judge the same episode.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch

from faultloco.config import load_named
from faultloco.envs.commands import CommandManager
from faultloco.envs.curriculum import TerrainCurriculum

RULES = ("game", "tracking")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20000)
    ap.add_argument("--task", default="go2_rough")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--run", help="a run directory: judge its policy's episodes instead of a perfect tracker")
    ap.add_argument("--num-envs", type=int, default=64, help="with --run")
    ap.add_argument("--device", default="cpu", help="with --run")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    if args.run:
        report = judge_policy(args.run, args.num_envs, args.device, args.seed)
        print(json.dumps(report, indent=1))
        if args.out:
            args.out.write_text(json.dumps(report, indent=2) + "\n")
        return report
    task = load_named("task", args.task)
    env_cfg, terrain = task["env"], task["terrain"]
    n, dt = args.episodes, float(task["sim"]["physics_dt"]) * int(task["sim"]["decimation"])
    steps = round(float(env_cfg["episode_length_s"]) / dt)
    g = torch.Generator().manual_seed(args.seed)
    commands = CommandManager(task["commands"], n, "cpu", g)
    everyone = torch.ones(n, dtype=torch.bool)
    commands.reset(everyone)
    yaw = torch.rand(n, generator=g) * 2 * math.pi
    # the tracking curriculum's own path integration is the perfect tracker's trajectory
    tc = TerrainCurriculum(task["curriculum"] | {"mode": "tracking"}, n, terrain["num_rows"], terrain["num_cols"],
                           "cpu", torch.Generator().manual_seed(args.seed), float(terrain["tile_size"]))  # fmt: skip
    tc.start_paths(everyone, yaw)
    length = torch.zeros(n, dtype=torch.long)
    for _ in range(steps):
        tc.advance_paths(commands.command, dt)
        length += 1
        commands.update(length)
    distance = tc.path_length
    speed = torch.linalg.norm(commands.command[:, :2], dim=-1)
    report: dict = {"task": args.task, "episodes": n, "episode_s": steps * dt,
                    "displacement_m": {"median": distance.median().item(), "p90": distance.quantile(0.9).item(),
                                       "max": distance.max().item()}}  # fmt: skip
    for mode in RULES:
        v = tc.verdicts(distance, speed, steps * dt, time_out=everyone, mode=mode)
        report[mode] = {"promoted": (v > 0).float().mean().item(), "demoted": (v < 0).float().mean().item()}
    print(json.dumps(report, indent=1))
    if args.out:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    return report


def judge_policy(run_dir: str, num_envs: int, device: str, seed: int) -> dict:
    """Both rules on each env's first episode of a trained policy (module docstring)."""
    from faultloco.cli.common import build_env, find_checkpoint, load_policy_checkpoint, load_run, resolve_task_cfg
    from faultloco.runners import FaultLocoRunner

    run = load_run(run_dir)
    torch.manual_seed(seed)
    env = build_env(resolve_task_cfg(run.task_cfg, ["curriculum.mode=tracking", f"env.seed={seed}"]), num_envs, device)
    runner = FaultLocoRunner(env, run.inference_agent_cfg(), log_dir=None, device=device)
    ckpt = find_checkpoint(run.path, None)
    load_policy_checkpoint(runner, ckpt, critic=False, optimizer=False, env_state=False)
    policy = runner.get_inference_policy(device)
    tc = env.curriculum
    verdicts = {mode: torch.zeros(num_envs, dtype=torch.long, device=device) for mode in RULES}
    judged = torch.zeros(num_envs, dtype=torch.bool, device=device)
    fell = torch.zeros_like(judged)
    update = tc.update

    def judging_update(mask, distance, speed, episode_time, expert, fault_class=None, time_out=None):
        """Record both rules' verdicts of each env's first episode, then update as usual."""
        first = mask & ~judged
        for mode in RULES:
            v = tc.verdicts(distance, speed, episode_time, time_out, mode=mode)
            verdicts[mode] = torch.where(first, v, verdicts[mode])
        fell.logical_or_(first & ~time_out)
        judged.logical_or_(mask)
        return update(mask, distance, speed, episode_time, expert, fault_class, time_out=time_out)

    tc.update = judging_update
    obs = env.get_observations()
    steps = 0
    with torch.inference_mode():
        while not bool(judged.all()) and steps < 2 * env.max_episode_length:
            obs, _, _, _ = env.step(policy(obs))
            steps += 1
    env.close()
    report: dict = {"run": str(run.path), "checkpoint": ckpt.name, "envs": num_envs, "steps": steps,
                    "fell": fell.float().mean().item()}  # fmt: skip
    for name, v in verdicts.items():
        report[name] = {"promoted": (v > 0).float().mean().item(), "demoted": (v < 0).float().mean().item()}
    return report


if __name__ == "__main__":
    main()
