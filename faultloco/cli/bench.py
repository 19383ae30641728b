"""faultloco-bench: throughput of the simulation and the env step, and PPO update time.

    faultloco-bench --task go2_rough --num-envs 4096 16384 --steps 200 --device cuda:0 --out bench.json
    faultloco-bench --ppo --agent moe_large mlp_large --num-envs 16384 --device cuda:0

Env mode measures, in the same process and on the same worlds:
- bare physics: the captured ``decimation x mjw.step`` loop alone (physics steps/s and policy steps/s);
- full env step: ``env.step`` with actuator, observations, rewards, terminations and resets (policy steps/s);
and their ratio. Policy steps/s = envs x env steps per second (one env step = ``decimation`` physics steps).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from faultloco.cli.common import device_name, write_json
from faultloco.runners.runner import gpu_memory_metrics


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_env(task: str, num_envs: int, steps: int, device: str, warmup: int, overrides: list[str]) -> dict:
    from faultloco.envs import make_env

    dev = torch.device(device)
    if dev.type == "cuda":
        torch.cuda.init()
        torch.cuda.reset_peak_memory_stats(dev.index or 0)
    t0 = time.perf_counter()
    from faultloco.config import parse_override

    parsed = {".".join(k): v for k, v in (parse_override(o) for o in overrides)}  # values are YAML
    env = make_env(task, num_envs, device, **parsed)
    build_s = time.perf_counter() - t0
    gen = torch.Generator(device=dev)
    gen.manual_seed(0)
    actions = torch.zeros(num_envs, env.num_actions, device=dev)

    t0 = time.perf_counter()
    env.step(actions)
    _sync(dev)
    first_step_s = time.perf_counter() - t0
    for _ in range(warmup):
        actions.normal_(0.0, 0.5, generator=gen)
        env.step(actions)
    _sync(dev)
    t0 = time.perf_counter()
    for _ in range(steps):
        actions.normal_(0.0, 0.5, generator=gen)
        env.step(actions)
    _sync(dev)
    env_s = time.perf_counter() - t0

    env.sim.bare_physics_step()  # capture outside the timed region
    _sync(dev)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.sim.bare_physics_step()
    _sync(dev)
    bare_s = time.perf_counter() - t0

    decimation = env.sim.decimation
    env_rate = num_envs * steps / env_s
    bare_rate = num_envs * steps / bare_s
    result = {
        "task": task,
        "num_envs": num_envs,
        "steps": steps,
        "decimation": decimation,
        "bare_physics_steps_per_s": bare_rate * decimation,
        "bare_policy_steps_per_s": bare_rate,
        "env_policy_steps_per_s": env_rate,
        "env_over_bare": env_rate / bare_rate,
        "build_s": build_s,
        "first_step_s": first_step_s,
    }
    memory = gpu_memory_metrics(dev)  # the same two numbers training logs; the JSON keeps its older names
    if memory:
        result["peak_torch_memory_gb"] = memory["Perf/gpu_memory_peak_gb"]
        result["device_memory_used_gb"] = memory["Perf/gpu_memory_used_gb"]
    return result


def bench_ppo(agent: str, num_envs: int, steps: int, device: str, repeats: int, dims: dict,
              overrides: list[str]) -> dict:
    """FaultPPO.update() on a filled rollout of synthetic observations of the env's real widths."""
    from faultloco.config import apply_overrides, load_named
    from faultloco.modules.bench import benchmark_ppo_update

    cfg = apply_overrides(load_named("agent", agent), overrides, source=f"agent {agent!r}")
    out = benchmark_ppo_update(cfg, num_envs=num_envs, num_steps=steps, device=device, repeats=repeats, **dims)
    out.update({"agent": agent, "update_ms": 1e3 * out["update_s"], "act_step_ms": 1e3 * out["act_step_s"]})
    return out


def bench_latency(agent: str, task: str, runs: int) -> dict:
    """Single-sample CPU latency (onnxruntime, 1 thread) of the agent's exported deployment graph (untrained)."""
    import tempfile

    from faultloco.config import load_named
    from faultloco.envs import make_env
    from faultloco.runners import FaultLocoRunner, model_report, onnx_latency

    env = make_env(task, 2, "cpu")
    runner = FaultLocoRunner(env, load_named("agent", agent), log_dir=None, device="cpu")
    with tempfile.TemporaryDirectory() as tmp:
        path = runner.export_policy_to_onnx(tmp, "policy.onnx")
        lat = onnx_latency(path, num_runs=runs)
    report = model_report(runner.alg.get_policy())
    return {"agent": agent, "latency_median_us": lat["median_us"], "latency_p90_us": lat["p90_us"], "report": report}


def _print_table(rows: list[dict], keys: list[str]) -> None:
    widths = [max(len(k), 12) for k in keys]
    print("  ".join(k.rjust(w) for k, w in zip(keys, widths)))
    for row in rows:
        cells = []
        for k, w in zip(keys, widths):
            v = row.get(k, "")
            cells.append((f"{v:,.3f}" if isinstance(v, float) and abs(v) < 100 else
                          f"{v:,.0f}" if isinstance(v, float) else str(v)).rjust(w))
        print("  ".join(cells))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="faultloco-bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="go2_rough")
    p.add_argument("--num-envs", type=int, nargs="+", default=[64])
    p.add_argument("--steps", type=int, default=100, help="env steps timed (or rollout length with --ppo)")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    p.add_argument("--ppo", action="store_true", help="time FaultPPO.update() instead of the env")
    p.add_argument("--agent", nargs="+", default=["moe_large"])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--latency", action="store_true", help="single-sample CPU latency of the exported ONNX policy")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    p.add_argument("overrides", nargs="*", help="config overrides key.sub=value (task; the agent with --ppo)")
    args = p.parse_args(argv)
    if any(n <= 0 for n in args.num_envs):
        p.error("--num-envs must be positive")

    rows = []
    if args.latency:
        rows = [bench_latency(agent, args.task, 2000) for agent in args.agent]
        keys = ["agent", "latency_median_us", "latency_p90_us"]
    elif args.ppo:
        from faultloco.envs import make_task_cfg

        rough = make_task_cfg(args.task).get("observations", {}).get("height_scan", {}).get("enabled", False)
        dims = {"policy_dim": 385, "critic_dim": 455} if rough else {"policy_dim": 216, "critic_dim": 286}
        for agent in args.agent:
            for n in args.num_envs:
                rows.append(bench_ppo(agent, n, args.steps, args.device, args.repeats, dims, args.overrides))
        keys = ["agent", "num_envs", "num_steps", "update_ms", "act_step_ms", "actor_params"]
    else:
        for n in args.num_envs:
            rows.append(bench_env(args.task, n, args.steps, args.device, args.warmup, args.overrides))
        keys = ["num_envs", "bare_physics_steps_per_s", "bare_policy_steps_per_s", "env_policy_steps_per_s",
                "env_over_bare", "first_step_s"]
    _print_table(rows, keys)
    meta = {
        "device": device_name(args.device),
        "command": " ".join(["faultloco-bench"] + (argv if argv is not None else sys.argv[1:])),
        "torch": torch.__version__,
    }
    if args.out:
        write_json(Path(args.out), {"meta": meta, "results": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
