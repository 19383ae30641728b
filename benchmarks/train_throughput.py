"""End-to-end training throughput (collection + PPO update) with FaultLocoRunner on one GPU.

    python benchmarks/train_throughput.py --task go2_rough --agent moe_large --num-envs 16384 --iterations 4 \
        [--cuda-graph] [algorithm.cuda_graph_update=true ...] [task.sim.solver_iterations=10 ...]

Prints and writes per-iteration collection and learning times; steps/s = num_envs x num_steps_per_env / time.
The first iteration includes kernel loading and CUDA-graph capture and is reported separately; so are the env
and runner construction (kernel compilation or cache load) and the device memory in use (torch's and Warp's).
Overrides: ``task.<key>=value`` for the task, ``agent.<key>=value`` or a bare ``<key>=value`` for the agent (the
suite's older lines use the bare form).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from faultloco.cli.common import split_overrides as split_cli_overrides
from faultloco.cli.common import write_json
from faultloco.config import load_named, parse_override
from faultloco.envs import make_env
from faultloco.runners import FaultLocoRunner


def split_overrides(items: list[str]) -> tuple[dict, list[str]]:
    """The CLIs' task/agent split, a bare key counting as the agent's -> (make_env's dotted keys, agent overrides)."""
    task, agent = split_cli_overrides([i if i.startswith(("task.", "agent.")) else f"agent.{i}" for i in items])
    return {".".join(key): value for key, value in map(parse_override, task)}, agent


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="go2_rough")
    p.add_argument("--agent", default="moe_large")
    p.add_argument("--num-envs", type=int, default=16384)
    p.add_argument("--iterations", type=int, default=4)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--out", default=None)
    p.add_argument("--cuda-graph", action="store_true", help="capture the env's torch work (env.cuda_graph=true)")
    p.add_argument("overrides", nargs="*",
                   help="task.key=value for the task; agent.key=value or key=value for the agent")
    args = p.parse_args()
    from faultloco.config import apply_overrides

    task_overrides, agent_overrides = split_overrides(args.overrides)
    t0 = time.perf_counter()
    env = make_env(args.task, args.num_envs, args.device, **{"env.cuda_graph": args.cuda_graph, **task_overrides})
    torch.cuda.synchronize()
    env_build_s = time.perf_counter() - t0
    cfg = apply_overrides(load_named("agent", args.agent), agent_overrides, source=args.agent)
    cfg["check_for_nan"] = False  # one host sync per obs group per step otherwise
    t0 = time.perf_counter()
    runner = FaultLocoRunner(env, cfg, log_dir=None, device=args.device)
    runner_build_s = time.perf_counter() - t0
    rows = []
    for it in range(args.iterations):
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        runner.learn(1, init_at_random_ep_len=(it == 0))
        torch.cuda.synchronize()
        dt = time.perf_counter() - t0
        rows.append({"iteration": it, "seconds": dt, "steps_per_s": args.num_envs * cfg["num_steps_per_env"] / dt})
        print(rows[-1], flush=True)
    steady = rows[1:] or rows
    result = {
        "task": args.task, "agent": args.agent, "num_envs": args.num_envs, "overrides": args.overrides,
        "device": torch.cuda.get_device_name(), "iterations": rows,
        "steady_steps_per_s": sum(r["steps_per_s"] for r in steady) / len(steady),
        "env_build_s": env_build_s, "runner_build_s": runner_build_s,
        "first_iteration_s": rows[0]["seconds"],
        "torch_peak_memory_gb": torch.cuda.max_memory_allocated() / 1e9,
        "device_memory_used_gb": (lambda free, total: (total - free) / 1e9)(*torch.cuda.mem_get_info()),
    }
    print(json.dumps({k: v for k, v in result.items() if k != "iterations"}))
    if args.out:
        write_json(Path(args.out), result)  # atomic, the CLIs' writer


if __name__ == "__main__":
    main()
