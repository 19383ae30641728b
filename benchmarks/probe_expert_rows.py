"""Probe for issue 6: the per-sample rows of a small per-expert table, by indexing against ``expert_rows``.

    python benchmarks/probe_expert_rows.py [--batch 98304] [--experts 4] [--width 12] [--out probe.json]

``MoEGaussianDistribution`` gathers each sample's std from its ``[K, A]`` per-expert table. By indexing,
``table[expert]``, the backward is an accumulating ``index_put_`` that CUDA serialises over duplicate indices: 89
of the 256 ms of kernel time of the MoE Large update on an H100 (seventh session, docs/benchmarks.md).
:func:`faultloco.modules.expert_rows.expert_rows` computes the same rows as a one-hot weighted sum. This probe
times forward + backward of both at the PPO mini-batch shape, eagerly and captured in a CUDA graph, in the same
process, and checks that the values and the table's gradients agree. On CPU it runs the agreement check only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from faultloco.modules.bench import time_cuda_step
from faultloco.modules.expert_rows import expert_rows


def index_rows(table: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
    """The old gather: advanced indexing (backward: accumulating ``index_put_``)."""
    return table[expert]


IMPLEMENTATIONS = {"index": index_rows, "expert_rows": expert_rows}


def inputs(batch: int, k: int, width: int, device: str, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator(device="cpu").manual_seed(seed)
    table = torch.rand(k, width, generator=g).add_(0.5).to(device).requires_grad_()
    expert = torch.randint(0, k, (batch,), generator=g).to(device)
    return table, expert


def agreement(batch: int, k: int, width: int, device: str) -> dict[str, float]:
    """Largest |difference| of the rows and of the table's gradient between the two implementations."""
    out = {}
    for name, fn in IMPLEMENTATIONS.items():
        table, expert = inputs(batch, k, width, device)
        rows = fn(table, expert)
        rows.backward(rows.detach() * 0.5 + 1.0)  # a gradient that depends on the values
        out[name] = (rows.detach(), table.grad)
    (ra, ga), (rb, gb) = out["index"], out["expert_rows"]
    return {"rows": float((ra - rb).abs().max()), "grad": float((ga - gb).abs().max() / ga.abs().max())}


def time_impl(fn, batch: int, k: int, width: int, iters: int, graph: bool) -> dict:
    table, expert = inputs(batch, k, width, "cuda")
    g_out = torch.randn(batch, width, device="cuda")

    def step() -> None:
        table.grad = None
        fn(table, expert).backward(g_out)

    return time_cuda_step(step, iters, graph)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=98304, help="mini-batch size (16384 x 24 / 4 by default)")
    ap.add_argument("--experts", type=int, default=4)
    ap.add_argument("--width", type=int, default=12, help="row width (the action dim for the std table)")
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    report: dict = {"torch": torch.__version__, "device": args.device, "shapes": vars(args) | {"out": None}}
    report["max_diff"] = agreement(min(args.batch, 4096), args.experts, args.width, args.device)
    if args.device.startswith("cuda"):
        report["device_name"] = torch.cuda.get_device_name()
        for name, fn in IMPLEMENTATIONS.items():
            for graph in (False, True):
                report[f"{name}_{'graph' if graph else 'eager'}"] = time_impl(
                    fn, args.batch, args.experts, args.width, args.iters, graph)
    print(json.dumps(report, indent=1))
    if args.out:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    return report


if __name__ == "__main__":
    main()
