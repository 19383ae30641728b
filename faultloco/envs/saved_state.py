"""Saving and restoring named tensor attributes, the one mechanism behind every manager's get_state/set_state.

Restores copy in place: a captured CUDA graph keeps the buffers it was recorded with, so a buffer must never be
replaced by a new tensor.
"""

from __future__ import annotations

import torch


def tensor_state(owner, names: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """Copies of ``owner``'s tensor attributes ``names``."""
    return {name: getattr(owner, name).clone() for name in names}


def load_tensor_state(owner, names: tuple[str, ...], state: dict[str, torch.Tensor], optional: tuple[str, ...] = ()
                      ) -> None:
    """Copy ``state[name]`` into ``owner.<name>`` in place for each of ``names``; a name in ``optional`` may be
    missing (state saved before it existed). A missing name or a shape that differs is a ValueError naming it."""
    for name in names:
        if name not in state:
            if name in optional:
                continue
            raise ValueError(f"saved state of {type(owner).__name__} has no {name!r}")
        own, value = getattr(owner, name), state[name]
        if own.shape != value.shape:
            raise ValueError(f"saved {type(owner).__name__}.{name} has shape {tuple(value.shape)}, "
                             f"this one {tuple(own.shape)}")
        own.copy_(value.to(own.device))
