"""Termination terms on StepState and the manager that combines them (reference.md §6).

Each term is ``term(s, **params) -> Tensor[N] bool``. The time-out is the env's job (``time_out``
below is the reference rule). Body-contact columns (docs/architecture.md): 0 base, 1-4 hips,
5-8 thighs, 9-12 calves, legs FL, FR, RL, RR.
"""

from __future__ import annotations

import copy
import inspect
import math
from typing import TYPE_CHECKING, Callable

import torch

if TYPE_CHECKING:
    from faultloco.envs.state import StepState

BASE = 0
HIPS = slice(1, 5)


def illegal_contact(s: StepState, min_legs_down: int = 2, gated_hips: str = "healthy") -> torch.Tensor:
    """Base or any hip touches while fewer than ``min_legs_down`` legs are down; else only some hips.

    With ``min_legs_down`` or more legs down the base may drag: ``gated_hips="healthy"`` terminates on
    the hips of the healthy legs (for the rear pair that is the two front hips, the reference rule, and
    it stays meaningful for a front pair); ``"front"`` always uses the two front hips (reference code).
    """
    contact = s.body_contact
    hips = contact[:, HIPS]
    full = contact[:, BASE] | hips.any(dim=1)
    if gated_hips == "healthy":
        gated = (hips & s.leg_ok).any(dim=1)
    elif gated_hips == "front":
        gated = hips[:, :2].any(dim=1)
    else:
        raise ValueError(f"illegal_contact: gated_hips must be 'healthy' or 'front', got {gated_hips!r}")
    return torch.where(s.num_legs_down < min_legs_down, full, gated)


def bad_orientation(s: StepState, limit_angle: float = 1.0) -> torch.Tensor:
    """Base tilt (angle between body z and world z) beyond ``limit_angle`` rad."""
    return -s.projected_gravity_b[:, 2] < math.cos(limit_angle)


def base_too_low(s: StepState, min_height: float = 0.05, relative_to_terrain: bool = True) -> torch.Tensor:
    """Base origin below ``min_height`` m above the terrain (mean of the pose scan) or world z = 0."""
    z = s.base_pos_w[:, 2]
    if relative_to_terrain:
        z = z - s.pose_scan_h.mean(dim=1)
    return z < min_height


def time_out(episode_length: torch.Tensor, max_episode_length: int) -> torch.Tensor:
    """Reference time-out: episode_length >= max_episode_length - 1 (1000-step episodes)."""
    return episode_length >= max_episode_length - 1


TERMS: dict[str, Callable[..., torch.Tensor]] = {
    "illegal_contact": illegal_contact,
    "bad_orientation": bad_orientation,
    "base_too_low": base_too_low,
}

_DEFAULT_TERMS = {
    "illegal_contact": {"enabled": True, "params": {}},
    "bad_orientation": {"enabled": False, "params": {"limit_angle": 1.0}},
    "base_too_low": {"enabled": False, "params": {"min_height": 0.05}},
}


def _check_params(name: str, params: dict) -> None:
    """ValueError for parameters the term does not take."""
    accepted = list(inspect.signature(TERMS[name]).parameters)[1:]
    unknown = set(params) - set(accepted)
    if unknown:
        raise ValueError(f"termination {name!r}: unknown params {sorted(unknown)}; valid: {accepted}")


class TerminationManager:
    """Evaluates the enabled termination terms; returns the OR and the per-term flags."""

    def __init__(self, cfg: dict | None):
        cfg = copy.deepcopy(cfg or {})
        unknown = set(cfg) - {"terms"}
        if unknown:
            raise ValueError(f"unknown key(s) terminations.{sorted(unknown)}; valid keys: terms")
        terms = copy.deepcopy(_DEFAULT_TERMS)
        for name, spec in (cfg.get("terms") or {}).items():
            if name not in TERMS:
                raise ValueError(f"unknown termination term {name!r}; valid terms: {', '.join(TERMS)}")
            spec = spec or {}
            bad = set(spec) - {"enabled", "params"}
            if bad:
                raise ValueError(f"terminations.terms.{name}: unknown keys {sorted(bad)}; valid: enabled, params")
            terms.setdefault(name, {"enabled": True, "params": {}})
            terms[name]["enabled"] = bool(spec.get("enabled", True))
            terms[name]["params"] = {**terms[name]["params"], **(spec.get("params") or {})}
        self.terms = {n: t["params"] for n, t in terms.items() if t["enabled"]}
        for name, params in self.terms.items():
            _check_params(name, params)

    @property
    def names(self) -> list[str]:
        """Enabled term names, in evaluation order."""
        return list(self.terms)

    def __call__(self, s: StepState) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """(terminated [N] bool, {name: flag [N] bool})."""
        flags = {name: TERMS[name](s, **params) for name, params in self.terms.items()}
        terminated = torch.zeros_like(s.num_legs_down, dtype=torch.bool)
        for flag in flags.values():
            terminated = terminated | flag
        return terminated, flags

    def compute(self, s: StepState) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Same as calling the manager."""
        return self(s)

    @staticmethod
    def log(flags: dict[str, torch.Tensor], done: torch.Tensor) -> dict[str, torch.Tensor]:
        """'Episode_Termination/<name>': number of finished envs ended by each term (0-d float32, as
        every other log entry, so that a captured step stacks them all into one tensor)."""
        return {f"Episode_Termination/{n}": (f & done).sum(dtype=torch.float32) for n, f in flags.items()}
