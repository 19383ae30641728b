"""The collision seam runs each data's own passes after MuJoCo-Warp's collision stage, in order, and no others."""

import mujoco
import mujoco_warp as mjw
from mujoco_warp._src import collision_driver

from faultloco.envs import collision_seam


def _scratch(env):
    mjd = mujoco.MjData(env.sim.mjm)
    mujoco.mj_forward(env.sim.mjm, mjd)
    return mjw.put_data(env.sim.mjm, mjd, nworld=2, nconmax=8, njmax=64)


def test_passes_run_in_order_on_their_own_data_only(flat_env):
    a, b = _scratch(flat_env), _scratch(flat_env)
    calls = []
    collision_seam.register(a, "second", lambda m, d: calls.append(("second", d is a)), order=2)
    collision_seam.register(a, "first", lambda m, d: calls.append(("first", d is a)), order=1)
    collision_driver.collision(flat_env.sim.model, a)
    assert calls == [("first", True), ("second", True)]
    calls.clear()
    collision_driver.collision(flat_env.sim.model, b)  # no passes registered on b
    assert calls == []
    collision_seam.register(a, "first", lambda m, d: calls.append(("replaced", True)), order=1)
    collision_driver.collision(flat_env.sim.model, a)
    assert calls == [("replaced", True), ("second", True)]
