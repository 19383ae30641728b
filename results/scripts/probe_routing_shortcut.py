"""Does the MoE's fault classifier detect the fault, or read back which expert is driving?

Each robot gets a fault mode and a *forced* expert (every pair of the grid, evenly), drives under that expert
(true velocity, deterministic actions) and records the classifier's prediction at every step. A classifier
that detects faults predicts along the rows (true fault) whatever expert drives; one that reads the driving
expert's action signature (``last_action`` in its input, where a reduced-output expert leaves its dead joints at
exactly 0) predicts along the columns. The grid is the reason a classifier trained only under label routing
locks in once it routes itself.

    python results/scripts/probe_routing_shortcut.py --run RUN --num-envs 128 --steps 150 --device cpu \
        --out results/eval/.../routing_shortcut.json task.curriculum.mode=fixed
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from faultloco.cli.common import (
    build_env,
    find_checkpoint,
    load_policy_checkpoint,
    load_run,
    resolve_task_cfg,
    split_overrides,
)
from faultloco.eval.rollout import assign_modes
from faultloco.runners import FaultLocoRunner


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True)
    p.add_argument("--checkpoint", type=int)
    p.add_argument("--num-envs", type=int, default=128)
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--skip", type=int, default=10, help="first steps after each reset left out")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path)
    p.add_argument("overrides", nargs="*", metavar="task.key=value")
    args = p.parse_args(argv)
    task_ovr, agent_ovr = split_overrides(args.overrides)
    if agent_ovr:
        raise SystemExit("task.* overrides only (the agent is the run's)")

    run = load_run(args.run)
    task_cfg = resolve_task_cfg(run.task_cfg, ["faults.resample_on_reset=false", "faults.onset.mode=reset",
                                               f"env.seed={args.seed}"] + task_ovr)
    torch.manual_seed(args.seed)
    env = build_env(task_cfg, args.num_envs, args.device)
    modes = list(env.fault_class_names)
    m = len(modes)
    if args.num_envs % (m * m):
        raise SystemExit(f"--num-envs must be a multiple of {m * m} (every fault x expert pair)")
    assign_modes(env, modes)  # env n: fault n % m
    runner = FaultLocoRunner(env, run.inference_agent_cfg(), log_dir=None, device=args.device)
    load_policy_checkpoint(runner, find_checkpoint(run.path, args.checkpoint), critic=False, optimizer=False,
                           env_state=False)
    policy = runner.get_inference_policy(args.device)
    policy.eval_routing, policy.eval_velocity_input = "label", "true"
    n = env.num_envs
    fault = torch.arange(n) % m
    forced = (torch.arange(n) // m) % m  # expert index; class k routes to expert class_to_expert[k]
    forced_expert = policy.class_to_expert[forced.to(policy.class_to_expert.device)].to(env.device)

    counts = np.zeros((m, m, m), dtype=np.int64)  # [true fault, forced class's expert, predicted class]
    since_reset = torch.zeros(n, dtype=torch.long, device=env.device)
    obs = env.get_observations()
    with torch.no_grad():
        for _ in range(args.steps):
            pred = policy.fault_logits(obs).argmax(-1)
            keep = (since_reset >= args.skip).cpu().numpy()
            for i in np.nonzero(keep)[0]:
                counts[fault[i], forced[i], int(pred[i])] += 1
            obs = obs.clone()
            obs["expert"] = forced_expert.reshape(obs["expert"].shape).to(obs["expert"].dtype)
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), 0, since_reset + 1)
    env.close()

    grid = counts / counts.sum(-1, keepdims=True).clip(min=1)
    rows = {modes[f]: {f"driven by {modes[e]} expert": {modes[c]: round(float(grid[f, e, c]), 3) for c in range(m)}
                       for e in range(m)} for f in range(m)}
    diag_fault = float(np.mean([grid[f, e, f] for f in range(m) for e in range(m)]))
    diag_expert = float(np.mean([grid[f, e, e] for f in range(m) for e in range(m)]))
    result = {
        "run": str(run.path), "num_envs": n, "steps": args.steps, "skip": args.skip, "device": args.device,
        "command": " ".join(["python", "results/scripts/probe_routing_shortcut.py"] + (argv or sys.argv[1:])),
        "predicted_class_share": rows,
        "mean_share_predicting_true_fault": round(diag_fault, 3),
        "mean_share_predicting_driving_expert": round(diag_expert, 3),
    }
    print(json.dumps(result, indent=1))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
