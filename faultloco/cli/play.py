"""faultloco-play: evaluate a trained run per fault mode (and compare runs), optionally render videos.

    faultloco-play --run RUN --num-envs 400 --steps 2000 --faults no_fail LF LH LH+RH
    faultloco-play --run RUN --onset random --routing classifier          # detection delay after onsets
    faultloco-play --run RUN_MOE --compare RUN_MLP RUN_MOE_SMALL            # side-by-side violins (Fig. 5)
    faultloco-play --run RUN --mirror classifier --routing classifier     # + RF and RH through the mirror
    faultloco-play --backend mujoco --onnx policy.onnx ...                 # sim-to-sim (faultloco.deploy.sim2sim)

Outputs go to ``<RUN>/eval/<name>/`` (name: --name or a timestamp): metrics.json, per_env.csv, violin.png, and
with --compare also compare.json, compare_violin.png and per_env_<label>.csv per compared run; with --video
robot_<i>.mp4. All inputs are checked and every evaluation runs before anything is written.
"""

from __future__ import annotations

import argparse
import copy
import csv
import io
import os
import sys
from pathlib import Path

from faultloco.cli.common import (
    CLIError,
    atomic_write_text,
    build_env,
    check_device,
    check_num_envs,
    command_line,
    default_device,
    device_name,
    find_checkpoint,
    load_policy_checkpoint,
    load_run,
    read_checkpoint,
    resolve_task_cfg,
    run_cli,
    split_overrides,
    timestamp,
    versions,
    without_step_compile,
    write_json,
)

PROG = "faultloco-play"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--backend", choices=["warp", "mujoco"], default="warp",
                   help="warp: batched evaluation (this tool); mujoco: sim-to-sim of an ONNX file")
    p.add_argument("--run", required=True, help="run directory to evaluate")
    p.add_argument("--checkpoint", type=int, metavar="K", help="model_K.pt of --run (default: latest)")
    p.add_argument("--num-envs", type=int, default=64, help="robots, split evenly over the fault modes")
    p.add_argument("--steps", type=int, default=2000, help="policy steps of the evaluation window (auto-resets)")
    p.add_argument("--faults", nargs="+", metavar="MODE", help="fault modes (default: the policy's fault set)")
    p.add_argument("--onset", choices=["reset", "random"], default="reset",
                   help="reset: fault from the first step; random: every faulty episode has a mid-episode onset")
    p.add_argument("--routing", choices=["label", "classifier"], help="MoE expert routing (default: the agent's)")
    p.add_argument("--velocity-input", choices=["true", "estimator"],
                   help="MoE base-velocity input: the observed one (true) or the estimator's (default: the agent's)")
    p.add_argument("--classifier-min-prob", type=float, metavar="P",
                   help="MoE classifier routing: below class probability P the fallback (healthy) expert drives "
                        "(default: the agent's classifier_min_prob; 0 = plain argmax, the paper's rule)")
    p.add_argument("--mirror", choices=["off", "label", "classifier"], default="off",
                   help="drive --faults modes the policy never trained on (RF, RH) through the left-right mirror of "
                        "their trained twin (LF, LH): label = mirror robots by their true fault; classifier = by the "
                        "MoE classifier's confidence in either frame (policies without a classifier use label)")
    p.add_argument("--mirror-rule", choices=["confidence", "side", "side_margin", "side_gate"], default="side_gate",
                   help="--mirror classifier: how the two frames' class probabilities pick one "
                        "(faultloco.eval.mirror.FRAME_RULES)")
    p.add_argument("--eval-noise", choices=["on", "off"], default="on", help="observation and action noise")
    p.add_argument("--detect-k", type=int, default=5, help="steps the correct class must persist to count")
    p.add_argument("--device", help="cuda:0 | cpu (default: cuda:0 if available)")
    p.add_argument("--seed", type=int, default=0, help="env seed, the same for every run compared")
    p.add_argument("--compare", nargs="+", metavar="RUN", default=[], help="more runs, evaluated identically")
    p.add_argument("--name", help="eval directory name (default: a timestamp)")
    p.add_argument("--video", action="store_true", help="render robot_<i>.mp4 (first env of every mode)")
    p.add_argument("--video-envs", type=int, nargs="+", metavar="I", help="envs to render (default: one per mode)")
    p.add_argument("--video-steps", type=int, default=250, help="frames per clip (policy steps)")
    p.add_argument("overrides", nargs="*", metavar="task.key=value", help="task config overrides for evaluation")
    return p


