"""Where an env step's GPU time goes, per phase (issue 6: profile before changing anything).

    python benchmarks/profile_step.py --task go2_rough --num-envs 16384 --steps 20 [--out profile.json]

Runs the eager env step (``env.cuda_graph=false``, so every phase is its own stretch of launches) under
``torch.profiler`` with one ``record_function`` range per phase (the phases of ``benchmarks/op_count.py``, plus
the physics and the kinematics refresh). For each phase it reports the device time the profiler gives the range,
per env step. On CUDA a range is also a GPU annotation spanning its kernels, so this may be the phase's GPU span
(idle gaps included) rather than its kernel sum; ``all_kernels_ms`` is the kernel sum over the whole step (the
ranges left out) and ``kernel_launches_per_step`` the kernel count. Kernels are also listed by name under
``top_kernels`` (MuJoCo-Warp launches through the driver API, so its kernels belong to no torch op), and each
phase's torch ops under ``top_ops_by_phase``: the ops called directly in the phase's range, by name, with the
device time of the kernels each launched (its nested ops' included), and ``torch_ops_ms``, their sum, so the
rest of the phase's span is Warp kernels and gaps. On CPU it reports CPU time instead (useful only as a smoke
test).

``--captured`` profiles the step as training runs it instead: captured into its CUDA graphs (``env.cuda_graph``
as the task sets it) and, with ``env.compile_step`` at its default, compiled. A graph replay has no phase ranges,
so only the kernel sum, the launch count and the kernel list are reported: what is left of the step's kernels
once they are fused (inductor's are named ``triton_*``). ``kernels_by_kind`` splits the kernel sum and the
launches between MuJoCo-Warp's Warp kernels, faultloco's own, inductor's, torch's other kernels and the memsets
and copies (use ``--top 200`` to list every kernel by name).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile, record_function

from faultloco.cli.common import write_json
from faultloco.config import parse_override
from faultloco.envs import make_env

from op_count import PHASES, wrap_phases  # noqa: E402  (benchmarks/ is the working directory or on sys.path)

EXTRA = [("sim", "step", "physics"), ("sim", "refresh", "kinematics_refresh")]
KINDS = ("mujoco_warp", "faultloco_warp", "inductor", "torch", "memset_memcpy")


def own_warp_kernels() -> set[str]:
    """The names of faultloco's own Warp kernels (a CUDA kernel is named ``<name>_<hash>_cuda_kernel_forward``)."""
    import importlib
    import pkgutil

    import warp as wp

    import faultloco.envs as envs

    names = set()
    for info in pkgutil.iter_modules(envs.__path__):
        module = importlib.import_module(f"faultloco.envs.{info.name}")
        names.update(obj.key for obj in vars(module).values() if isinstance(obj, wp.Kernel))
    return names


def kernel_kind(name: str, own: set[str]) -> str:
    """Which library a kernel of the profile belongs to, from its name (one of ``KINDS``)."""
    if name.startswith("triton_"):
        return "inductor"
    if name.lower().startswith(("memset", "memcpy")):
        return "memset_memcpy"
    if name.endswith("_cuda_kernel_forward"):
        return "faultloco_warp" if name.rsplit("_", 4)[0] in own else "mujoco_warp"
    return "torch"


def kernels_by_kind(kernels: list[tuple[str, float, int]], own: set[str], steps: int) -> dict[str, dict]:
    """Kernel time (ms) and launches per env step by kind, from (name, total µs, count) of every kernel."""
    out = {k: {"ms_per_step": 0.0, "launches_per_step": 0.0} for k in KINDS}
    for name, total_us, count in kernels:
        entry = out[kernel_kind(name, own)]
        entry["ms_per_step"] += total_us / steps / 1e3
        entry["launches_per_step"] += count / steps
    return out


