"""Probe for issue 6: can the MoE's expert heads run sparsely (each sample through its own head only) inside the
captured PPO update, and would it pay?

    python benchmarks/probe_grouped_mm.py --batch 98304 --dtype float32 bfloat16 [--out probe.json]

The dense dispatch that the captured update uses by default (``train_dispatch=dense``) evaluates all K heads
on every sample and keeps the routed one: K times the expert work and activation memory. The sparse dispatch
(``train_dispatch=sparse``) indexes each head's samples, which needs their count on the host, so it cannot be
captured. ``train_dispatch=grouped_mm`` uses ``torch._grouped_mm``, which takes the group boundaries as a
device tensor: sort the samples by expert, run one grouped matmul per layer, unsort. This probe times one head stage (Linear-ELU-Linear, K heads, the MoE Large
shapes by default) forward + backward both ways, eagerly and, on CUDA, captured in a CUDA graph (a capture that
needs a host sync fails, and the probe reports that), and checks that outputs and gradients agree.
On CPU it runs the agreement check only (a smoke test); the timings mean something on the GPU. On an H100 with
torch 2.11 (seventh session, docs/benchmarks.md) it did not pay: 27.6 ms against 2.1 ms dense in float32, and the
float32 grouped matmul could not be captured.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from faultloco.modules.bench import time_cuda_step
from faultloco.modules.moe import stacked_heads_dense, stacked_heads_grouped_mm

ELU = torch.nn.ELU()


def make_heads(k: int, d_in: int, hidden: int, d_out: int, dtype: torch.dtype, device: str, seed: int = 0) -> dict:
    """K heads' parameters as nn.Linear would hold them (weight [out, in])."""
    g = torch.Generator(device="cpu").manual_seed(seed)

    def param(*shape: int) -> torch.Tensor:
        return (torch.randn(*shape, generator=g) / shape[-1] ** 0.5).to(device, dtype).requires_grad_()

    return {"w1": [param(hidden, d_in) for _ in range(k)], "b1": [param(hidden) for _ in range(k)],
            "w2": [param(d_out, hidden) for _ in range(k)], "b2": [param(d_out) for _ in range(k)]}  # fmt: skip


def dense_heads(z: torch.Tensor, expert: torch.Tensor, p: dict) -> torch.Tensor:
    """Every head on every sample, then the routed one (what ``train_dispatch=dense`` runs)."""
    return stacked_heads_dense(z, expert, p["w1"], p["b1"], ELU, p["w2"], p["b2"])


def grouped_heads(z: torch.Tensor, expert: torch.Tensor, p: dict) -> torch.Tensor:
    """Each sample through its own head only, sync-free (what ``train_dispatch=grouped_mm`` runs)."""
    return stacked_heads_grouped_mm(z, expert, p["w1"], p["b1"], ELU, p["w2"], p["b2"])


IMPLEMENTATIONS = {"dense": dense_heads, "grouped_mm": grouped_heads}


def inputs(batch: int, k: int, d_in: int, dtype: torch.dtype, device: str, seed: int = 1) -> tuple:
    g = torch.Generator(device="cpu").manual_seed(seed)
    z = torch.randn(batch, d_in, generator=g).to(device, dtype).requires_grad_()
    expert = torch.randint(0, k, (batch,), generator=g).to(device)
    return z, expert


def fwd_bwd(fn, z: torch.Tensor, expert: torch.Tensor, p: dict, g_out: torch.Tensor) -> None:
    y = fn(z, expert, p)
    y.backward(g_out)


def agreement(batch: int, k: int, d_in: int, hidden: int, d_out: int, dtype: torch.dtype, device: str) -> dict:
    """Largest |difference| between the two implementations in the output and in every gradient, relative to the
    largest |value| of the dense one."""
    results = {}
    for name, fn in IMPLEMENTATIONS.items():
        p = make_heads(k, d_in, hidden, d_out, dtype, device)
        z, expert = inputs(batch, k, d_in, dtype, device)
        y = fn(z, expert, p)
        y.backward(torch.ones_like(y) * 0.5 + y.detach())  # a gradient that depends on the output
        grads = {"z": z.grad, **{f"{n}{i}": t.grad for n, ts in p.items() for i, t in enumerate(ts)}}
        results[name] = {"y": y.detach(), **grads}
    a, b = results["dense"], results["grouped_mm"]
    return {key: float((a[key].float() - b[key].float()).abs().max() / a[key].float().abs().max()) for key in a}


def time_impl(fn, batch: int, k: int, d_in: int, hidden: int, d_out: int, dtype: torch.dtype, iters: int,
              graph: bool) -> dict:  # fmt: skip
    device = "cuda"
    p = make_heads(k, d_in, hidden, d_out, dtype, device)
    z, expert = inputs(batch, k, d_in, dtype, device)
    g_out = torch.randn(batch, d_out, device=device, dtype=dtype)
    return time_cuda_step(lambda: fwd_bwd(fn, z, expert, p, g_out), iters, graph)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=98304, help="mini-batch size (16384 x 24 / 4 by default)")
    ap.add_argument("--experts", type=int, default=4)
    ap.add_argument("--in-dim", type=int, default=128, help="the encoder's latent width")
    ap.add_argument("--hidden", type=int, default=128, help="each head's hidden width")
    ap.add_argument("--out-dim", type=int, default=12)
    ap.add_argument("--dtype", nargs="+", default=["float32", "bfloat16"])
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    report: dict = {"torch": torch.__version__, "device": args.device, "shapes": vars(args) | {"out": None}}
    if args.device.startswith("cuda"):
        report["device_name"] = torch.cuda.get_device_name()
    for dtype_name in args.dtype:
        dtype = getattr(torch, dtype_name)
        row: dict = {}
        shape = (args.experts, args.in_dim, args.hidden, args.out_dim)
        try:
            row["max_rel_diff"] = agreement(min(args.batch, 4096), *shape, dtype, args.device)
        except Exception as e:
            row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"
        if args.device.startswith("cuda") and "error" not in row:
            for name, fn in IMPLEMENTATIONS.items():
                for graph in (False, True):
                    row[f"{name}_{'graph' if graph else 'eager'}"] = time_impl(
                        fn, args.batch, *shape, dtype, args.iters, graph)
        report[dtype_name] = row
        print(dtype_name, json.dumps(row, indent=1))
    if args.out:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
    return report


if __name__ == "__main__":
    main()
