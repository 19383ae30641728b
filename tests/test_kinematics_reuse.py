"""sim.reuse_kinematics: the first physics step of a policy step may skip MuJoCo-Warp's kinematics passes, which
the refresh after the resets computed from the same qpos and qvel; the physics must not change.

On CPU, where MuJoCo-Warp is deterministic, two envs with the same seed step in lockstep, one with the reuse and one
without: every tensor of their state and outputs must be equal, bit for bit, over steps with resets inside them
(0.2 s episodes), and after qpos or qvel are written from outside between steps (the device-side check must then
recompute the kinematics). On CUDA, whose contact order is not deterministic, the reuse is held to the spread of
two plain runs instead.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
import warp as wp

from env_cfgs import SMALL_ROUGH
from env_tensors import step_tensors
from faultloco.envs import kinematics_seam, make_env
from faultloco.envs.sim import SimCfg

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # graph_equivalence

N_ENVS = 6
on_warp_cpu = pytest.mark.skipif(not wp.is_cpu_available(), reason="Warp's CPU backend (LLVM) is not loaded")
SHORT_EPISODES = {**SMALL_ROUGH, "env.episode_length_s": 0.2}  # every robot resets at its tenth step


def _tensors(env, out) -> dict[str, torch.Tensor]:
    """Every tensor of the env's and the simulation's state, the kinematics in MuJoCo's data, the outputs."""
    obs, rewards, dones, _ = out
    data = {name: getattr(env.sim, name)
            for name in ("xpos", "xquat", "site_xpos", "subtree_com", "cvel", "sensordata", "peak_contact_force")}
    return step_tensors(env, obs, rewards, dones, data=data)


def _unequal(a: dict, b: dict) -> list[str]:
    return [k for k in a if not torch.equal(a[k], b[k])]


@pytest.fixture(scope="module")
def env_pair():
    full = make_env("go2_rough", N_ENVS, "cpu", **SHORT_EPISODES, **{"sim.reuse_kinematics": False})
    reuse = make_env("go2_rough", N_ENVS, "cpu", **SHORT_EPISODES, **{"sim.reuse_kinematics": True})
    return full, reuse


@on_warp_cpu
def test_reusing_the_refresh_kinematics_is_bit_identical(env_pair):
    full, reuse = env_pair
    assert reuse.sim._reuse_kinematics and not full.sim._reuse_kinematics
    gen = torch.Generator().manual_seed(0)
    resets = 0
    skipped = 0
    for i in range(14):
        actions = 1.5 * torch.randn(N_ENVS, 12, generator=gen)
        a, b = full.step(actions), reuse.step(actions)
        skipped += int(reuse.sim._kinematics_stale.numpy()[0] == 0)
        resets += int(a[2].sum())
        differ = _unequal(_tensors(full, a), _tensors(reuse, b))
        assert not differ, f"step {i}: {differ[:8]}"
    assert resets >= N_ENVS, "no resets inside the compared steps"
    assert skipped >= 12, f"the reuse skipped the kinematics in only {skipped} of 14 steps"


@on_warp_cpu
def test_qpos_or_qvel_written_between_steps_recompute_the_kinematics(env_pair):
    full, reuse = env_pair
    gen = torch.Generator().manual_seed(1)
    for write in ("qpos", "qvel"):
        for env in (full, reuse):  # the same outside write in both, after their refresh
            if write == "qpos":
                env.sim.qpos[2, 7:] += 0.05
            else:
                env.sim.qvel[4, 0:3] = torch.tensor([0.3, -0.2, 0.1])
        actions = torch.randn(N_ENVS, 12, generator=gen)
        a, b = full.step(actions), reuse.step(actions)
        assert int(reuse.sim._kinematics_stale.numpy()[0]) == 1, f"a {write} write went unnoticed"
        differ = _unequal(_tensors(full, a), _tensors(reuse, b))
        assert not differ, f"after a {write} write: {differ[:8]}"


@on_warp_cpu
def test_a_step_without_a_refresh_in_between_recomputes(env_pair):
    _, reuse = env_pair
    reuse.sim.step()  # the env's refresh ran before this one
    assert int(reuse.sim._kinematics_stale.numpy()[0]) == 0
    reuse.sim.step()  # no refresh since the last step: the poses in d are one substep old
    assert int(reuse.sim._kinematics_stale.numpy()[0]) == 1


@on_warp_cpu
def test_outside_the_reusing_step_the_seam_calls_mujoco_warp(env_pair):
    """set_const (at qpos0) and the refresh go through the wrapped functions; they must still compute."""
    _, reuse = env_pair
    sim = reuse.sim
    sim.qpos[0, 7:] += 0.1
    sim.refresh()
    before = sim.xpos.clone()
    sim.xpos.zero_()
    sim.refresh()
    torch.testing.assert_close(sim.xpos, before, rtol=0, atol=0)
    sim.set_constants()
    assert int(sim._kinematics_valid.numpy()[0]) == 0, "set_const ran kinematics at qpos0: the reuse must not trust d"


