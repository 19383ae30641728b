"""PCGrad (Yu et al. 2020, "Gradient Surgery for Multi-Task Learning") on the per-fault-mode PPO gradients.

The released MoE was trained with ``use_pcgrad: true`` (reference.md §7.1), but no public code implements it.
What is here is the published algorithm applied the way the paper's setting suggests: each fault condition (the
env's ``expert`` index) is a task, and the parameters every task reaches (the MoE's shared encoder; for a
monolithic or learned-gate policy, all of its policy parameters) get the sum of the per-task gradients after
each has been projected off the normal plane of every other task's gradient it conflicts with. Parameters only
one task reaches (an explicitly routed expert head, its row of the std table) keep their plain gradient, which is
also what PCGrad gives them, since their per-task gradients do not overlap.

Everything stays on the device (no host sync, static shapes), so it can run inside a captured mini-batch step.
"""

from __future__ import annotations

import torch

__all__ = ["conflict_share", "project_conflicting"]


def project_conflicting(grads: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """PCGrad's projection of ``grads`` ``[K, P]`` (one flat gradient per task) -> ``[K, P]``.

    For every task i, in a random order of all tasks j (itself included, as in the authors' code, where it never
    projects: g_i . g_i >= 0), whenever the running g_i conflicts with the original g_j (negative dot product),
    g_i loses its component along g_j. A task with no samples has a zero gradient and changes nothing.
    """
    if grads.dim() != 2:
        raise ValueError(f"project_conflicting expects [tasks, params], got shape {tuple(grads.shape)}")
    k = grads.shape[0]
    order = torch.argsort(torch.rand(k, k, device=grads.device, generator=generator), dim=1)
    sq_norms = (grads * grads).sum(dim=1)
    projected = grads.clone()
    for step in range(k):
        idx = order[:, step]
        other = grads.index_select(0, idx)
        dots = (projected * other).sum(dim=1)
        scale = torch.where(dots < 0, dots / sq_norms.index_select(0, idx).clamp_min(1e-30), torch.zeros_like(dots))
        projected = projected - scale.unsqueeze(1) * other
    return projected


def conflict_share(grads: torch.Tensor) -> torch.Tensor:
    """Share of task pairs (both with a nonzero gradient) whose gradients conflict, a 0-d tensor (0 if none)."""
    nonzero = (grads * grads).sum(dim=1) > 0
    dots = grads @ grads.T
    upper = torch.triu(torch.ones_like(dots, dtype=torch.bool), diagonal=1)
    pairs = upper & nonzero.unsqueeze(0) & nonzero.unsqueeze(1)
    conflicts = (pairs & (dots < 0)).sum()
    return conflicts.float() / pairs.sum().clamp_min(1).float()
