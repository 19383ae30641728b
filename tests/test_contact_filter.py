"""The deep-contact filter: the kernel drops only impossible contacts, and it runs inside every mjw.step."""

from __future__ import annotations

import torch
import warp as wp

from faultloco.envs import contact_filter, make_env


def test_kernel_drops_only_contacts_deeper_than_the_limit(rough_env):
    env = rough_env
    for _ in range(20):  # let the robots land: foot contacts a few mm deep
        env.step(torch.zeros(env.num_envs, 12))
    d = env.sim.data
    n = int(wp.to_torch(d.nacon)[0])
    dist = wp.to_torch(d.contact.dist)
    worldid = wp.to_torch(d.contact.worldid)
    assert n >= 2 and bool((dist[:n] > -0.1).all()), "landed robots have shallow contacts only"
    before = dist[:n].clone()
    dist[0] = -5.0  # what MuJoCo-Warp's heightfield collision sometimes reports for a resting foot
    counter = wp.zeros(env.num_envs, dtype=int)
    contact_filter.drop_deep_contacts(d, 0.1, counter)
    after = wp.to_torch(d.contact.dist)[:n]
    assert float(after[0]) == contact_filter.INACTIVE_DIST
    assert torch.equal(after[1:], before[1:])
    counts = wp.to_torch(counter)
    assert int(counts[int(worldid[0])]) == 1 and int(counts.sum()) == 1


def test_filter_runs_inside_the_step():
    # a limit below the feet's real depth (mm) drops them: the counter shows the filter ran in mjw.step
    env = make_env("go2_flat", 2, "cpu", **{"sim.max_contact_depth": 1e-5})
    for _ in range(25):  # spawned 0.35 m up, the feet touch down after about 0.3 s
        _, _, _, extras = env.step(torch.zeros(2, 12))
    assert int(env.sim.dropped_contacts.sum()) > 0
    assert float(extras["log"]["Sim/dropped_deep_contacts_total"]) == float(env.sim.dropped_contacts.sum())


def test_default_limit_keeps_real_contacts(flat_env):
    env = flat_env
    start = int(env.sim.dropped_contacts.sum())
    for _ in range(25):
        env.step(torch.zeros(env.num_envs, 12))
    assert env.sim_cfg.max_contact_depth == 0.1
    assert int(env.sim.dropped_contacts.sum()) == start  # standing on a plane: nothing near 10 cm deep
