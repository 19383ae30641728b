"""Terrain curriculum: per-env terrain level (row) and fixed terrain type (column).

Modes:
- ``game`` (legged_gym / IsaacLab / mjlab rule, which the reference lacks): at reset, promote if the
  robot walked more than ``promote_fraction_of_tile`` of a tile from its spawn origin, demote if it
  walked less than ``demote_fraction_of_command`` x |cmd| x the full episode length (as in those codes, so a
  robot that falls early is demoted; before the fifteenth session the ending episode's own duration, which
  spared it). Envs pushed above their cap
  are re-drawn uniformly in [0, cap] (``beyond_top: redraw``) or kept at the cap (``stay``).
- ``tracking``: the game rule measured against the commanded path instead of a tile and |cmd| x time. Without a
  heading command a yaw-rate command curves the path, so a perfect tracker of go2_rough's commands ends its
  episode 2.1 m from its spawn (median) and the ``game`` rule demotes it 45 % of the time and promotes it 4 %
  (docs/results.md, eighth session): the levels sink to 0. Here the env integrates the commanded twist from the
  spawn heading (:meth:`start_paths`, :meth:`advance_paths`); an episode that timed out is promoted if the robot
  got ``promote_fraction_of_path`` of the commanded displacement away from its spawn and that displacement is
  at least ``min_path_for_promotion``; it is demoted if it got less than ``demote_fraction_of_path`` of it, or if
  the episode was terminated (a fall).
- ``random_capped`` (reference.md §1 "Terrain"): every reset re-draws the level uniformly in [0, cap].
- ``fixed``: levels never change after ``reset_levels``.

The cap depends on the fault: per expert (``level_caps``), optionally per pattern (``pattern_caps``,
after ``bind_fault_classes``). Pass the expert of the episode's sampled fault (FaultManager's
``episode_expert``), not the current label, which says healthy before a mid-episode onset.
Column of env i: floor(i / (num_envs / num_cols)), as IsaacLab.
"""

from __future__ import annotations

import copy

import torch

from faultloco.envs.faults import EXPERT_NAMES, canonical_name
from faultloco.envs.inplace import masked_assign
from faultloco.envs.saved_state import load_tensor_state, tensor_state
from faultloco.envs.step_random import StepRandom

MODES = ("game", "tracking", "random_capped", "fixed")

_DEFAULTS = {
    "mode": "game",
    "max_init_level": 5,
    "promote_fraction_of_tile": 0.5,
    "demote_fraction_of_command": 0.5,
    "promote_fraction_of_path": 0.8,  # tracking mode
    "demote_fraction_of_path": 0.5,
    "min_path_for_promotion": 1.0,  # m
    "beyond_top": "redraw",
    "level_caps": {"healthy": 9, "front_leg": 4, "rear_leg": 4, "rear_pair": 1, "front_pair": 1},
    "pattern_caps": {},
}


def _merge(defaults: dict, cfg: dict | None, where: str) -> dict:
    """Defaults overridden by cfg (dict values replace, not merge); unknown keys are an error."""
    out = copy.deepcopy(defaults)
    for key, value in (cfg or {}).items():
        if key not in defaults:
            raise ValueError(f"unknown key {where}.{key}; valid keys: {', '.join(defaults)}")
        out[key] = value
    return out


