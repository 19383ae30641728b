"""faultloco-refine: retrain a MoE run's fault classifier and velocity estimator on its own routing (DAgger).

    faultloco-refine --run RUN --out RUN_REFINED --num-envs 128 --rounds 3 --steps 250 --mask-terms last_action
    faultloco-play --run RUN_REFINED --routing classifier --velocity-input estimator ...

The policy (encoder, experts, std) and the critic are left as they are; only the chosen aux networks train
(faultloco.runners.refine explains the rounds and routers). The output is a new run directory that every other
tool takes: the run's task config, its agent config with the classifier's ``masked_terms``, ``run.json`` with a
``refined_from`` entry, ``refine.json`` (settings, per-round statistics) and ``model_<K>.pt`` (the input
checkpoint with the refined actor). Everything is checked and refined before the directory is written, and it is
written under a temporary name and renamed, so an interrupted refine leaves nothing behind.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import tempfile
from pathlib import Path

from faultloco.atomic import new_mode
from faultloco.cli.common import (
    CLIError,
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
    versions,
    without_captured_update,
    without_step_compile,
    write_json,
    write_yaml,
)

PROG = "faultloco-refine"


def build_parser() -> argparse.ArgumentParser:
    from faultloco.runners.refine import NETS, RefineConfig

    d = RefineConfig()
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="MoE run directory to refine")
    p.add_argument("--checkpoint", type=int, metavar="K", help="model_K.pt of --run (default: latest)")
    p.add_argument("--out", required=True, help="new run directory to write (must not exist)")
    p.add_argument("--num-envs", type=int, default=128)
    p.add_argument("--rounds", type=int, default=d.rounds)
    p.add_argument("--steps", type=int, default=d.steps_per_round, help="env steps per round")
    p.add_argument("--epochs", type=int, default=d.epochs, help="passes over the aggregate after each round")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--learning-rate", type=float, default=d.learning_rate)
    p.add_argument("--nets", nargs="+", choices=list(NETS), default=list(d.nets), help="aux networks to train")
    p.add_argument("--mix", nargs="+", metavar="ROUTER=W", default=[f"{k}={v}" for k, v in d.router_mix.items()],
                   help="share of episodes per router: classifier, label, random")
    p.add_argument("--switch-prob", type=float, default=d.switch_prob,
                   help="per-step probability that a randomly routed env draws a new expert")
    p.add_argument("--mask-terms", nargs="*", metavar="TERM",
                   help="estimator terms the classifier must not see (e.g. last_action); default: the run's own")
    p.add_argument("--device", help="cuda:0 | cpu (default: cuda:0 if available)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", metavar="task.key=value", help="task config overrides for collection")
    return p


def _parse_mix(items: list[str]) -> dict[str, float]:
    mix = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            mix[name] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise CLIError(f"--mix entry {item!r} is not ROUTER=WEIGHT")
    return mix


def _refined_agent_cfg(agent_cfg: dict, mask_terms: list[str] | None) -> dict:
    cfg = copy.deepcopy(agent_cfg)
    actor = cfg.get("actor", {})
    name = str(actor.get("class_name", "")).replace(":", ".").split(".")[-1]
    if name != "MoEActor" or not actor.get("classifier_cfg"):
        raise CLIError("faultloco-refine needs a MoE run with a fault classifier that routes (MoEActor; the gated "
                       f"MoE routes by its gate), not actor class_name {actor.get('class_name')!r}")
    if mask_terms is not None:
        cls_cfg = actor["classifier_cfg"]
        cls_cfg = {"type": cls_cfg} if isinstance(cls_cfg, str) else dict(cls_cfg)
        cls_cfg.pop("masked_columns", None)
        cls_cfg["masked_terms"] = list(mask_terms)
        if not mask_terms:
            cls_cfg.pop("masked_terms")
        actor["classifier_cfg"] = cls_cfg
    return cfg


def refine(args: argparse.Namespace, argv: list[str] | None) -> int:
    import torch

    from faultloco.runners import FaultLocoRunner
    from faultloco.runners.refine import RefineConfig, refine_aux_networks, settings_of
    from faultloco.runners.runner import atomic_torch_save

    # -- check every input before anything is built
    check_num_envs(args.num_envs)
    args.device = args.device or default_device()
    check_device(args.device)
    out = Path(args.out)
    if out.exists():
        raise CLIError(f"--out {str(out)!r} exists already; refine writes a new run directory")
    task_ovr, agent_ovr = split_overrides(args.overrides)
    if agent_ovr:
        raise CLIError("faultloco-refine takes task.* overrides only (the agent is the run's)")
    cfg = RefineConfig(rounds=args.rounds, steps_per_round=args.steps, epochs=args.epochs, batch_size=args.batch_size,
                       learning_rate=args.learning_rate, nets=tuple(args.nets), router_mix=_parse_mix(args.mix),
                       switch_prob=args.switch_prob, seed=args.seed)
    try:
        cfg.check()
    except ValueError as e:
        raise CLIError(str(e)) from None
    run = load_run(args.run)
    ckpt_path = find_checkpoint(run.path, args.checkpoint)
    ckpt = read_checkpoint(ckpt_path)
    agent_cfg = _refined_agent_cfg(run.agent_cfg, args.mask_terms)
    task_cfg = without_step_compile(
        resolve_task_cfg(copy.deepcopy(run.task_cfg), [f"env.seed={args.seed}"] + task_ovr, shipped=run.task), task_ovr)

    # -- build, load, refine
    torch.manual_seed(args.seed)
    env = build_env(task_cfg, args.num_envs, args.device)
    inference_cfg = without_captured_update(agent_cfg)
    try:
        runner = FaultLocoRunner(env, inference_cfg, log_dir=None, device=args.device)
    except (ValueError, TypeError, KeyError) as e:
        raise CLIError(f"run {str(run.path)!r}: agent config does not fit the env: {e}") from None
    load_policy_checkpoint(runner, ckpt_path, critic=False, optimizer=False, env_state=False)
    actor = runner.alg.get_policy()
    try:
        history = refine_aux_networks(env, actor, cfg)
    except ValueError as e:
        raise CLIError(str(e)) from None
    env.close()

    # -- write the new run directory under a temporary name, then rename it
    saved = dict(ckpt)
    saved["actor_state_dict"] = {k: v.detach().cpu() for k, v in actor.state_dict().items()}
    meta = copy.deepcopy(run.meta)
    entry = {"command": command_line(PROG, argv), "run": str(run.path), "checkpoint": ckpt_path.name,
             "device": args.device, "device_name": device_name(args.device)}
    meta["refined_from"] = entry
    meta.setdefault("sessions", []).append({**entry, "kind": "refine", "start_iteration": int(ckpt["iter"])})
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp_{out.name}.", dir=out.parent))
    try:
        shutil.copyfile(run.path / "resolved_task.yaml", tmp / "resolved_task.yaml")
        write_yaml(tmp / "resolved_agent.yaml", agent_cfg)
        write_json(tmp / "run.json", meta)
        write_json(tmp / "refine.json", {**entry, "settings": settings_of(cfg), "num_envs": args.num_envs,
                                         "task_overrides": task_ovr, "mask_terms": args.mask_terms,
                                         "rounds": history, "versions": versions()})
        atomic_torch_save(saved, str(tmp / ckpt_path.name))
        tmp.chmod(new_mode(directory=True))  # mkdtemp's 0700 would hide the run from other users
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    last = history[-1]
    print(f"[{PROG}] wrote {out} ({ckpt_path.name}); last round: "
          + json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in last.items()}))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_cli(PROG, lambda: refine(args, argv))


if __name__ == "__main__":
    raise SystemExit(main())