# ---------------------------------------------------------------------------------------------- dispatch
def _dispatch_mujoco(argv: list[str]) -> int:
    """--backend mujoco: hand the remaining arguments to faultloco.deploy.sim2sim.main (issue 8)."""
    try:
        from faultloco.deploy import sim2sim
    except ImportError as e:
        print(f"{PROG}: error: --backend mujoco needs faultloco.deploy.sim2sim, which is not available ({e})",
              file=sys.stderr)
        return 2
    return int(sim2sim.main(argv) or 0)


def _strip_backend(argv: list[str]) -> list[str]:
    out, skip = [], False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if a == "--backend":
            skip = True
            continue
        if a.startswith("--backend="):
            continue
        out.append(a)
    return out


# ---------------------------------------------------------------------------------------------- evaluation
def _eval_task_cfg(task_cfg: dict, args: argparse.Namespace, overrides: list[str], shipped: str | None = None
                   ) -> dict:
    """The run's task config for evaluation: fixed per-env patterns, the chosen onset, noise and seed. ``shipped``
    (the run's task name) lets an override set a key that was added to that task after the run was made."""
    eval_ovr = [
        "faults.resample_on_reset=false",
        f"faults.onset.mode={args.onset}",
        f"env.seed={args.seed}",
        f"randomization.action_noise.enabled={'true' if args.eval_noise == 'on' else 'false'}",
    ]
    if args.onset == "random":
        eval_ovr.append("faults.onset.probability=1.0")
    return without_step_compile(resolve_task_cfg(copy.deepcopy(task_cfg), eval_ovr + overrides, shipped=shipped),
                                overrides)


def _prepare(args: argparse.Namespace) -> tuple[list[dict], Path]:
    """Check every input (runs, checkpoints, names, eval dir); nothing is built."""
    from faultloco.envs.faults import canonical_name

    check_num_envs(args.num_envs)
    if args.classifier_min_prob is not None and not 0.0 <= args.classifier_min_prob < 1.0:
        raise CLIError(f"--classifier-min-prob {args.classifier_min_prob} must be in [0, 1)")
    if args.steps <= 0:
        raise CLIError(f"--steps must be positive, got {args.steps}")
    if args.detect_k <= 0:
        raise CLIError(f"--detect-k must be positive, got {args.detect_k}")
    device = args.device or default_device()
    check_device(device)
    args.device = device
    task_ovr, agent_ovr = split_overrides(args.overrides)
    if agent_ovr:
        raise CLIError("faultloco-play takes task.* overrides only (the agent is the run's)")
    for name in args.faults or []:
        try:
            canonical_name(name)
        except ValueError as e:
            raise CLIError(str(e)) from None
    runs = []
    for i, path in enumerate([args.run] + list(args.compare)):
        run = load_run(path)
        ckpt_path = find_checkpoint(run.path, args.checkpoint if i == 0 else None)
        read_checkpoint(ckpt_path)
        task_cfg = _eval_task_cfg(run.task_cfg, args, task_ovr, shipped=run.task)
        runs.append({"run": run, "ckpt_path": ckpt_path, "task_cfg": task_cfg})
    labels = [r["run"].agent for r in runs]
    for r in runs:
        r["label"] = r["run"].agent if labels.count(r["run"].agent) == 1 else f"{r['run'].agent}:{r['run'].path.name}"
    eval_dir = Path(args.run) / "eval" / (args.name or timestamp())
    if eval_dir.exists():
        raise CLIError(f"eval directory {str(eval_dir)!r} exists already; pick another --name")
    return runs, eval_dir


