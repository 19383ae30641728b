"""What the robots' contacts cost the physics, with the same worlds posed three ways (issue 6: the bare physics,
969-972 k policy steps/s at 16,384 envs on an H100, is under the 1 M target by itself):

    python benchmarks/contact_cost.py --task go2_rough --num-envs 16384 --reps 20 [--out contact_cost.json] \
        [key=value ...]

The robots first stand for ``--settle`` policy steps (zero actions: the default pose). Then, from that one state:

- ``standing``: as settled, every foot on the terrain;
- ``hovering``: every robot raised by ``--hover`` metres (0.15), so no sphere touches the terrain; on the full
  terrain (its top is 0.77 m) the spheres still lie inside the heightfield's bounding box, so the pairs pass the
  broadphase and reach MuJoCo-Warp's heightfield kernel, which finds no prism high enough for its CCD;
- ``clear``: raised above the terrain's highest point, so the broadphase passes no pair at all.

For each, ``--reps`` times from the same state: one ``mjw.step`` (the state restored before each) and the
collision stage alone (``collision_driver.collision``, the deep-contact filter included), under
``torch.profiler``, which gives each kernel's device time (on CPU: CPU time, a smoke test only). The JSON has
the kernel time per step and per collision by kernel name, the pairs (``ncollision``), contacts and constraint
rows per world. ``standing - hovering`` is what contact CCD and the contacts' constraint rows cost;
``hovering - clear`` is the per-pair overhead of the heightfield kernel (the pairs that find nothing).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import warp as wp
from torch.profiler import ProfilerActivity, profile

from faultloco.cli.common import write_json
from faultloco.config import parse_override
from faultloco.envs import make_env

SCENARIOS = ("standing", "hovering", "clear")


CALL = "contact_cost.call"  # the profiler range around each measured call


def _torch_kernel(name: str) -> bool:
    """Kernels that torch's own ops launched (the state restore), not MuJoCo-Warp's."""
    return "at::native" in name or "at::cuda" in name or name.startswith("Memcpy") or name.startswith("Memset")


def counts_as_kernel(name: str, device_type: str) -> bool:
    """A device event that is one of MuJoCo-Warp's kernels: not torch's, and not the ``CALL`` range, which the
    profiler also puts on the GPU timeline (as a user annotation spanning the whole call; the twenty-eighth
    session's first GPU run summed it in, about 36 ms of its 40 ms per step)."""
    return device_type == "CUDA" and name != CALL and not _torch_kernel(name)


def lifts(env, hover: float) -> dict[str, float]:  # noqa: ANN001
    """{scenario: metres every robot's base is raised}; ``clear`` puts the lowest sphere above the terrain's top."""
    top = float(env.terrain.heights.max())
    lowest = float(wp.to_torch(env.sim.data.geom_xpos)[..., 2].min())
    return {"standing": 0.0, "hovering": hover, "clear": max(0.0, top - lowest) + 0.5}


def pose(env, state: dict, lift: float) -> None:  # noqa: ANN001
    """The settled state with every free base raised by ``lift`` (kinematics recomputed)."""
    lifted = dict(state)
    lifted["qpos"] = state["qpos"].clone()
    lifted["qpos"][:, 2] += lift
    env.sim.set_state(lifted)


def profiled(fn, reps: int, before, cuda: bool) -> tuple[float, dict[str, float]]:  # noqa: ANN001
    """(total ms per call, {kernel: ms per call}) of ``fn`` over ``reps`` calls, ``before`` run ahead of each;
    the kernels that torch launched (``before``'s restore) are left out."""
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    fn()  # warm-up: every kernel compiled and loaded
    if cuda:
        torch.cuda.synchronize()
    with profile(activities=activities) as prof:
        for _ in range(reps):
            before()
            fn()
        if cuda:
            torch.cuda.synchronize()
    attr = "device_time_total" if cuda else "cpu_time_total"
    if cuda:
        kernels = {e.key: getattr(e, attr) / reps / 1e3 for e in prof.key_averages()
                   if counts_as_kernel(e.key, e.device_type.name)}
    else:  # Warp's CPU kernels are not profiler events: the wall time of the call
        kernels = {e.key: getattr(e, attr) / reps / 1e3 for e in prof.key_averages() if e.key == CALL}
    return sum(kernels.values()), dict(sorted(kernels.items(), key=lambda kv: -kv[1]))


def measure(env, reps: int, hover: float, settle: int, top: int = 12) -> dict:  # noqa: ANN001
    """The three scenarios' costs and counts on ``env``'s worlds; the env's simulation state is put back after."""
    import mujoco_warp as mjw
    from mujoco_warp._src import collision_driver

    sim = env.sim
    cuda = sim.qpos.is_cuda
    zero = torch.zeros(env.num_envs, env.num_actions, device=sim.qpos.device)
    original = sim.get_state()
    for _ in range(settle):
        env.step(zero)
    settled = sim.get_state()
    out = {}
    with wp.ScopedDevice(sim.wp_device):
        for name, lift in lifts(env, hover).items():
            pose(env, settled, lift)
            collision_driver.collision(sim.model, sim.data)
            counts = {
                "lift_m": lift,
                "pairs_per_world": int(wp.to_torch(sim.data.ncollision)[0]) / env.num_envs,
                "contacts_per_world": int(wp.to_torch(sim.data.nacon)[0]) / env.num_envs,
            }

            def restore(lift=lift):
                pose(env, settled, lift)

            def call_step():
                with torch.profiler.record_function(CALL):
                    mjw.step(sim.model, sim.data)

            def call_collision():
                with torch.profiler.record_function(CALL):
                    collision_driver.collision(sim.model, sim.data)

            step_ms, step_kernels = profiled(call_step, reps, restore, cuda)
            counts["constraint_rows_per_world"] = float(wp.to_torch(sim.data.nefc).float().mean())
            collision_ms, collision_kernels = profiled(call_collision, reps, restore, cuda)
            out[name] = {**counts, "step_ms": step_ms, "collision_ms": collision_ms,
                         "step_top_kernels": dict(list(step_kernels.items())[:top]),
                         "collision_kernels": dict(list(collision_kernels.items())[:top])}
    sim.set_state(original)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="go2_rough")
    p.add_argument("--num-envs", type=int, default=16384)
    p.add_argument("--device", default="cuda")
    p.add_argument("--reps", type=int, default=20)
    p.add_argument("--settle", type=int, default=25, help="policy steps of standing before the measurement")
    p.add_argument("--hover", type=float, default=0.15, help="metres the hovering robots are raised")
    p.add_argument("--out", type=Path)
    p.add_argument("overrides", nargs="*", help="task overrides, e.g. terrain.hfield_block_tiles=3")
    args = p.parse_args(argv)
    overrides = {".".join(k): v for k, v in map(parse_override, args.overrides)}
    env = make_env(args.task, args.num_envs, args.device, **{**overrides, "env.cuda_graph": False})
    result = {"task": args.task, "num_envs": args.num_envs, "reps": args.reps, "settle": args.settle,
              "overrides": args.overrides,
              "device": torch.cuda.get_device_name() if args.device.startswith("cuda") else "cpu",
              "unit": "ms per call (" + ("kernel time on the device" if args.device.startswith("cuda")
                                         else "CPU wall time of the call") + ")",
              "scenarios": measure(env, args.reps, args.hover, args.settle)}
    s = result["scenarios"]
    for name in SCENARIOS:
        r = s[name]
        print(f"{name:9s} pairs {r['pairs_per_world']:6.2f} contacts {r['contacts_per_world']:5.2f} rows "
              f"{r['constraint_rows_per_world']:5.1f} | mjw.step {r['step_ms']:8.3f} ms | "
              f"collision {r['collision_ms']:8.3f} ms")
    print(json.dumps(result, indent=1))
    if args.out:
        write_json(args.out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
