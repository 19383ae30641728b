"""sim.terrain_contacts: spheres: the closed-form sphere-heightfield contacts against MuJoCo-Warp's own."""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco
import mujoco_warp as mjw
import pytest
import torch
import warp as wp
from mujoco_warp._src import collision_driver

from env_cfgs import MUJOCO_CONTACTS, SMALL_ROUGH
from faultloco.envs import make_env
from faultloco.envs.sphere_terrain import SphereTerrainContacts

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # graph_equivalence

# The GPU machine's kit ships Warp without its LLVM CPU backend, so there only the CUDA test can run.
on_warp_cpu = pytest.mark.skipif(not wp.is_cpu_available(), reason="Warp's CPU backend (LLVM) is not loaded")


@pytest.fixture(scope="module")
def env():
    return make_env("go2_rough", 6, "cpu", **SMALL_ROUGH, **MUJOCO_CONTACTS)  # the reference: MuJoCo's contacts


def closed_form(env, grid: torch.Tensor | None = None):
    """(the kernel on the env's terrain, or on ``grid`` in its place; a scratch mjw.Data of the env's size for its
    contacts)."""
    kernel = SphereTerrainContacts.for_terrain(env.sim.mjm, env.terrain, env.device)
    if grid is not None:
        t = env.terrain
        kernel = SphereTerrainContacts(env.sim.mjm, kernel.terrain_geoms, grid, t.x0, t.y0, t.h, t.nx, t.ny)
    mjd = mujoco.MjData(env.sim.mjm)
    mujoco.mj_forward(env.sim.mjm, mjd)
    scratch = mjw.put_data(env.sim.mjm, mjd, nworld=env.num_envs, nconmax=env.sim.cfg.nconmax, njmax=env.sim.cfg.njmax)
    return kernel, scratch


def run_closed_form(env, kernel, scratch) -> None:
    wp.copy(scratch.geom_xpos, env.sim.data.geom_xpos)
    scratch.nacon.zero_()
    kernel.launch(env.sim.model, scratch)


def contacts(d) -> list[tuple[int, int, float, torch.Tensor]]:
    """(world, robot geom, dist, normal) of every active contact."""
    n = int(wp.to_torch(d.nacon)[0])
    g, w = wp.to_torch(d.contact.geom)[:n], wp.to_torch(d.contact.worldid)[:n]
    dist, normal = wp.to_torch(d.contact.dist)[:n], wp.to_torch(d.contact.frame)[:n][:, 0]
    return [(int(w[k]), int(g[k, 1]), float(dist[k]), normal[k].clone()) for k in range(n) if dist[k] < 1e5]


def deepest(d) -> dict[tuple[int, int], tuple[float, torch.Tensor]]:
    out = {}
    for w, g, dist, normal in contacts(d):
        if (w, g) not in out or dist < out[(w, g)][0]:
            out[(w, g)] = (dist, normal)
    return out


@on_warp_cpu
def test_deepest_contact_of_each_sphere_is_mujocos(env):
    """Stumbling robots (random actions): the same touching spheres, and each one's deepest contact at the same
    distance and normal as MuJoCo-Warp's heightfield CCD at the same poses."""
    kernel, scratch = closed_form(env)
    gen = torch.Generator().manual_seed(0)
    compared = 0
    for _ in range(30):
        env.step(0.8 * torch.randn(env.num_envs, 12, generator=gen))
        collision_driver.collision(env.sim.model, env.sim.data)  # MuJoCo's contacts at the refreshed poses
        run_closed_form(env, kernel, scratch)
        ref, ours = deepest(env.sim.data), deepest(scratch)
        assert set(ref) == set(ours)
        for key, (dist, normal) in ref.items():
            assert ours[key][0] == pytest.approx(dist, abs=1e-5)
            assert float(normal @ ours[key][1]) > 0.9999
        compared += len(ref)
    assert compared > 100


@on_warp_cpu
def test_a_sphere_gets_one_contact_per_face_direction(env):
    """On a flat grid a resting sphere gets one contact; in a V-shaped valley (two faces) two, one per face."""
    t = env.terrain
    x = t.x0 + torch.arange(t.nx, dtype=torch.float32) * t.h
    flat = torch.zeros(t.ny, t.nx)
    valley = (x - 0.0).abs().expand(t.ny, t.nx).contiguous()  # slopes of 45 degrees meeting along x = 0
    foot = next(g for g in closed_form(env)[0].spheres_list if "foot" in env.sim.mjm.geom(g).name)
    radius = float(env.sim.mjm.geom_size[foot, 0])
    for grid, pos, expected in ((flat, (0.03, 0.02, radius - 0.001), 1),
                                (valley, (0.0, 0.02, 2**0.5 * (radius - 0.001)), 2)):
        kernel, scratch = closed_form(env, grid)
        run_closed_form(env, kernel, scratch)
        xpos = wp.to_torch(scratch.geom_xpos)
        xpos[:, :, 2] += 10.0  # every sphere far above the terrain ...
        xpos[0, foot] = torch.tensor(pos)  # ... but one foot of world 0
        scratch.nacon.zero_()
        kernel.launch(env.sim.model, scratch)
        found = contacts(scratch)
        assert len(found) == expected and all(w == 0 and g == foot for w, g, _, _ in found)
        assert all(dist == pytest.approx(-0.001, abs=1e-5) for _, _, dist, _ in found)
        if expected == 2:
            normals = torch.stack([n for *_, n in found])
            assert torch.allclose(normals[:, 2], torch.full((2,), 2**-0.5), atol=1e-5)
            assert float(normals[0] @ normals[1]) == pytest.approx(0.0, abs=1e-5)  # the two faces' normals


