"""Time series (50 Hz) and summary of a sim-to-sim run: tracking, falls, fault detection (docs/sim2sim.md).

Detection is judged against the scheduled pattern: by fault class when the pattern is one of the policy's
classes, else by expert (what routing needs). The delay after a fault change is the time until the prediction
first matches and then stays right for ``HOLD_S`` (a single lucky frame is not a detection).
"""

from __future__ import annotations

import numpy as np

from faultloco.envs.faults import get_pattern

__all__ = ["Recorder", "FALL_HEIGHT", "HOLD_S"]

FALL_HEIGHT = 0.12  # m, base above the terrain
HOLD_S = 0.1


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


class Recorder:
    """Collects one row per policy step; ``summary(schedule)`` reduces them per fault segment and event."""

    def __init__(self, class_names: list[str], policy_dt: float) -> None:
        self.class_names = class_names
        self.policy_dt = policy_dt
        self.rows: dict[str, list] = {k: [] for k in (
            "t", "command", "base_lin_vel", "base_ang_vel_z", "lin_vel_error", "yaw_rate_error", "base_height",
            "fault", "fault_active", "expert", "pred_class", "pred_fault", "est_lin_vel", "fallen",
        )}

    def add(self, t: float, command, lin_vel, ang_vel_z: float, height: float, fault: str, fallen: bool,
            expert: int | None, logits: np.ndarray | None, est_vel: np.ndarray | None) -> None:
        cmd = np.asarray(command, dtype=float)
        r = self.rows
        r["t"].append(round(float(t), 6))
        r["command"].append(cmd.tolist())
        r["base_lin_vel"].append(np.asarray(lin_vel, dtype=float).tolist())
        r["base_ang_vel_z"].append(float(ang_vel_z))
        r["lin_vel_error"].append(float(np.linalg.norm(np.asarray(lin_vel[:2]) - cmd[:2])))
        r["yaw_rate_error"].append(float(ang_vel_z - cmd[2]))
        r["base_height"].append(float(height))
        r["fault"].append(fault)
        r["fault_active"].append(bool(any(get_pattern(fault).mask)))
        r["expert"].append(expert)
        cls = None if logits is None else int(np.argmax(logits))
        r["pred_class"].append(cls)
        r["pred_fault"].append(None if cls is None else self._name(cls))
        r["est_lin_vel"].append(None if est_vel is None else np.asarray(est_vel, dtype=float).tolist())
        r["fallen"].append(bool(fallen))

    def _name(self, cls: int) -> str:
        return self.class_names[cls] if cls < len(self.class_names) else f"class_{cls}"

    def _correct(self, fault: str) -> np.ndarray:
        """Per row: does the prediction identify ``fault`` (by class if it is a class, else by expert)?"""
        pred = self.rows["pred_fault"]
        if fault in self.class_names:
            return np.array([p == fault for p in pred])
        want = get_pattern(fault).expert
        return np.array([p is not None and _expert_of(p) == want for p in pred])

    def summary(self, fault_events: list[tuple[float, str]], duration: float) -> dict:
        t = np.array(self.rows["t"])
        lin = np.array(self.rows["lin_vel_error"])
        yaw = np.array(self.rows["yaw_rate_error"])
        fallen = np.array(self.rows["fallen"], dtype=bool)
        rises = np.flatnonzero(fallen & ~np.concatenate(([False], fallen[:-1])))
        has_pred = any(p is not None for p in self.rows["pred_class"])
        hold = max(int(round(HOLD_S / self.policy_dt)), 1)
        bounds = [e[0] for e in fault_events] + [duration]
        segments = []
        for i, (t0, name) in enumerate(fault_events):
            sel = (t >= t0 - 1e-9) & (t < bounds[i + 1] - 1e-9)
            seg = {"t_start": t0, "t_end": bounds[i + 1], "fault": name, "expert": get_pattern(name).expert,
                   "rms_lin_vel_error": _rms(lin[sel]), "rms_yaw_rate_error": _rms(yaw[sel]),
                   "falls": int(np.sum((t[rises] >= t0 - 1e-9) & (t[rises] < bounds[i + 1] - 1e-9)))}
            if has_pred and sel.any():
                ok = self._correct(name)[sel]
                preds = [p for p, s in zip(self.rows["pred_fault"], sel) if s]
                seg["detection_accuracy"] = float(ok.mean())
                seg["detected"] = max(set(preds), key=preds.count)
                seg["detection_delay_s"] = _first_hold(ok, hold, self.policy_dt)
            segments.append(seg)
        events = []
        for i in range(1, len(segments)):
            before, after = segments[i - 1], segments[i]
            events.append({
                "t": after["t_start"], "from": before["fault"], "to": after["fault"],
                "rms_lin_vel_error_before": before["rms_lin_vel_error"],
                "rms_lin_vel_error_after": after["rms_lin_vel_error"],
                "rms_yaw_rate_error_before": before["rms_yaw_rate_error"],
                "rms_yaw_rate_error_after": after["rms_yaw_rate_error"],
                "detection_delay_s": after.get("detection_delay_s"),
            })
        return {
            "num_steps": len(t),
            "rms_lin_vel_error": _rms(lin),
            "rms_yaw_rate_error": _rms(yaw),
            "falls": len(rises),
            "fall_times": [float(t[i]) for i in rises],
            "segments": segments,
            "fault_events": events,
        }


def _first_hold(ok: np.ndarray, hold: int, dt: float) -> float | None:
    """Time from the segment start to the first run of ``hold`` correct predictions; None if none."""
    run = 0
    for i, good in enumerate(ok):
        run = run + 1 if good else 0
        if run >= hold:
            return round((i - hold + 1) * dt, 6)
    return None


def _expert_of(name: str) -> int | None:
    try:
        return get_pattern(name).expert
    except ValueError:
        return None
