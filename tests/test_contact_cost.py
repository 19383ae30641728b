"""benchmarks/contact_cost.py: the three poses give the contacts they claim, and the env's state is put back."""

import importlib.util
from pathlib import Path

import pytest
import torch

from env_cfgs import MUJOCO_CONTACTS, SMALL_ROUGH

BENCH = Path(__file__).parents[1] / "benchmarks" / "contact_cost.py"
spec = importlib.util.spec_from_file_location("contact_cost", BENCH)
contact_cost = importlib.util.module_from_spec(spec)
spec.loader.exec_module(contact_cost)


@pytest.fixture(scope="module")
def env():
    from faultloco.envs import make_env

    return make_env("go2_rough", 2, "cpu", **SMALL_ROUGH, **MUJOCO_CONTACTS)  # the pairs are MuJoCo's


def test_poses_contacts_and_restore(env):
    before = env.sim.get_state()
    out = contact_cost.measure(env, reps=1, hover=0.15, settle=40)
    standing, hovering, clear = (out[k] for k in contact_cost.SCENARIOS)
    # standing robots rest on their feet: contacts, and 4 constraint rows for each on top of the joints' rows
    assert standing["contacts_per_world"] >= 2
    assert standing["constraint_rows_per_world"] >= clear["constraint_rows_per_world"] + 4 * 2
    # raised, nothing touches; above the terrain's top the broadphase passes no pair at all
    assert hovering["contacts_per_world"] == 0 and clear["contacts_per_world"] == 0
    assert clear["pairs_per_world"] == 0 < standing["pairs_per_world"]
    assert clear["lift_m"] > hovering["lift_m"] == 0.15
    assert all(r["step_ms"] > 0 and r["collision_ms"] > 0 for r in out.values())
    after = env.sim.get_state()
    assert torch.equal(after["qpos"], before["qpos"]) and torch.equal(after["qvel"], before["qvel"])


def test_only_mujoco_warps_device_kernels_are_summed():
    """The profiler's range around each call is on the GPU timeline too; it is not a kernel (nor are torch's)."""
    assert contact_cost.counts_as_kernel("ccd_hfield_kernel_cuda_kernel_forward", "CUDA")
    assert not contact_cost.counts_as_kernel(contact_cost.CALL, "CUDA")
    assert not contact_cost.counts_as_kernel("void at::native::elementwise_kernel<128, 2>", "CUDA")
    assert not contact_cost.counts_as_kernel("ccd_hfield_kernel_cuda_kernel_forward", "CPU")
