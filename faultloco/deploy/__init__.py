"""MuJoCo sim-to-sim deployment of an exported faultloco policy (docs/sim2sim.md).

Runs one Go2 in MuJoCo's C engine with its own actuator, observation pipeline and fault/command schedules,
so that nothing of the training env (MuJoCo-Warp, torch task terms) is reused: a layout or sign mistake in
either side shows up as a policy that walks in training and not here.
"""

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``faultloco-play --backend mujoco``; see :func:`faultloco.deploy.sim2sim.main`."""
    from faultloco.deploy.sim2sim import main as _main

    return _main(argv)
