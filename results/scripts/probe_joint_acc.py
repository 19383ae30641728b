"""How much the joint acceleration's time base changes the joints_acc_l2 input, under a trained policy:

    python results/scripts/probe_joint_acc.py --run RUN [--num-envs 64] [--steps 300] [--out acc.json] [task.k=v]

The env differences joint velocities over the last 5 ms physics step of each policy step, as IsaacLab does
(thirteenth session); before, it differenced them over the 20 ms policy step, which averages fast accelerations
away. This runs the run's policy (label routing and true velocity for a MoE) and reports the mean per-step sum
over the 12 joints of the squared acceleration both ways, leaving out the first --skip steps of each episode.
"""

from __future__ import annotations

import torch

from probe_common import parse_probe_args, probe_env, probe_policy, write_probe_result


def main(argv: list[str] | None = None) -> int:
    args = parse_probe_args(__doc__, argv, num_envs=64, steps=300)
    env, _ = probe_env(args)
    policy = probe_policy(env, args, oracle_inputs=True)

    obs, prev = env.get_observations(), env.state.joint_vel.clone()
    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    physics_step = policy_step = torch.zeros((), device=env.device)
    counted = 0
    with torch.inference_mode():
        for _ in range(args.steps):
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)
            joint_vel, keep = env.state.joint_vel, since_reset > args.skip
            physics_step = physics_step + (env.state.joint_acc[keep] ** 2).sum()
            policy_step = policy_step + (((joint_vel - prev) / env.step_dt)[keep] ** 2).sum()
            counted += int(keep.sum())
            prev = joint_vel.clone()
    physics_step, policy_step = float(physics_step) / max(counted, 1), float(policy_step) / max(counted, 1)
    ratio = physics_step / policy_step if policy_step > 0 else float("nan")
    print(f"sum over joints of acc^2 per env step ({counted} counted): over the last physics step "
          f"{physics_step:.4g}, over the policy step {policy_step:.4g} (ratio {ratio:.2f})")
    write_probe_result(args, {
        "run": str(args.run_info.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
        "overrides": args.task_overrides, "env_steps_counted": counted,
        "sum_sq_joint_acc_over_physics_step": physics_step, "sum_sq_joint_acc_over_policy_step": policy_step,
        "ratio": ratio,
    })
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
