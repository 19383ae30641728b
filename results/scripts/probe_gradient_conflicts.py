"""How much the fault conditions' PPO gradients conflict in a trained policy's shared parameters:

    python results/scripts/probe_gradient_conflicts.py --run RUN [--num-envs 256] [--rollouts 8] [--warmup 2] \
        [--out conflicts.json] [task.curriculum.mode=fixed ...]

The MoE's case for its experts is that one network serving every fault condition has to trade them off. This
measures that trade-off where PCGrad would act (``algorithm.use_pcgrad``, faultloco/runners/pcgrad.py): it
collects rollouts with the run's policy (a MoE routed by the label with the true velocity, as in training),
splits each PPO mini-batch's loss by fault condition, and records the cosine between every pair of conditions'
gradients on the shared parameters (the MoE's encoders; all of an MLP's weights), for the actor and the critic.
Nothing is updated: the policy stays the checkpoint's. The first ``--warmup`` rollouts (the robots standing up
from the reset) are left out.

A mini-batch gradient is mostly sampling noise, and two noisy high-dimensional vectors are close to orthogonal
whatever they estimate. So each condition's samples are also split in two random halves: the cosine between the
two halves of one condition is what agreement looks like at this batch size, and the cosine between halves of
two conditions (the same number of samples) is compared with it.

Because nothing is updated, the mini-batches' gradients are all taken at the same parameters, and their sum is
the gradient of one large batch (``pooled``: every measured sample of a condition, about as many as one training
mini-batch holds per condition at 16,384 envs). Its halves' cosine c gives the pooled gradient's reliability
r = 2c / (1 + c) (Spearman-Brown: the share of its squared norm that is signal, if the halves' noise is
independent and of equal size), and a pair's cosine divided by sqrt(r_i r_j) estimates the cosine of the two
conditions' noise-free gradients (``disattenuated``). The ratio is only as good as the reliabilities: it is
reported where both are at least 0.5 (at least half of each pooled gradient is signal).
"""

from __future__ import annotations

import copy
import itertools
import statistics

import torch

from faultloco.cli.common import find_checkpoint, load_policy_checkpoint
from faultloco.runners import FaultLocoRunner
from faultloco.runners.pcgrad import project_conflicting
from probe_common import parse_probe_args, probe_env, write_probe_result

MIN_RELIABILITY = 0.5  # below it, dividing by sqrt(r_i r_j) mostly amplifies noise


