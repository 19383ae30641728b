"""The env's random draws, which a compiled step takes ahead of its compiled code.

Why: torch.compile cannot trace a draw from a ``torch.Generator``. Each draw splits the compiled step in two, and
the small ops around each draw stay unfused kernels of their own (``torch._dynamo.explain`` found 47 graph breaks
in go2_rough's post-physics step on CPU; 10 with this module, all at Warp launches). The step's draws do not
depend on the data: their kinds and shapes are fixed by the env's size and config, and nothing branches on values.
So the first step runs eagerly and records them (:meth:`StepRandom.recording`). Every later step makes the same
calls, in the same order, before the compiled code runs, and the compiled code takes the results in turn
(:meth:`StepRandom.ahead`). The same calls on the same generator in the same order give the same numbers, bit for
bit, so the compiled step draws what the eager one does.

Outside those two contexts every draw goes straight to the generator, as a plain ``torch.rand`` would.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

Call = tuple  # (kind, shape) or ("randint", shape, low, high)


class StepRandom:
    """One generator's draws for the env and its managers (see the module docstring)."""

    def __init__(self, generator: torch.Generator, device: torch.device | str):
        self.generator = generator
        self.device = torch.device(device)
        self.tapes: dict[str, list[Call]] = {}
        """The recorded draws of each named phase ("pre", "post"), in call order."""
        self._recording: list[Call] | None = None
        self._ahead_calls: list[Call] | None = None  # the tape being taken ahead, None outside ahead()
        self._ahead: list[torch.Tensor] = []
        self._next = 0

    @classmethod
    def wrap(cls, source: "StepRandom | torch.Generator", device: torch.device | str) -> "StepRandom":
        """A manager's draws: the env's shared ``StepRandom``, or a plain generator (managers built on their own)."""
        return source if isinstance(source, StepRandom) else cls(source, device)

    # ------------------------------------------------------------------ draws
    def rand(self, *shape: int) -> torch.Tensor:
        return self._draw(("rand", _ints(shape)))

    def randn(self, *shape: int) -> torch.Tensor:
        return self._draw(("randn", _ints(shape)))

    def randint(self, low: int, high: int, shape: tuple[int, ...]) -> torch.Tensor:
        return self._draw(("randint", _ints(shape), int(low), int(high)))

    def _draw(self, call: Call) -> torch.Tensor:
        if self._ahead_calls is not None:
            i = self._next
            if i >= len(self._ahead_calls) or self._ahead_calls[i] != call:
                expected = self._ahead_calls[i] if i < len(self._ahead_calls) else "no more draws"
                raise RuntimeError(f"StepRandom: draw {i} of this step is {call}, but the recorded step drew "
                                   f"{expected}; the step's draws must not depend on the data")
            self._next = i + 1
            return self._ahead[i]
        if self._recording is not None:
            self._recording.append(call)
        return self._make(call)

    def _make(self, call: Call) -> torch.Tensor:
        kind, shape = call[0], call[1]
        g, dev = self.generator, self.device
        if kind == "rand":
            return torch.rand(shape, device=dev, generator=g)
        if kind == "randn":
            return torch.randn(shape, device=dev, generator=g)
        return torch.randint(call[2], call[3], shape, device=dev, generator=g)

    # ------------------------------------------------------------------ phases
    @contextmanager
    def recording(self, phase: str) -> Iterator[None]:
        """Run one phase eagerly and keep its draws as the phase's tape."""
        self._recording = []
        try:
            yield
            self.tapes[phase] = self._recording
        finally:
            self._recording = None

    @contextmanager
    def ahead(self, phase: str) -> Iterator[None]:
        """Draw the phase's tape now; the code inside takes the results in order and must take them all."""
        calls = self.tapes[phase]
        self._ahead = [self._make(c) for c in calls]
        self._ahead_calls, self._next = calls, 0
        try:
            yield
            if self._next != len(calls):
                raise RuntimeError(f"StepRandom: the step took {self._next} of the {len(calls)} draws recorded for "
                                   f"{phase!r}; the step's draws must not depend on the data")
        finally:
            self._ahead_calls, self._ahead, self._next = None, [], 0


def _ints(shape) -> tuple[int, ...]:
    if len(shape) == 1 and isinstance(shape[0], (tuple, list, torch.Size)):
        shape = shape[0]
    return tuple(int(s) for s in shape)
