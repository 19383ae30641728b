"""faultloco-train / -play / -export end to end on CPU (go2_flat, 8 envs, 8 steps per iteration)."""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from faultloco.cli import export as export_cli
from faultloco.cli import play as play_cli
from faultloco.cli import train as train_cli
from faultloco.cli import bench as bench_cli
from faultloco.cli import refine as refine_cli
from faultloco.cli.common import device_name, list_checkpoints
from faultloco.runners import policy_only_checkpoint

FAST = ["agent.num_steps_per_env=8", "agent.algorithm.num_mini_batches=2"]
EPOCHS, MINI_BATCHES = 5, 2  # agent.algorithm.num_learning_epochs (config), num_mini_batches (FAST)


def _train(log_dir: Path, agent: str, *extra: str) -> Path:
    argv = ["--task", "go2_flat", "--agent", agent, "--num-envs", "8", "--device", "cpu", "--max-iterations", "2",
            "--log-dir", str(log_dir), "--seed", "3", *extra, *FAST]
    assert train_cli.main(argv) == 0
    (run,) = [p for p in (log_dir / "go2_flat").iterdir() if p.name.endswith(agent) or f"_{agent}_" in p.name]
    return run


def _load_script(name: str, monkeypatch):
    """A results/scripts/ module, imported the way ``python results/scripts/<name>.py`` would (its folder on the
    path, for the scripts' shared probe_common)."""
    import importlib.util

    folder = Path(__file__).parents[1] / "results" / "scripts"
    monkeypatch.syspath_prepend(str(folder))
    spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _snapshot(root: Path) -> dict[str, tuple[int, float]]:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def _adam_steps(ckpt: dict) -> set[int]:
    return {int(s["step"]) for s in ckpt["optimizer_state_dict"]["state"].values()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("logs")
    return {"root": root, "moe": _train(root, "moe_small"), "mlp": _train(root, "mlp_small", "--run-name", "base")}


def test_train_writes_a_run_directory(runs):
    run = runs["moe"]
    assert run.parent.name == "go2_flat" and run.name.endswith("_moe_small")
    assert runs["mlp"].name.endswith("_mlp_small_base")
    meta = json.loads((run / "run.json").read_text())
    assert meta["seed"] == 3 and meta["task"] == "go2_flat" and meta["agent"] == "moe_small"
    assert "torch" in meta["versions"] and "--max-iterations" in meta["command"]
    task = yaml.safe_load((run / "resolved_task.yaml").read_text())
    agent = yaml.safe_load((run / "resolved_agent.yaml").read_text())
    assert task["env"]["seed"] == 3 and agent["num_steps_per_env"] == 8
    assert sorted(list_checkpoints(run)) == [0, 1]
    ckpt = torch.load(run / "model_1.pt", weights_only=False)
    assert ckpt["iter"] == 1 and "env_state" in ckpt["infos"]
    assert any(p.name.startswith("events.out.tfevents") for p in run.iterdir())


def test_resume_continues_iterations_and_optimizer(runs, capsys, monkeypatch):
    from faultloco.runners import FaultLocoRunner

    run = runs["mlp"]
    before = torch.load(run / "model_1.pt", weights_only=False)
    learn_kwargs = []
    learn = FaultLocoRunner.learn
    monkeypatch.setattr(FaultLocoRunner, "learn", lambda self, *a, **k: learn_kwargs.append(k) or learn(self, *a, **k))
    assert train_cli.main(["--resume", str(run), "--max-iterations", "3", "--device", "cpu"]) == 0
    # the checkpoint holds the simulation: every episode continues where it was, no phases are redrawn
    assert learn_kwargs == [{"init_at_random_ep_len": False}]
    after = torch.load(run / "model_2.pt", weights_only=False)
    assert after["iter"] == 2  # one more iteration, numbered as in a single run
    # Adam's step count continues from the checkpoint (a fresh optimizer would restart at EPOCHS * MINI_BATCHES)
    assert _adam_steps(after) == {s + EPOCHS * MINI_BATCHES for s in _adam_steps(before)}
    meta = json.loads((run / "run.json").read_text())
    assert len(meta["sessions"]) == 2 and meta["sessions"][1]["resumed_from"] == "model_1.pt"
    assert meta["sessions"][1]["start_iteration"] == 2
    assert meta["sessions"][1]["device_name"] == device_name("cpu") != ""  # which machine made the numbers
    out = capsys.readouterr().out
    assert "[faultloco] it 2/2" in out and "steps/s" in out and "LH+RH" in out


def test_resume_restores_optimizer_state_exactly(runs):
    plan = train_cli._plan(train_cli.build_parser().parse_args(
        ["--resume", str(runs["moe"]), "--device", "cpu", "--max-iterations", "4"]))
    _, _, runner = train_cli._build_runner(plan)
    ckpt = torch.load(runs["moe"] / "model_1.pt", weights_only=False)
    own = runner.alg.optimizer.state_dict()["state"]
    for key, state in ckpt["optimizer_state_dict"]["state"].items():
        assert torch.equal(own[key]["exp_avg"], state["exp_avg"]) and int(own[key]["step"]) == int(state["step"])
    assert runner.current_learning_iteration == 2


def test_max_minutes_stops_after_one_iteration_and_saves(tmp_path, capsys):
    run = _train(tmp_path, "mlp_small", "--max-minutes", "0.0001", "--max-iterations", "50")
    assert sorted(list_checkpoints(run)) == [0]  # stopped after iteration 0, checkpoint written
    assert "--resume" in capsys.readouterr().out
    assert json.loads((run / "run.json").read_text())["max_iterations"] == 50


def test_play_writes_metrics_csv_and_violin(runs):
    run = runs["moe"]
    argv = ["--run", str(run), "--num-envs", "8", "--steps", "30", "--device", "cpu", "--name", "e1",
            "--faults", "no_fail", "LF", "LH", "LH+RH", "--onset", "random", "task.faults.onset.min_s=0.1",
            "task.faults.onset.max_s=0.3"]
    assert play_cli.main(argv) == 0
    out = run / "eval" / "e1"
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics["modes"]) == ["no_fail", "LF", "LH", "LH+RH"]
    assert metrics["device"] == "cpu" and metrics["device_name"] == device_name("cpu")
    for mode, m in metrics["modes"].items():
        assert m["num_envs"] == 2 and 0.0 <= m["survival_rate"] <= 1.0
        assert 0.0 <= m["classification_accuracy"] <= 1.0 and m["vel_rms_xy"] >= 0
        assert "detection" in m
    assert metrics["modes"]["LF"]["detection"]["onsets"] >= 1  # onset in 5..15 steps of a 30-step window
    rows = list(csv.DictReader((out / "per_env.csv").open()))
    assert len(rows) == 8 and [r["mode"] for r in rows[:4]] == ["no_fail", "LF", "LH", "LH+RH"]
    assert {"total_reward", "mean_step_reward", "survived", "cls_acc"} <= set(rows[0])
    assert (out / "violin.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_play_velocity_input_switch(runs):
    """--velocity-input picks the MoE's base-velocity input for the evaluation and is recorded."""
    base = ["--run", str(runs["moe"]), "--num-envs", "4", "--steps", "3", "--device", "cpu", "--eval-noise", "off"]
    assert play_cli.main(base + ["--name", "vdefault"]) == 0
    assert play_cli.main(base + ["--name", "vtrue", "--velocity-input", "true"]) == 0
    default, true = (json.loads((runs["moe"] / "eval" / n / "metrics.json").read_text()) for n in ("vdefault", "vtrue"))
    assert default["velocity_input"] == "estimator" and true["velocity_input"] == "true"
    assert default["modes"]["no_fail"]["total_reward"] != true["modes"]["no_fail"]["total_reward"]


def test_play_classifier_min_prob(runs):
    """--classifier-min-prob sets the MoE's confidence gate for classifier routing and is recorded; with a gate no
    class can pass, the fallback (healthy) expert drives every robot."""
    base = ["--run", str(runs["moe"]), "--num-envs", "4", "--steps", "3", "--device", "cpu", "--eval-noise", "off",
            "--routing", "classifier"]
    assert play_cli.main(base + ["--name", "gate0"]) == 0
    assert play_cli.main(base + ["--name", "gate99", "--classifier-min-prob", "0.999"]) == 0
    plain, gated = (json.loads((runs["moe"] / "eval" / n / "metrics.json").read_text()) for n in ("gate0", "gate99"))
    assert plain["classifier_min_prob"] == 0.0 and gated["classifier_min_prob"] == 0.999
    # a barely trained classifier is never 99.9 % sure: expert 0 drives every robot, so the rollouts change
    reward = {n: {m: v["total_reward"]["mean"] for m, v in d["modes"].items()} for n, d in (("plain", plain),
                                                                                        ("gated", gated))}  # fmt: skip
    assert reward["plain"] != reward["gated"], reward


def test_play_compare_two_runs(runs):
    argv = ["--run", str(runs["moe"]), "--compare", str(runs["mlp"]), "--num-envs", "4", "--steps", "10",
            "--device", "cpu", "--name", "cmp", "--eval-noise", "off"]
    assert play_cli.main(argv) == 0
    out = runs["moe"] / "eval" / "cmp"
    cmp = json.loads((out / "compare.json").read_text())
    assert [r["agent"] for r in cmp["runs"]] == ["moe_small", "mlp_small"]
    assert all(set(r["modes"]) == {"no_fail", "LF", "LH", "LH+RH"} for r in cmp["runs"])
    assert (out / "compare_violin.png").stat().st_size > 0
    assert (out / "per_env_mlp_small.csv").is_file() and not (runs["mlp"] / "eval" / "cmp").exists()


def test_play_mirror_adds_the_right_side_modes(runs):
    """--mirror evaluates RF and RH through the LF and LH twins: the MoE in its classifier's frame, the MLP (no
    classifier) in the label frame, which mirrors exactly the RF and RH robots."""
    argv = ["--run", str(runs["moe"]), "--compare", str(runs["mlp"]), "--num-envs", "6", "--steps", "6",
            "--device", "cpu", "--eval-noise", "off", "--mirror", "classifier", "--routing", "classifier",
            "--name", "mirror"]
    assert play_cli.main(argv) == 0
    moe, mlp = json.loads((runs["moe"] / "eval" / "mirror" / "compare.json").read_text())["runs"]
    for r in (moe, mlp):
        assert list(r["modes"]) == ["no_fail", "LF", "LH", "LH+RH", "RF", "RH"]
        assert r["fault_set"] == ["no_fail", "LF", "LH", "LH+RH", "RF", "RH"]
        assert r["mirror"]["policy_classes"] == ["no_fail", "LF", "LH", "LH+RH"]
    assert moe["mirror"]["frame"] == "classifier" and mlp["mirror"]["frame"] == "label"
    assert moe["mirror"]["rule"] == "side_gate" and mlp["mirror"]["rule"] is None
    assert mlp["mirror"]["mirrored_share"] == pytest.approx(2 / 6)
    assert 0.0 <= moe["modes"]["RF"]["classification_accuracy"] <= 1.0


def test_export_onnx_with_metadata(runs, tmp_path):
    import onnx
    import onnxruntime as ort
    import numpy as np

    out = tmp_path / "moe.onnx"
    assert export_cli.main(["--run", str(runs["moe"]), "--out", str(out)]) == 0
    model = onnx.load(str(out))
    meta = {p.key: json.loads(p.value) for p in model.metadata_props}
    assert meta["joint_names"][:2] == ["FL_hip_joint", "FR_hip_joint"] and len(meta["default_joint_pos"]) == 12
    assert meta["fault_class_names"] == ["no_fail", "LF", "LH", "LH+RH"] and meta["class_to_expert"] == [0, 1, 2, 3]
    assert meta["decimation"] == 4 and meta["vel_obs_slice"] == [0, 3]
    assert meta["obs_layout"]["policy"][0] == ["base_lin_vel", 0, 3]
    assert json.loads(out.with_suffix(".json").read_text()) == meta
    mirror = meta["mirror"]
    assert set(mirror["inputs"]) == {"policy_obs", "estimator_obs"} and mirror["one_sided_classes"] == ["LF", "LH"]
    for io in list(mirror["inputs"].values()) + [mirror["actions"]]:
        x = np.random.default_rng(0).normal(size=len(io["perm"]))
        twice = (x[io["perm"]] * io["sign"])[io["perm"]] * io["sign"]
        np.testing.assert_allclose(twice, x)  # an involution
    assert mirror["inputs"]["policy_obs"]["sign"][:3] == [1.0, -1.0, 1.0]  # base_lin_vel: y flips
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    feed = {"policy_obs": np.zeros((1, 216), np.float32), "estimator_obs": np.zeros((1, 240), np.float32),
            "expert_override": np.array([-1], np.int64)}
    actions = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, feed)))["actions"]
    assert actions.shape == (1, 12) and np.isfinite(actions).all()


