"""The closed-form sphere-terrain contacts (``sim.terrain_contacts: spheres``) against MuJoCo-Warp's heightfield
CCD, at the same poses, under a trained policy on the run's terrain:

    python results/scripts/probe_sphere_contacts.py --run RUN [--num-envs 64] [--steps 200] [--out cmp.json] \
        [task.key=value ...]

The env steps with MuJoCo's contacts (the run's setting); after each policy step both collide the same
refreshed poses: MuJoCo-Warp's collision stage on the env's data, the closed-form kernel on a scratch copy. Per
(world, robot sphere) that touches: the deepest contact's distance and normal in both, and which touch in one
only (with their distance). Also the contacts per world of both.

Where they differ (about 0.5 % of touching spheres under the iteration-1310 pair), MuJoCo-Warp's deepest contact
was the deeper one in the 12 cases inspected (by 1-3.5 cm; up to 7 cm in all), with a vertical normal, on sloped
cells, where the closed form's normal is the slope's and the sphere's centre was within about a centimetre of the
surface under it. MuJoCo-Warp collides the sphere with each cell's triangular prism on its own (GJK/EPA), so a
prism's side wall, which lies inside the terrain, can bound its penetration; the closed form measures against the
surface alone.
"""

from __future__ import annotations

import mujoco
import mujoco_warp as mjw
import torch
import warp as wp
from mujoco_warp._src import collision_driver

from faultloco.envs.contact_filter import INACTIVE_DIST
from faultloco.envs.sphere_terrain import SphereTerrainContacts
from probe_common import parse_probe_args, probe_env, probe_policy, write_probe_result


def deepest(d, worlds: torch.Tensor) -> tuple[dict[tuple[int, int], tuple[float, torch.Tensor]], int]:
    """({(world, robot geom): (deepest distance, its normal)}, active contacts) of the worlds in ``worlds``."""
    n = int(wp.to_torch(d.nacon)[0])
    geom, world = wp.to_torch(d.contact.geom)[:n].cpu(), wp.to_torch(d.contact.worldid)[:n].cpu()
    dist, normal = wp.to_torch(d.contact.dist)[:n].cpu(), wp.to_torch(d.contact.frame)[:n, 0].cpu()
    keep = (dist < 0.5 * INACTIVE_DIST) & worlds[world.long()]
    out: dict[tuple[int, int], tuple[float, torch.Tensor]] = {}
    for k in torch.nonzero(keep).flatten().tolist():
        key = (int(world[k]), int(geom[k, 1]))
        if key not in out or float(dist[k]) < out[key][0]:
            out[key] = (float(dist[k]), normal[k])
    return out, int(keep.sum())


def main(argv: list[str] | None = None) -> int:
    args = parse_probe_args(__doc__, argv, num_envs=64, steps=200)
    env, _ = probe_env(args)
    if env.sim.sphere_terrain is not None:
        raise SystemExit("probe_sphere_contacts.py: the env already uses sim.terrain_contacts: spheres; run it with "
                         "task.sim.terrain_contacts=mujoco")
    policy = probe_policy(env, args, oracle_inputs=True)
    sim, terrain = env.sim, env.terrain
    kernel = SphereTerrainContacts.for_terrain(sim.mjm, terrain, env.device)
    mjd = mujoco.MjData(sim.mjm)
    mujoco.mj_forward(sim.mjm, mjd)
    with wp.ScopedDevice(sim.wp_device):
        scratch = mjw.put_data(sim.mjm, mjd, nworld=env.num_envs, nconmax=sim.cfg.nconmax, njmax=sim.cfg.njmax)
    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    worlds = 0
    both = only_mujoco = only_closed_form = 0
    worst_dist, worst_dot = 0.0, 1.0
    differ = differ_mujoco_deeper = 0  # touching in both, deepest distances more than 1e-5 m apart
    one_side = []
    contacts = {"mujoco": 0, "closed_form": 0}
    obs = env.get_observations()
    with torch.inference_mode(), wp.ScopedDevice(sim.wp_device):
        for _ in range(args.steps):
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)
            keep = (since_reset > args.skip).cpu()
            collision_driver.collision(sim.model, sim.data)  # MuJoCo's contacts at the refreshed poses
            wp.copy(scratch.geom_xpos, sim.data.geom_xpos)
            scratch.nacon.zero_()
            kernel.launch(sim.model, scratch)
            ref, n_ref = deepest(sim.data, keep)
            ours, n_ours = deepest(scratch, keep)
            worlds += int(keep.sum())
            contacts["mujoco"] += n_ref
            contacts["closed_form"] += n_ours
            for key in ref.keys() | ours.keys():
                if key in ref and key in ours:
                    both += 1
                    gap = abs(ref[key][0] - ours[key][0])
                    worst_dist = max(worst_dist, gap)
                    differ += gap > 1e-5
                    differ_mujoco_deeper += gap > 1e-5 and ref[key][0] < ours[key][0]
                    worst_dot = min(worst_dot, float(ref[key][1] @ ours[key][1]))
                else:
                    side = ref if key in ref else ours
                    only_mujoco += key in ref
                    only_closed_form += key in ours
                    one_side.append(side[key][0])
    if worlds == 0:
        raise SystemExit("probe_sphere_contacts.py: no world was counted; lower --skip or raise --steps")
    result = {
        "run": str(args.run_info.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
        "overrides": args.task_overrides, "world_steps_counted": worlds,
        "touching_spheres_in_both": both, "only_mujoco": only_mujoco, "only_closed_form": only_closed_form,
        "one_side_deepest_dist_m": {"min": min(one_side), "max": max(one_side)} if one_side else None,
        "deepest_dist_differ_over_1e-5_m": differ, "of_which_mujoco_deeper": differ_mujoco_deeper,
        "deepest_dist_max_abs_diff_m": worst_dist, "deepest_normal_min_dot": worst_dot,
        "contacts_per_world": {k: v / worlds for k, v in contacts.items()},
    }
    print(f"{worlds} world-steps, {both} touching spheres in both, {only_mujoco} only MuJoCo's, {only_closed_form} "
          f"only closed form; deepest contact more than 1e-5 m apart: {differ} "
          f"({differ_mujoco_deeper} MuJoCo's deeper), "
          f"max |dist diff| {worst_dist:.2e} m, min normal dot {worst_dot:.6f}; "
          f"contacts per world MuJoCo {result['contacts_per_world']['mujoco']:.2f}, closed form "
          f"{result['contacts_per_world']['closed_form']:.2f}")
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
