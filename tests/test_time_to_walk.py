"""results/scripts/time_to_walk.py: milestones from a run's logged per-class survival and tracking error."""

import importlib.util
import json
import lzma
from pathlib import Path

import pytest
import yaml
from torch.utils.tensorboard import SummaryWriter

SCRIPT = Path(__file__).parents[1] / "results" / "scripts" / "time_to_walk.py"
spec = importlib.util.spec_from_file_location("time_to_walk", SCRIPT)
ttw = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ttw)


def _fake_run(tmp_path: Path) -> Path:
    """10 iterations of 2 s each; No fail walks from iteration 4 (rms 0.05), LF survives from iteration 7."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"agent": "moe_large", "num_envs": 100}))
    (run / "resolved_agent.yaml").write_text(yaml.safe_dump({"num_steps_per_env": 24}))
    w = SummaryWriter(log_dir=str(run))
    for it in range(10):
        w.add_scalar("Perf/collection_time", 1.5, it)
        w.add_scalar("Perf/learning_time", 0.5, it)
        w.add_scalar("Train/vel_rms_by_fault/no_fail", 0.05 if it >= 4 else 0.2, it)
        w.add_scalar("Train/survival_by_fault/no_fail", 0.99 if it >= 3 else 0.5, it)
        w.add_scalar("Train/survival_by_fault/LF", 0.97 if it >= 7 else 0.9, it)
    w.close()
    return run


def test_milestones(tmp_path):
    out = ttw.time_to_walk(str(_fake_run(tmp_path)), vel_rms=0.1, survival=0.95, hold=2)
    assert out["healthy_tracking"] == {"iteration": 4, "env_steps": 5 * 2400, "train_seconds": 10.0}
    assert out["every_mode_survives"] == {"iteration": 7, "env_steps": 8 * 2400, "train_seconds": 16.0}
    assert out["last"]["survival"] == {"no_fail": 0.9900000095367432, "LF": 0.9700000286102295}


def test_hold_and_unmet(tmp_path):
    run = str(_fake_run(tmp_path))
    assert ttw.time_to_walk(run, vel_rms=0.1, survival=0.95, hold=4)["every_mode_survives"] is None  # only 3 left
    assert ttw.time_to_walk(run, vel_rms=0.01, survival=0.95, hold=1)["healthy_tracking"] is None


def test_reads_xz_compressed_events_of_a_committed_run(tmp_path):
    run = _fake_run(tmp_path)
    plain = ttw.time_to_walk(str(run), vel_rms=0.1, survival=0.95, hold=2)
    for events in run.glob("events.out.tfevents.*"):
        with open(events, "rb") as src, lzma.open(f"{events}.xz", "wb") as dst:
            dst.write(src.read())
        events.unlink()
    assert ttw.time_to_walk(str(run), vel_rms=0.1, survival=0.95, hold=2) == plain


def _plot_curves_module():
    import sys

    sys.path.insert(0, str(SCRIPT.parent))  # plot_curves imports time_to_walk's event reader
    spec = importlib.util.spec_from_file_location("plot_curves", SCRIPT.parent / "plot_curves.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_plot_curves_per_mode(tmp_path):
    pc = _plot_curves_module()
    run = _fake_run(tmp_path)
    label, curves = pc.run_curves(str(run), "env_steps")
    assert label == "moe_large" and sorted(curves) == ["survival_by_fault", "vel_rms_by_fault"]
    x, y = curves["survival_by_fault"]["LF"]
    assert x[0] == 2400 and x[-1] == 10 * 2400 and y[6] < 0.95 <= y[7]  # (iteration + 1) x envs x steps
    x_s, _ = pc.run_curves(str(run), "seconds")[1]["survival_by_fault"]["LF"]
    assert x_s[0] == 2.0 and x_s[-1] == 20.0  # 1.5 + 0.5 s per iteration, summed
    assert pc.smooth([0.0, 2.0, 4.0, 6.0], 2) == [0.0, 1.0, 3.0, 5.0]
    out = tmp_path / "curves.png"
    pc.main([str(run), "--out", str(out)])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_curves_labels_name_runs_of_one_agent(tmp_path, monkeypatch):
    pc = _plot_curves_module()
    run = _fake_run(tmp_path)
    seen = []
    monkeypatch.setattr(pc.plt.Axes, "plot", lambda self, *a, label=None, **k: seen.append(label), raising=True)
    pc.plot([str(run), str(run)], str(tmp_path / "c.png"), "env_steps", 1, ["base", "fast"])
    assert set(seen) == {"base", "fast"}
    with pytest.raises(SystemExit, match="1 labels for 2 runs"):
        pc.plot([str(run), str(run)], str(tmp_path / "c.png"), "env_steps", 1, ["base"])


def test_plot_curves_max_iteration_cuts_a_longer_run(tmp_path):
    pc = _plot_curves_module()
    run = str(_fake_run(tmp_path))
    x, y = pc.run_curves(run, "env_steps", max_iteration=5)[1]["survival_by_fault"]["LF"]
    assert x == [(it + 1) * 2400 for it in range(6)] and len(y) == 6  # iterations 0..5 of 0..9
    x_s, _ = pc.run_curves(run, "seconds", max_iteration=5)[1]["survival_by_fault"]["LF"]
    assert x_s[-1] == 12.0  # the clock still sums every drawn iteration's times
    with pytest.raises(SystemExit):
        pc.main([run, "--out", str(tmp_path / "c.png"), "--max-iteration", "-1"])