def test_cuda_trained_run_plays_and_exports_on_cpu(runs, tmp_path):
    """A run trained with the captured PPO update (CUDA only) still plays and exports on a CPU machine."""
    run = tmp_path / runs["mlp"].name
    shutil.copytree(runs["mlp"], run)
    agent = yaml.safe_load((run / "resolved_agent.yaml").read_text())
    agent["algorithm"]["cuda_graph_update"] = True  # as written by a GPU run
    agent["algorithm"]["capture_gathers"] = True  # set explicitly: needs cuda_graph_update
    (run / "resolved_agent.yaml").write_text(yaml.safe_dump(agent))
    assert play_cli.main(["--run", str(run), "--num-envs", "4", "--steps", "5", "--device", "cpu", "--name", "c"]) == 0
    assert export_cli.main(["--run", str(run), "--out", str(tmp_path / "p.onnx")]) == 0
    assert yaml.safe_load((run / "resolved_agent.yaml").read_text())["algorithm"]["cuda_graph_update"] is True


def test_export_mlp_agent(runs):
    import onnxruntime as ort

    assert export_cli.main(["--run", str(runs["mlp"]), "--checkpoint", "1"]) == 0
    out = runs["mlp"] / "exported" / "policy_1.onnx"
    sess = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert sess.get_inputs()[0].shape[-1] == 216 + 4  # policy + fault_onehot
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["actor"] == "MLPModel" and meta["actor_obs_groups"] == ["policy", "fault_onehot"]


