"""Time to walk of a faultloco-train run (issue 7, item 1), from its tensorboard events:

    python results/scripts/time_to_walk.py RUN [RUN ...] [--vel-rms 0.1] [--survival 0.95] [--out t.json]

Two milestones, each the first iteration from which its condition holds for ``--hold`` consecutive iterations
(statistics over the last 100 finished episodes of each fault class, as logged by faultloco-train):

- healthy tracking: No fail episodes track the velocity command to an RMS planar error <= ``--vel-rms`` and
  survive (run to their time-out) at least ``--survival`` of the time. A robot that stands still scores an RMS
  error of about 0.23 m/s under the task's command ranges (U(-0.3, 0.3) x U(-0.25, 0.25) m/s), so 0.1 m/s
  means it walks;
- every fault mode survives: the survival of every fault class is >= ``--survival``.

Each is reported as iteration, env steps ((iteration + 1) x num_envs x num_steps_per_env) and training wall clock
(the sum of rsl-rl's per-iteration collection and learning times: no start-up, no time between sessions).
"""

from __future__ import annotations

import argparse
import glob
import json
import lzma
import os
import shutil
import tempfile
from pathlib import Path

import yaml
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from faultloco.cli.common import write_json


def load_scalars(run: str) -> dict[str, dict[int, float]]:
    """tag -> {iteration: value} over every event file of the run (a resumed run has one per session); the
    xz-compressed events of a committed run (``results/runs/``) are read as they are."""
    out: dict[str, dict[int, float]] = {}
    paths = sorted(glob.glob(os.path.join(run, "events.out.tfevents.*")))
    if not paths:
        raise SystemExit(f"{run}: no tensorboard event files (events.out.tfevents.*)")
    with tempfile.TemporaryDirectory() as tmp:
        for path in paths:
            if path.endswith(".xz"):
                plain = os.path.join(tmp, os.path.basename(path)[: -len(".xz")])
                with lzma.open(path) as src, open(plain, "wb") as dst:
                    shutil.copyfileobj(src, dst)
                path = plain
            acc = EventAccumulator(path, size_guidance={"scalars": 0})
            acc.Reload()
            for tag in acc.Tags()["scalars"]:
                out.setdefault(tag, {}).update({e.step: e.value for e in acc.Scalars(tag)})
    return out


def first_held(iterations: list[int], ok: dict[int, bool], hold: int) -> int | None:
    """First iteration from which ``ok`` is true for ``hold`` consecutive logged iterations."""
    run = 0
    for i, it in enumerate(iterations):
        run = run + 1 if ok.get(it, False) else 0
        if run == hold:
            return iterations[i - hold + 1]
    return None


def time_to_walk(run: str, vel_rms: float, survival: float, hold: int) -> dict:
    scalars = load_scalars(run)
    meta = json.load(open(os.path.join(run, "run.json")))
    agent = yaml.safe_load(open(os.path.join(run, "resolved_agent.yaml")))
    steps_per_it = int(meta["num_envs"]) * int(agent["num_steps_per_env"])
    iterations = sorted(scalars.get("Perf/collection_time", {}))
    seconds, elapsed = {}, 0.0
    for it in iterations:
        elapsed += scalars["Perf/collection_time"][it] + scalars.get("Perf/learning_time", {}).get(it, 0.0)
        seconds[it] = elapsed
    surv = {k.rsplit("/", 1)[1]: v for k, v in scalars.items() if k.startswith("Train/survival_by_fault/")}
    rms = scalars.get("Train/vel_rms_by_fault/no_fail", {})
    if not surv:
        raise SystemExit(f"{run}: no Train/survival_by_fault/* scalars (trained before faultloco logged them)")
    healthy = {it: rms.get(it, 1e9) <= vel_rms and surv.get("no_fail", {}).get(it, 0.0) >= survival
               for it in iterations}
    all_modes = {it: all(v.get(it, 0.0) >= survival for v in surv.values()) for it in iterations}

    def milestone(ok: dict[int, bool]) -> dict | None:
        it = first_held(iterations, ok, hold)
        if it is None:
            return None
        return {"iteration": it, "env_steps": (it + 1) * steps_per_it, "train_seconds": round(seconds[it], 1)}

    last = iterations[-1] if iterations else None
    return {
        "run": run, "agent": meta.get("agent"), "num_envs": meta["num_envs"], "iterations_logged": len(iterations),
        "criteria": {"vel_rms_no_fail_max": vel_rms, "survival_min": survival, "hold_iterations": hold},
        "healthy_tracking": milestone(healthy),
        "every_mode_survives": milestone(all_modes),
        "last": None if last is None else {
            "iteration": last, "env_steps": (last + 1) * steps_per_it, "train_seconds": round(seconds[last], 1),
            "vel_rms_no_fail": rms.get(last), "survival": {k: v.get(last) for k, v in surv.items()}},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--vel-rms", type=float, default=0.1, help="m/s, No fail RMS planar tracking error")
    p.add_argument("--survival", type=float, default=0.95)
    p.add_argument("--hold", type=int, default=10, help="consecutive iterations the condition must hold")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    results = [time_to_walk(r, args.vel_rms, args.survival, args.hold) for r in args.runs]
    print(json.dumps(results, indent=1))
    if args.out:
        write_json(Path(args.out), results)  # atomic, the CLIs' writer


if __name__ == "__main__":
    main()
