"""Sync-free per-expert helpers: one-hot, counts, and per-sample rows of a small table with a cheap backward.

``table[expert]`` (advanced indexing) is exact, but its backward is ``index_put_`` with accumulation, whose CUDA
kernel serialises over duplicate indices. A PPO mini-batch sends 98,304 samples into 4 expert rows, and on an
H100 that one backward took 4.5 ms per mini-batch, 89 of the 256 ms of kernel time of the MoE Large update
(``benchmarks/profile_ppo.py``, seventh session; docs/benchmarks.md). :func:`expert_rows` gives the same values as a
one-hot weighted sum over the K rows, whose backward is a plain reduction over the batch, without a host sync.
"""

from __future__ import annotations

import torch

__all__ = ["expert_counts", "expert_one_hot", "expert_rows"]


def expert_one_hot(expert: torch.Tensor, num_experts: int, dtype: torch.dtype = torch.bool) -> torch.Tensor:
    """``[..., K]`` one-hot of an integer index by comparison with ``arange(K)``: no range check and no read of
    the index on the host (``torch.bincount`` reads its maximum there on CUDA), so it fits a captured CUDA graph."""
    return (expert.unsqueeze(-1) == torch.arange(num_experts, device=expert.device)).to(dtype)


def expert_counts(expert: torch.Tensor, num_experts: int) -> torch.Tensor:
    """Samples per expert ``[K]`` of a flat index tensor, without a host sync."""
    return expert_one_hot(expert, num_experts).sum(0)


def expert_rows(table: torch.Tensor, expert: torch.Tensor) -> torch.Tensor:
    """``table[expert]`` for a ``[K, ...]`` table and an integer index ``[...]``, as ``sum_k onehot_k * table[k]``.

    Each sum has one nonzero term, so the values equal the indexing exactly (for finite tables); the gradient of
    row k is the sum of the gradients of the samples routed to k, and exactly 0 for a row no sample uses."""
    one_hot = expert_one_hot(expert, table.shape[0], table.dtype)  # [..., K]
    one_hot = one_hot.reshape(*one_hot.shape, *([1] * (table.dim() - 1)))  # [..., K, 1...]
    return (one_hot * table).sum(dim=expert.dim())
