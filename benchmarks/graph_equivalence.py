"""GPU check: the env step replayed from its CUDA graph matches the eager step.

    python benchmarks/graph_equivalence.py --task go2_rough --num-envs 1024 --steps 60

Two envs with the same seed, one eager (env.cuda_graph=false) and one captured, get the same actions. With
randomization and observation noise on, both draw from their own generator in the same order, so their states
should agree to float tolerance (MuJoCo-Warp's contact order on GPU is not bit-deterministic).
"""

from __future__ import annotations

import argparse
import json

import torch

from faultloco.envs import make_env


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="go2_rough")
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--out", default=None)
    p.add_argument("--no-random", action="store_true", help="randomization and observation noise off")
    p.add_argument("--action-std", type=float, default=0.5)
    args = p.parse_args()
    extra = {}
    if args.no_random:
        extra = {"randomization.enabled": False, "observations.groups.policy.noise": False,
                 "observations.groups.estimator.noise": False,
                 "faults.set": [{"pattern": "no_fail", "weight": 1.0}]}
    eager = make_env(args.task, args.num_envs, "cuda", **{"env.cuda_graph": False}, **extra)
    graph = make_env(args.task, args.num_envs, "cuda", **{"env.cuda_graph": True}, **extra)
    gen = torch.Generator(device="cuda").manual_seed(0)
    worst = {}
    for t in range(args.steps):
        a = args.action_std * torch.randn(args.num_envs, 12, device="cuda", generator=gen)
        oe, re, de, _ = eager.step(a)
        og, rg, dg, _ = graph.step(a)
        dq = float((eager.sim.qpos - graph.sim.qpos).abs().max())
        worst["qpos"] = max(worst.get("qpos", 0.0), dq)
        worst.setdefault("qpos_per_step", []).append(dq)
        worst["reward"] = max(worst.get("reward", 0.0), float((re - rg).abs().max()))
        worst["dones_mismatch"] = max(worst.get("dones_mismatch", 0), int((de != dg).sum()))
        worst["dones_total"] = worst.get("dones_total", 0) + int(de.sum())
        for k in oe.keys():
            d = float((oe[k].float() - og[k].float()).abs().max())
            worst[f"obs/{k}"] = max(worst.get(f"obs/{k}", 0.0), d)
    worst["graph_captured"] = graph._graph is not None
    print(json.dumps(worst, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(worst, f, indent=1)


if __name__ == "__main__":
    main()