BASE = ["--task", "go2_flat", "--agent", "mlp_small", "--num-envs", "8", "--device", "cpu", "--max-iterations", "1"]


@pytest.mark.parametrize("argv, message", [
    (["--task", "go2_moon"] + BASE[2:], "unknown task 'go2_moon'; valid tasks: go2_flat, go2_rough"),
    (BASE[:2] + ["--agent", "moe_huge"] + BASE[4:], "unknown agent 'moe_huge'; valid agents:"),
    (BASE + ["agent.algorithm.learning_rat=1"], "unknown key 'algorithm.learning_rat'"),
    (BASE + ["task.faults.set=[LF, XX]"], "unknown fault pattern 'XX'"),
    (BASE + ["sim.njmax=3"], "must start with 'task.' or 'agent.'"),
    (BASE[:4] + ["--num-envs", "0"] + BASE[6:], "--num-envs must be a positive integer"),
])
def test_train_bad_inputs_change_nothing(tmp_path, capsys, argv, message):
    (tmp_path / "keep").mkdir()
    before = _snapshot(tmp_path)
    assert train_cli.main(argv + ["--log-dir", str(tmp_path)]) == 2
    assert message in capsys.readouterr().err
    assert _snapshot(tmp_path) == before


def test_resume_bad_inputs_change_nothing(runs, tmp_path, capsys):
    root = runs["root"]
    before = _snapshot(root)
    cases = [
        (["--resume", str(tmp_path)], "is not a faultloco run directory"),
        (["--resume", str(runs["moe"]), "--checkpoint", "7"], "no checkpoint model_7.pt; available: [0, 1]"),
        (["--resume", str(runs["moe"]), "--agent", "mlp_small"], "was trained with agent 'moe_small'"),
    ]
    for argv, message in cases:
        assert train_cli.main(argv + ["--device", "cpu", "--max-iterations", "5"]) == 2
        assert message in capsys.readouterr().err
    # a foreign checkpoint: the MLP run's weights in the MoE run's directory
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    for name in ("run.json", "resolved_task.yaml", "resolved_agent.yaml"):
        (foreign / name).write_bytes((runs["moe"] / name).read_bytes())
    (foreign / "model_1.pt").write_bytes((runs["mlp"] / "model_1.pt").read_bytes())
    snap = _snapshot(foreign)
    assert train_cli.main(["--resume", str(foreign), "--device", "cpu", "--max-iterations", "5"]) == 2
    assert "does not fit this agent config" in capsys.readouterr().err
    assert _snapshot(foreign) == snap
    # a policy-only checkpoint (what results/ commits for evaluation) cannot continue a run exactly
    slim = tmp_path / "slim"
    slim.mkdir()
    for name in ("run.json", "resolved_task.yaml", "resolved_agent.yaml"):
        (slim / name).write_bytes((runs["moe"] / name).read_bytes())
    policy_only_checkpoint(str(runs["moe"] / "model_1.pt"), str(slim / "model_1.pt"))
    snap = _snapshot(slim)
    assert train_cli.main(["--resume", str(slim), "--device", "cpu", "--max-iterations", "5"]) == 2
    assert "holds no optimizer or critic state (a policy-only checkpoint)" in capsys.readouterr().err
    assert _snapshot(slim) == snap
    assert _snapshot(root) == before


