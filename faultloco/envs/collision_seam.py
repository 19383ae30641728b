"""One seam between MuJoCo-Warp's collision detection and its constraint assembly, for the env's own contact
passes (the closed-form sphere-terrain contacts, the deep-contact filter).

``mujoco_warp._src.forward`` calls ``collision_driver.collision(m, d)`` inside ``mjw.step``. The first
:func:`register` wraps that module function once per process; the wrapper runs the original, then the passes
registered on that ``mjw.Data`` in their ``order`` (others' data pass through untouched; the incremental pass of
MuJoCo-Warp's sleeping, which appends contacts, runs none). The passes are therefore part of every step and of
captured step graphs. Pinned to mujoco-warp 4.0.x: :func:`register` raises if the seam is not there.
"""

from __future__ import annotations

from collections.abc import Callable

_ATTR = "_faultloco_collision_passes"  # on the mjw.Data: {name: (order, fn(m, d))}
_ORIGINAL = None


def _collision_then_passes(m, d, awake_prev=None):  # noqa: ANN001
    out = _ORIGINAL(m, d, awake_prev=awake_prev)
    if awake_prev is not None:  # the sleeping pass that appends woken bodies' contacts: the passes already ran
        return out
    for _, fn in sorted(getattr(d, _ATTR, {}).values(), key=lambda entry: entry[0]):
        fn(m, d)
    return out


def register(d, name: str, fn: Callable, order: int) -> None:  # noqa: ANN001
    """Run ``fn(m, d)`` after the collision stage of every step of MuJoCo-Warp data ``d`` (lower ``order``
    first); registering ``name`` again replaces it."""
    global _ORIGINAL
    from mujoco_warp._src import collision_driver, forward

    if getattr(forward, "collision_driver", None) is not collision_driver or not callable(
        getattr(collision_driver, "collision", None)
    ):
        raise RuntimeError(
            f"{name}: this mujoco-warp version has no forward.collision_driver.collision seam (expected 4.0.x)"
        )
    if _ORIGINAL is None:
        _ORIGINAL = collision_driver.collision
        collision_driver.collision = _collision_then_passes
    passes = dict(getattr(d, _ATTR, {}))
    passes[name] = (order, fn)
    setattr(d, _ATTR, passes)
