"""Fig. 5 of the paper from faultloco-play compare.json files: cumulative episodic reward per fault mode, MoE
against MLP, one box pair per actor size. The boxes are drawn from the stored quantiles (median, quartiles,
min/max whiskers), so the per-env CSVs are not needed.

    python results/scripts/plot_sizes.py --out fig5 large=A/compare.json medium=B/compare.json small=C/compare.json

writes fig5.png and fig5.md (a table of mean reward and survival per size, agent and fault mode).
"""
from __future__ import annotations

import argparse
import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

COLOURS = {"moe": "tab:blue", "mlp": "tab:orange"}


def moe_and_mlp(path: str | pathlib.Path) -> dict[str, dict]:
    """A compare.json of one MoE run against one MLP run -> {"moe"|"mlp": its run entry}."""
    by_kind = {}
    for run in json.loads(pathlib.Path(path).read_text())["runs"]:
        by_kind["moe" if run["actor"].startswith("MoE") else "mlp"] = run
    if set(by_kind) != {"moe", "mlp"}:
        raise SystemExit(f"{path} must compare one MoE run with one MLP run")
    return by_kind


def load(entries: list[str]) -> tuple[list[str], dict[str, dict[str, dict]]]:
    """``size=path`` entries -> (sizes in order, {size: {"moe"|"mlp": run entry of compare.json}})."""
    sizes, table = [], {}
    for entry in entries:
        size, sep, path = entry.partition("=")
        if not sep:
            raise SystemExit(f"plot_sizes.py: expected SIZE=compare.json, got {entry!r}")
        sizes.append(size)
        table[size] = moe_and_mlp(path)
    return sizes, table


def box_stats(mode: dict, label: str) -> dict:
    r = mode["total_reward"]
    return {"med": r["median"], "q1": r["q25"], "q3": r["q75"], "whislo": r["min"], "whishi": r["max"],
            "mean": r["mean"], "label": label}


def plot(sizes: list[str], table: dict, out: pathlib.Path) -> None:
    modes = list(table[sizes[0]]["moe"]["modes"])
    fig, axes = plt.subplots(1, len(modes), figsize=(3.2 * len(modes), 3.6), sharey=True)
    for ax, mode in zip(axes, modes):
        for i, size in enumerate(sizes):
            for j, kind in enumerate(("moe", "mlp")):
                stats = [box_stats(table[size][kind]["modes"][mode], size)]
                art = ax.bxp(stats, positions=[3 * i + j], widths=0.8, showmeans=True, patch_artist=True,
                             showfliers=False)
                for box in art["boxes"]:
                    box.set_facecolor(COLOURS[kind])
        ax.set_xticks([3 * i + 0.5 for i in range(len(sizes))], sizes)
        ax.set_title(mode)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("cumulative episodic reward")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in COLOURS.values()]
    fig.legend(handles, ["MoE", "MLP"], loc="upper center", ncol=2, bbox_to_anchor=(0.5, 1.0))
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(out.with_suffix(".png"), dpi=120)
    plt.close(fig)


def table_md(sizes: list[str], table: dict) -> str:
    modes = list(table[sizes[0]]["moe"]["modes"])
    lines = ["| size | agent | " + " | ".join(modes) + " |", "|---|---|" + "---:|" * len(modes)]
    for size in sizes:
        for kind in ("moe", "mlp"):
            cells = []
            for mode in modes:
                m = table[size][kind]["modes"][mode]
                cells.append(f"{m['total_reward']['mean']:.1f} ({m['survival_rate']:.2f})")
            lines.append(f"| {size} | {kind.upper()} | " + " | ".join(cells) + " |")
    return "mean cumulative reward (survival rate)\n\n" + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=pathlib.Path, help="output path without suffix")
    p.add_argument("entries", nargs="+", help="SIZE=compare.json, in plotting order")
    args = p.parse_args(argv)
    sizes, table = load(args.entries)
    plot(sizes, table, args.out)
    args.out.with_suffix(".md").write_text(table_md(sizes, table))
    print(table_md(sizes, table))


if __name__ == "__main__":
    main()
