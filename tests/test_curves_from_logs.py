"""results/scripts/curves_from_logs.py: training curves from faultloco-train's console progress lines."""

import importlib.util
import json
import lzma
from pathlib import Path

import pytest

from faultloco.cli.progress import progress_line

SCRIPT = Path(__file__).parents[1] / "results" / "scripts" / "curves_from_logs.py"
spec = importlib.util.spec_from_file_location("curves_from_logs", SCRIPT)
cfl = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cfl)


def _fake_log(path: Path, iterations: int, lf_offset: float) -> Path:
    """A log as faultloco-train writes it: rsl-rl's block with the Aux lines, then our progress line."""
    lines = []
    for it in range(iterations):
        lines += ["#" * 80, f"   Learning iteration {it}/{iterations}", f"  Mean reward: {it:.2f}",
                  f"     Aux/vel_rmse: {0.2 - 0.01 * it:.4f}", f"     Aux/fault_cls_acc: {0.5 + 0.05 * it:.4f}"]
        per_class = {"no_fail": float(it), "LF": None if it == 0 else it + lf_offset}
        lines.append(progress_line(it, iterations - 1, 1000.0 * (it + 1), 0.0, float(it), per_class))
    text = "\n".join(lines) + "\n"
    if path.suffix == ".xz":
        path.write_bytes(lzma.compress(text.encode()))
    else:
        path.write_text(text)
    return path


def test_reads_every_series_of_each_iteration(tmp_path):
    series = cfl.read_log(str(_fake_log(tmp_path / "a.log.xz", 5, lf_offset=0.5)))
    assert series["no_fail"] == {i: float(i) for i in range(5)}
    assert series["LF"] == {i: i + 0.5 for i in range(1, 5)}  # '-' (no episode yet) is left out
    assert series["steps_per_s"][3] == 4000.0
    assert series["vel_rmse"][2] == pytest.approx(0.18)  # the Aux line printed before iteration 2's progress line
    assert series["fault_cls_acc"][4] == pytest.approx(0.7)
    assert cfl.modes_of(series) == ["no_fail", "LF"]


def test_summary_and_plot(tmp_path):
    logs = [_fake_log(tmp_path / "a.log", 6, lf_offset=0.0), _fake_log(tmp_path / "b.log.xz", 6, lf_offset=10.0)]
    out, summary = tmp_path / "curves.png", tmp_path / "summary.json"
    cfl.main([str(p) for p in logs] + ["--labels", "base", "fast", "--out", str(out), "--summary", str(summary),
                                       "--last", "2", "--smooth", "2"])
    assert out.stat().st_size > 0
    runs = json.loads(summary.read_text())["runs"]
    assert runs["base"]["no_fail"] == pytest.approx(4.5)  # iterations 4 and 5
    assert runs["fast"]["LF"] - runs["base"]["LF"] == pytest.approx(10.0)
    assert runs["fast"]["last_iteration"] == 5


def test_bad_input_is_named(tmp_path):
    log = _fake_log(tmp_path / "a.log", 3, lf_offset=0.0)
    with pytest.raises(SystemExit, match="2 labels for 1 logs"):
        cfl.main([str(log), "--labels", "a", "b", "--out", str(tmp_path / "x.png")])
    empty = tmp_path / "empty.log"
    empty.write_text("no progress here\n")
    with pytest.raises(SystemExit, match="no '\\[faultloco\\] it' progress lines"):
        cfl.read_log(str(empty))
