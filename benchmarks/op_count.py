"""Count the torch ops of one env step, per phase: a planning tool for kernel-count cuts (runs on CPU).

    python benchmarks/op_count.py --task go2_rough --num-envs 16 [--top 15] [curriculum.mode=tracking ...]

On the GPU every ATen op that is not a view becomes at least one kernel node of the captured step, and at a few
thousand envs a node costs about 2-3 µs however little it does (docs/benchmarks.md), so the count predicts the
captured step's overhead. Ops are attributed to the innermost phase that ran them; ``--top`` lists the most
frequent ops of each phase.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import json
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from faultloco.cli.common import write_json
from faultloco.config import parse_override
from faultloco.envs import make_env


class OpCounter(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.stack = ["other"]
        self.kernels: collections.Counter = collections.Counter()
        self.views: collections.Counter = collections.Counter()
        self.by_op: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        phase = self.stack[-1]
        if func.is_view:
            self.views[phase] += 1
        else:
            self.kernels[phase] += 1
            self.by_op[phase][func.name()] += 1
        return func(*args, **(kwargs or {}))

    @contextlib.contextmanager
    def phase(self, label: str):
        self.stack.append(label)
        try:
            yield
        finally:
            self.stack.pop()


PHASES = [  # (attribute path on the env, label); inner phases are attributed to themselves
    ("", "_pre_physics", "pre_physics"),
    ("", "_sanitize", "sanitize"),
    ("", "_update_state", "state"),
    ("faults", "step", "faults"),
    ("", "_write_actuator_gains", "actuator_gains"),
    ("commands", "update", "commands"),
    ("terminations", "compute", "terminations"),
    ("rewards", "compute", "rewards"),
    ("", "_reset_envs", "resets"),
    ("", "_apply_pushes", "pushes"),
    ("observations", "compute", "observations"),
]


def wrap_phases(env, phases, context) -> None:
    """Run each phase method of ``env`` inside ``context(label)`` (a counter's phase, a profiler range)."""
    for path, name, label in phases:
        owner = getattr(env, path) if path else env
        fn = getattr(owner, name)

        def wrapped(*a, _fn=fn, _label=label, **k):
            with context(_label):
                return _fn(*a, **k)

        setattr(owner, name, functools.wraps(fn)(wrapped))


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="go2_rough")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=3, help="steps counted (after 2 uncounted ones); mean per step")
    p.add_argument("--top", type=int, default=0)
    p.add_argument("--out", default=None)
    p.add_argument("overrides", nargs="*", help="task overrides, key.sub=value (YAML values)")
    args = p.parse_args()
    overrides = {".".join(key): value for key, value in map(parse_override, args.overrides)}
    env = make_env(args.task, args.num_envs, "cpu", **overrides)
    gen = torch.Generator().manual_seed(0)
    actions = lambda: 0.5 * torch.randn(args.num_envs, env.num_actions, generator=gen)  # noqa: E731
    for _ in range(2):
        env.step(actions())
    counter = OpCounter()
    wrap_phases(env, PHASES, counter.phase)
    batch = [actions() for _ in range(args.steps)]
    with counter:
        for a in batch:
            env.step(a)
    per_step = {k: v / args.steps for k, v in counter.kernels.most_common()}
    result = {"task": args.task, "num_envs": args.num_envs, "overrides": args.overrides,
              "kernel_ops_per_step": sum(per_step.values()),
              "view_ops_per_step": sum(counter.views.values()) / args.steps, "kernel_ops_by_phase": per_step}
    print(json.dumps(result, indent=1))
    for phase in per_step if args.top else []:
        top = ", ".join(f"{op} {n / args.steps:.0f}" for op, n in counter.by_op[phase].most_common(args.top))
        print(f"{phase}: {top}")
    if args.out:
        write_json(Path(args.out), result)  # atomic, the CLIs' writer


if __name__ == "__main__":
    main()
