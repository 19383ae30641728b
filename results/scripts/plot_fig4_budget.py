"""Fig. 4 of the paper at several training budgets: for each evaluated checkpoint of one MoE / MLP pair, the mean
cumulative episodic reward per fault mode of the MoE deployed (its own classifier and estimator), the MoE with the
paper's inputs (label routing, true velocity) and the MLP, with two standard errors. Shows whether the gaps close
as training goes on.

    python results/scripts/plot_fig4_budget.py --out fig4_budget EVAL_DIR [EVAL_DIR ...]

Each EVAL_DIR holds one checkpoint's ``eval_pair.sh`` output: ``fig4_it<K>/compare.json`` (deployed) and
``fig4_oracle_it<K>/compare.json`` (the paper's inputs); K + 1 iterations had trained. Writes fig4_budget.png and
fig4_budget.md (the table: each mean with the MoE - MLP differences in standard errors).
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import re
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from plot_sizes import moe_and_mlp  # noqa: E402

SERIES = {"moe deployed": "tab:blue", "moe, paper's inputs": "tab:cyan", "mlp": "tab:orange"}  # plotted
ORACLE_MLP = "mlp, oracle compare"


def checkpoint(eval_dir: pathlib.Path) -> tuple[int, dict[str, dict]]:
    """(iterations trained, {series: run entry}) of one evaluated checkpoint."""
    found = sorted(int(m.group(1)) for p in eval_dir.glob("fig4_it*")
                   if (m := re.fullmatch(r"fig4_it(\d+)", p.name)))
    if len(found) != 1:
        raise SystemExit(f"plot_fig4_budget.py: {eval_dir} must hold exactly one fig4_it<K>/, found {found}")
    k = found[0]
    deployed = moe_and_mlp(eval_dir / f"fig4_it{k}" / "compare.json")
    oracle = moe_and_mlp(eval_dir / f"fig4_oracle_it{k}" / "compare.json")
    # the paper's-inputs gap is taken against the MLP of its own compare (the same robots and seed)
    return k + 1, {"moe deployed": deployed["moe"], "moe, paper's inputs": oracle["moe"], "mlp": deployed["mlp"],
                   "mlp, oracle compare": oracle["mlp"]}


def mean_and_se(run: dict, mode: str) -> tuple[float, float]:
    m = run["modes"][mode]
    return m["total_reward"]["mean"], m["total_reward"]["std"] / math.sqrt(m["num_envs"])


def plot(points: list[tuple[int, dict]], out: pathlib.Path) -> None:
    modes = list(points[0][1]["mlp"]["modes"])
    fig, axes = plt.subplots(1, len(modes), figsize=(3.4 * len(modes), 3.4))
    iterations = [it for it, _ in points]
    for ax, mode in zip(axes, modes):
        for name, colour in SERIES.items():
            means, ses = zip(*(mean_and_se(series[name], mode) for _, series in points))
            ax.errorbar(iterations, means, yerr=[2 * s for s in ses], color=colour, marker="o", capsize=3, label=name)
        ax.set_title(mode)
        ax.set_xlabel("PPO iterations")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("cumulative episodic reward")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=120)
    plt.close(fig)


def gap(a: float, sa: float, b: float, sb: float) -> str:
    """a - b, and how many standard errors of the difference of two independent means that is."""
    return f"{a - b:+.1f} ({abs(a - b) / math.hypot(sa, sb):.1f} SE)"


def table_md(points: list[tuple[int, dict]]) -> str:
    lines = ["| iterations | mode | MoE deployed | MoE, paper's inputs | MLP | MoE - MLP, deployed | "
             "MoE - MLP, paper's inputs |", "|---:|---|---:|---:|---:|---:|---:|"]
    for it, series in points:
        for mode in series["mlp"]["modes"]:
            names = (*SERIES, ORACLE_MLP)
            (d, sd), (o, so), (b, sb), (bo, sbo) = (mean_and_se(series[name], mode) for name in names)
            cells = [f"{d:.1f}", f"{o:.1f}", f"{b:.1f}", gap(d, sd, b, sb), gap(o, so, bo, sbo)]
            lines.append(f"| {it} | {mode} | " + " | ".join(cells) + " |")
    return "mean cumulative reward per mode; standard errors of the difference of two independent means\n\n" + \
        "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=pathlib.Path, help="output path without suffix")
    p.add_argument("eval_dirs", nargs="+", type=pathlib.Path, help="one eval_pair.sh output folder per checkpoint")
    args = p.parse_args(argv)
    points = sorted((checkpoint(d) for d in args.eval_dirs), key=lambda point: point[0])
    plot(points, args.out)
    args.out.with_suffix(".md").write_text(table_md(points))
    print(table_md(points))


if __name__ == "__main__":
    main()
