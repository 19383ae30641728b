"""The env's per-step log scalars stacked into one tensor, so that a captured step copies them out at once."""

from __future__ import annotations

import torch


class PackedLog:
    """The log of a captured step (``{name: tensor}``), built while the graph records.

    The 0-d float32 entries (all of the env's, about 30) are stacked into :attr:`buffer`, one kernel of the graph
    that every replay rewrites; :meth:`unpack` copies that buffer once and hands the entries out as views of the
    copy, where a copy per entry would cost a kernel launch each at every step. Entries of another shape or dtype
    are copied one by one.
    """

    def __init__(self, log: dict[str, torch.Tensor]) -> None:
        self.keys = list(log)
        self._stacked = [k for k, v in log.items() if v.dim() == 0 and v.dtype == torch.float32]
        stacked = set(self._stacked)
        self._rest = {k: v for k, v in log.items() if k not in stacked}
        self.buffer = torch.stack([log[k] for k in self._stacked]) if self._stacked else None
        """The graph's static output: the stacked entries, in the order of ``self._stacked``."""

    def unpack(self) -> dict[str, torch.Tensor]:
        """A copy of the log, in the log's order; nothing in it aliases the graph's buffers."""
        out = {k: v.clone() for k, v in self._rest.items()}
        if self.buffer is not None:
            out.update(zip(self._stacked, self.buffer.clone().unbind(0)))
        return {k: out[k] for k in self.keys}
