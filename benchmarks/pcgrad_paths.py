"""PCGrad's cost in the MoE's update: per-condition gradients through the encoder's output against the whole graph.

    python benchmarks/pcgrad_paths.py [--agent moe_large] [--num-envs 1024] [--steps 24] [--device cpu] \
        [--rounds 2] [--out docs/bench/pcgrad_paths_cpu1024.json]

``FaultPPO`` takes a MoE's per-condition gradients by backpropagating the loss's gradient at the encoder's
output through the encoder alone, once per condition in one batched pass (faultloco/runners/pcgrad.py); a model
without a shared module gets each condition's loss backpropagated through the whole network. This times one PPO
update (``faultloco-bench --ppo``'s synthetic rollout of the rough task's widths) for plain PPO and both ways,
interleaved over ``--rounds`` rounds so that drift of a noisy machine hits all three, and reports each way's
fastest update.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from faultloco.cli.common import write_json
from faultloco.config import load_named
from faultloco.modules.bench import filled_ppo

WAYS = ("plain", "output", "whole")


def time_update(agent: str, way: str, num_envs: int, steps: int, device: str, repeats: int) -> list[float]:
    cfg = load_named("agent", agent)
    cfg["algorithm"].update(use_pcgrad=way != "plain", cuda_graph_update=False)
    alg, _ = filled_ppo(cfg, num_envs=num_envs, num_steps=steps, device=device, policy_dim=385, critic_dim=455)
    if way == "whole":
        alg._pcgrad_captures = {}  # every group then takes the whole-graph path
    elif way == "output" and not alg._pcgrad_captures:
        raise SystemExit(f"{agent}'s models have no pcgrad_shared_module(): nothing takes the output path")
    alg.update()  # warm-up
    times = []
    for _ in range(repeats):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        alg.update()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return times


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", default="moe_large")
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--device", default="cpu")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--repeats", type=int, default=2, help="timed updates per way and round")
    p.add_argument("--out")
    args = p.parse_args(argv)
    torch.manual_seed(0)
    times: dict[str, list[float]] = {way: [] for way in WAYS}
    for _ in range(args.rounds):
        for way in WAYS:
            times[way] += time_update(args.agent, way, args.num_envs, args.steps, args.device, args.repeats)
    best = {way: min(t) for way, t in times.items()}
    for way in WAYS:
        print(f"{way:>6}: fastest update {best[way] * 1e3:,.0f} ms ({best[way] / best['plain']:.2f}x plain); "
              f"all {', '.join(f'{t * 1e3:,.0f}' for t in times[way])} ms")
    if args.out:
        write_json(Path(args.out), {"agent": args.agent, "num_envs": args.num_envs, "steps": args.steps,
                                    "device": args.device, "update_s_fastest": best, "update_s_all": times,
                                    "torch": torch.__version__})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
