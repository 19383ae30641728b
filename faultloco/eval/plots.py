"""Violin plots of the total evaluation reward per fault mode: one run (paper Fig. 4) or several (Fig. 5)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _pyplot():
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:
        raise ImportError("plots need matplotlib: pip install 'faultloco[plots]'") from e
    return plt


def violin_compare(groups: dict[str, dict[str, np.ndarray]], path: str | Path, title: str = "",
                   ylabel: str = "total reward over the evaluation window") -> Path:
    """``groups[run_label][mode] = totals``: one violin group per mode, one colour per run (a single run = Fig. 4)."""
    plt = _pyplot()
    runs = list(groups)
    modes = list(dict.fromkeys(m for g in groups.values() for m in g))
    width = 0.8 / len(runs)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(modes) * max(1, len(runs)) ** 0.5), 4.0))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for r, run in enumerate(runs):
        pos = [m + (r - (len(runs) - 1) / 2) * width for m in range(len(modes)) if modes[m] in groups[run]]
        data = [np.asarray(groups[run][mode], dtype=float) for mode in modes if mode in groups[run]]
        parts = ax.violinplot(data, positions=pos, widths=width * 0.9, showmeans=True, showmedians=True,
                              showextrema=True)
        color = colors[r % len(colors)]
        for body in parts["bodies"]:
            body.set_facecolor(color)
            body.set_edgecolor(color)
            body.set_alpha(0.5)
        for key in ("cmeans", "cmedians", "cmins", "cmaxes", "cbars"):
            if key in parts:
                parts[key].set_color(color)
        ax.plot([], [], color=color, linewidth=6, alpha=0.5, label=run)
    ax.set_xticks(range(len(modes)))
    ax.set_xticklabels(modes)
    ax.set_xlabel("fault mode")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    if len(runs) > 1:
        ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
