"""How many robot-sphere x heightfield pairs reach MuJoCo-Warp's heightfield collision kernel, with the shipped
single heightfield and with the terrain cut into one heightfield per block of tiles (a what-if for issue 6):

    python results/scripts/probe_hfield_pairs.py --run RUN [--num-envs 64] [--steps 200] [--block-tiles 1 2] \
        [--out pairs.json] [task.curriculum.mode=fixed ...]

The broadphase passes a sphere-heightfield pair when the sphere, grown by the margins, overlaps the heightfield
geom's box: the whole terrain in x and y, and from its base up to its highest sample in z. With one heightfield
for all tiles that top is the tallest tile's, so every sphere of every robot passes at every substep, and the
GPU kernel (``ccd_hfield_kernel``, a third of the env step's kernel time on the H100) runs one thread per pair.
Cut into one heightfield per block of K x K tiles (``--block-tiles K``; the flat border in blocks of the same
size), a pair passes only for the blocks under the sphere whose own top it reaches; the broadphase then tests
every sphere against every block (NXN), so larger blocks pass more pairs to the kernel but test fewer. This counts both under the run's policy (label routing
and true velocity for a MoE) at the last substep of each policy step, using the same box test as MuJoCo-Warp's
broadphase on the geoms' world positions. The per-tile count is a prediction of the pairs, not a measurement
of the kernel: whether its time falls in proportion is for the GPU to tell.
"""

from __future__ import annotations

import mujoco
import torch
import warp as wp

from probe_common import parse_probe_args, probe_env, probe_policy, write_probe_result


