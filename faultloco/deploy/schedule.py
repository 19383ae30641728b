"""Fault and velocity-command schedules: piecewise-constant in time, from CLI strings or a YAML script.

Both are lists of (start time, value) events sorted by time; the value holds until the next event. The
first event is moved to t = 0 if the user starts later, so there is always a value (healthy / standing).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from faultloco.envs.faults import HEALTHY, canonical_name, get_pattern

__all__ = ["FaultSchedule", "CommandSchedule", "parse_faults", "parse_commands", "load_script"]


@dataclass
class _Piecewise:
    times: list[float] = field(default_factory=list)
    values: list = field(default_factory=list)

    def add(self, t: float, value) -> None:
        if t < 0:
            raise ValueError(f"schedule time must be >= 0, got {t}")
        i = bisect.bisect_right(self.times, t)
        if i > 0 and self.times[i - 1] == t:
            self.values[i - 1] = value  # a later entry at the same time wins
            return
        self.times.insert(i, t)
        self.values.insert(i, value)

    def index_at(self, t: float) -> int:
        return max(bisect.bisect_right(self.times, t + 1e-9) - 1, 0)

    def at(self, t: float):
        return self.values[self.index_at(t)]

    @property
    def events(self) -> list:
        """[(start time, value)] in time order."""
        return list(zip(self.times, self.values))


class FaultSchedule(_Piecewise):
    """Times (s) at which the active fault pattern (canonical catalogue name) changes."""

    def __init__(self, events: list[tuple[float, str]] | None = None) -> None:
        super().__init__()
        self.add(0.0, HEALTHY)
        for t, name in events or []:
            self.add(float(t), canonical_name(name))

    def mask_at(self, t: float) -> np.ndarray:
        """Failed joints at time t, bool [12] type-major."""
        return np.array(get_pattern(self.at(t)).mask, dtype=bool)


class CommandSchedule(_Piecewise):
    """Times (s) at which the body-frame command (vx, vy, wz) changes."""

    def __init__(self, events: list[tuple[float, tuple[float, float, float]]] | None = None) -> None:
        super().__init__()
        self.add(0.0, (0.0, 0.0, 0.0))
        for t, cmd in events or []:
            cmd = tuple(float(c) for c in cmd)
            if len(cmd) != 3:
                raise ValueError(f"a command is (vx, vy, wz), got {cmd}")
            self.add(float(t), cmd)


def parse_faults(text: str) -> FaultSchedule:
    """``"0:no_fail,3:LF,7:no_fail"`` -> schedule; names are fault-catalogue patterns or aliases."""
    events = []
    for item in filter(None, (s.strip() for s in text.split(","))):
        t, _, name = item.partition(":")
        if not name:
            raise ValueError(f"fault event {item!r}: expected TIME:PATTERN")
        events.append((float(t), name))
    return FaultSchedule(events)


def parse_commands(text: str) -> CommandSchedule:
    """``"0:0.3,0,0;5:0,0,0.3"`` -> schedule of (vx m/s, vy m/s, wz rad/s), body frame."""
    events = []
    for item in filter(None, (s.strip() for s in text.split(";"))):
        t, _, vals = item.partition(":")
        parts = [float(v) for v in vals.split(",")] if vals else []
        if len(parts) != 3:
            raise ValueError(f"command event {item!r}: expected TIME:VX,VY,WZ")
        events.append((float(t), parts))
    return CommandSchedule(events)


def load_script(path: str | Path) -> tuple[CommandSchedule | None, FaultSchedule | None]:
    """A YAML script ``{commands: [{t, cmd: [vx, vy, wz]}], faults: [{t, pattern}]}``; either key optional."""
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    unknown = set(data) - {"commands", "faults"}
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}; valid: commands, faults")
    cmds = faults = None
    if "commands" in data:
        cmds = CommandSchedule([(e["t"], e["cmd"]) for e in data["commands"]])
    if "faults" in data:
        faults = FaultSchedule([(e["t"], e["pattern"]) for e in data["faults"]])
    return cmds, faults