def test_play_and_export_bad_inputs_change_nothing(runs, tmp_path, capsys):
    root = runs["root"]
    before = _snapshot(root)
    cases = [
        (play_cli.main, ["--run", str(runs["moe"]), "--faults", "LF", "XY", "--device", "cpu"], "unknown fault pattern 'XY'"),
        (play_cli.main, ["--run", str(runs["moe"]), "--faults", "RF", "--num-envs", "2", "--steps", "2",
                         "--device", "cpu"], "not in the policy's fault set"),
        (play_cli.main, ["--run", str(runs["moe"]), "--faults", "RF", "--num-envs", "2", "--steps", "2",
                         "--device", "cpu"], "--mirror label|classifier drives RF/RH"),
        (play_cli.main, ["--run", str(runs["moe"]), "--faults", "LF+RF", "--mirror", "label", "--num-envs", "2",
                         "--steps", "2", "--device", "cpu"], "nor is its mirror image 'LF+RF'"),
        (play_cli.main, ["--run", str(runs["moe"]), "--mirror", "classifier", "--routing", "label", "--num-envs", "6",
                         "--steps", "2", "--device", "cpu"], "--mirror classifier needs the MoE routed by its classifier"),
        (play_cli.main, ["--run", str(runs["moe"]), "--num-envs", "-1", "--device", "cpu"], "--num-envs must be"),
        (play_cli.main, ["--run", str(runs["moe"]), "--classifier-min-prob", "1.5", "--device", "cpu"],
         "--classifier-min-prob 1.5 must be in [0, 1)"),
        (play_cli.main, ["--run", str(runs["mlp"]), "--classifier-min-prob", "0.5", "--num-envs", "4", "--steps", "2",
                         "--device", "cpu"], "--classifier-min-prob but the actor has no classifier routing"),
        (play_cli.main, ["--run", str(tmp_path), "--device", "cpu"], "is not a faultloco run directory"),
        (play_cli.main, ["--run", str(runs["moe"]), "--checkpoint", "9", "--device", "cpu"], "no checkpoint model_9.pt"),
        (export_cli.main, ["--run", str(runs["moe"]), "--checkpoint", "9"], "no checkpoint model_9.pt"),
        (export_cli.main, ["--run", str(tmp_path)], "is not a faultloco run directory"),
    ]
    for fn, argv, message in cases:
        assert fn(argv) == 2
        assert message in capsys.readouterr().err
    assert _snapshot(root) == before


def test_play_backend_mujoco_dispatches(monkeypatch, capsys):
    import sys
    import types

    seen = {}
    fake = types.ModuleType("faultloco.deploy.sim2sim")
    fake.main = lambda argv: seen.setdefault("argv", argv) and 0
    monkeypatch.setitem(sys.modules, "faultloco.deploy.sim2sim", fake)
    import faultloco.deploy as deploy

    monkeypatch.setattr(deploy, "sim2sim", fake, raising=False)
    assert play_cli.main(["--backend", "mujoco", "--onnx", "p.onnx", "--steps", "5"]) == 0
    assert seen["argv"] == ["--onnx", "p.onnx", "--steps", "5"]


@pytest.mark.skipif(os.environ.get("FAULTLOCO_SKIP_VIDEO") == "1", reason="FAULTLOCO_SKIP_VIDEO=1")
def test_play_video(runs):
    """In a subprocess: MuJoCo picks its GL backend (MUJOCO_GL, set to egl by --video) at its first import."""
    import subprocess
    import sys

    pytest.importorskip("imageio")
    argv = ["--run", str(runs["moe"]), "--num-envs", "4", "--steps", "5", "--device", "cpu", "--name", "vid",
            "--video", "--video-envs", "1"]
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = f"from faultloco.cli.play import main; raise SystemExit(main({argv!r}))"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    clip = runs["moe"] / "eval" / "vid" / "robot_1.mp4"
    assert clip.stat().st_size > 0
    import imageio.v2 as imageio

    frames = imageio.mimread(clip)
    assert len(frames) == 6 and frames[0].shape == (360, 480, 3) and frames[0].mean() > 5  # not a black image


def test_multi_gpu_rank_settings(monkeypatch):
    """torchrun's environment picks each rank's device; a conflicting --device is a clear error."""
    from faultloco.cli import train as train_cli
    from faultloco.cli.common import CLIError

    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert train_cli.distributed_rank() == (1, 0, 0)
    assert train_cli._rank_device("cpu") == "cpu"
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert train_cli.distributed_rank() == (2, 1, 1)
    assert train_cli._rank_device(None) == "cuda:1"
    with pytest.raises(CLIError, match="cuda:1"):
        train_cli._rank_device("cuda:0")


