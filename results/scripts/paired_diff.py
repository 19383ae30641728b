"""Per-mode reward difference between two faultloco-play evaluations of the same runs with the same seed, robot
by robot (the same robots get the same commands, faults and terrain, so the paired difference has a much smaller
standard error than the two means' own):

    python results/scripts/paired_diff.py EVAL_A EVAL_B [--out paired.json]

EVAL_A and EVAL_B are ``faultloco-play`` directories (``per_env_<label>.csv`` or ``.csv.xz`` for each compared
run, ``per_env.csv`` for a single run). For every run label and fault mode: the mean of B - A, its standard error
over robots, their ratio, and the unpaired standard error of the difference for comparison. GPU contact order is
not bit-deterministic, so two runs of one setting differ too: a paired shift of a few standard errors says the
settings differ measurably, not by how much that matters; read the shift itself against the rewards.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import lzma
import math
import statistics
from pathlib import Path


def read_per_env(path: Path) -> list[dict]:
    text = lzma.open(path, "rt").read() if path.suffix == ".xz" else path.read_text()
    return list(csv.DictReader(io.StringIO(text)))


def per_env_files(folder: Path) -> dict[str, Path]:
    """{run label: per-env CSV} of one evaluation directory."""
    out = {}
    for p in sorted(folder.glob("per_env*.csv*")):
        label = p.name.split(".csv")[0].removeprefix("per_env").removeprefix("_") or "run"
        out.setdefault(label, p)
    if len(out) > 1:
        out.pop("run", None)  # per_env.csv duplicates the first compared run's file
    if not out:
        raise SystemExit(f"paired_diff.py: no per_env*.csv in {folder}")
    return out


def paired(a_rows: list[dict], b_rows: list[dict]) -> dict[str, dict]:
    if [r["env_id"] for r in a_rows] != [r["env_id"] for r in b_rows] or \
            [r["mode"] for r in a_rows] != [r["mode"] for r in b_rows]:
        raise SystemExit("paired_diff.py: the two evaluations do not have the same robots in the same modes")
    diffs: dict[str, list[tuple[float, float]]] = {}
    for a, b in zip(a_rows, b_rows):
        diffs.setdefault(a["mode"], []).append((float(a["total_reward"]), float(b["total_reward"])))
    out = {}
    for mode, pairs in diffs.items():
        ra, rb = [p[0] for p in pairs], [p[1] for p in pairs]
        d = [y - x for x, y in pairs]
        n = len(d)
        se = statistics.stdev(d) / math.sqrt(n)
        unpaired = math.hypot(statistics.stdev(ra), statistics.stdev(rb)) / math.sqrt(n)
        out[mode] = {"robots": n, "mean_a": statistics.fmean(ra), "mean_b": statistics.fmean(rb),
                     "diff": statistics.fmean(d), "paired_se": se, "diff_over_paired_se": statistics.fmean(d) / se if se > 0 else None,
                     "unpaired_se": unpaired, "diff_over_unpaired_se": statistics.fmean(d) / unpaired}
    return out


def _ratio(x: float | None) -> str:
    return "exact" if x is None else f"{x:+.1f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("eval_a", type=Path)
    p.add_argument("eval_b", type=Path)
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    fa, fb = per_env_files(args.eval_a), per_env_files(args.eval_b)
    if set(fa) != set(fb):
        raise SystemExit(f"paired_diff.py: runs differ: {sorted(fa)} against {sorted(fb)}")
    result = {"a": str(args.eval_a), "b": str(args.eval_b),
              "runs": {label: paired(read_per_env(fa[label]), read_per_env(fb[label])) for label in fa}}
    for label, modes in result["runs"].items():
        for mode, r in modes.items():
            print(f"{label:12s} {mode:8s} {r['mean_a']:8.3f} -> {r['mean_b']:8.3f}  diff {r['diff']:+.3f}  "
                  f"paired SE {r['paired_se']:.3f} ({_ratio(r['diff_over_paired_se'])})  "
                  f"unpaired SE {r['unpaired_se']:.3f} ({r['diff_over_unpaired_se']:+.2f})")
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
