"""The training actuator (faultloco/envs/actuator.py, reference.md §1) re-implemented in numpy for one robot.

PD toward the joint targets, the IsaacLab DC-motor four-quadrant torque-speed clip, an optional delay of
whole physics steps, and zero-torque faults (Kp = Kd = 0 on failed joints, so the PD torque is 0 and only the
engine's joint friction / damping / armature act). Joint arrays are type-major [12].
"""

from __future__ import annotations

from collections import deque

import numpy as np

from faultloco.envs.robot import TORQUE_LIMITS_TYPE_MAJOR, VELOCITY_LIMITS_TYPE_MAJOR

__all__ = ["PDDCMotor"]


class PDDCMotor:
    """tau = clip_DC(Kp (q* - q) - Kd qd) x healthy, delayed by ``delay_steps`` physics steps."""

    def __init__(self, kp: float = 20.0, kd: float = 1.5, delay_steps: int = 0) -> None:
        self.kp = np.full(12, float(kp))
        self.kd = np.full(12, float(kd))
        self.saturation = TORQUE_LIMITS_TYPE_MAJOR.numpy().astype(np.float64)  # tau_sat = effort limit
        self.effort_limit = self.saturation.copy()
        self.velocity_limit = VELOCITY_LIMITS_TYPE_MAJOR.numpy().astype(np.float64)
        self.healthy = np.ones(12)
        self.delay_steps = int(delay_steps)
        self.reset()

    def reset(self) -> None:
        """Empty the delay line: the next torque fills it (IsaacLab's CircularBuffer on its first push)."""
        self._history: deque[np.ndarray] = deque(maxlen=self.delay_steps + 1)

    def set_failed(self, failed: np.ndarray) -> None:
        """Zero-torque fault: failed joints (bool [12]) get Kp = Kd = 0."""
        self.healthy = (~np.asarray(failed, dtype=bool)).astype(np.float64)

    def clip(self, tau: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """DC motor: the available torque shrinks linearly with speed, capped at the effort limit."""
        sat, lim, vmax = self.saturation, self.effort_limit, self.velocity_limit
        vclip = vmax * (1.0 + lim / sat)
        qd_c = np.clip(qd, -vclip, vclip)
        tau_max = np.clip(sat * (1.0 - qd_c / vmax), 0.0, lim)
        tau_min = np.clip(sat * (-1.0 - qd_c / vmax), -lim, 0.0)
        return np.clip(tau, tau_min, tau_max)

    def __call__(self, target: np.ndarray, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Torque to apply this physics step (type-major)."""
        kp, kd = self.kp * self.healthy, self.kd * self.healthy
        tau = self.clip(kp * (target - q) - kd * qd, qd)
        if not self._history:
            self._history.extend([tau] * self.delay_steps)
        self._history.append(tau)
        return self._history[0]  # delay_steps old (the newest when delay_steps = 0)
