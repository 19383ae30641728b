"""Why do worlds run away? Print the contacts of every world the env resets for |qvel| > sim.max_qvel.

    python benchmarks/runaway_probe.py --pattern LH+RH --num-envs 64 --steps 250 --action-std 1.1 [--device cpu]

Random actions N(0, std^2) on go2_rough with one fault pattern. Whenever the runaway guard fires, prints the
world's qvel, its contacts (geom pair, dist) of the step's last physics substep and of the step before, its foot
positions and the terrain height under them. See docs/benchmarks.md, "Physics buffers and stability".
"""

from __future__ import annotations

import argparse

import mujoco
import torch
import warp as wp

from faultloco.envs import make_env


def world_contacts(env, world: int) -> list[tuple[str, str, float]]:
    d, mjm = env.sim.data, env.mjm
    n = int(wp.to_torch(d.nacon)[0])
    wid = wp.to_torch(d.contact.worldid)[:n]
    geom = wp.to_torch(d.contact.geom)[:n]
    dist = wp.to_torch(d.contact.dist)[:n]
    name = lambda g: mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_GEOM, g) or str(g)  # noqa: E731
    return [(name(int(geom[i, 0])), name(int(geom[i, 1])), round(float(dist[i]), 4))
            for i in torch.nonzero(wid == world).flatten().tolist()]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--pattern", default="LH+RH")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=250)
    p.add_argument("--action-std", type=float, default=1.1)
    p.add_argument("--device", default="cpu")
    p.add_argument("overrides", nargs="*", help="task overrides key=value (values as YAML), e.g. sim.ccd_iterations=500")
    args = p.parse_args()
    from faultloco.config import parse_override

    extra = {".".join(k): v for k, v in (parse_override(o) for o in args.overrides)}
    env = make_env("go2_rough", args.num_envs, args.device,
                   **{"faults.set": [{"pattern": args.pattern, "weight": 1.0}]}, **extra)
    sim, feet = env.sim, env._i_foot_sites
    step, previous = [0], {}
    detect = sim.runaway_worlds

    def probed() -> torch.Tensor:
        mask = detect()
        for w in torch.nonzero(mask).flatten().tolist():
            foot = sim.site_xpos[w, feet]
            print(f"step {step[0]} world {w}: max|qvel| {float(sim.qvel[w].abs().max()):.1f}")
            print("  contacts now :", world_contacts(env, w))
            print("  contacts prev:", previous["contacts"].get(w, []))
            print("  feet z", [round(z, 3) for z in foot[:, 2].tolist()],
                  "terrain under feet", [round(h, 3) for h in env.terrain.height_at(foot[:, :2]).tolist()])
        return mask

    sim.runaway_worlds = probed
    gen = torch.Generator(device=env.device).manual_seed(0)
    for t in range(args.steps):
        step[0] = t
        previous["contacts"] = {w: world_contacts(env, w) for w in range(args.num_envs)}
        env.step(args.action_std * torch.randn(args.num_envs, 12, device=env.device, generator=gen))
    print(f"runaway resets: {int(env.runaway_count)}, non-finite: {int(env.nonfinite_count)}, "
          f"overflow: {int(env.overflow_count)}, deep contacts dropped: {int(env.sim.dropped_contacts.sum())} "
          f"in {args.steps * args.num_envs} env steps")


if __name__ == "__main__":
    main()
