"""benchmarks/pcgrad_paths.py: every way is timed, and asking for the output path on a model without a shared
module is an error, not a silent whole-graph timing (the timings themselves are in docs/benchmarks.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from pcgrad_paths import main, time_update  # noqa: E402


def test_pcgrad_paths_times_every_way(tmp_path: Path) -> None:
    out = tmp_path / "paths.json"
    assert main(["--num-envs", "8", "--steps", "2", "--rounds", "1", "--repeats", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["update_s_fastest"]) == {"plain", "output", "whole"}
    assert all(len(t) == 1 and t[0] > 0 for t in result["update_s_all"].values())


def test_the_output_path_needs_a_shared_module() -> None:
    with pytest.raises(SystemExit, match="no pcgrad_shared_module"):
        time_update("mlp_large", "output", num_envs=8, steps=2, device="cpu", repeats=1)