def test_a_bad_setting_is_named_and_the_data_is_tagged_only_inside_reusing():
    with pytest.raises(ValueError, match="sim.reuse_kinematics must be true or false"):
        SimCfg.from_dict({"reuse_kinematics": "yes"})
    guard = wp.zeros(1, dtype=int, device="cpu")
    kinematics_seam.install()

    class Data:  # the seam only tags the data object
        pass

    d = Data()
    with kinematics_seam.reusing(d, guard):
        assert getattr(d, kinematics_seam._ATTR)[0] is guard
    assert getattr(d, kinematics_seam._ATTR) is None


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA (run on the GPU machine)")
def test_on_the_gpu_the_reuse_moves_worlds_no_further_than_gpu_nondeterminism():
    """Captured on CUDA, where the skip is a conditional graph node. MuJoCo-Warp's contact order on the GPU is not
    bit-deterministic, so two envs of one seed differ from their first step even without the reuse (a bit-for-bit
    version of this test failed at step 0 that way on an H200). Three envs step the same random actions
    through resets, an outside write to every world's joints (step 20) and a constants refresh (step 24): the
    reuse's per-world qpos distance from a plain env must stay within 10x a second plain env's
    (benchmarks/graph_equivalence.py's verdict). Kinematics left stale after the write would move every world."""
    from graph_equivalence import summarize, verdict, world_distance

    cfg = {**SHORT_EPISODES, "env.cuda_graph": True, "env.compile_step": False}
    envs = {name: make_env("go2_rough", 64, "cuda", **cfg, **{"sim.reuse_kinematics": name == "reuse"})
            for name in ("full", "control", "reuse")}
    gen = torch.Generator(device="cuda").manual_seed(0)
    steps = {"control": [], "reuse": []}
    resets = 0
    for i in range(30):
        if i == 20:  # between two replays: the check inside the graph has to notice it
            for env in envs.values():
                env.sim.qpos[:, 7:] += 0.1
        actions = 1.5 * torch.randn(64, 12, device="cuda", generator=gen)
        out = {name: env.step(actions) for name, env in envs.items()}
        resets += int(out["full"][2].sum())
        if i == 20:
            assert int(envs["reuse"].sim._kinematics_stale.numpy()[0]) == 1, "the outside write went unnoticed"
        for name in steps:
            steps[name].append(summarize(world_distance(envs["full"], envs[name])))
    assert envs["reuse"]._graph is not None and resets >= 64
    assert int(envs["reuse"].sim._kinematics_stale.numpy()[0]) == 0, "the captured step did not reuse the kinematics"
    assert verdict(steps["reuse"], steps["control"], floor=1e-4), {"reuse": steps["reuse"], "control": steps["control"]}


@on_warp_cpu
def test_the_state_only_refresh_computes_what_the_state_reads_as_the_full_one(env_pair):
    """The refresh before the rewards leaves out the geom poses and composite inertias; every field the state
    reads must come out bit for bit as the full refresh's, and the two left out must keep their old values."""
    full, _ = env_pair
    sim, d = full.sim, full.sim.data
    full.step(torch.randn(N_ENVS, 12, generator=torch.Generator().manual_seed(2)))
    read = ("xpos", "xquat", "xmat", "xipos", "site_xpos", "subtree_com", "cdof", "cvel")
    left_out = ("geom_xpos", "cinert")

    def fields(names):
        return {k: wp.to_torch(getattr(d, k)).clone() for k in names}

    pose_a = sim.qpos.clone(), sim.qvel.clone()
    pose_b = pose_a[0] + 0.02 * (torch.arange(sim.qpos.shape[1]) >= 7), pose_a[1] + 0.1
    sim.qpos.copy_(pose_b[0]), sim.qvel.copy_(pose_b[1])
    sim.refresh()
    want = fields(read)
    sim.qpos.copy_(pose_a[0]), sim.qvel.copy_(pose_a[1])
    sim.refresh()
    old = fields(left_out)
    sim.qpos.copy_(pose_b[0]), sim.qvel.copy_(pose_b[1])
    sim.refresh(state_only=True)
    for k, v in fields(read).items():
        assert torch.equal(v, want[k]), k
    for k, v in fields(left_out).items():
        assert torch.equal(v, old[k]), f"{k} was recomputed"
    sim.refresh()
    assert not torch.equal(wp.to_torch(d.geom_xpos), old["geom_xpos"]), "pose b should move the geoms"


@on_warp_cpu
def test_a_failed_capture_of_the_reusing_step_names_the_setting(env_pair, monkeypatch):
    _, reuse = env_pair
    sim = reuse.sim

    def no_conditional_nodes(fn):
        raise RuntimeError("conditional graph nodes need CUDA 12.4")

    monkeypatch.setattr(sim, "_capture", no_conditional_nodes)
    monkeypatch.setattr(sim, "use_graph", True)  # as on CUDA, where the physics step is captured
    monkeypatch.setattr(sim, "_graphs", {})
    with pytest.raises(RuntimeError, match=r"retry with task\.sim\.reuse_kinematics=false"):
        sim.step()
