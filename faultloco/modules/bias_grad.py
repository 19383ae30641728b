"""Linear layers whose bias gradient is a matrix product instead of a column sum.

autograd takes ``nn.Linear``'s bias gradient as ``grad_out.sum(0)``. Over a PPO mini-batch (98,304 rows) on an
H100 that reduction ran at about 81 µs per call, about a fifth of the memory bandwidth: 17 such sums per MoE Large
mini-batch step (16 of them bias gradients) took 27.6 ms of its update's 164 ms of kernel time, the MLP Large's 8
took 13.5 of 82 (``benchmarks/profile_ppo.py``, docs/benchmarks.md, twentieth session). ``ones[1, B] @ grad_out``
is the same sum as one cuBLAS product, which streams the gradient once: on the H100 the column sums fell from
32.8 to 5.7 ms per MoE Large update and the captured update from 172 to 153 ms (twenty-first session). With TF32
on, the product rounds its inputs to TF32 as every weight gradient already is. The forward, the input and weight
gradients and the parameters are those of ``nn.Linear``; outside autograd (``no_grad``, inference, tracing, ONNX
export) the layer is ``F.linear`` exactly.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["MatmulBiasGradLinear", "linear", "use_matmul_bias_grad"]


class _LinearMatmulBiasGrad(torch.autograd.Function):
    @staticmethod
    @torch.amp.custom_fwd(device_type="cuda")
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        rows = x.reshape(-1, x.shape[-1])
        ctx.save_for_backward(rows, weight)
        ctx.input_shape = x.shape
        return torch.addmm(bias, rows, weight.t()).reshape(*x.shape[:-1], weight.shape[0])

    @staticmethod
    @torch.amp.custom_bwd(device_type="cuda")
    def backward(ctx, grad: torch.Tensor):
        rows, weight = ctx.saved_tensors
        g = grad.reshape(-1, weight.shape[0])
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = (g @ weight.to(g.dtype)).reshape(ctx.input_shape)
        if ctx.needs_input_grad[1]:
            grad_w = g.t() @ rows.to(g.dtype)
        if ctx.needs_input_grad[2]:
            grad_b = (g.new_ones(1, g.shape[0]) @ g).squeeze(0)
        return grad_x, grad_w, grad_b


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """``F.linear`` whose bias gradient is one matrix product; plain ``F.linear`` outside autograd (no grad,
    tracing, compiling, ONNX export) or without a bias."""
    if (bias is None or not torch.is_grad_enabled() or torch.jit.is_tracing() or torch.jit.is_scripting()
            or torch.compiler.is_compiling() or torch.onnx.is_in_onnx_export()):
        return F.linear(x, weight, bias)
    return _LinearMatmulBiasGrad.apply(x, weight, bias)


class MatmulBiasGradLinear(nn.Linear):
    """``nn.Linear`` with the bias gradient of :func:`linear`; same parameters and state dict."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return linear(x, self.weight, self.bias)


def use_matmul_bias_grad(module: nn.Module) -> int:
    """Turn every plain ``nn.Linear`` inside ``module`` into a :class:`MatmulBiasGradLinear` in place (parameters,
    hooks and state-dict keys stay as they are), and set ``linear_fn = linear`` on every submodule that has a
    ``linear_fn`` attribute (layers computed functionally, like the MoE's stacked expert heads); returns how
    many layers and modules changed."""
    changed = 0
    for layer in module.modules():
        if type(layer) is nn.Linear:
            layer.__class__ = MatmulBiasGradLinear
            changed += 1
        elif hasattr(layer, "linear_fn"):
            layer.linear_fn = linear
            changed += 1
    return changed
