"""faultloco-export: the deployment ONNX of a run's checkpoint, with everything a controller needs as metadata.

    faultloco-export --run RUN [--checkpoint K] [--out FILE.onnx]

The graph comes from ``FaultLocoRunner.export_policy_to_onnx`` (MoE: estimator + classifier + conditional experts,
verified against PyTorch for every expert; MLP agents: rsl-rl's MLPModel graph). The metadata (joint order,
default pose, action pipeline, PD gains, timing, observation layouts, fault tables) is stored in the ONNX file's
``metadata_props`` (JSON-encoded values) and in a sidecar ``<FILE>.json`` with the same content.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
from pathlib import Path

from faultloco.atomic import replacing
from faultloco.cli.common import (
    CLIError,
    build_env,
    find_checkpoint,
    load_policy_checkpoint,
    load_run,
    read_checkpoint,
    run_cli,
    versions,
    write_json,
)

PROG = "faultloco-export"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="run directory")
    p.add_argument("--checkpoint", type=int, metavar="K", help="model_K.pt (default: latest)")
    p.add_argument("--out", help="ONNX file (default: <RUN>/exported/policy_<K>.onnx)")
    return p


def deployment_metadata(env, policy, run, ckpt_path: Path, iteration: int, onnx_io: dict) -> dict:
    """Everything outside the graph that a controller must match (all in the env's type-major joint order)."""
    from faultloco.envs import robot

    actor_groups = list(policy.obs_groups) if hasattr(policy, "obs_groups") else []
    layouts = {g: [list(r) for r in env.observations.group_layout(g)] for g in env.observations.groups
               if g in actor_groups or g in ("policy", "estimator")}
    meta = {
        "format": "faultloco-deploy/1",
        "task": run.task, "agent": run.agent, "checkpoint": ckpt_path.name, "iteration": iteration,
        "actor": type(policy).__name__,
        "onnx_inputs": onnx_io["inputs"], "onnx_outputs": onnx_io["outputs"],
        "joint_names": list(robot.JOINT_NAMES_TYPE_MAJOR),
        "joint_order": "type-major: [FL,FR,RL,RR]_hip, _thigh, _calf",
        "default_joint_pos": [float(x) for x in robot.DEFAULT_JOINT_POS_TYPE_MAJOR],
        "torque_limits": [float(x) for x in robot.TORQUE_LIMITS_TYPE_MAJOR],
        "action_scale": env.action_scale, "action_clip": env.action_clip, "action_ema_alpha": env.ema_alpha,
        "action_pipeline": "a = clip(raw, -clip, clip); f = alpha*a + (1-alpha)*f_prev; q* = default + scale*f",
        "kp": env.kp_nominal, "kd": env.kd_nominal,
        "physics_dt": env.sim_cfg.physics_dt, "decimation": env.sim_cfg.decimation, "policy_dt": env.step_dt,
        "actor_obs_groups": actor_groups,
        "obs_layout": layouts,
        "obs_dims": {g: int(d) for g, d in env.observations.dims.items()},
        "expert_names": env.faults.expert_names,
        "fault_class_names": env.fault_class_names,
        "class_to_expert": (policy.class_to_expert.tolist() if hasattr(policy, "class_to_expert")
                            else env.fault_class_experts),
        "vel_obs_slice": list(policy.vel_obs_slice) if getattr(policy, "vel_obs_slice", None) else None,
        "eval_routing": getattr(policy, "eval_routing", None),
        "eval_velocity_input": getattr(policy, "eval_velocity_input", None),
        "mirror": mirror_metadata(env, [g for g in ("policy", "estimator") if g in layouts]),
        "versions": versions(),
    }
    return meta


def mirror_metadata(env, groups: list[str]) -> dict:
    """The left-right mirror of the graph's inputs and outputs, for driving RF/RH faults through LF/LH
    (``faultloco.envs.symmetry``; ``faultloco-play --mirror`` does the same in simulation)."""
    from faultloco.envs.symmetry import ObservationMirror, class_mirror, joint_mirror

    names = env.fault_class_names
    try:
        mirror = ObservationMirror(env.observations, list(range(len(names))), "cpu")
    except ValueError as e:  # a custom observation term without a mirror: export without one
        return {"unavailable": str(e)}
    twins = class_mirror(names)
    perm, sign = joint_mirror(angular=True)
    return {
        "how": "x_m = x[perm] * sign for each input, and actions = a_m[perm] * sign for the output; a fault class "
               "listed in one_sided_classes seen in the mirror is its mirror image (LF <-> RF, LH <-> RH)",
        "rule": "with the classifier: mirror when the softmax of fault_logits, summed over one_sided_classes, is "
                "higher for the mirrored inputs than for the inputs as they are, and above 0.5 (faultloco-play "
                "--mirror-rule side_gate)",
        "inputs": {f"{g}_obs": dict(zip(("perm", "sign"), mirror.columns(g))) for g in groups},
        "actions": {"perm": perm, "sign": sign},
        "one_sided_classes": [n for n, t in zip(names, twins) if t != names.index(n)],
    }


def write_onnx_metadata(path: Path, meta: dict) -> None:
    """Put ``meta`` into the file's metadata_props (values JSON-encoded), rewriting the file atomically."""
    import onnx

    model = onnx.load(str(path))
    del model.metadata_props[:]
    for key, value in meta.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=key, value=json.dumps(value)))
    with replacing(path, suffix=".onnx") as tmp:
        onnx.save(model, tmp)


