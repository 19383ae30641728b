"""Masked updates of persistent buffers, in place and in one kernel.

``buf.copy_(torch.where(mask, new, buf))`` is two kernels per update (the where into a temporary, then the copy);
at about 30 such updates in each env step and 2-3 µs per captured node, writing the where straight into the
buffer saves about 0.1 ms of the step. In place, so a captured graph keeps reading the same storage.
"""

from __future__ import annotations

import torch


def masked_assign(buf: torch.Tensor, mask: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
    """``buf[mask] = new[mask]`` with ``mask`` and ``new`` (a tensor: torch.where has no ``out=`` for a scalar)
    broadcast to ``buf``'s shape, ``new`` of a dtype that casts to ``buf``'s; returns ``buf``."""
    return torch.where(mask, new, buf, out=buf)
