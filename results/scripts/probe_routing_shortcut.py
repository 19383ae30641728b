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

import json
import sys

import numpy as np
import torch

from faultloco.cli.common import build_env
from faultloco.eval.rollout import assign_modes
from probe_common import parse_probe_args, probe_policy, probe_task_cfg, write_probe_result


def main(argv: list[str] | None = None) -> int:
    args = parse_probe_args(__doc__, argv, num_envs=128, steps=150)
    run = args.run_info
    env = build_env(probe_task_cfg(args), args.num_envs, args.device)
    modes = list(env.fault_class_names)
    m = len(modes)
    if args.num_envs % (m * m):
        raise SystemExit(f"--num-envs must be a multiple of {m * m} (every fault x expert pair)")
    assign_modes(env, modes)  # env n: fault n % m
    policy = probe_policy(env, args)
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
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