class TerrainCurriculum:
    """Per-env terrain levels under a fault-dependent cap; ``levels`` and ``cols`` are [N] long."""

    def __init__(
        self,
        cfg: dict | None,
        num_envs: int,
        num_rows: int,
        num_cols: int,
        device: torch.device | str,
        generator: torch.Generator | StepRandom,
        tile_size: float = 8.0,
    ):
        self.cfg = _merge(_DEFAULTS, cfg, "curriculum")
        if self.cfg["mode"] not in MODES:
            raise ValueError(f"curriculum.mode {self.cfg['mode']!r} unknown; valid: {', '.join(MODES)}")
        if self.cfg["beyond_top"] not in ("redraw", "stay"):
            raise ValueError(f"curriculum.beyond_top must be 'redraw' or 'stay', got {self.cfg['beyond_top']!r}")
        self.num_envs, self.num_rows, self.num_cols = num_envs, num_rows, num_cols
        self.device = torch.device(device)
        self.random = StepRandom.wrap(generator, device)
        self.promote_distance = float(self.cfg["promote_fraction_of_tile"]) * tile_size
        self.expert_caps = self._expert_cap_table()
        self.class_caps: torch.Tensor | None = None
        ids = torch.arange(num_envs, device=self.device)
        self.cols = torch.div(ids * num_cols, num_envs, rounding_mode="floor").clamp(max=num_cols - 1)
        top = num_rows - 1 if self.cfg["max_init_level"] is None else min(int(self.cfg["max_init_level"]), num_rows - 1)
        self.max_init_level = top
        self.levels = self._uniform_upto(torch.full((num_envs,), top, dtype=torch.long, device=self.device))
        self.path_xy = torch.zeros(num_envs, 2, device=self.device)  # commanded displacement (tracking mode), m
        self.path_yaw = torch.zeros(num_envs, device=self.device)  # commanded heading along it, rad

    def _expert_cap_table(self) -> torch.Tensor:
        """Cap per expert index, clamped to the top row; experts not listed get the top row."""
        caps = dict(self.cfg["level_caps"] or {})
        unknown = set(caps) - set(EXPERT_NAMES)
        if unknown:
            raise ValueError(f"curriculum.level_caps: unknown experts {sorted(unknown)}; valid: {EXPERT_NAMES}")
        top = self.num_rows - 1
        table = [top if caps.get(name) is None else min(int(caps[name]), top) for name in EXPERT_NAMES]
        return torch.tensor(table, dtype=torch.long, device=self.device)

    def bind_fault_classes(self, class_names: list[str]) -> None:
        """Per-class caps from ``pattern_caps`` (names or aliases), for ``fault_class`` in update."""
        caps = {canonical_name(k): v for k, v in (self.cfg["pattern_caps"] or {}).items()}
        table = [min(int(caps[n]), self.num_rows - 1) if n in caps else -1 for n in class_names]
        self.class_caps = torch.tensor(table, dtype=torch.long, device=self.device)

    def caps(self, expert: torch.Tensor, fault_class: torch.Tensor | None = None) -> torch.Tensor:
        """Max level [N] per env: the pattern's cap if configured, else its expert's."""
        cap = self.expert_caps[expert.to(self.device)]
        if fault_class is not None and self.class_caps is not None:
            per_class = self.class_caps[fault_class.to(self.device)]
            cap = torch.where(per_class >= 0, per_class, cap)
        return cap

    def _uniform_upto(self, cap: torch.Tensor) -> torch.Tensor:
        """Uniform integer in [0, cap] per env (inclusive)."""
        u = self.random.rand(self.num_envs)
        return torch.minimum((u * (cap + 1).float()).long(), cap)

    def reset_levels(
        self, mask: torch.Tensor, expert: torch.Tensor, fault_class: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Initial levels for masked envs: uniform in [0, min(max_init_level, cap)]."""
        cap = torch.clamp(self.caps(expert, fault_class), max=self.max_init_level)
        masked_assign(self.levels, mask.to(self.device), self._uniform_upto(cap))
        return self.levels

    # -- the commanded path (tracking mode) ---------------------------------------------------------------
    def start_paths(self, mask: torch.Tensor, yaw: torch.Tensor) -> None:
        """Start the masked envs' commanded paths at their spawn heading ``yaw`` [N] (rad)."""
        self.path_xy.masked_fill_(mask.unsqueeze(-1), 0.0)
        masked_assign(self.path_yaw, mask, yaw)

    def advance_paths(self, command: torch.Tensor, dt: float) -> None:
        """Integrate one step of the base-frame command ``[vx, vy, wz]`` [N, 3] along the commanded heading (only
        in tracking mode: the other modes never read the path)."""
        if self.cfg["mode"] != "tracking":
            return
        c, s = torch.cos(self.path_yaw), torch.sin(self.path_yaw)
        vx, vy = command[:, 0], command[:, 1]
        self.path_xy += torch.stack((c * vx - s * vy, s * vx + c * vy), dim=-1) * dt
        self.path_yaw += command[:, 2] * dt

    @property
    def path_length(self) -> torch.Tensor:
        """|commanded displacement| [N] since the envs' last reset (m)."""
        return torch.linalg.norm(self.path_xy, dim=-1)

    def update(
        self,
        mask: torch.Tensor,
        distance: torch.Tensor,
        command_speed: torch.Tensor,
        episode_length_s: float | torch.Tensor,
        expert: torch.Tensor,
        fault_class: torch.Tensor | None = None,
        time_out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """New levels for the masked (resetting) envs; returns ``levels``.

        distance [N]: m walked from the spawn origin (xy); command_speed [N]: |cmd| (m/s);
        episode_length_s: the full episode length (s, scalar or [N]; the game rule's |cmd| x time);
        expert/fault_class [N]: of the next episode;
        time_out [N] bool: the episode ended by time-out, not termination (needed by the tracking mode).
        """
        cap = self.caps(expert, fault_class)
        mode = self.cfg["mode"]
        if mode == "random_capped":
            new = self._uniform_upto(cap)
        elif mode in ("game", "tracking"):
            new = self._capped(self.levels + self.verdicts(distance, command_speed, episode_length_s, time_out), cap)
        else:
            new = torch.minimum(self.levels, cap)
        masked_assign(self.levels, mask.to(self.device), new)
        return self.levels

    def verdicts(
        self,
        distance: torch.Tensor,
        command_speed: torch.Tensor,
        episode_length_s: float | torch.Tensor,
        time_out: torch.Tensor | None = None,
        mode: str | None = None,
    ) -> torch.Tensor:
        """+1 (promote), -1 (demote) or 0 per env for the ending episodes, by the rule of ``mode`` (``game`` or
        ``tracking``; default: this curriculum's), before caps; arguments as in :meth:`update`. Changes nothing,
        so one episode can be judged by both rules (results/scripts/curriculum_tracker.py)."""
        mode = mode or self.cfg["mode"]
        if mode == "game":
            up = distance > self.promote_distance
            required = float(self.cfg["demote_fraction_of_command"]) * command_speed * episode_length_s
            down = distance < required
        elif mode == "tracking":  # against the commanded path (module docstring)
            if time_out is None:
                raise ValueError("curriculum.mode 'tracking' needs the episodes' time_out flags in update()")
            time_out = time_out.to(self.device)
            path = self.path_length
            up = time_out & (path >= float(self.cfg["min_path_for_promotion"]))
            up &= distance >= float(self.cfg["promote_fraction_of_path"]) * path
            down = ~time_out | (distance < float(self.cfg["demote_fraction_of_path"]) * path)
        else:
            raise ValueError(f"curriculum mode {mode!r} has no promote/demote rule; rules: game, tracking")
        return up.long() - (down & ~up).long()

    def _capped(self, level: torch.Tensor, cap: torch.Tensor) -> torch.Tensor:
        """Levels of at least 0; those above the cap re-drawn in [0, cap] (``beyond_top: redraw``) or kept at it."""
        level = level.clamp(min=0)
        beyond = level > cap
        if self.cfg["beyond_top"] == "redraw":
            return torch.where(beyond, self._uniform_upto(cap), level)
        return torch.minimum(level, cap)

    @property
    def mean_level(self) -> torch.Tensor:
        """Mean terrain level over envs (0-d, for logging)."""
        return self.levels.float().mean()

    _STATE = ("levels", "cols", "path_xy", "path_yaw")

    def get_state(self) -> dict[str, torch.Tensor]:
        """Levels, columns and the commanded paths (tracking mode), for exact resume."""
        return tensor_state(self, self._STATE)

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore get_state() output (checkpoints before the paths were saved hold levels and columns only)."""
        load_tensor_state(self, self._STATE, state, optional=("path_xy", "path_yaw"))