def evaluate_run(entry: dict, args: argparse.Namespace) -> dict:
    """Build the env and the policy of one run, record the rollout, compute the metrics (writes nothing)."""
    import numpy as np
    import torch

    from faultloco.eval.metrics import detection_delays, per_env_metrics, summarize_modes
    from faultloco.eval.mirror import (
        MirroredPolicy,
        PolicyClassView,
        extend_fault_set,
        policy_class_names,
        with_mirror_images,
    )
    from faultloco.eval.rollout import assign_modes, record_rollout, resolve_modes
    from faultloco.runners import FaultLocoRunner

    run = entry["run"]
    torch.manual_seed(args.seed)
    task_cfg, policy_classes, requested = entry["task_cfg"], None, args.faults
    if args.mirror != "off":
        policy_classes = policy_class_names(run.task_cfg)
        requested = args.faults or with_mirror_images(policy_classes)
        try:
            task_cfg, _ = extend_fault_set(task_cfg, policy_classes, requested)
        except ValueError as e:
            raise CLIError(f"--mirror {args.mirror}: {e}") from None
    env = build_env(task_cfg, args.num_envs, args.device)
    try:
        modes = resolve_modes(requested, env.fault_class_names)
        mode_of_env = assign_modes(env, modes)
    except ValueError as e:
        hint = "" if args.mirror != "off" else " (--mirror label|classifier drives RF/RH through their LF/LH twins)"
        raise CLIError(f"{e}{hint}") from None
    env.observations.noise_enabled = args.eval_noise == "on"
    runner_env = env if policy_classes is None else PolicyClassView(env, len(policy_classes))
    try:
        runner = FaultLocoRunner(runner_env, run.inference_agent_cfg(), log_dir=None, device=args.device)
    except (ValueError, TypeError, KeyError) as e:
        raise CLIError(f"run {str(run.path)!r}: agent config does not fit the evaluation env: {e}") from None
    infos = load_policy_checkpoint(runner, entry["ckpt_path"], critic=False, optimizer=False, env_state=False)
    del infos
    policy = runner.get_inference_policy(args.device)
    routing = getattr(policy, "eval_routing", None)
    if args.routing is not None and routing is not None:
        if args.routing == "classifier" and getattr(policy, "classifier", None) is None:
            raise CLIError(f"run {str(run.path)!r}: --routing classifier but the actor has no fault classifier")
        policy.eval_routing = routing = args.routing
    velocity_input = getattr(policy, "eval_velocity_input", None)
    if args.velocity_input is not None and velocity_input is not None:
        if args.velocity_input == "estimator" and getattr(policy, "estimator", None) is None:
            raise CLIError(f"run {str(run.path)!r}: --velocity-input estimator but the actor has no velocity estimator")
        policy.eval_velocity_input = velocity_input = args.velocity_input
    min_prob = getattr(policy, "classifier_min_prob", None)
    if args.classifier_min_prob is not None:
        if min_prob is None:
            raise CLIError(f"run {str(run.path)!r}: --classifier-min-prob but the actor has no classifier routing")
        policy.classifier_min_prob = min_prob = args.classifier_min_prob
    mirror_frame = None
    if policy_classes is not None:
        mirror_frame = args.mirror if getattr(policy, "classifier", None) is not None else "label"
        if mirror_frame == "classifier" and routing != "classifier":
            raise CLIError("--mirror classifier needs the MoE routed by its classifier (--routing classifier): "
                           "label routing would read the robots' unmirrored fault labels")
        policy = MirroredPolicy(policy, env, len(policy_classes), mirror_frame, args.mirror_rule)
    video_envs = []
    if args.video:
        video_envs = args.video_envs or [mode_of_env.index(m) for m in modes]
        bad = [i for i in video_envs if not 0 <= i < args.num_envs]
        if bad:
            raise CLIError(f"--video-envs {bad} outside 0..{args.num_envs - 1}")
    rec = record_rollout(env, policy, args.steps, video_envs)
    per_env = per_env_metrics(rec.reward, rec.done, rec.time_out, rec.vel_err_sq, rec.yaw_err_sq, rec.valid,
                              rec.label, rec.pred)
    detections = None
    if rec.pred is not None and args.onset == "random":
        healthy = env.faults.healthy_class
        detections = detection_delays(rec.label, rec.pred, rec.done, healthy, args.detect_k) if healthy >= 0 else []
    summary = summarize_modes(mode_of_env, per_env, rec.vel_err_sq, rec.yaw_err_sq, rec.valid, env.step_dt,
                              detections)
    result = {
        "run": str(run.path), "label": entry["label"], "agent": run.agent, "task": run.task,
        "checkpoint": entry["ckpt_path"].name, "actor": type(policy).__name__, "routing": routing,
        "velocity_input": velocity_input, "classifier_min_prob": min_prob,
        "fault_set": env.fault_class_names, "modes": summary,
    }
    if mirror_frame is not None:
        as_is, mirrored = policy.frame_counts.tolist()
        result["mirror"] = {"frame": mirror_frame, "rule": args.mirror_rule if mirror_frame == "classifier" else None,
                            "policy_classes": policy_classes,
                            "mirrored_share": mirrored / max(as_is + mirrored, 1)}
    clips = {}
    if video_envs:
        from faultloco.eval.video import render_clip

        clips = {i: (env.mjm, rec.qpos[i][: args.video_steps + 1], 1.0 / env.step_dt) for i in video_envs}
    env.close()
    totals = {m: per_env["total_reward"][np.asarray(mode_of_env) == m] for m in modes}
    rows = _csv_rows(mode_of_env, per_env)
    return {"result": result, "totals": totals, "rows": rows, "clips": clips, "render": render_clip if clips else None}


