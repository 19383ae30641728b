"""How much MuJoCo's armature-derived constants move the physics, when they are not recomputed after a draw.

MuJoCo scales the softness of the joint-friction, joint-limit and contact constraints by inverse weights that
``set_const`` derives from the masses and the armature (``dof_invweight0``, ``body_invweight0``). The env redraws
each joint's armature x U(0.8, 1.2) at every reset (reference.md §6). Until the fifteenth session it kept the
constants of startup (and those of world 0 for every world); it now recomputes them per world every
``sim.constants_refresh_interval`` steps. This probe measures what keeping them costs, on one Go2 in MuJoCo C:
the same PD-driven trajectory (one leg limp, random targets on the others) with the armature scaled and the
constants recomputed (exact), with the armature scaled and the constants kept, and with the nominal armature;
and, as the floor of a chaotic system, the exact rollout with its start nudged by 1e-4 rad.

    python results/scripts/probe_armature_constants.py [--scale 0.8 1.2] [--horizons 0.1 0.5 2] [--out probe.json]
"""

from __future__ import annotations

import argparse
import copy
import json

import mujoco
import numpy as np

from faultloco.envs.robot import DEFAULT_JOINT_POS_PER_TYPE
from faultloco.paths import GO2_XML

KP, KD = 20.0, 1.5
LIMP_LEG = 0  # FL: kp = kd = 0, the passive limb of a fault


def build_model() -> mujoco.MjModel:
    spec = mujoco.MjSpec.from_file(str(GO2_XML))
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], friction=[1.0, 0.005, 0.0001])
    return spec.compile()


def rollout(model: mujoco.MjModel, armature_scale: float, recompute: bool, seconds: float, seed: int,
            nudge: float = 0.0) -> np.ndarray:
    """Joint angles [T, 12] of one PD-driven rollout; targets redrawn every 0.1 s from a fixed seed; ``nudge``
    (rad) offsets the first joint's start, to show how fast any difference grows (the contacts are chaotic)."""
    m = copy.copy(model)
    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)  # startup constants, nominal armature
    m.dof_armature[6:] *= armature_scale
    if recompute:
        mujoco.mj_setConst(m, d)
    default = np.tile([DEFAULT_JOINT_POS_PER_TYPE[t] for t in ("hip", "thigh", "calf")], 4)
    d.qpos[:3] = [0.0, 0.0, 0.35]
    d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    d.qpos[7:] = default
    d.qpos[7] += nudge
    mujoco.mj_forward(m, d)
    kp = np.full(12, KP)
    kd = np.full(12, KD)
    kp[3 * LIMP_LEG:3 * LIMP_LEG + 3] = 0.0
    kd[3 * LIMP_LEG:3 * LIMP_LEG + 3] = 0.0
    rng = np.random.default_rng(seed)
    steps = int(round(seconds / m.opt.timestep))
    hold = int(round(0.1 / m.opt.timestep))
    target = default.copy()
    out = np.empty((steps, 12))
    for t in range(steps):
        if t % hold == 0:
            target = default + rng.normal(0.0, 0.3, 12)
        q, qd = d.qpos[7:], d.qvel[6:]
        d.ctrl[:] = np.clip(kp * (target - q) - kd * qd, m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1])
        mujoco.mj_step(m, d)
        out[t] = d.qpos[7:]
    return out


def rms(a: np.ndarray, b: np.ndarray, steps: int) -> float:
    return float(np.sqrt(np.mean((a[:steps] - b[:steps]) ** 2)))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scale", type=float, nargs="+", default=[0.8, 1.2])
    p.add_argument("--horizons", type=float, nargs="+", default=[0.1, 0.5, 2.0], help="seconds")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--nudge", type=float, default=1e-4, help="rad: the chaos floor's start offset")
    p.add_argument("--out")
    args = p.parse_args(argv)
    model = build_model()
    seconds = max(args.horizons)
    horizon_steps = {h: int(round(h / model.opt.timestep)) for h in args.horizons}
    result = {"horizons_s": args.horizons, "seeds": args.seeds, "limp_leg": "FL", "nudge_rad": args.nudge,
              "scales": {}}
    for scale in args.scale:
        m = copy.copy(model)
        d = mujoco.MjData(m)
        mujoco.mj_setConst(m, d)
        nominal_w = m.dof_invweight0[6:].copy()
        m.dof_armature[6:] *= scale
        mujoco.mj_setConst(m, d)
        row = {"dof_invweight0_change_max": float(np.max(np.abs(m.dof_invweight0[6:] / nominal_w - 1.0)))}
        pairs = {"exact_vs_kept": [], "exact_vs_nominal": [], "chaos_floor": []}
        for seed in range(args.seeds):
            exact = rollout(model, scale, True, seconds, seed)
            others = {"exact_vs_kept": rollout(model, scale, False, seconds, seed),
                      "exact_vs_nominal": rollout(model, 1.0, True, seconds, seed),
                      "chaos_floor": rollout(model, scale, True, seconds, seed, nudge=args.nudge)}
            for name, other in others.items():
                pairs[name].append([rms(exact, other, n) for n in horizon_steps.values()])
        for name, values in pairs.items():
            row[f"rms_rad_{name}"] = dict(zip(map(str, args.horizons), np.mean(values, axis=0).tolist()))
        result["scales"][str(scale)] = row
        print(f"armature x{scale}: dof_invweight0 moves up to {row['dof_invweight0_change_max']:.1%}")
        for name in pairs:
            cells = ", ".join(f"{h:g} s {v:.2e}" for h, v in zip(args.horizons, row[f"rms_rad_{name}"].values()))
            print(f"  joint-angle rms, {name:17s}: {cells}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