def main(argv: list[str] | None = None) -> int:
    def add_args(p):
        p.add_argument("--rollouts", type=int, default=8, help="measured rollouts of num_steps_per_env steps")
        p.add_argument("--warmup", type=int, default=2, help="rollouts collected first and left out")

    args = parse_probe_args(__doc__, argv, num_envs=256, steps=0, add_args=add_args)
    run = args.run_info
    env, _ = probe_env(args)
    cfg = copy.deepcopy(run.agent_cfg)
    cfg["algorithm"].update(use_pcgrad=True, pcgrad_num_tasks="auto", pcgrad_networks=["actor", "critic"],
                            cuda_graph_update=False)
    for key, value in (("routing", "label"), ("velocity_input", "true")):
        if key in cfg["actor"]:
            cfg["actor"][key] = value
    runner = FaultLocoRunner(env, cfg, log_dir=None, device=args.device)
    load_policy_checkpoint(runner, find_checkpoint(run.path, args.checkpoint), optimizer=False, env_state=False)
    alg = runner.alg
    alg.train_mode()
    alg.optimizer.step = lambda *a, **k: None  # measure only: the parameters stay the checkpoint's

    def parameters() -> dict[str, torch.Tensor]:
        return {f"{m}.{k}": v for m in ("actor", "critic") for k, v in getattr(alg, m).named_parameters()}

    loaded = {k: v.detach().clone() for k, v in parameters().items()}
    names = list(env.fault_class_names) if len(env.fault_class_names) == alg.pcgrad_num_tasks else None

    recorded: list[dict[str, torch.Tensor]] = []
    task_gradients = alg.pcgrad_task_gradients

    def record(*args):  # noqa: ANN002, ANN202
        grads = task_gradients(*args)
        recorded.append({k: v.detach().clone() for k, v in grads.items()})
        return grads

    alg.pcgrad_task_gradients = record
    halves = torch.Generator(device=env.device).manual_seed(args.seed)
    sample_tasks = alg._pcgrad_sample_tasks

    def split_tasks(batch, num_samples):  # noqa: ANN001, ANN202
        """Tasks 2k and 2k + 1: a random half of condition k's samples each (their sum: its loss)."""
        tasks, k = sample_tasks(batch, num_samples)
        half = torch.rand(tasks.shape, generator=halves, device=tasks.device) < 0.5
        return 2 * tasks + half.long(), 2 * k

    alg._pcgrad_sample_tasks = split_tasks
    counts = torch.zeros(alg.pcgrad_num_tasks, dtype=torch.long)
    obs = env.get_observations()
    for rollout in range(args.warmup + args.rollouts):
        with torch.inference_mode():
            for _ in range(cfg["num_steps_per_env"]):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
            alg.compute_returns(obs)
        if rollout >= args.warmup:
            for batch in alg.storage.mini_batch_generator(alg.num_mini_batches, 1):
                alg._mini_batch_step(batch)
                counts += torch.bincount(batch.observations[alg.pcgrad_task_group].reshape(-1).long().cpu(),
                                         minlength=alg.pcgrad_num_tasks)
        else:
            recorded.clear()
        alg.storage.clear()

    moved = [k for k, v in parameters().items() if not torch.equal(v, loaded[k])]
    if moved:  # every gradient must be taken at the checkpoint's parameters for the pooled sums to mean anything
        raise SystemExit(f"probe_gradient_conflicts.py: the update moved {moved[:3]}; the measurement is invalid")
    k = alg.pcgrad_num_tasks
    label = (lambda i: names[i]) if names else str

    def cosines(a: torch.Tensor, b: torch.Tensor) -> list[float]:
        """Per mini-batch cosine of ``a`` and ``b`` ``[batches, params]``, where both are nonzero."""
        na, nb = a.norm(dim=1), b.norm(dim=1)
        ok = (na > 0) & (nb > 0)
        return ((a * b).sum(dim=1)[ok] / (na * nb)[ok]).tolist()

    def summary(values: list[float]) -> dict:
        return {"mean_cosine": statistics.fmean(values), "conflict_share": sum(v < 0 for v in values) / len(values)}

    def pooled_cosines(half_sums: torch.Tensor, label) -> dict:  # noqa: ANN001
        """Cosines of the gradients pooled over every mini-batch ``[k, 2 halves, params]`` (module docstring)."""
        full_sums = half_sums.sum(dim=1)

        def cos(a: torch.Tensor, b: torch.Tensor) -> float:
            return float((a * b).sum() / (a.norm() * b.norm()).clamp_min(1e-30))

        halves = [cos(half_sums[i, 0], half_sums[i, 1]) for i in range(k)]
        reliability = [2 * c / (1 + c) for c in halves]
        pairs = {}
        for i, j in itertools.combinations(range(k), 2):
            c = cos(full_sums[i], full_sums[j])
            entry = {"cosine": c}
            if min(reliability[i], reliability[j]) >= MIN_RELIABILITY:
                entry["disattenuated"] = c / (reliability[i] * reliability[j]) ** 0.5
            pairs[f"{label(i)} / {label(j)}"] = entry
        return {"halves_cosine": {label(i): halves[i] for i in range(k)},
                "reliability": {label(i): reliability[i] for i in range(k)}, "pairs": pairs}

    order = torch.Generator(device=env.device).manual_seed(args.seed)

    def pcgrad_step(full: torch.Tensor) -> dict:
        """What PCGrad's projection would do to each mini-batch's PPO gradient ``[batches, k, params]``: the norm
        of the change relative to the plain gradient's, and the cosine between the projected sum and the plain."""
        plain = full.sum(dim=1)
        merged = torch.stack([project_conflicting(g, generator=order).sum(dim=0) for g in full])
        change = ((merged - plain).norm(dim=1) / plain.norm(dim=1).clamp_min(1e-30)).tolist()
        cosine = ((merged * plain).sum(dim=1) / (merged.norm(dim=1) * plain.norm(dim=1)).clamp_min(1e-30)).tolist()
        return {"mean_change": statistics.fmean(change), "median_change": statistics.median(change),
                "mean_cosine_to_plain": statistics.fmean(cosine)}

    groups = {}
    for group in recorded[0]:
        rows = torch.stack([r[group] for r in recorded])  # [batches, 2 k, params]: halves of each condition
        half = rows.view(rows.shape[0], k, 2, -1)
        full = half.sum(dim=2)  # [batches, k, params]
        pairs, cross_halves = {}, []
        for i, j in itertools.combinations(range(k), 2):
            values = cosines(full[:, i], full[:, j])
            if values:
                pairs[f"{label(i)} / {label(j)}"] = summary(values)
            cross_halves += cosines(half[:, i, 0], half[:, j, 1]) + cosines(half[:, i, 1], half[:, j, 0])
        within = {label(i): summary(v) for i in range(k) if (v := cosines(half[:, i, 0], half[:, i, 1]))}
        if not pairs:
            raise SystemExit("probe_gradient_conflicts.py: fewer than two fault conditions had samples")
        groups[group] = {
            "params": int(rows.shape[2]),
            "pairs": pairs,
            "all_pairs": summary([v for i, j in itertools.combinations(range(k), 2)
                                  for v in cosines(full[:, i], full[:, j])]),
            "halves_same_condition": within,
            "halves_same_condition_all": summary([v for i in range(k) for v in cosines(half[:, i, 0], half[:, i, 1])]),
            "halves_different_conditions_all": summary(cross_halves),
            "mean_grad_norm": {label(i): float(full[:, i].norm(dim=1).mean()) for i in range(k)},
            "pooled": pooled_cosines(half.sum(dim=0), label),
            "pcgrad_step": pcgrad_step(full),
        }
    result = {"run": str(run.path), "checkpoint": str(find_checkpoint(run.path, args.checkpoint).name),
              "num_envs": args.num_envs, "rollouts": args.rollouts, "warmup": args.warmup,
              "mini_batches": len(recorded), "overrides": args.task_overrides,
              "samples_per_task": {label(i): int(c) for i, c in enumerate(counts)}, "groups": groups}  # fmt: skip
    for group, g in groups.items():
        same, other = g["halves_same_condition_all"], g["halves_different_conditions_all"]
        print(f"{group}: {g['params']} shared params; conditions' gradients: mean cosine "
              f"{g['all_pairs']['mean_cosine']:+.3f}, conflicting in {g['all_pairs']['conflict_share']:.0%}; halves of "
              f"one condition {same['mean_cosine']:+.3f} ({same['conflict_share']:.0%}), of two "
              f"{other['mean_cosine']:+.3f} ({other['conflict_share']:.0%})")
        for pair, v in g["pairs"].items():
            print(f"    {pair:>22}: cosine {v['mean_cosine']:+.3f}, conflict {v['conflict_share']:.0%}")
        for mode, v in g["halves_same_condition"].items():
            print(f"    {mode:>22} halves: cosine {v['mean_cosine']:+.3f}, conflict {v['conflict_share']:.0%}")
        step = g["pcgrad_step"]
        print(f"  PCGrad would change each mini-batch's gradient by {step['mean_change']:.0%} of its norm (median "
              f"{step['median_change']:.0%}); projected against plain: cosine {step['mean_cosine_to_plain']:+.3f}")
        pooled = g["pooled"]
        print("  pooled over all mini-batches: halves' cosine " + ", ".join(
            f"{m} {c:+.3f}" for m, c in pooled["halves_cosine"].items()))
        for pair, v in pooled["pairs"].items():
            extra = f", disattenuated {v['disattenuated']:+.3f}" if "disattenuated" in v else ""
            print(f"    {pair:>22}: cosine {v['cosine']:+.3f}{extra}")
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