def _csv_rows(modes: list[str], per_env: dict) -> str:
    cols = ["total_reward", "mean_step_reward", "episodes", "failures", "survived", "vel_rms_xy", "yaw_rms"]
    cols += ["cls_acc"] if "cls_acc" in per_env else []
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(["env_id", "mode"] + cols)
    for n, mode in enumerate(modes):
        w.writerow([n, mode] + [_cell(per_env[c][n]) for c in cols])
    return out.getvalue()


def _cell(v):
    import numpy as np

    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if hasattr(v, "item"):
        v = v.item()
    return f"{v:.6g}" if isinstance(v, float) else v


def play(args: argparse.Namespace, argv: list[str] | None) -> int:
    if args.video:
        os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco
        try:
            from faultloco.eval.video import require_imageio

            require_imageio()
        except ImportError as e:
            raise CLIError(str(e)) from None
    from faultloco.eval.plots import violin_compare

    runs, eval_dir = _prepare(args)
    evals = [evaluate_run(entry, args) for entry in runs]
    settings = {
        "command": command_line(PROG, argv), "num_envs": args.num_envs, "steps": args.steps, "seed": args.seed,
        "onset": args.onset, "eval_noise": args.eval_noise, "routing": args.routing,
        "velocity_input": args.velocity_input, "detect_k": args.detect_k, "mirror": args.mirror,
        "faults": args.faults, "device": args.device, "device_name": device_name(args.device),
        "versions": versions(),
        "reward": "sum of the env reward (x dt) per env over the window, across auto-resets (reference.md §9)",
    }
    # -- everything evaluated: write
    eval_dir.mkdir(parents=True)
    first = evals[0]
    write_json(eval_dir / "metrics.json", {**settings, **first["result"]})
    atomic_write_text(eval_dir / "per_env.csv", first["rows"])
    violin_compare({first["result"]["label"]: first["totals"]}, eval_dir / "violin.png",
                   title=f"{first['result']['label']} ({first['result']['checkpoint']})")
    if len(evals) > 1:
        write_json(eval_dir / "compare.json", {**settings, "runs": [e["result"] for e in evals]})
        violin_compare({e["result"]["label"]: e["totals"] for e in evals}, eval_dir / "compare_violin.png",
                       title="total reward per fault mode")
        for e in evals:
            safe = "".join(c if c.isalnum() or c in "._-" else "_" for c in e["result"]["label"])
            atomic_write_text(eval_dir / f"per_env_{safe}.csv", e["rows"])
    for i, (mjm, qpos, fps) in first["clips"].items():
        first["render"](mjm, qpos, eval_dir / f"robot_{i}.mp4", fps)
    _print_summary(evals, eval_dir)
    return 0


def _print_summary(evals: list[dict], eval_dir: Path) -> None:
    for e in evals:
        print(f"[{PROG}] {e['result']['label']} ({e['result']['checkpoint']}):")
        for mode, m in e["result"]["modes"].items():
            acc = m.get("classification_accuracy")
            print(f"  {mode:>8}: reward {m['total_reward']['mean']:8.3f} ± {m['total_reward']['std']:.3f} | "
                  f"survival {m['survival_rate']:.2f} | vel rms {m['vel_rms_xy']:.3f} | yaw rms {m['yaw_rms']:.3f}"
                  + ("" if acc is None else f" | cls acc {acc:.2f}"))
    print(f"[{PROG}] wrote {eval_dir}")


def main(argv: list[str] | None = None) -> int:
    raw = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--backend", choices=["warp", "mujoco"], default="warp")
    known, _ = pre.parse_known_args(raw)
    if known.backend == "mujoco":
        return _dispatch_mujoco(_strip_backend(raw))
    args = build_parser().parse_args(raw)
    return run_cli(PROG, lambda: play(args, argv))


if __name__ == "__main__":
    raise SystemExit(main())