def block_tops(heights: torch.Tensor, n: int) -> torch.Tensor:
    """[by, bx] highest sample of each ``n``-cell block of the vertex grid ``heights`` [ny, nx], its shared
    edge samples included (each block's heightfield would hold them); the last block of a row or column may be
    shorter."""
    ny, nx = heights.shape
    by, bx = -(-(ny - 1) // n), -(-(nx - 1) // n)
    tops = torch.empty(by, bx, dtype=heights.dtype)
    for i in range(by):
        for j in range(bx):
            tops[i, j] = heights[i * n : (i + 1) * n + 1, j * n : (j + 1) * n + 1].max()
    return tops


def tile_pairs(pos: torch.Tensor, reach: torch.Tensor, tops: torch.Tensor, x0: float, y0: float,
               block: float) -> torch.Tensor:
    """[..., S] pairs each sphere would form with per-block heightfields: the blocks its box overlaps in x and y
    (1, 2 or 4: a sphere is far smaller than a block) whose top it reaches. ``reach`` = radius + margins."""
    by, bx = tops.shape
    lo_x = ((pos[..., 0] - reach - x0) / block).floor().long().clamp(0, bx - 1)
    hi_x = ((pos[..., 0] + reach - x0) / block).floor().long().clamp(0, bx - 1)
    lo_y = ((pos[..., 1] - reach - y0) / block).floor().long().clamp(0, by - 1)
    hi_y = ((pos[..., 1] + reach - y0) / block).floor().long().clamp(0, by - 1)
    bottom = pos[..., 2] - reach
    count = torch.zeros(pos.shape[:-1], dtype=torch.long, device=pos.device)
    for ix, new_x in ((lo_x, None), (hi_x, hi_x != lo_x)):  # the second block in x only if it is another one
        for iy, new_y in ((lo_y, None), (hi_y, hi_y != lo_y)):
            hit = bottom <= tops[iy, ix]
            if new_x is not None:
                hit &= new_x
            if new_y is not None:
                hit &= new_y
            count += hit.long()
    return count


def main(argv: list[str] | None = None) -> int:
    def add_args(p):
        p.add_argument("--block-tiles", type=int, nargs="+", default=[1, 2], help="block sizes K to count, in tiles")

    args = parse_probe_args(__doc__, argv, num_envs=64, steps=200, add_args=add_args)
    if any(k < 1 for k in args.block_tiles):
        raise SystemExit("--block-tiles: each K must be >= 1")
    env, _ = probe_env(args)
    policy = probe_policy(env, args, oracle_inputs=True)
    if env.sim.sphere_terrain is not None:
        raise SystemExit("probe_hfield_pairs.py: the task uses sim.terrain_contacts: spheres, so MuJoCo-Warp's "
                         "heightfield kernel gets no pairs; run it with task.sim.terrain_contacts=mujoco")
    mjm, terrain = env.sim.mjm, env.terrain
    hf = mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_GEOM, "terrain")
    if hf < 0 or mjm.geom_type[hf] != mujoco.mjtGeom.mjGEOM_HFIELD:
        raise SystemExit("probe_hfield_pairs.py: the task's terrain is not a heightfield named 'terrain' "
                         "(a plane, or already cut into blocks by terrain.hfield_block_tiles)")
    touches = [g for g in range(mjm.ngeom) if g != hf and mjm.geom_bodyid[g] != 0
               and ((mjm.geom_contype[g] & mjm.geom_conaffinity[hf]) or (mjm.geom_contype[hf] & mjm.geom_conaffinity[g]))]
    if any(mjm.geom_type[g] != mujoco.mjtGeom.mjGEOM_SPHERE for g in touches):
        raise SystemExit("probe_hfield_pairs.py: counts sphere colliders only")
    spheres = torch.tensor(touches, device=env.device)
    reach = torch.tensor(mjm.geom_size[touches, 0] + mjm.geom_margin[touches] + mjm.geom_margin[hf],
                         dtype=torch.float32, device=env.device)
    heights = torch.as_tensor(terrain.heights).double()
    n = int(round(terrain.tile_size / terrain.h))
    tops = {k: block_tops(heights, k * n).float().to(env.device) for k in args.block_tiles}
    global_top = float(heights.max())
    xpos = wp.to_torch(env.sim.data.geom_xpos)  # [worlds, ngeom, 3]
    since_reset = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    worlds, single_sum = 0, 0
    block_sum = {k: 0 for k in args.block_tiles}
    per_sphere = torch.zeros(len(touches), dtype=torch.double)  # per-tile blocks (K = 1) if counted, else the first K
    k_sphere = 1 if 1 in args.block_tiles else args.block_tiles[0]
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(args.steps):
            obs, _, dones, _ = env.step(policy(obs))
            since_reset = torch.where(dones.bool(), torch.zeros_like(since_reset), since_reset + 1)
            keep = since_reset > args.skip
            pos = xpos[keep][:, spheres]  # [k, S, 3]
            single = (pos[..., 2] - reach <= global_top).long()  # xy: the heightfield spans the whole terrain
            worlds += pos.shape[0]
            single_sum += int(single.sum())
            for k in args.block_tiles:
                tiled = tile_pairs(pos, reach, tops[k], terrain.x0, terrain.y0, k * terrain.tile_size)
                block_sum[k] += int(tiled.sum())
                if k == k_sphere:
                    per_sphere += tiled.sum(0).double().cpu()
    if worlds == 0:
        raise SystemExit("probe_hfield_pairs.py: no world was counted; lower --skip or raise --steps")
    names = [mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_GEOM, g) or str(g) for g in touches]
    result = {
        "run": str(args.run_info.path), "num_envs": args.num_envs, "steps": args.steps, "skip": args.skip,
        "overrides": args.task_overrides, "spheres_per_robot": len(touches), "world_steps_counted": int(worlds),
        "terrain_top_m": global_top, "tile_m": terrain.tile_size,
        "one_heightfield": {"heightfields": 1, "pairs_per_world": single_sum / worlds},
        "blocks": {str(k): {"block_m": k * terrain.tile_size, "heightfields": int(tops[k].numel()),
                            "grid": list(tops[k].shape), "pairs_per_world": block_sum[k] / worlds,
                            "broadphase_pairs_per_world": len(touches) * int(tops[k].numel())}
                   for k in args.block_tiles},
        "pairs_per_sphere_blocks_of": k_sphere,
        "pairs_per_sphere": {nm: float(v) / worlds for nm, v in zip(names, per_sphere.tolist())},
    }
    print(f"sphere-heightfield pairs per world ({len(touches)} spheres, {worlds} world-steps): one heightfield "
          f"{single_sum / worlds:.2f}")
    for k, b in result["blocks"].items():
        print(f"  blocks of {k} x {k} tiles ({b['heightfields']} heightfields, {b['broadphase_pairs_per_world']} "
              f"broadphase pairs per world): {b['pairs_per_world']:.2f} ({b['pairs_per_world'] * worlds / max(single_sum, 1):.2f}x)")
    write_probe_result(args, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