def export(args: argparse.Namespace) -> int:
    try:
        import onnx  # noqa: F401
        import onnxruntime  # noqa: F401
    except ImportError:
        raise CLIError("export needs onnx and onnxruntime: pip install 'faultloco[onnx]'") from None
    from faultloco.runners import FaultLocoRunner

    run = load_run(args.run)
    ckpt_path = find_checkpoint(run.path, args.checkpoint)
    ckpt = read_checkpoint(ckpt_path)
    out = Path(args.out) if args.out else run.path / "exported" / f"policy_{ckpt['iter']}.onnx"
    if out.suffix != ".onnx":
        raise CLIError(f"--out {str(out)!r} must end in .onnx")
    env = build_env(copy.deepcopy(run.task_cfg), 1, "cpu")
    try:
        runner = FaultLocoRunner(env, run.inference_agent_cfg(), log_dir=None, device="cpu")
    except (ValueError, TypeError, KeyError) as e:
        raise CLIError(f"agent config rejected: {e}") from None
    load_policy_checkpoint(runner, ckpt_path, critic=False, optimizer=False, env_state=False)
    policy = runner.get_inference_policy("cpu")
    with replacing(out, suffix=".onnx") as tmp:
        try:
            runner.export_policy_to_onnx(str(out.parent), os.path.basename(tmp))  # verifies every MoE expert
            import onnxruntime as ort

            sess = ort.InferenceSession(tmp, providers=["CPUExecutionProvider"])
            io = {"inputs": {i.name: [d if isinstance(d, int) else str(d) for d in i.shape]
                             for i in sess.get_inputs()},
                  "outputs": {o.name: [d if isinstance(d, int) else str(d) for d in o.shape]
                              for o in sess.get_outputs()}}
            meta = deployment_metadata(env, policy, run, ckpt_path, int(ckpt["iter"]), io)
            write_onnx_metadata(Path(tmp), meta)
        finally:
            if os.path.exists(tmp + ".data"):  # external weights the exporter may write beside the file
                os.remove(tmp + ".data")
    write_json(out.with_suffix(".json"), meta)
    print(f"[{PROG}] wrote {out} and {out.with_suffix('.json')} ({meta['actor']}, inputs {list(io['inputs'])})")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(PROG, lambda: export(args))


if __name__ == "__main__":
    raise SystemExit(main())