def test_bench_ppo_writes_its_json(tmp_path):
    out = tmp_path / "ppo.json"
    argv = ["--ppo", "--agent", "mlp_large", "--num-envs", "16", "--steps", "2", "--repeats", "1", "--device", "cpu",
            "--out", str(out)]
    assert bench_cli.main(argv) == 0
    data = json.loads(out.read_text())
    assert data["meta"]["device"] == device_name("cpu") and data["meta"]["command"].startswith("faultloco-bench --ppo")
    (row,) = data["results"]
    assert row["agent"] == "mlp_large" and row["num_envs"] == 16 and row["update_ms"] > 0
    assert [p.name for p in tmp_path.iterdir()] == ["ppo.json"]  # written atomically: no temporary file left


def test_apply_overrides_admits_keys_of_the_newer_config():
    from faultloco.config import ConfigError, apply_overrides

    run_cfg = {"actor": {"routing": "label", "width": 32}}
    shipped = {"actor": {"routing": "label", "width": 128, "hold": 1, "extra": {"a": 1, "b": 2}}}
    out = apply_overrides(run_cfg, ["actor.hold=250", "actor.extra.b=5"], newer=shipped)
    assert out == {"actor": {"routing": "label", "width": 32, "hold": 250, "extra": {"a": 1, "b": 5}}}
    assert run_cfg == {"actor": {"routing": "label", "width": 32}}  # the input is not modified
    with pytest.raises(ConfigError, match="unknown key 'actor.hold'"):
        apply_overrides(run_cfg, ["actor.hold=250"])  # without the newer config it is still unknown
    with pytest.raises(ConfigError, match="unknown key 'actor.nope'"):
        apply_overrides(run_cfg, ["actor.nope=1"], newer=shipped)
    # a shipped key whose default is null (sim.tolerance) is a key all the same
    out = apply_overrides({"sim": {"dt": 0.005}}, ["sim.tol=1e-6"], newer={"sim": {"dt": 0.005, "tol": None}})
    assert out == {"sim": {"dt": 0.005, "tol": 1e-6}}


def test_overrides_and_config_files_read_exponents_as_numbers(tmp_path):
    """PyYAML reads ``1e-6`` (no dot) as a string; configs and overrides read it as the number a user means."""
    from faultloco.config import load_yaml, parse_override

    assert parse_override("sim.tolerance=1e-6") == (["sim", "tolerance"], 1e-6)
    assert parse_override("a=-2.5E+3")[1] == -2500.0 and parse_override("a=12")[1] == 12
    assert parse_override("a=e5")[1] == "e5" and parse_override("a=1.5")[1] == 1.5
    (tmp_path / "c.yaml").write_text("weight: -2.5e-7\nname: 1e-6x\n")
    assert load_yaml(tmp_path / "c.yaml") == {"weight": -2.5e-7, "name": "1e-6x"}


def test_resume_overrides_a_key_the_run_predates(runs, tmp_path):
    """A run saved before a config key existed can still be resumed with an override of that key."""
    old = tmp_path / "old_run"
    shutil.copytree(runs["moe"], old)
    agent = yaml.safe_load((old / "resolved_agent.yaml").read_text())
    del agent["actor"]["schedule_hold_steps"]
    (old / "resolved_agent.yaml").write_text(yaml.safe_dump(agent))
    argv = ["--resume", str(old), "--device", "cpu", "--max-iterations", "3",
            "agent.actor.routing=scheduled", "agent.actor.schedule_hold_steps=7"]
    assert train_cli.main(argv) == 0
    resumed = yaml.safe_load((old / "resolved_agent.yaml").read_text())
    assert resumed["actor"]["schedule_hold_steps"] == 7 and resumed["actor"]["routing"] == "scheduled"
    assert resumed["actor"]["encoder_hidden_dims"] == agent["actor"]["encoder_hidden_dims"]
    assert sorted(list_checkpoints(old))[-1] == 2


def test_refine_writes_a_run_that_plays(runs, tmp_path):
    """faultloco-refine retrains only the classifier (--nets classifier) on its own routing's rollouts, masks
    last_action out of its input, and writes a run directory that faultloco-play takes."""
    out = tmp_path / "refined"
    argv = ["--run", str(runs["moe"]), "--out", str(out), "--num-envs", "8", "--rounds", "2", "--steps", "6",
            "--epochs", "2", "--nets", "classifier", "--mask-terms", "last_action", "--device", "cpu", "--seed", "1"]
    assert refine_cli.main(argv) == 0
    assert sorted(p.name for p in out.iterdir()) == ["model_1.pt", "refine.json", "resolved_agent.yaml",
                                                     "resolved_task.yaml", "run.json"]
    report = json.loads((out / "refine.json").read_text())
    assert [r["pool"] for r in report["rounds"]] == [48, 96]
    assert set(report["rounds"][0]) >= {"cls_acc_classifier_routed", "cls_acc_label_routed", "loss_classifier"}
    agent = yaml.safe_load((out / "resolved_agent.yaml").read_text())
    assert agent["actor"]["classifier_cfg"]["masked_terms"] == ["last_action"]
    meta = json.loads((out / "run.json").read_text())
    assert meta["refined_from"]["run"] == str(runs["moe"]) and meta["sessions"][-1]["kind"] == "refine"
    old, new = (torch.load(d / "model_1.pt", weights_only=False) for d in (runs["moe"], out))
    before, after = old["actor_state_dict"], new["actor_state_dict"]
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith("classifier.") for k in changed), changed
    for k, v in old["critic_state_dict"].items():
        assert torch.equal(v, new["critic_state_dict"][k])
    assert new["iter"] == old["iter"] and _adam_steps(new) == _adam_steps(old)
    play = ["--run", str(out), "--num-envs", "4", "--steps", "3", "--device", "cpu", "--routing", "classifier",
            "--name", "deploy"]
    assert play_cli.main(play) == 0
    assert json.loads((out / "eval" / "deploy" / "metrics.json").read_text())["routing"] == "classifier"
    # the exported deployment graph carries the mask: last_action (per-frame 36..48 of 48) cannot move the logits
    import numpy as np
    import onnxruntime as ort

    onnx_path = tmp_path / "refined.onnx"
    assert export_cli.main(["--run", str(out), "--out", str(onnx_path)]) == 0
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]

    def logits(est: np.ndarray) -> np.ndarray:
        feed = {"policy_obs": np.zeros((1, 216), np.float32), "estimator_obs": est[None],
                "expert_override": np.array([-1], np.int64)}
        return dict(zip(names, sess.run(None, feed)))["fault_logits"]

    base, actions, joints = (np.zeros(240, np.float32) for _ in range(3))
    actions.reshape(5, 48)[:, 36:] = 3.0
    joints.reshape(5, 48)[:, 12:24] = 3.0
    assert np.array_equal(logits(actions), logits(base)) and not np.allclose(logits(joints), logits(base))


