"""How a terrain curriculum treats a perfect command tracker: the fraction of its episodes promoted and demoted.

    python results/scripts/curriculum_tracker.py [--episodes 20000] [--task go2_rough] [--out tracker.json]

The robot is replaced by the commands it is given: go2_rough's CommandManager draws them (resamples, stand
phase, standing envs) and the base follows the commanded twist exactly from a random spawn heading for a whole
episode, ending by time-out. Each curriculum mode's own update rule (faultloco.envs.curriculum) then decides.
A curriculum that demotes a perfect tracker sinks its levels whatever the policy learns.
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


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20000)
    ap.add_argument("--task", default="go2_rough")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    task = load_named("task", args.task)
    env_cfg, terrain = task["env"], task["terrain"]
    n, dt = args.episodes, float(task["sim"]["physics_dt"]) * int(task["sim"]["decimation"])
    steps = round(float(env_cfg["episode_length_s"]) / dt)
    g = torch.Generator().manual_seed(args.seed)
    commands = CommandManager(task["commands"], n, "cpu", g)
    everyone = torch.ones(n, dtype=torch.bool)
    commands.reset(everyone)
    yaw = torch.rand(n, generator=g) * 2 * math.pi
    curricula = {mode: TerrainCurriculum(task["curriculum"] | {"mode": mode}, n, terrain["num_rows"], terrain["num_cols"],
                                         "cpu", torch.Generator().manual_seed(args.seed), float(terrain["tile_size"]))
                 for mode in ("game", "tracking")}  # fmt: skip
    truth = curricula["tracking"]  # its path integration is the perfect tracker's trajectory
    truth.start_paths(everyone, yaw)
    length = torch.zeros(n, dtype=torch.long)
    for _ in range(steps):
        truth.advance_paths(commands.command, dt)
        length += 1
        commands.update(length)
    distance = truth.path_length.clone()
    speed = torch.linalg.norm(commands.command[:, :2], dim=-1)
    report: dict = {"task": args.task, "episodes": n, "episode_s": steps * dt,
                    "displacement_m": {"median": distance.median().item(), "p90": distance.quantile(0.9).item(),
                                       "max": distance.max().item()}}  # fmt: skip
    for mode, tc in curricula.items():
        tc.levels.fill_(3)
        tc.path_xy.copy_(truth.path_xy)
        new = tc.update(everyone, distance, speed, steps * dt, torch.zeros(n, dtype=torch.long),
                        time_out=torch.ones(n, dtype=torch.bool))  # fmt: skip
        report[mode] = {"promoted": (new > 3).float().mean().item(), "demoted": (new < 3).float().mean().item()}
    print(json.dumps(report, indent=1))
    if args.out:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    return report


if __name__ == "__main__":
    main()
