"""How many Newton iterations the physics solver takes per world under a trained policy, and what that implies
for a captured GPU step:

    python results/scripts/probe_solver.py --run RUN [--num-envs 256] [--steps 200] [--worlds 16384] \
        [--actions policy|random] [--out solver.json] [task.sim.solver_iterations=6 ...]

MuJoCo-Warp runs the solver loop of a captured step as a conditional node: it stops when every world has
converged or the slowest has used ``sim.solver_iterations``. So the GPU cost per physics step follows the maximum
over all worlds, not the mean. This records MuJoCo-Warp's per-world ``solver_niter`` of the last physics step of
every policy step (the run's policy, label routing and true velocity for a MoE, or with --actions random the
benchmark's random actions; the first --skip steps of each episode left out). It reports their distribution, the
share of worlds at the cap, and the expected number of loop passes of a step with --worlds worlds, were their
counts independent draws from that distribution: E[max] = sum_k (1 - F(k - 1) ** worlds), F the empirical CDF.
"""

from __future__ import annotations

import torch
import warp as wp

from probe_common import parse_probe_args, probe_env, probe_policy, write_probe_result


def expected_max(counts: torch.Tensor, worlds: int) -> float:
    """E[max of ``worlds`` independent draws] from the histogram ``counts`` (index = iterations)."""
    cdf = counts.double().cumsum(0) / counts.sum()
    below = torch.cat((torch.zeros(1, dtype=torch.double), cdf[:-1]))  # F(k - 1) for k = 0..cap
    return float((1.0 - below[1:] ** worlds).sum())


def main(argv: list[str] | None = None) -> int:
    def add_args(p):
        p.add_argument("--worlds", type=int, default=16384, help="worlds of the GPU step to predict for")
        p.add_argument("--actions", choices=["policy", "random"], default="policy",
                       help="the run's policy, or faultloco-bench's N(0, 0.5^2) actions (robots stumble and fall)")

    args = parse_probe_args(__doc__, argv, num_envs=256, steps=200, add_args=add_args)
    env, _ = probe_env(args)
    if args.actions == "policy":
        policy = probe_policy(env, args, oracle_inputs=True)
    else:
        gen = torch.Generator(device=env.device).manual_seed(args.seed)

        def policy(_obs):
            return 0.5 * torch.randn(env.num_envs, env.num_actions, generator=gen, device=env.device)

    cap = int(env.sim.model.opt.iterations)
    niter = wp.to_torch(env.sim.data.solver_niter)
    counts = torch.zeros(cap + 1, dtype=torch.long)
    step_max = []
    gait = torch.zeros(4, dtype=torch.double)  # healthy feet: in contact, last air time, last contact time, samples
    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(args.steps):
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)
            keep = since_reset > args.skip
            n = niter[keep].clamp(0, cap).long().cpu()
            if n.numel():
                counts += torch.bincount(n, minlength=cap + 1)
                step_max.append(int(n.max()))
                st = env.state
                healthy = st.leg_ok[keep] & (st.last_air_time[keep] > 0)  # feet that finished a swing
                gait += torch.stack([(st.foot_contact_time[keep] > 0)[healthy].sum(),
                                     st.last_air_time[keep][healthy].sum(),
                                     st.last_contact_time[keep][healthy].sum(), healthy.sum()]).double().cpu()
    total = int(counts.sum())
    if total == 0:
        raise SystemExit("probe_solver.py: no world was counted; lower --skip or raise --steps")
    share = (counts.double() / total).tolist()
    mean = float((torch.arange(cap + 1, dtype=torch.double) * counts).sum() / total)
    result = {
        "run": str(args.run_info.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
        "actions": args.actions, "overrides": args.task_overrides, "solver_iterations": cap,
        "tolerance": float(env.sim.mjm.opt.tolerance), "worlds_counted": total,
        "niter_share": share, "mean_niter": mean, "share_at_cap": share[cap],
        "mean_step_max_at_num_envs": sum(step_max) / max(len(step_max), 1),
        "expected_max_at_worlds": {str(args.worlds): expected_max(counts, args.worlds),
                                   str(args.num_envs): expected_max(counts, args.num_envs)},
        # the gait, to check that a solver setting leaves it alone: over healthy feet past their first swing
        "gait": {"duty_factor": float(gait[0] / gait[3].clamp(min=1)),
                 "mean_last_air_time_s": float(gait[1] / gait[3].clamp(min=1)),
                 "mean_last_contact_time_s": float(gait[2] / gait[3].clamp(min=1)), "foot_samples": int(gait[3])},
    }
    print(f"solver iterations per world (cap {cap}, tolerance {result['tolerance']:g}, {total} counted): mean "
          f"{mean:.2f}, at the cap {share[cap]:.3f}; expected max over {args.worlds} worlds "
          f"{result['expected_max_at_worlds'][str(args.worlds)]:.2f}")
    g = result["gait"]
    print(f"gait: duty factor {g['duty_factor']:.3f}, last air time {g['mean_last_air_time_s']:.3f} s, last contact "
          f"time {g['mean_last_contact_time_s']:.3f} s")
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