def test_refine_bad_inputs_change_nothing(runs, tmp_path, capsys):
    root = runs["root"]
    (tmp_path / "taken").mkdir()
    before, here = _snapshot(root), _snapshot(tmp_path)
    base = ["--run", str(runs["moe"]), "--num-envs", "4", "--rounds", "1", "--steps", "2", "--device", "cpu"]
    cases = [
        (base + ["--out", str(tmp_path / "taken")], "exists already"),
        (["--run", str(runs["mlp"]), "--out", str(tmp_path / "o1"), "--device", "cpu"],
         "needs a MoE run with a fault classifier"),
        (base + ["--out", str(tmp_path / "o2"), "--mask-terms", "last_actions"],
         "['last_actions'] are not terms of group 'estimator'"),
        (base + ["--out", str(tmp_path / "o3"), "--mix", "classifier=1", "oracle=1"], "unknown routers ['oracle']"),
        (base + ["--out", str(tmp_path / "o4"), "--mix", "classifier"], "is not ROUTER=WEIGHT"),
        (base + ["--out", str(tmp_path / "o5"), "--rounds", "0"], "rounds=0 must be >= 1"),
        (base + ["--out", str(tmp_path / "o6"), "agent.actor.routing=label"], "task.* overrides only"),
    ]
    for argv, message in cases:
        assert refine_cli.main(argv) == 2
        assert message in capsys.readouterr().err
    assert _snapshot(root) == before and _snapshot(tmp_path) == here


def test_probe_routing_shortcut_writes_the_grid(runs, tmp_path, monkeypatch):
    """results/scripts/probe_routing_shortcut.py: every (fault, forced expert) pair gets robots, and each cell's
    predicted-class shares sum to 1."""
    probe = _load_script("probe_routing_shortcut", monkeypatch)
    out = tmp_path / "probe.json"
    assert probe.main(["--run", str(runs["moe"]), "--num-envs", "16", "--steps", "6", "--skip", "0",
                       "--out", str(out)]) == 0
    grid = json.loads(out.read_text())["predicted_class_share"]
    assert list(grid) == ["no_fail", "LF", "LH", "LH+RH"]
    for fault, cells in grid.items():
        assert len(cells) == 4
        for shares in cells.values():
            assert sum(shares.values()) == pytest.approx(1.0, abs=2e-3)
    with pytest.raises(SystemExit, match="multiple of 16"):
        probe.main(["--run", str(runs["moe"]), "--num-envs", "8", "--steps", "2"])


