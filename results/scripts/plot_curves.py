"""Training curves of faultloco-train runs, per fault mode, on one figure (issue 7: MoE against MLP over training):

    python results/scripts/plot_curves.py RUN [RUN ...] --out curves.png [--x env_steps|seconds] [--smooth 10]
        [--labels A B ...] [--max-iteration K]

Rows: mean episode reward, survival and No-fail-style RMS velocity error of each fault mode (the
``Train/*_by_fault/*`` statistics faultloco-train logs: the last 100 finished episodes of each mode, under the
training routing and exploration noise). Columns: the fault modes. One line per run, labelled by its agent.
x is env steps ((iteration + 1) x num_envs x num_steps_per_env) or training seconds (the sum of rsl-rl's
per-iteration times, as in ``time_to_walk.py``). ``--max-iteration K`` draws iterations 0..K only, so that a long
run's start shares the axes with shorter runs (Fig. 5's sizes against the Large pair at the same iteration). Reads
committed runs' xz-compressed events as they are.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import yaml  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from time_to_walk import load_scalars  # noqa: E402

ROWS = (("mean_reward_by_fault", "episode reward"), ("survival_by_fault", "survival"),
        ("vel_rms_by_fault", "RMS velocity error (m/s)"))  # fmt: skip


def smooth(values: list[float], window: int) -> list[float]:
    """Trailing moving average over ``window`` logged iterations (1 = raw)."""
    out, acc = [], 0.0
    for i, v in enumerate(values):
        acc += v
        if i >= window:
            acc -= values[i - window]
        out.append(acc / min(i + 1, window))
    return out


def run_curves(run: str, x_axis: str,
               max_iteration: int | None = None) -> tuple[str, dict[str, dict[str, tuple[list[float], list[float]]]]]:
    """(label, {row: {mode: (x, y)}}) of one run, up to ``max_iteration`` (inclusive) if given."""
    scalars = load_scalars(run)
    with open(os.path.join(run, "run.json")) as f:
        meta = json.load(f)
    with open(os.path.join(run, "resolved_agent.yaml")) as f:
        steps_per_it = int(meta["num_envs"]) * int(yaml.safe_load(f)["num_steps_per_env"])
    times = scalars.get("Perf/collection_time", {})
    seconds, elapsed = {}, 0.0
    for it in sorted(times):
        elapsed += times[it] + scalars.get("Perf/learning_time", {}).get(it, 0.0)
        seconds[it] = elapsed
    curves: dict[str, dict[str, tuple[list[float], list[float]]]] = {}
    for row, _ in ROWS:
        prefix = f"Train/{row}/"
        for tag, series in scalars.items():
            if not tag.startswith(prefix):
                continue
            its = sorted(it for it in series if (x_axis == "env_steps" or it in seconds)
                         and (max_iteration is None or it <= max_iteration))
            x = [(it + 1) * steps_per_it if x_axis == "env_steps" else seconds[it] for it in its]
            curves.setdefault(row, {})[tag[len(prefix):]] = (x, [series[it] for it in its])
    if not curves:
        raise SystemExit(f"{run}: no Train/*_by_fault/* scalars (trained before faultloco logged them)")
    return str(meta.get("agent", os.path.basename(run.rstrip("/")))), curves


def plot(runs: list[str], out: str, x_axis: str, window: int, labels: list[str] | None = None,
         max_iteration: int | None = None) -> list[str]:
    """Write the figure; returns the fault modes plotted (columns). ``labels`` replace the agents' names."""
    if labels is not None and len(labels) != len(runs):
        raise SystemExit(f"--labels: {len(labels)} labels for {len(runs)} runs")
    data = [run_curves(r, x_axis, max_iteration) for r in runs]
    if labels is not None:
        data = [(label, curves) for label, (_, curves) in zip(labels, data)]
    modes: list[str] = []
    for _, curves in data:
        for row, _ in ROWS:
            for mode in curves.get(row, {}):
                if mode not in modes:
                    modes.append(mode)
    fig, axes = plt.subplots(len(ROWS), len(modes), figsize=(3.2 * len(modes), 2.6 * len(ROWS)), squeeze=False,
                             sharex=True)  # fmt: skip
    for label, curves in data:
        for r, (row, ylabel) in enumerate(ROWS):
            for c, mode in enumerate(modes):
                if mode in curves.get(row, {}):
                    x, y = curves[row][mode]
                    axes[r][c].plot([v / 1e6 for v in x] if x_axis == "env_steps" else x, smooth(y, window),
                                    label=label, linewidth=1.2)  # fmt: skip
                axes[r][c].set_ylabel(ylabel if c == 0 else "")
                axes[0][c].set_title(mode)
                axes[r][c].grid(alpha=0.3)
    for c in range(len(modes)):
        axes[-1][c].set_xlabel("env steps (M)" if x_axis == "env_steps" else "training seconds")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"training statistics by fault mode (moving average over {window} iterations)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return modes


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", default="curves.png")
    p.add_argument("--x", choices=["env_steps", "seconds"], default="env_steps")
    p.add_argument("--smooth", type=int, default=10, help="moving-average window, in logged iterations")
    p.add_argument("--labels", nargs="+", help="one legend label per run (default: each run's agent)")
    p.add_argument("--max-iteration", type=int, help="draw iterations up to this one (inclusive) only")
    args = p.parse_args(argv)
    if args.smooth < 1:
        p.error("--smooth must be >= 1")
    if args.max_iteration is not None and args.max_iteration < 0:
        p.error("--max-iteration must be >= 0")
    modes = plot(args.runs, args.out, args.x, args.smooth, args.labels, args.max_iteration)
    print(f"wrote {args.out}: {len(args.runs)} runs x {len(modes)} modes ({', '.join(modes)})")


if __name__ == "__main__":
    main()
