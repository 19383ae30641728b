"""How well can the MoE's own classifier tell which frame (as is, or mirrored) a robot should be driven in?

Every robot gets one of the six modes (no_fail, LF, LH, LH+RH, RF, RH) and is driven in the *right* frame (RF and RH
mirrored, by the fault label), routed by its classifier in that frame. At every step the classifier is also run on
the robot's history in both frames, and each candidate rule of ``faultloco.eval.mirror`` picks a frame from the two
outputs. Per mode and rule: the share of steps in the right frame (for no_fail and LH+RH either frame is right; the
share mirrored is reported), the share of steps on which the rule changes a robot's frame (a policy that is not
exactly mirror-symmetric acts a little differently in each frame), and the classifier's accuracy against the true
fault in the frame the rule picks.

    python results/scripts/probe_mirror_frame.py --run RUN --num-envs 96 --steps 300 --device cpu \
        --out results/eval/.../mirror_frame.json task.curriculum.mode=fixed task.curriculum.max_init_level=0
"""

from __future__ import annotations

import numpy as np
import torch

from faultloco.cli.common import build_env
from faultloco.eval.mirror import (
    FRAME_RULES,
    MirroredPolicy,
    PolicyClassView,
    extend_fault_set,
    policy_class_names,
    with_mirror_images,
)
from faultloco.eval.rollout import assign_modes
from probe_common import parse_probe_args, probe_policy, probe_task_cfg, write_probe_result


def main(argv: list[str] | None = None) -> int:
    args = parse_probe_args(__doc__, argv, num_envs=96, steps=300)
    run = args.run_info
    classes = policy_class_names(run.task_cfg)
    modes = with_mirror_images(classes)
    task_cfg, _ = extend_fault_set(probe_task_cfg(args), classes, modes)
    env = build_env(task_cfg, args.num_envs, args.device)
    mode_of_env = assign_modes(env, modes)
    policy = probe_policy(PolicyClassView(env, len(classes)), args)
    policy.eval_routing = "classifier"
    driver = MirroredPolicy(policy, env, len(classes), "label")
    mirror, k = driver.mirror, len(classes)
    to_env = torch.tensor(driver.mirror_of[:k], device=env.device)

    frame_right = {r: np.zeros(len(modes)) for r in FRAME_RULES}
    mirrored = {r: np.zeros(len(modes)) for r in FRAME_RULES}
    correct = {r: np.zeros(len(modes)) for r in FRAME_RULES}
    flips = {r: np.zeros(len(modes)) for r in FRAME_RULES}
    previous = {r: None for r in FRAME_RULES}
    steps = np.zeros(len(modes))
    mode_idx = torch.tensor([modes.index(m) for m in mode_of_env], device=env.device)
    should_mirror = mode_idx >= k
    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    obs = env.get_observations()
    with torch.no_grad():
        for _ in range(args.steps):
            p_raw = torch.softmax(policy.fault_logits(obs).float(), -1)
            p_mir = torch.softmax(policy.fault_logits(mirror.observations(obs)).float(), -1)
            keep = since_reset >= args.skip
            label = obs["fault_class"].long()
            for rule, fn in FRAME_RULES.items():
                rows = fn(p_raw, p_mir, driver.side_classes)
                pred = torch.where(rows, to_env[p_mir.argmax(-1)], p_raw.argmax(-1))
                either = ~driver.side_modes[mode_idx]
                right = either | (rows == should_mirror)
                flip = rows != (rows if previous[rule] is None else previous[rule])
                previous[rule] = rows
                for name, value in ((frame_right, right), (mirrored, rows), (correct, pred == label), (flips, flip)):
                    np.add.at(name[rule], mode_idx[keep].cpu().numpy(), value[keep].float().cpu().numpy())
            np.add.at(steps, mode_idx[keep].cpu().numpy(), 1.0)
            obs, _, dones, _ = env.step(driver(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)

    frac = lambda a, i: float(a[i] / max(steps[i], 1))  # noqa: E731
    out = {"run": str(run.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
           "overrides": args.task_overrides, "modes": modes, "policy_classes": classes,
           "steps_per_mode": steps.tolist(),
           "rules": {r: {m: {"frame_right": frac(frame_right[r], i), "mirrored": frac(mirrored[r], i),
                             "cls_acc": frac(correct[r], i), "flips": frac(flips[r], i)}
                         for i, m in enumerate(modes)} for r in FRAME_RULES}}
    write_probe_result(args, out)
    for r in FRAME_RULES:
        rows = out["rules"][r].items()
        print(r, "(frame right, cls acc):", {m: (round(v["frame_right"], 3), round(v["cls_acc"], 3)) for m, v in rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
