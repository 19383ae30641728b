"""results/scripts/plot_sizes.py: the Fig. 5 table and box plot from faultloco-play compare.json files."""

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "results" / "scripts" / "plot_sizes.py"
spec = importlib.util.spec_from_file_location("plot_sizes", SCRIPT)
plot_sizes = importlib.util.module_from_spec(spec)
spec.loader.exec_module(plot_sizes)


def _mode(mean: float, survival: float) -> dict:
    reward = {"mean": mean, "std": 1.0, "median": mean, "q25": mean - 1, "q75": mean + 1, "min": mean - 5,
              "max": mean + 5}
    return {"total_reward": reward, "survival_rate": survival}


def _compare(path: Path, moe: float, mlp: float, actors=("MoEActor", "MLPModel")) -> Path:
    runs = [{"actor": actor, "modes": {"no_fail": _mode(r, 0.9), "LH+RH": _mode(r + 10, 1.0)}}
            for actor, r in zip(actors, (moe, mlp))]
    path.write_text(json.dumps({"runs": runs}))
    return path


def test_table_and_plot_per_size(tmp_path: Path) -> None:
    large = _compare(tmp_path / "large.json", moe=70.0, mlp=71.5)
    small = _compare(tmp_path / "small.json", moe=60.25, mlp=40.0)
    out = tmp_path / "fig5"
    plot_sizes.main(["--out", str(out), f"large={large}", f"small={small}"])
    assert out.with_suffix(".png").stat().st_size > 0
    rows = [line for line in out.with_suffix(".md").read_text().splitlines() if line.startswith("| ")]
    assert rows[0] == "| size | agent | no_fail | LH+RH |"
    assert rows[1:] == ["| large | MOE | 70.0 (0.90) | 80.0 (1.00) |", "| large | MLP | 71.5 (0.90) | 81.5 (1.00) |",
                        "| small | MOE | 60.2 (0.90) | 70.2 (1.00) |", "| small | MLP | 40.0 (0.90) | 50.0 (1.00) |"]


def test_rejects_a_compare_without_both_agents(tmp_path: Path) -> None:
    both_moe = _compare(tmp_path / "x.json", 1.0, 2.0, actors=("MoEActor", "MoEActor"))
    with pytest.raises(SystemExit, match="one MoE run with one MLP run"):
        plot_sizes.main(["--out", str(tmp_path / "f"), f"large={both_moe}"])
    with pytest.raises(SystemExit, match="expected SIZE=compare.json"):
        plot_sizes.main(["--out", str(tmp_path / "f"), str(both_moe)])
