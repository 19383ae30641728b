"""Evaluation metrics from a recorded rollout: pure numpy on ``[T, N]`` arrays, so they are testable by hand.

Conventions (``t`` = policy step of the evaluation window, ``n`` = env):

- ``reward[t, n]``: env reward of step t (already x dt); the total over the window is the paper's Fig. 4 value
  (accumulated across auto-resets, like the authors' violin-plot script, reference.md §9);
- ``done[t, n]`` / ``time_out[t, n]``: the step ended an episode / by time-out; a *failure* is a done that is not
  a time-out. Episodes of an env = dones + the one still running at the end of the window;
- ``vel_err_sq[t, n]`` / ``yaw_err_sq[t, n]``: squared error of (commanded - actual) base xy velocity / yaw rate;
  ``valid[t, n]`` is False where the step reset the env (its state is the new episode's spawn);
- ``label[t, n]`` / ``pred[t, n]``: true fault class and classifier argmax of the observation acted on at t.
"""

from __future__ import annotations

import numpy as np


def detection_delays(label: np.ndarray, pred: np.ndarray, done: np.ndarray, healthy_class: int, k: int = 5
                     ) -> list[dict]:
    """Mid-episode fault onsets and how long the classifier took to detect them.

    An onset at step t: ``label[t] != healthy`` while ``label[t-1] == healthy`` in the same episode (step t-1 did
    not end the episode). Detected at the first s >= t where ``pred == label`` holds for k consecutive steps
    s .. s+k-1 of that episode; delay = s - t (steps). Undetected: the episode or the window ends first.
    Returns ``[{env, onset_step, delay (int or None)}]``.
    """
    label, pred, done = np.asarray(label), np.asarray(pred), np.asarray(done, dtype=bool)
    T, N = label.shape
    events = []
    for n in range(N):
        t = 1
        while t < T:
            if label[t, n] != healthy_class and label[t - 1, n] == healthy_class and not done[t - 1, n]:
                onset, delay, run, s = t, None, 0, t
                while s < T:
                    if pred[s, n] == label[s, n]:
                        run += 1
                        if run == k:
                            delay = s - k + 1 - onset
                            break
                    else:
                        run = 0
                    if done[s, n]:
                        break
                    s += 1
                events.append({"env": n, "onset_step": onset, "delay": delay})
                # skip to the end of this episode
                while t < T and not done[t, n]:
                    t += 1
            t += 1
    return events


def per_env_metrics(reward: np.ndarray, done: np.ndarray, time_out: np.ndarray, vel_err_sq: np.ndarray,
                    yaw_err_sq: np.ndarray, valid: np.ndarray, label: np.ndarray | None = None,
                    pred: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-env columns: total_reward, mean_step_reward, episodes, failures, survived, vel_rms_xy, yaw_rms, cls_acc."""
    done, time_out, valid = (np.asarray(a, dtype=bool) for a in (done, time_out, valid))
    failures = (done & ~time_out).sum(0)
    count = np.maximum(valid.sum(0), 1)
    out = {
        "total_reward": reward.sum(0),
        "mean_step_reward": reward.mean(0),
        "episodes": done.sum(0) + 1,
        "failures": failures,
        "survived": failures == 0,
        "vel_rms_xy": np.sqrt((vel_err_sq * valid).sum(0) / count),
        "yaw_rms": np.sqrt((yaw_err_sq * valid).sum(0) / count),
    }
    if label is not None and pred is not None:
        out["cls_acc"] = (np.asarray(pred) == np.asarray(label)).mean(0)
    return out


def _dist(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, dtype=np.float64)
    q25, med, q75 = np.percentile(x, [25, 50, 75])
    return {"mean": float(x.mean()), "std": float(x.std()), "median": float(med), "q25": float(q25),
            "q75": float(q75), "min": float(x.min()), "max": float(x.max())}


def summarize_modes(modes: list[str], per_env: dict[str, np.ndarray], vel_err_sq: np.ndarray,
                    yaw_err_sq: np.ndarray, valid: np.ndarray, step_dt: float,
                    detections: list[dict] | None = None) -> dict[str, dict]:
    """Per fault mode: reward distribution, survival rate over episodes, RMS tracking errors, classifier accuracy
    and detection delay (when recorded). ``modes[n]`` is env n's mode."""
    modes_arr = np.asarray(modes)
    valid = np.asarray(valid, dtype=bool)
    out = {}
    for mode in dict.fromkeys(modes):
        idx = np.nonzero(modes_arr == mode)[0]
        v = valid[:, idx]
        cnt = max(int(v.sum()), 1)
        episodes, failures = int(per_env["episodes"][idx].sum()), int(per_env["failures"][idx].sum())
        entry = {
            "num_envs": int(idx.size),
            "total_reward": _dist(per_env["total_reward"][idx]),
            "mean_step_reward": float(per_env["mean_step_reward"][idx].mean()),
            "episodes": episodes,
            "failures": failures,
            "survival_rate": 1.0 - failures / episodes,
            "envs_without_failure": float(per_env["survived"][idx].mean()),
            "vel_rms_xy": float(np.sqrt((vel_err_sq[:, idx] * v).sum() / cnt)),
            "yaw_rms": float(np.sqrt((yaw_err_sq[:, idx] * v).sum() / cnt)),
        }
        if "cls_acc" in per_env:
            entry["classification_accuracy"] = float(per_env["cls_acc"][idx].mean())
        if detections is not None:
            ev = [e for e in detections if e["env"] in set(idx.tolist())]
            delays = np.array([e["delay"] for e in ev if e["delay"] is not None], dtype=np.float64)
            entry["detection"] = {
                "onsets": len(ev),
                "detected": int(delays.size),
                "undetected_fraction": (1.0 - delays.size / len(ev)) if ev else None,
                "median_delay_steps": float(np.median(delays)) if delays.size else None,
                "mean_delay_steps": float(delays.mean()) if delays.size else None,
                "median_delay_s": float(np.median(delays) * step_dt) if delays.size else None,
                "mean_delay_s": float(delays.mean() * step_dt) if delays.size else None,
            }
        out[mode] = entry
    return out
