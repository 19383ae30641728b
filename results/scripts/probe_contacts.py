"""How many contacts and constraint rows a walking robot makes, and how many of them each foot's one
sphere-heightfield pair contributes (a question for issue 6: the physics is the ceiling of the env step):

    python results/scripts/probe_contacts.py --run RUN [--num-envs 64] [--steps 200] [--out contacts.json] \
        [task.key=value ...]

MuJoCo-Warp's heightfield collision runs CCD on the two prisms of every cell under a sphere and keeps up to four
contacts per pair (the deepest and three spread points), so a foot resting on the terrain can yield several
contacts, each of ``condim`` 3 (4 rows of the pyramidal cone). This counts, under the run's policy (label routing
and true velocity for a MoE) after each policy step, the contacts per world by collider group, the contacts per
foot in contact, how far one foot's contacts lie from their mean (feet with two or more), the constraint rows
per world and the broadphase pairs.
"""

from __future__ import annotations

import mujoco
import torch
import warp as wp

from faultloco.envs.contact_filter import INACTIVE_DIST
from probe_common import parse_probe_args, probe_env, probe_policy, write_probe_result


def collider_groups(mjm: mujoco.MjModel) -> dict[int, str]:
    """{geom id: group} for every robot collider: 'foot', 'calf', 'thigh', 'hip', 'body' (trunk and head)."""
    groups = {}
    for g in range(mjm.ngeom):
        if mjm.geom_bodyid[g] == 0 or not mjm.geom_contype[g]:
            continue
        name = mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        groups[g] = next((k for k in ("foot", "calf", "thigh", "hip") if k in name), "body")
    return groups


def foot_spread(pos: torch.Tensor, key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For contacts ``pos`` [C, 3] labelled by ``key`` [C] (one key per world and foot), the number of contacts
    of each key present and the largest distance of one of its contacts from their mean, in metres."""
    uniq, inv, counts = torch.unique(key, return_inverse=True, return_counts=True)
    mean = torch.zeros(len(uniq), 3, dtype=pos.dtype).index_add_(0, inv, pos) / counts[:, None]
    dist = (pos - mean[inv]).norm(dim=1)
    spread = torch.zeros(len(uniq), dtype=pos.dtype).scatter_reduce_(0, inv, dist, "amax")
    return counts, spread


def main(argv: list[str] | None = None) -> int:
    args = parse_probe_args(__doc__, argv, num_envs=64, steps=200)
    env, _ = probe_env(args)
    policy = probe_policy(env, args, oracle_inputs=True)
    mjm, d = env.sim.mjm, env.sim.data
    groups = collider_groups(mjm)
    names = ("foot", "calf", "thigh", "hip", "body")
    group_of = torch.full((mjm.ngeom,), -1, dtype=torch.long)
    for g, k in groups.items():
        group_of[g] = names.index(k)
    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    totals = {k: 0 for k in names}
    worlds, rows, pairs = 0, 0, 0
    per_foot_counts = torch.zeros(5, dtype=torch.long)  # feet in contact with 1, 2, 3, 4, >4 contacts
    spreads = []
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(args.steps):
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)
            keep = (since_reset > args.skip).cpu()
            n = int(wp.to_torch(d.nacon).cpu()[0])
            geom = wp.to_torch(d.contact.geom).cpu()[:n]
            world = wp.to_torch(d.contact.worldid).cpu()[:n].long()
            pos = wp.to_torch(d.contact.pos).cpu()[:n].double()
            active = wp.to_torch(d.contact.dist).cpu()[:n] < 0.5 * INACTIVE_DIST  # the deep-contact filter's
            robot = torch.where(group_of[geom[:, 0].long()] >= 0, geom[:, 0], geom[:, 1]).long()
            grp = group_of[robot]
            sel = keep[world] & (grp >= 0) & active
            worlds += int(keep.sum())
            rows += int(wp.to_torch(d.nefc).cpu().long()[keep].sum())
            pairs += int(wp.to_torch(d.ncollision).cpu()[0]) * int(keep.sum()) // env.num_envs
            for i, k in enumerate(names):
                totals[k] += int((sel & (grp == i)).sum())
            feet = sel & (grp == 0)
            if feet.any():
                counts, spread = foot_spread(pos[feet], world[feet] * mjm.ngeom + robot[feet])
                per_foot_counts += torch.bincount(counts.clamp(max=5) - 1, minlength=5)
                spreads.append(spread[counts > 1])
    if worlds == 0:
        raise SystemExit("probe_contacts.py: no world was counted; lower --skip or raise --steps")
    spread = torch.cat(spreads) if spreads else torch.zeros(0, dtype=torch.double)
    feet_in_contact = int(per_foot_counts.sum())
    result = {
        "run": str(args.run_info.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
        "overrides": args.task_overrides, "world_steps_counted": worlds,
        "contacts_per_world": {k: v / worlds for k, v in totals.items()},
        "constraint_rows_per_world": rows / worlds,
        "broadphase_pairs_per_world_approx": pairs / worlds,
        "feet_in_contact_per_world": feet_in_contact / worlds,
        "contacts_per_foot_in_contact": {
            "mean": totals["foot"] / max(feet_in_contact, 1),
            "share_with_1_2_3_4_more": (per_foot_counts / max(feet_in_contact, 1)).tolist(),
        },
        "foot_contact_spread_m_with_2_or_more": {q: float(spread.quantile(p)) if len(spread) else None
                                                 for q, p in (("median", 0.5), ("p90", 0.9), ("max", 1.0))},
    }
    c = result["contacts_per_world"]
    per_foot = result["contacts_per_foot_in_contact"]
    shares = ", ".join(f"{x:.2f}" for x in per_foot["share_with_1_2_3_4_more"])
    print(f"{worlds} world-steps: contacts per world " + ", ".join(f"{k} {v:.2f}" for k, v in c.items())
          + f"; constraint rows {result['constraint_rows_per_world']:.1f}; feet in contact "
          f"{result['feet_in_contact_per_world']:.2f}, {per_foot['mean']:.2f} contacts each (share with 1/2/3/4/>4: "
          f"{shares}); spread of one foot's contacts (2 or more): median "
          f"{result['foot_contact_spread_m_with_2_or_more']['median']}")
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
