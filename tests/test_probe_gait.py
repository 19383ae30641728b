"""results/scripts/probe_gait.py under the committed iteration-1310 MLP Large: the lifted failed leg shows."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
SCRIPTS = ROOT / "results" / "scripts"
sys.path.insert(0, str(SCRIPTS))  # the probe imports probe_common from its own folder
spec = importlib.util.spec_from_file_location("probe_gait", SCRIPTS / "probe_gait.py")
probe_gait = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe_gait)

SMALL = ["task.terrain.num_rows=2", "task.terrain.num_cols=3", "task.terrain.tile_size=4.0",
         "task.terrain.border_width=1.0"]


@pytest.fixture(scope="module")
def mlp_run(tmp_path_factory):
    committed = next((ROOT / "results" / "runs" / "go2_rough_release_pair_seed42").glob("*_mlp_large_pair"))
    dest = tmp_path_factory.mktemp("runs") / committed.name
    subprocess.run(["bash", str(SCRIPTS / "restore_run.sh"), str(committed), str(dest)], check=True,
                   capture_output=True)
    return dest


def test_the_policy_keeps_the_failed_leg_in_the_air(mlp_run, tmp_path):
    out = tmp_path / "gait.json"
    assert probe_gait.main(["--run", str(mlp_run), "--num-envs", "8", "--steps", "30", "--skip", "2",
                            "--out", str(out), *SMALL]) == 0
    modes = json.loads(out.read_text())["modes"]
    assert set(modes) == {"no_fail", "LF", "LH", "LH+RH"}
    for name, r in modes.items():
        assert all(0.0 <= v <= 1.0 for v in r["duty_factor"].values()), name
        assert r["env_steps"] > 0 and "track_lin_vel_xy_exp" in r["reward_terms_per_step"]
    lf, lh = modes["LF"]["duty_factor"], modes["LH"]["duty_factor"]
    assert lf["FL"] < 0.2 < min(lf["FR"], lf["RL"], lf["RR"])  # the limp leg is carried, the other three walk
    assert lh["RL"] < 0.2 < min(lh["FL"], lh["FR"], lh["RR"])
    assert all(v > 0 for v in modes["no_fail"]["touchdowns_per_s"].values())


def _gait(duty_fl: float, swing_fl: float, touchdowns_fl: float) -> dict:
    foot = lambda v, rest=0.5: {"FL": v, "FR": rest, "RL": rest, "RR": rest}  # noqa: E731
    return {"modes": {"LF": {"duty_factor": foot(duty_fl), "touchdowns_per_s": foot(touchdowns_fl, 3.0),
                             "swing_time_s": foot(swing_fl), "stance_time_s": foot(0.2), "swing_peak_m": foot(0.04),
                             "reward_terms_per_step": {"track": 0.05, "slide": -0.01}}}}


def test_compare_names_the_largest_change_and_skips_rare_swings():
    a, b = _gait(0.01, 0.9, 0.05), _gait(0.03, 1.4, 0.06)  # FL is the limp leg: few touchdowns, long swings
    out = probe_gait.compare_gaits(a, b)
    assert out["duty_factor"]["which"] == "FL" and out["duty_factor"]["abs_diff"] == pytest.approx(0.02)
    assert out["swing_time_s"]["abs_diff"] == 0.0 and out["swing_time_s"]["which"] != "FL"  # 0.5 s of FL left out
    assert out["reward_per_step"]["LF"] == {"a": pytest.approx(0.04), "b": pytest.approx(0.04)}
    with pytest.raises(SystemExit, match="modes differ"):
        probe_gait.compare_gaits(a, {"modes": {}})


def test_table_lines_up_runs_in_one_mode(tmp_path):
    lagging, walking = _gait(0.66, 0.1, 3.0), _gait(0.01, 0.9, 0.2)
    table = probe_gait.gait_table([("lag", lagging), ("walk", walking)], "LF", ["track"])
    lines = table.splitlines()
    assert lines[0].startswith("| run | duty FL |") and lines[0].endswith("| track |")
    assert lines[2] == "| lag | 0.660 | 0.500 | 0.500 | 0.500 | 3.00 | 3.00 | 3.00 | 3.00 | 0.0500 |"
    assert lines[3].startswith("| walk | 0.010 |") and len(lines) == 4
    for path, result in (("lag.json", lagging), ("walk.json", walking)):
        (tmp_path / path).write_text(json.dumps(result))
    out = tmp_path / "t.md"
    assert probe_gait.main(["--table", str(tmp_path / "lag.json"), str(tmp_path / "walk.json"), "--mode", "LF",
                            "--terms", "track", "--out", str(out)]) == 0
    assert out.read_text() == table
    with pytest.raises(SystemExit, match="no mode 'LH'"):
        probe_gait.gait_table([("lag", lagging)], "LH", [])
    with pytest.raises(SystemExit, match="no reward term 'height'"):
        probe_gait.gait_table([("lag", lagging)], "LF", ["height"])
