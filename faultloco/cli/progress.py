"""Per-iteration hook on the rsl-rl learn loop: one compact progress line and a wall-clock budget.

rsl-rl's ``OnPolicyRunner.learn`` has no callback, but it calls ``runner.logger.log(...)`` exactly once per
iteration, after the update and after ``current_learning_iteration`` is set. Wrapping that method lets one
``learn()`` call run the whole session (so the iteration count, the logger, and ``init_at_random_ep_len`` behave as
in a single run) while we print our line and stop cleanly when the time budget is spent: the hook raises
:class:`TimeBudgetReached` after the iteration's bookkeeping, and the caller saves the checkpoint.
"""

from __future__ import annotations

import statistics
import time
from typing import Callable


class TimeBudgetReached(Exception):
    """Raised from the log hook after the iteration in which the time budget ran out."""

    def __init__(self, iteration: int) -> None:
        super().__init__(f"time budget reached after iteration {iteration}")
        self.iteration = iteration


def format_duration(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def progress_line(it: int, last_it: int, steps_per_s: float, eta_s: float, mean_reward: float | None,
                  per_class: dict[str, float | None]) -> str:
    """``it 12/99 | 3,456 steps/s | ETA 1:02 | reward 1.23 | no_fail 1.50 LF 0.90 ...`` ('-' = no episode yet)."""
    fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    classes = " ".join(f"{k} {fmt(v)}" for k, v in per_class.items())
    return (f"[faultloco] it {it}/{last_it} | {steps_per_s:,.0f} steps/s | ETA {format_duration(eta_s)} | "
            f"reward {fmt(mean_reward)} | {classes}")


class ProgressHook:
    """Installed on ``runner.logger``; see the module docstring."""

    def __init__(self, runner, stats, last_iteration: int, started_at: float, max_minutes: float | None = None,
                 printer: Callable[[str], None] = print) -> None:
        self.runner, self.stats = runner, stats
        self.last_iteration = last_iteration
        self.started_at = started_at
        self.deadline = None if max_minutes is None else started_at + 60.0 * max_minutes
        self.printer = printer
        self.iteration_times: list[float] = []
        self.lines: list[str] = []
        self._orig = runner.logger.log
        runner.logger.log = self._log

    def _log(self, it: int, start_it: int, total_it: int, collect_time: float, learn_time: float, *args, **kwargs):
        self._orig(it, start_it, total_it, collect_time, learn_time, *args, **kwargs)
        logger = self.runner.logger
        self.stats.pop_finished()
        per_class = self.stats.mean_returns()
        if logger.writer is not None:
            for tag, values in (("mean_reward_by_fault", per_class), ("survival_by_fault", self.stats.survival()),
                                ("vel_rms_by_fault", self.stats.vel_rms())):
                for name, value in values.items():
                    if value is not None:
                        logger.writer.add_scalar(f"Train/{tag}/{name}", value, it)
        dt = collect_time + learn_time
        self.iteration_times.append(dt)
        steps = self.runner.cfg["num_steps_per_env"] * self.runner.env.num_envs
        recent = self.iteration_times[-20:]
        eta = (self.last_iteration - it) * sum(recent) / len(recent)
        now = time.time()
        if self.deadline is not None:
            eta = min(eta, max(0.0, self.deadline - now))
        mean_reward = statistics.mean(logger.rewbuffer) if len(logger.rewbuffer) else None
        line = progress_line(it, self.last_iteration, steps / max(dt, 1e-9), eta, mean_reward, per_class)
        self.lines.append(line)
        if getattr(logger, "disable_logs", False) is False:
            self.printer(line)
        if self.deadline is not None and self._agreed(now >= self.deadline) and it < self.last_iteration:
            raise TimeBudgetReached(it)

    def _agreed(self, stop: bool) -> bool:
        """Multi-GPU: every rank must stop after the same iteration, so rank 0's clock decides for all."""
        import torch
        import torch.distributed as dist

        if not (dist.is_available() and dist.is_initialized()):
            return stop
        flag = torch.tensor([1 if stop else 0], device=self.runner.device)
        dist.broadcast(flag, src=0)
        return bool(flag.item())
