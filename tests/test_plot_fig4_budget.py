"""results/scripts/plot_fig4_budget.py: Fig. 4 per checkpoint, from eval_pair.sh's fig4 and fig4_oracle folders."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).parents[1] / "results" / "scripts"
sys.path.insert(0, str(SCRIPTS))  # the script imports plot_sizes from its own folder
spec = importlib.util.spec_from_file_location("plot_fig4_budget", SCRIPTS / "plot_fig4_budget.py")
plot_fig4_budget = importlib.util.module_from_spec(spec)
spec.loader.exec_module(plot_fig4_budget)


def _run(actor: str, rewards: dict[str, tuple[float, float]]) -> dict:
    """A compare.json run entry: per mode (mean, std) over 100 envs."""
    return {"actor": actor, "modes": {m: {"num_envs": 100, "total_reward": {"mean": mean, "std": std}}
                                      for m, (mean, std) in rewards.items()}}


def _checkpoint(root: Path, k: int, moe: float, oracle: float, mlp: float, mlp_oracle: float) -> Path:
    d = root / f"it{k}"
    for step, moe_mean, mlp_mean in (("fig4", moe, mlp), ("fig4_oracle", oracle, mlp_oracle)):
        (d / f"{step}_it{k}").mkdir(parents=True)
        runs = [_run("MoEActor", {"LF": (moe_mean, 3.0), "LH+RH": (moe_mean + 10, 4.0)}),
                _run("MLPModel", {"LF": (mlp_mean, 4.0), "LH+RH": (mlp_mean + 10, 3.0)})]
        (d / f"{step}_it{k}" / "compare.json").write_text(json.dumps({"runs": runs}))
    return d


def test_table_per_checkpoint_in_iteration_order(tmp_path: Path) -> None:
    late = _checkpoint(tmp_path, 979, moe=80.0, oracle=84.0, mlp=87.0, mlp_oracle=86.0)
    early = _checkpoint(tmp_path, 323, moe=60.0, oracle=62.0, mlp=79.0, mlp_oracle=79.0)
    out = tmp_path / "fig4_budget"
    plot_fig4_budget.main(["--out", str(out), str(late), str(early)])
    assert out.with_suffix(".png").stat().st_size > 0
    rows = [line for line in out.with_suffix(".md").read_text().splitlines() if line.startswith("| ")][1:]
    # SE of a difference: hypot(3, 4) / sqrt(100) = 0.5; the paper's-inputs gap is against its own compare's MLP
    assert rows == [
        "| 324 | LF | 60.0 | 62.0 | 79.0 | -19.0 (38.0 SE) | -17.0 (34.0 SE) |",
        "| 324 | LH+RH | 70.0 | 72.0 | 89.0 | -19.0 (38.0 SE) | -17.0 (34.0 SE) |",
        "| 980 | LF | 80.0 | 84.0 | 87.0 | -7.0 (14.0 SE) | -2.0 (4.0 SE) |",
        "| 980 | LH+RH | 90.0 | 94.0 | 97.0 | -7.0 (14.0 SE) | -2.0 (4.0 SE) |",
    ]


def test_a_folder_needs_exactly_one_checkpoint(tmp_path: Path) -> None:
    d = _checkpoint(tmp_path, 323, 1.0, 2.0, 3.0, 3.0)
    (d / "fig4_it657").mkdir()
    with pytest.raises(SystemExit, match=r"exactly one fig4_it<K>/, found \[323, 657\]"):
        plot_fig4_budget.main(["--out", str(tmp_path / "f"), str(d)])
