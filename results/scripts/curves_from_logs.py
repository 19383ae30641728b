"""Training curves from faultloco-train's console logs, for runs whose event files did not come back:

    python results/scripts/curves_from_logs.py LOG [LOG ...] --labels A B ... --out curves.png [--smooth 10]
        [--summary summary.json] [--last 50]

Reads the progress line faultloco-train prints once per iteration (``[faultloco] it K/N | ... | reward R |
no_fail x LF y ...``: the last 100 finished episodes of each mode, as ``Train/mean_reward_by_fault``) and
rsl-rl's ``Aux/vel_rmse`` and ``Aux/fault_cls_acc`` lines of the same iteration. Logs may be xz-compressed.
x is the iteration (every run of one comparison has the same env count and rollout length). The summary gives each
run's mean per mode over its last ``--last`` iterations and its steps/s over them.
"""

from __future__ import annotations

import argparse
import json
import lzma
import os
import re
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from plot_curves import smooth  # noqa: E402

PROGRESS = re.compile(r"^\[faultloco\] it (\d+)/\d+ \| ([\d,]+) steps/s \| ETA \S+ \| reward (\S+) \| (.*)$")
AUX = re.compile(r"^\s*Aux/(vel_rmse|fault_cls_acc):\s*(\S+)")


def read_log(path: str) -> dict[str, dict[int, float]]:
    """{series: {iteration: value}}: ``reward``, one series per fault mode, ``steps_per_s`` and the aux metrics.

    rsl-rl prints an iteration's Aux lines just before faultloco's progress line of the same iteration."""
    opener = lzma.open if path.endswith(".xz") else open
    series: dict[str, dict[int, float]] = {}
    pending: dict[str, float] = {}
    with opener(path, "rt") as f:
        for line in f:
            m = AUX.match(line)
            if m:
                pending[m.group(1)] = float(m.group(2))
                continue
            m = PROGRESS.match(line.rstrip("\n"))
            if not m:
                continue
            it = int(m.group(1))
            values = {"steps_per_s": float(m.group(2).replace(",", "")), **pending}
            if m.group(3) != "-":
                values["reward"] = float(m.group(3))
            words = m.group(4).split()
            for mode, value in zip(words[::2], words[1::2]):
                if value != "-":
                    values[mode] = float(value)
            for key, value in values.items():
                series.setdefault(key, {})[it] = value
            pending = {}
    if not series:
        raise SystemExit(f"{path}: no '[faultloco] it' progress lines (not a faultloco-train log?)")
    return series


def modes_of(series: dict[str, dict[int, float]]) -> list[str]:
    return [k for k in series if k not in ("reward", "steps_per_s", "vel_rmse", "fault_cls_acc")]


def summarise(series: dict[str, dict[int, float]], last: int) -> dict[str, float]:
    """Mean of each series over the run's last ``last`` logged iterations."""
    out = {}
    for key, values in series.items():
        its = sorted(values)[-last:]
        out[key] = sum(values[i] for i in its) / len(its)
    out["last_iteration"] = max(max(v) for v in series.values())
    return out


def plot(all_series: list[dict[str, dict[int, float]]], labels: list[str], out: str, window: int) -> None:
    modes = modes_of(all_series[0])
    panels = ["reward", *modes, "vel_rmse"]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.0), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        for series, label in zip(all_series, labels):
            if panel not in series:
                continue
            its = sorted(series[panel])
            ax.plot(its, smooth([series[panel][i] for i in its], window), label=label, lw=1.2)
        ax.set_title("estimator RMSE (m/s)" if panel == "vel_rmse" else f"episode reward: {panel}", fontsize=9)
        ax.set_xlabel("iteration", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="+")
    p.add_argument("--labels", nargs="+", required=True, help="one legend label per log")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--smooth", type=int, default=10, help="moving-average window, in iterations")
    p.add_argument("--summary", default=None, help="JSON of each run's means over its last --last iterations")
    p.add_argument("--last", type=int, default=50)
    args = p.parse_args(argv)
    if len(args.labels) != len(args.logs):
        raise SystemExit(f"--labels: {len(args.labels)} labels for {len(args.logs)} logs")
    all_series = [read_log(path) for path in args.logs]
    plot(all_series, args.labels, args.out, args.smooth)
    summary = {label: {"log": path, **summarise(s, args.last)}
               for label, path, s in zip(args.labels, args.logs, all_series)}
    text = json.dumps({"last_iterations": args.last, "runs": summary}, indent=1)
    if args.summary:
        with open(args.summary, "w") as f:
            f.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