def phase_ops(events, labels: list[str], attr: str, steps: int, top: int) -> dict[str, dict]:  # noqa: ANN001
    """Per phase: the time of the torch ops called directly in its ranges, summed by op name (nested phases are
    left to their own entry), in ms per env step."""
    out = {}
    for label in labels:
        by_op: dict[str, list[float]] = {}
        for r in (e for e in events if e.name == label):
            for child in r.cpu_children:
                if child.name in labels:
                    continue
                entry = by_op.setdefault(child.name, [0.0, 0])
                entry[0] += getattr(child, attr)
                entry[1] += 1
        if not by_op:
            continue
        ranked = sorted(by_op.items(), key=lambda kv: -kv[1][0])
        out[label] = {
            "torch_ops_ms": sum(t for t, _ in by_op.values()) / steps / 1e3,
            "ops_per_step": sum(n for _, n in by_op.values()) / steps,
            "top": [{"op": name, "ms_per_step": t / steps / 1e3, "calls_per_step": n / steps}
                    for name, (t, n) in ranked[:top]],
        }
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="go2_rough")
    p.add_argument("--num-envs", type=int, default=16384)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--device", default="cuda")
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--top-ops", type=int, default=8, help="torch ops listed per phase")
    p.add_argument("--out", default=None)
    p.add_argument("--captured", action="store_true", help="the captured (and compiled) step, without phase ranges")
    p.add_argument("overrides", nargs="*", help="task overrides, e.g. terrain.hfield_block_tiles=3")
    args = p.parse_args()
    cuda = args.device.startswith("cuda")
    overrides = {".".join(k): v for k, v in map(parse_override, args.overrides)}
    if not args.captured:
        overrides["env.cuda_graph"] = False
    env = make_env(args.task, args.num_envs, args.device, **overrides)
    gen = torch.Generator(device=args.device).manual_seed(0)
    actions = lambda: 0.5 * torch.randn(args.num_envs, env.num_actions, device=args.device, generator=gen)  # noqa: E731
    for _ in range(5):
        env.step(actions())
    labels = [] if args.captured else [label for _, _, label in PHASES + EXTRA]
    if not args.captured:
        wrap_phases(env, PHASES + EXTRA, record_function)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    if cuda:
        torch.cuda.synchronize()
    with profile(activities=activities) as prof:
        for _ in range(args.steps):
            env.step(actions())
        if cuda:
            torch.cuda.synchronize()
    events = prof.key_averages()
    attr = "device_time_total" if cuda else "cpu_time_total"
    per_phase = {e.key: getattr(e, attr) / args.steps / 1e3 for e in events if e.key in labels}
    # the phase ranges show up as device events too (their GPU span): keep them out of the kernel list and sum
    all_kernels = [e for e in events if cuda and e.device_type.name == "CUDA" and e.key not in labels]
    kernels = sorted(all_kernels, key=lambda e: -getattr(e, attr))[: args.top]
    total_device = sum(getattr(e, attr) for e in all_kernels)
    ops_by_phase = phase_ops(prof.events(), labels, attr, args.steps, args.top_ops)
    result = {
        "task": args.task, "num_envs": args.num_envs, "steps": args.steps, "captured": args.captured,
        "step_compiled": env.step_compiled,
        "device": torch.cuda.get_device_name() if cuda else "cpu",
        "unit": "ms per env step (" + ("kernel time on the device" if cuda else "CPU time") + ")",
        "per_phase_ms": dict(sorted(per_phase.items(), key=lambda kv: -kv[1])),
        "all_kernels_ms": total_device / args.steps / 1e3 if cuda else None,
        "kernel_launches_per_step": sum(e.count for e in all_kernels) / args.steps if cuda else None,
        "kernels_by_kind": kernels_by_kind([(e.key, getattr(e, attr), e.count) for e in all_kernels],
                                           own_warp_kernels(), args.steps) if cuda else None,
        "top_kernels": [{"name": e.key[:120], "ms_per_step": getattr(e, attr) / args.steps / 1e3, "calls": e.count}
                        for e in kernels],
        "top_ops_by_phase": ops_by_phase,
    }
    print(json.dumps(result, indent=1))
    if args.out:
        write_json(Path(args.out), result)  # atomic, the CLIs' writer


if __name__ == "__main__":
    main()
