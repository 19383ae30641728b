"""How many Newton iterations the physics solver takes per world under a trained policy, and what that implies
for a captured GPU step:

    python results/scripts/probe_solver.py --run RUN [--num-envs 256] [--steps 200] [--worlds 16384] \
        [--out solver.json] [task.sim.tolerance=1e-6 ...]

MuJoCo-Warp runs the solver loop of a captured step as a conditional node: it stops when every world has
converged or the slowest has used ``sim.solver_iterations``. So the GPU cost per physics step follows the maximum
over all worlds, not the mean. This records MuJoCo-Warp's per-world ``solver_niter`` of the last physics step of
every policy step (the run's policy; label routing and true velocity for a MoE; the first --skip steps of each
episode left out) and reports its distribution, the share of worlds at the cap, and the expected number of loop
passes of a step with --worlds worlds, were their counts independent draws from that distribution:
E[max] = sum_k (1 - F(k - 1) ** worlds), F the empirical CDF.
"""

from __future__ import annotations

import torch
import warp as wp

from faultloco.cli.common import build_env
from probe_common import parse_probe_args, probe_policy, probe_task_cfg, write_probe_result


def expected_max(counts: torch.Tensor, worlds: int) -> float:
    """E[max of ``worlds`` independent draws] from the histogram ``counts`` (index = iterations)."""
    cdf = counts.double().cumsum(0) / counts.sum()
    below = torch.cat((torch.zeros(1, dtype=torch.double), cdf[:-1]))  # F(k - 1) for k = 0..cap
    return float((1.0 - below[1:] ** worlds).sum())


def main(argv: list[str] | None = None) -> int:
    def add_args(p):
        p.add_argument("--worlds", type=int, default=16384, help="worlds of the GPU step to predict for")

    args = parse_probe_args(__doc__, argv, num_envs=256, steps=200, add_args=add_args)
    env = build_env(probe_task_cfg(args), args.num_envs, args.device)
    policy = probe_policy(env, args)
    for name, value in (("eval_routing", "label"), ("eval_velocity_input", "true")):
        if hasattr(policy, name):
            setattr(policy, name, value)

    cap = int(env.sim.model.opt.iterations)
    niter = wp.to_torch(env.sim.data.solver_niter)
    counts = torch.zeros(cap + 1, dtype=torch.long)
    step_max = []
    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(args.steps):
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)
            n = niter[since_reset > args.skip].clamp(0, cap).long().cpu()
            if n.numel():
                counts += torch.bincount(n, minlength=cap + 1)
                step_max.append(int(n.max()))
    total = int(counts.sum())
    if total == 0:
        raise SystemExit("probe_solver.py: no world was counted; lower --skip or raise --steps")
    share = (counts.double() / total).tolist()
    mean = float((torch.arange(cap + 1, dtype=torch.double) * counts).sum() / total)
    result = {
        "run": str(args.run_info.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
        "overrides": args.task_overrides, "solver_iterations": cap,
        "tolerance": float(env.sim.mjm.opt.tolerance), "worlds_counted": total,
        "niter_share": share, "mean_niter": mean, "share_at_cap": share[cap],
        "mean_step_max_at_num_envs": sum(step_max) / max(len(step_max), 1),
        "expected_max_at_worlds": {str(args.worlds): expected_max(counts, args.worlds),
                                   str(args.num_envs): expected_max(counts, args.num_envs)},
    }
    print(f"solver iterations per world (cap {cap}, tolerance {result['tolerance']:g}, {total} counted): mean "
          f"{mean:.2f}, at the cap {share[cap]:.3f}; expected max over {args.worlds} worlds "
          f"{result['expected_max_at_worlds'][str(args.worlds)]:.2f}")
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
