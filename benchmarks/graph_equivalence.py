"""GPU check: the env step replayed from its CUDA graph matches the eager step as well as eager matches itself.

    python benchmarks/graph_equivalence.py --task go2_rough --num-envs 512 --steps 20 --no-random --action-std 0 \
        [key=value ...]

Three envs with the same seed get the same actions: two eager ones (``control``: how far MuJoCo-Warp's GPU
nondeterminism alone carries two identical runs apart) and a captured one (``graph``). Contact order on the GPU is
not bit-deterministic and legged contact dynamics amplify a 1e-16 difference exponentially, so a max over worlds
says little on its own; the verdict compares the per-world distance quantiles of the graph against the control.
A graph bug (a stale buffer, a baked-in value) moves most worlds; nondeterminism moves a few, equally in both.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from faultloco.cli.common import write_json
from faultloco.config import parse_override
from faultloco.envs import make_env

QUANTILES = (0.5, 0.9, 0.99)


def world_distance(a, b) -> torch.Tensor:
    """Per-world max |qpos difference| (float64 so that tiny differences are not rounded away)."""
    return (a.sim.qpos.double() - b.sim.qpos.double()).abs().max(-1).values


def summarize(d: torch.Tensor) -> dict:
    q = torch.quantile(d, torch.tensor(QUANTILES, dtype=d.dtype, device=d.device)).tolist()
    return {"max": float(d.max()), **{f"q{int(100 * p)}": v for p, v in zip(QUANTILES, q)},
            "worlds_over_1mm": int((d > 1e-3).sum())}


def verdict(graph_steps: list[dict], control_steps: list[dict], floor: float) -> bool:
    """The graph is equivalent if at every step its median and 90th-percentile world distance stay within 10x
    the control's (or under ``floor``)."""
    return all(g[k] <= max(10.0 * c[k], floor) for g, c in zip(graph_steps, control_steps) for k in ("q50", "q90"))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="go2_rough")
    p.add_argument("--num-envs", type=int, default=512)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--device", default="cuda")
    p.add_argument("--out", default=None)
    p.add_argument("--no-random", action="store_true", help="randomization and observation noise off")
    p.add_argument("--action-std", type=float, default=0.5)
    p.add_argument("--floor", type=float, default=1e-4, help="distances below this always pass (m or rad)")
    p.add_argument("overrides", nargs="*", help="task overrides for all three envs, e.g. sim.terrain_contacts=spheres")
    args = p.parse_args()
    extra = {".".join(k): v for k, v in map(parse_override, args.overrides)}
    if args.no_random:
        extra |= {"randomization.enabled": False, "observations.groups.policy.noise": False,
                 "observations.groups.estimator.noise": False,
                 "faults.set": [{"pattern": "no_fail", "weight": 1.0}]}
    envs = {name: make_env(args.task, args.num_envs, args.device, **{"env.cuda_graph": graph}, **extra)
            for name, graph in (("eager", False), ("control", False), ("graph", True))}
    gen = torch.Generator(device=args.device).manual_seed(0)
    steps = {"control": [], "graph": []}
    reward_gap = {"control": 0.0, "graph": 0.0}
    dones = {"control": 0, "graph": 0}
    for _ in range(args.steps):
        a = args.action_std * torch.randn(args.num_envs, 12, device=args.device, generator=gen)
        out = {name: env.step(a) for name, env in envs.items()}
        for name in ("control", "graph"):
            steps[name].append(summarize(world_distance(envs["eager"], envs[name])))
            reward_gap[name] = max(reward_gap[name], float((out["eager"][1] - out[name][1]).abs().max()))
            dones[name] += int((out["eager"][2] != out[name][2]).sum())
    result = {
        "device": torch.cuda.get_device_name() if args.device.startswith("cuda") else args.device,
        "args": vars(args),
        "graph_captured": envs["graph"]._graph is not None,
        "equivalent": envs["graph"]._graph is not None and verdict(steps["graph"], steps["control"], args.floor),
        "max_reward_gap": reward_gap,
        "dones_mismatch": dones,
        "per_step": steps,
    }
    for name in ("control", "graph"):
        print(name, " ".join(f"{s['q50']:.1e}/{s['q90']:.1e}/{s['max']:.1e}" for s in steps[name]))
    print(json.dumps({k: v for k, v in result.items() if k != "per_step"}, indent=1))
    if args.out:
        write_json(Path(args.out), result)  # atomic, the CLIs' writer


if __name__ == "__main__":
    main()
