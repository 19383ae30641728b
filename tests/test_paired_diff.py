"""results/scripts/paired_diff.py: robot-by-robot reward differences between two evaluations."""

import importlib.util
import json
import lzma
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "results" / "scripts" / "paired_diff.py"
spec = importlib.util.spec_from_file_location("paired_diff", SCRIPT)
paired_diff = importlib.util.module_from_spec(spec)
spec.loader.exec_module(paired_diff)

HEADER = "env_id,mode,total_reward,mean_step_reward,episodes,failures,survived,vel_rms_xy,yaw_rms\n"


def write_eval(folder: Path, rewards: dict[str, list[float]], xz: bool = False) -> Path:
    folder.mkdir()
    rows, k = [], 0
    for mode, values in rewards.items():
        for r in values:
            rows.append(f"{k},{mode},{r},0,1,0,1,0.1,0.1\n")
            k += 1
    text = HEADER + "".join(rows)
    for label in ("moe_large", "mlp_large"):
        name = f"per_env_{label}.csv"
        if xz:
            with lzma.open(folder / f"{name}.xz", "wt") as f:
                f.write(text)
        else:
            (folder / name).write_text(text)
    (folder / "per_env.csv").write_text(text)  # the first run's duplicate, as faultloco-play writes it
    return folder


def test_a_constant_shift_per_robot_is_found_with_a_tiny_paired_error(tmp_path):
    spread = [80.0, 90.0, 70.0, 85.0, 75.0, 95.0]
    a = write_eval(tmp_path / "a", {"no_fail": spread, "LF": spread})
    b = write_eval(tmp_path / "b", {"no_fail": [r + 0.5 for r in spread], "LF": [r + (0.1 if i % 2 else -0.1)
                                                                                 for i, r in enumerate(spread)]},
                   xz=True)
    out = tmp_path / "paired.json"
    assert paired_diff.main([str(a), str(b), "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["runs"]) == {"moe_large", "mlp_large"}
    nf, lf = result["runs"]["moe_large"]["no_fail"], result["runs"]["moe_large"]["LF"]
    assert nf["diff"] == pytest.approx(0.5) and nf["paired_se"] == pytest.approx(0.0, abs=1e-9)
    assert nf["unpaired_se"] > 4.0  # the spread between robots, which the pairing removes
    assert lf["diff"] == pytest.approx(0.0, abs=1e-9) and lf["paired_se"] > 0


def test_evaluations_of_different_robots_are_refused(tmp_path):
    a = write_eval(tmp_path / "a", {"no_fail": [1.0, 2.0], "LF": [1.0, 2.0]})
    b = write_eval(tmp_path / "b", {"LF": [1.0, 2.0], "no_fail": [1.0, 2.0]})
    with pytest.raises(SystemExit, match="not have the same robots"):
        paired_diff.main([str(a), str(b)])
