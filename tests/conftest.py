"""Shared fixtures. Env construction compiles Warp kernels once per process (the kernel cache is on disk),
so env tests share a few small session-scoped envs and build others only where a config must differ."""

from __future__ import annotations

import pytest

from env_cfgs import SMALL_ROUGH


@pytest.fixture(scope="session")
def flat_env():
    from faultloco.envs import make_env

    return make_env("go2_flat", 8, "cpu")


@pytest.fixture(scope="session")
def rough_env():
    from faultloco.envs import make_env

    return make_env("go2_rough", 6, "cpu", **SMALL_ROUGH)