def test_probe_mirror_frame_scores_every_rule(runs, tmp_path, monkeypatch):
    """results/scripts/probe_mirror_frame.py: all six modes get robots; every rule's shares are in [0, 1]; for the
    side-free modes any frame is right."""
    from faultloco.eval.mirror import FRAME_RULES

    probe = _load_script("probe_mirror_frame", monkeypatch)
    out = tmp_path / "frame.json"
    assert probe.main(["--run", str(runs["moe"]), "--num-envs", "6", "--steps", "4", "--skip", "0",
                       "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["modes"] == ["no_fail", "LF", "LH", "LH+RH", "RF", "RH"] and result["steps_per_mode"] == [4.0] * 6
    assert set(result["rules"]) == set(FRAME_RULES)
    for rule in result["rules"].values():
        assert rule["no_fail"]["frame_right"] == 1.0 and rule["LH+RH"]["frame_right"] == 1.0
        assert all(0.0 <= v <= 1.0 for m in rule.values() for v in m.values())


def test_probe_joint_acc_compares_the_two_time_bases(runs, tmp_path, monkeypatch):
    """results/scripts/probe_joint_acc.py: both sums are counted over the same env steps and positive, for the MoE
    and the MLP (whose policy has no routing settings)."""
    probe = _load_script("probe_joint_acc", monkeypatch)
    for name in ("moe", "mlp"):
        out = tmp_path / f"{name}.json"
        assert probe.main(["--run", str(runs[name]), "--num-envs", "4", "--steps", "5", "--skip", "1",
                           "--out", str(out)]) == 0
        result = json.loads(out.read_text())
        assert result["env_steps_counted"] > 0
        assert result["sum_sq_joint_acc_over_physics_step"] > 0 and result["sum_sq_joint_acc_over_policy_step"] > 0
        assert result["ratio"] == pytest.approx(
            result["sum_sq_joint_acc_over_physics_step"] / result["sum_sq_joint_acc_over_policy_step"])


def test_probe_solver_counts_iterations_and_predicts_the_slowest_world(runs, tmp_path, monkeypatch):
    """results/scripts/probe_solver.py: a share per iteration count that sums to 1, and an expected maximum over
    many worlds that is at least the mean and grows with the number of worlds."""
    probe = _load_script("probe_solver", monkeypatch)
    out = tmp_path / "solver.json"
    assert probe.main(["--run", str(runs["mlp"]), "--num-envs", "4", "--steps", "6", "--skip", "1",
                       "--worlds", "1000", "--out", str(out), "task.sim.solver_iterations=4"]) == 0
    result = json.loads(out.read_text())
    assert result["solver_iterations"] == 4 and len(result["niter_share"]) == 5
    assert sum(result["niter_share"]) == pytest.approx(1.0)
    predicted = result["expected_max_at_worlds"]
    assert result["mean_niter"] - 1e-9 <= predicted["4"] <= predicted["1000"] <= 4
    assert 0.0 <= result["gait"]["duty_factor"] <= 1.0 and result["gait"]["mean_last_air_time_s"] >= 0.0
    assert probe.main(["--run", str(runs["mlp"]), "--num-envs", "4", "--steps", "3", "--skip", "0",
                       "--actions", "random", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["actions"] == "random"
    counts = torch.tensor([0, 2, 2])  # half the worlds take 1 iteration, half 2: the max of two is 1.75 on average
    assert probe.expected_max(counts, 2) == pytest.approx(1.75)


def test_probe_hfield_pairs_counts_the_blocks_a_sphere_reaches(runs, monkeypatch):
    """results/scripts/probe_hfield_pairs.py: per-block tops include the shared edge samples; a sphere forms a
    pair with each block under it whose top it reaches (one, two across an edge, none high above flat ground);
    a plane terrain is refused by name."""
    probe = _load_script("probe_hfield_pairs", monkeypatch)
    heights = torch.zeros(5, 9, dtype=torch.float64)  # two 4-cell blocks in x, one in y; 1 m cells
    heights[2, 6] = 1.0  # a peak inside the second block
    tops = probe.block_tops(heights, 4)
    assert tops.tolist() == [[0.0, 1.0]]
    heights[2, 4] = 0.5  # on the shared edge: both blocks hold that sample
    assert probe.block_tops(heights, 4).tolist() == [[0.5, 1.0]]
    assert probe.block_tops(heights, 3).tolist() == [[0.0, 1.0, 1.0], [0.0, 0.0, 0.0]]  # short last blocks
    tops = tops.float()
    pos = torch.tensor([[1.0, 2.0, 0.01],    # on the flat block: 1
                        [1.0, 2.0, 0.50],    # high above the flat block: 0
                        [3.98, 2.0, 0.01],   # across the edge at ground level: 2
                        [6.0, 2.0, 0.80]])   # over the peak's block, below its top: 1
    reach = torch.full((4,), 0.05)
    assert probe.tile_pairs(pos, reach, tops, 0.0, 0.0, 4.0).tolist() == [1, 0, 2, 1]
    with pytest.raises(SystemExit, match="not a heightfield"):
        probe.main(["--run", str(runs["mlp"]), "--num-envs", "4", "--steps", "1"])
    with pytest.raises(SystemExit, match="must be >= 1"):
        probe.main(["--run", str(runs["mlp"]), "--block-tiles", "0"])


def test_probe_env_spreads_the_fault_sets_modes_over_the_robots(runs, monkeypatch):
    """results/scripts/probe_common.py: robot n runs mode n % M (the thirteenth and fourteenth sessions' probes ran
    every robot healthy because no mode was assigned)."""
    common = _load_script("probe_common", monkeypatch)
    args = common.parse_probe_args("probe", ["--run", str(runs["mlp"]), "--num-envs", "8"], num_envs=8, steps=1)
    env, modes = common.probe_env(args)
    names = list(env.fault_class_names)
    assert len(names) > 1 and modes == [names[n % len(names)] for n in range(8)]
    assert env.faults.pattern.tolist() == [env.faults.class_names.index(m) for m in modes]


def test_probe_gradient_conflicts_reports_every_pair_and_leaves_the_policy_alone(runs, tmp_path, monkeypatch):
    """results/scripts/probe_gradient_conflicts.py: cosines in [-1, 1] for every pair of conditions, in the actor
    and the critic, and samples from every condition (the probe itself fails if the parameters moved)."""
    probe = _load_script("probe_gradient_conflicts", monkeypatch)
    for name in ("moe", "mlp"):
        out = tmp_path / f"{name}.json"
        assert probe.main(["--run", str(runs[name]), "--num-envs", "8", "--rollouts", "1", "--warmup", "0",
                           "--out", str(out)]) == 0
        result = json.loads(out.read_text())
        assert set(result["groups"]) == {"actor", "critic"} and all(c > 0 for c in result["samples_per_task"].values())
        for group in result["groups"].values():
            assert len(group["pairs"]) == 6 and len(group["pooled"]["pairs"]) == 6
            cosines = [v["mean_cosine"] for v in group["pairs"].values()]
            cosines += [v["cosine"] for v in group["pooled"]["pairs"].values()]
            assert all(-1.0 - 1e-6 <= c <= 1.0 + 1e-6 for c in cosines)
            assert all(0 < n for n in group["mean_grad_norm"].values())
            step = group["pcgrad_step"]
            assert step["mean_change"] >= 0 and -1.0 - 1e-6 <= step["mean_cosine_to_plain"] <= 1.0 + 1e-6


def test_probe_armature_constants_compares_kept_against_recomputed_constants(tmp_path, monkeypatch):
    """results/scripts/probe_armature_constants.py: a smaller armature raises the inverse weights, and at the
    shortest horizon keeping the old constants moves the joints less than the armature change itself does."""
    probe = _load_script("probe_armature_constants", monkeypatch)
    out = tmp_path / "armature.json"
    probe.main(["--scale", "0.8", "--horizons", "0.05", "0.2", "--seeds", "1", "--out", str(out)])
    row = json.loads(out.read_text())["scales"]["0.8"]
    assert row["dof_invweight0_change_max"] > 0.05
    kept, moved = row["rms_rad_exact_vs_kept"]["0.05"], row["rms_rad_exact_vs_nominal"]["0.05"]
    assert 0.0 < kept < moved
    assert row["rms_rad_chaos_floor"]["0.2"] > 0.0


def test_play_and_probes_override_a_key_the_run_predates(runs, tmp_path, monkeypatch, capsys):
    """A run saved before a task key existed (here sim.tolerance) is still evaluated with an override of it: the
    key is taken from the run's shipped task config, every other value stays the run's."""
    old = tmp_path / "old_run"
    shutil.copytree(runs["mlp"], old)
    task = yaml.safe_load((old / "resolved_task.yaml").read_text())
    del task["sim"]["tolerance"]
    (old / "resolved_task.yaml").write_text(yaml.safe_dump(task))
    assert play_cli.main(["--run", str(old), "--num-envs", "4", "--steps", "3", "--device", "cpu", "--name", "t",
                          "task.sim.tolerance=1e-6"]) == 0
    probe = _load_script("probe_solver", monkeypatch)
    assert probe.main(["--run", str(old), "--num-envs", "4", "--steps", "3", "--skip", "0",
                       "task.sim.tolerance=1e-6"]) == 0
    assert play_cli.main(["--run", str(old), "--num-envs", "4", "--steps", "3", "--device", "cpu",
                          "task.sim.tolerances=1e-6"]) == 2
    assert "unknown key 'sim.tolerances'" in capsys.readouterr().err


def _same_tensors(a, b, where: str = "") -> list[str]:
    """Paths of the tensors that differ between two nested checkpoint structures."""
    if isinstance(a, dict):
        return [d for k in a for d in _same_tensors(a[k], b[k], f"{where}/{k}")]
    if isinstance(a, (list, tuple)):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same_tensors(x, y, f"{where}[{i}]")]
    if isinstance(a, torch.Tensor):
        return [] if torch.equal(a, b) else [where]
    return []


def test_resume_continues_exactly_as_an_uninterrupted_run(tmp_path):
    """Stop after iteration 1 and resume: iteration 2 is bit for bit the uninterrupted run's (weights, optimizer,
    the simulation and every env buffer), because the checkpoint holds the whole env and torch's random streams."""
    straight = _train(tmp_path / "a", "moe_small", "--max-iterations", "3")
    stopped = _train(tmp_path / "b", "moe_small")
    ckpt = torch.load(stopped / "model_1.pt", weights_only=False)
    assert "rng_state" in ckpt["infos"] and "sim" not in ckpt["infos"]["env_state"]  # the checkpoint stays small
    assert torch.load(stopped / "sim_state.pt", weights_only=False)["checkpoint"] == "model_1.pt"
    assert train_cli.main(["--resume", str(stopped), "--max-iterations", "3", "--device", "cpu"]) == 0
    a = torch.load(straight / "model_2.pt", weights_only=False)
    b = torch.load(stopped / "model_2.pt", weights_only=False)
    for key in ("actor_state_dict", "critic_state_dict", "optimizer_state_dict"):
        assert _same_tensors(a[key], b[key]) == [], key
    env_a, env_b = a["infos"]["env_state"], b["infos"]["env_state"]
    assert _same_tensors(env_a, env_b) == []
    assert env_a["common_step_counter"] == env_b["common_step_counter"] == 3 * 8
    sim_a, sim_b = (torch.load(run / "sim_state.pt", weights_only=False) for run in (straight, stopped))
    assert sim_a["checkpoint"] == sim_b["checkpoint"] == "model_2.pt"
    assert _same_tensors(sim_a["state"], sim_b["state"]) == []


def test_resume_of_a_checkpoint_without_the_simulation_spreads_episode_phases(runs, tmp_path, capsys, monkeypatch):
    """An older checkpoint (sim_state.pt names the latest) or a run from before the simulation was saved still
    resumes: the robots restart at their spawns, so the episode phases are drawn again (or every time-out would
    fall on one step), and the CLI says so."""
    from faultloco.runners import FaultLocoRunner

    old = tmp_path / runs["mlp"].name
    shutil.copytree(runs["mlp"], old)
    first = min(list_checkpoints(old))
    learn_kwargs = []
    learn = FaultLocoRunner.learn
    monkeypatch.setattr(FaultLocoRunner, "learn", lambda self, *a, **k: learn_kwargs.append(k) or learn(self, *a, **k))
    argv = ["--resume", str(old), "--checkpoint", str(first), "--max-iterations", str(first + 2), "--device", "cpu"]
    assert train_cli.main(argv) == 0
    assert learn_kwargs == [{"init_at_random_ep_len": True}]
    assert f"no sim_state.pt of model_{first}.pt" in capsys.readouterr().out
    (old / "sim_state.pt").unlink()  # a run from before: the latest checkpoint has none either
    last = max(list_checkpoints(old))
    assert train_cli.main(["--resume", str(old), "--max-iterations", str(last + 2), "--device", "cpu"]) == 0
    assert learn_kwargs[-1] == {"init_at_random_ep_len": True}
