"""PCGrad (Yu et al. 2020, "Gradient Surgery for Multi-Task Learning") on the per-fault-mode PPO gradients.

The released MoE was trained with ``use_pcgrad: true`` (reference.md §7.1), but no public code implements it.
What is here is the published algorithm applied the way the paper's setting suggests: each fault condition (the
env's ``expert`` index) is a task, and the parameters every task reaches (the MoE's shared encoder; for a
monolithic or learned-gate policy, all of its policy parameters) get the sum of the per-task gradients after
each has been projected off the normal plane of every other task's gradient it conflicts with. Parameters only
one task reaches (an explicitly routed expert head, its row of the std table) keep their plain gradient, which is
also what PCGrad gives them, since their per-task gradients do not overlap.

Everything stays on the device (no host sync, static shapes), so it can run inside a captured mini-batch step.

The per-task gradients come one of two ways. Where the shared parameters are one module whose output for a sample
depends only on that sample and reaches the loss only through the rest of the network (the MoE's encoder: a
model's ``pcgrad_shared_module()``), task k's gradient is the backward pass through that module alone of the
loss's gradient at its output, masked to task k's samples (:func:`task_gradients_through_output`): one ordinary
backward, then a batched one through the encoder. Otherwise (an MLP, a learned gate) each task's loss is
backpropagated through the whole network, all tasks in one batched pass (:func:`task_gradients_of_losses`).
"""

from __future__ import annotations

import torch

__all__ = [
    "OutputCapture",
    "conflict_share",
    "project_conflicting",
    "task_gradients_of_losses",
    "task_gradients_through_output",
]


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


def _flat(grads: tuple, params: list[torch.nn.Parameter], k: int) -> torch.Tensor:
    return torch.cat([(torch.zeros(k, p.numel(), dtype=p.dtype, device=p.device) if g is None else g.reshape(k, -1))
                      for p, g in zip(params, grads)], dim=1).float()


def task_gradients_of_losses(task_losses: torch.Tensor, params: list[torch.nn.Parameter]) -> torch.Tensor:
    """Each task's gradient ``[K, P]`` (flat, float32) of ``task_losses`` ``[K]``, in one vmapped backward pass
    (a row of the identity per task). The graph is kept for the loss's own backward."""
    k = task_losses.shape[0]
    basis = torch.eye(k, dtype=task_losses.dtype, device=task_losses.device)
    grads = torch.autograd.grad(task_losses, params, grad_outputs=basis, retain_graph=True, allow_unused=True,
                                is_grads_batched=True)
    return _flat(grads, params, k)


def task_gradients_through_output(output: torch.Tensor, output_grad: torch.Tensor, task_mask: torch.Tensor,
                                  params: list[torch.nn.Parameter]) -> torch.Tensor:
    """Each task's gradient ``[K, P]`` of the parameters behind ``output`` ``[B, ...]``, given the loss's gradient at
    it (``output_grad``) and which samples belong to each task (``task_mask`` ``[K, B]``): one batched backward
    pass through the module that made ``output``. Exact when each sample's output depends on that sample alone."""
    if output_grad.shape != output.shape or task_mask.shape[1] != output.shape[0]:
        raise ValueError(f"PCGrad: output {tuple(output.shape)}, its gradient {tuple(output_grad.shape)} and the task "
                         f"mask {tuple(task_mask.shape)} disagree on the samples")
    mask = task_mask.to(output_grad.dtype).reshape(*task_mask.shape, *([1] * (output.dim() - 1)))
    grads = torch.autograd.grad(output, params, grad_outputs=mask * output_grad.unsqueeze(0), allow_unused=True,
                                is_grads_batched=True)
    return _flat(grads, params, task_mask.shape[0])


class OutputCapture:
    """A forward hook that keeps a module's output from the first call after :meth:`arm` (the update's forward
    pass; the aux losses may call the module again). :meth:`take` hands it over and forgets it."""

    def __init__(self, module: torch.nn.Module) -> None:
        self._armed, self._output = False, None
        self._handle = module.register_forward_hook(self._hook)

    def _hook(self, module: torch.nn.Module, inputs: tuple, output: torch.Tensor) -> None:
        if self._armed:
            self._armed, self._output = False, output

    def arm(self) -> None:
        self._armed, self._output = True, None

    def take(self) -> torch.Tensor:
        output, self._armed, self._output = self._output, False, None
        if not isinstance(output, torch.Tensor) or not output.requires_grad:
            raise RuntimeError("PCGrad: the shared module's output was not captured with a graph in the update's "
                               "forward pass (is the model's pcgrad_shared_module() called by its forward?)")
        return output