@on_warp_cpu
def test_a_centre_below_the_surface_is_pushed_out_upwards(env):
    t = env.terrain
    kernel, scratch = closed_form(env, torch.zeros(t.ny, t.nx))
    run_closed_form(env, kernel, scratch)
    xpos = wp.to_torch(scratch.geom_xpos)
    xpos[:, :, 2] += 10.0
    g = kernel.spheres_list[0]
    radius = float(env.sim.mjm.geom_size[g, 0])
    xpos[0, g] = torch.tensor((0.01, 0.03, -0.004))
    scratch.nacon.zero_()
    kernel.launch(env.sim.model, scratch)
    (w, geom, dist, normal), = contacts(scratch)
    assert (w, geom) == (0, g) and dist == pytest.approx(-0.004 - radius, abs=1e-6)
    assert torch.allclose(normal, torch.tensor((0.0, 0.0, 1.0)))


@on_warp_cpu
def test_the_env_steps_on_closed_form_contacts_alone():
    env = make_env("go2_rough", 2, "cpu", **SMALL_ROUGH, **{"sim.terrain_contacts": "spheres"})
    for _ in range(40):  # the robots land and stand
        env.step(torch.zeros(2, 12))
    assert int(wp.to_torch(env.sim.data.ncollision)[0]) == 0  # MuJoCo tests no robot-terrain pair any more
    found = contacts(env.sim.data)
    assert len(found) >= 4 and all(dist > -0.05 for _, _, dist, _ in found)
    assert bool((env.sim.qpos[:, 2] > 0.05).all())  # held up by them


@on_warp_cpu
def test_bad_settings_name_the_problem():
    with pytest.raises(ValueError, match="terrain_contacts must be 'mujoco' or 'spheres'"):
        make_env("go2_rough", 1, "cpu", **SMALL_ROUGH, **{"sim.terrain_contacts": "boxes"})
    with pytest.raises(ValueError, match="needs a heightfield terrain"):
        make_env("go2_flat", 1, "cpu", **{"sim.terrain_contacts": "spheres"})


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (run on the GPU machine)")
def test_on_the_gpu_the_kernel_matches_mujoco_and_captures():
    """On CUDA: the lockstep comparison of the first test, and the env step with the closed-form contacts replayed
    from its CUDA graphs against the fully eager step. Standing robots, no randomization and no faults, so that no
    episode ends: a reset's random draws inside a captured graph come from another Philox offset than the eager
    step's (the first GPU run, with random faults, had 11 of 64 robots reset within 30 steps and diverge). A second
    eager env is the control, as the GPU solver need not be bit-deterministic: the captured env must stay within
    10x the control's spread (benchmarks/graph_equivalence.py's verdict). On an H100 this found the captured env
    6.4 mm off in every world after its first step, against 1e-7 for the control: the call that captured the
    physics graph also launched it, so the first step ran twice (fixed; tests/test_sim_graphs.py)."""
    from graph_equivalence import summarize, verdict, world_distance

    env = make_env("go2_rough", 64, "cuda", **SMALL_ROUGH, **MUJOCO_CONTACTS)
    kernel, scratch = closed_form(env)
    gen = torch.Generator(device="cuda").manual_seed(0)
    for _ in range(20):
        env.step(0.8 * torch.randn(env.num_envs, 12, device="cuda", generator=gen))
        collision_driver.collision(env.sim.model, env.sim.data)
        run_closed_form(env, kernel, scratch)
        ref, ours = deepest(env.sim.data), deepest(scratch)
        assert set(ref) == set(ours)
        assert all(ours[k][0] == pytest.approx(ref[k][0], abs=1e-4) for k in ref)
    quiet = {**SMALL_ROUGH, "sim.terrain_contacts": "spheres", "randomization.enabled": False,
             "faults.set": [{"pattern": "no_fail", "weight": 1.0}]}
    eager_cfg = {**quiet, "env.cuda_graph": False, "sim.use_cuda_graph": False}
    # compile_step off: inductor's cold compile of the step (about a minute) is tests/test_step_compile.py's subject
    envs = {"eager": make_env("go2_rough", 64, "cuda", **eager_cfg),
            "control": make_env("go2_rough", 64, "cuda", **eager_cfg),
            "graph": make_env("go2_rough", 64, "cuda", **quiet, **{"env.cuda_graph": True, "env.compile_step": False})}
    zero = torch.zeros(64, 12, device="cuda")
    steps = {"control": [], "graph": []}
    for _ in range(30):
        for name, env in envs.items():
            assert not env.step(zero)[2].any(), f"a {name} robot fell"
        for name in steps:
            steps[name].append(summarize(world_distance(envs["eager"], envs[name])))
    assert envs["graph"]._graph is not None
    assert verdict(steps["graph"], steps["control"], floor=1e-4), steps


def test_new_rough_runs_default_to_the_closed_form_and_older_runs_keep_mujocos():
    """go2_rough (and what inherits it) collides with the closed form; the plane task keeps MuJoCo's collision; a
    run resolved before the setting existed (its resolved_task.yaml has no key) resumes and evaluates as it trained."""

    from faultloco.cli.common import load_run
    from faultloco.config import load_named
    from faultloco.envs.sim import SimCfg

    assert load_named("task", "go2_rough")["sim"]["terrain_contacts"] == "spheres"
    assert load_named("task", "go2_rough_release")["sim"]["terrain_contacts"] == "spheres"
    assert load_named("task", "go2_flat")["sim"]["terrain_contacts"] == "mujoco"
    pair = Path(__file__).parents[1] / "results" / "runs" / "go2_rough_release_pair_seed42"
    old = load_run(next(p for p in sorted(pair.iterdir()) if p.is_dir()))
    assert "terrain_contacts" not in old.task_cfg["sim"]
    assert SimCfg.from_dict(old.task_cfg["sim"]).terrain_contacts == "mujoco"
