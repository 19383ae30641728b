"""Let the first physics step of a policy step reuse the kinematics that the env's last refresh computed.

Why: a policy step ends with a kinematics refresh (body poses, subtree COM, ``cdof``, ``cvel`` from ``qpos`` and
``qvel``) so that the observations see the post-reset state. The next ``mjw.step`` starts by computing the same
quantities from the same ``qpos`` and ``qvel`` again: about 11 launches and 0.27 ms per policy step at 16,384
worlds on an H100 (docs/benchmarks.md, "Thirtieth session").

How: ``mujoco_warp._src.forward`` calls ``smooth.kinematics``, ``smooth.com_pos`` and ``smooth.com_vel`` through the
``smooth`` module inside every ``mjw.step``. :func:`install` wraps those three module functions once per process.
Inside :func:`reusing` (which the simulation enters for its first physics step only) the step's first call of
each runs under ``wp.capture_if(stale)``: the kernels run only if the device-side flag ``stale`` is set, which the
simulation computes right before the step (``qpos`` or ``qvel`` changed since the refresh, or no refresh since the
last step). Outside :func:`reusing`, and for every other caller (``set_const``, the refresh itself), the wrappers
call the originals. Results are bit-identical to ``mjw.step``'s (``tests/test_kinematics_reuse.py``). Pinned to
mujoco-warp 4.0.x: :func:`install` raises if the seam is not there.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import warp as wp

_SEAMS = ("kinematics", "com_pos", "com_vel")
_ATTR = "_faultloco_reuse_kinematics"  # on the mjw.Data inside reusing(): (stale flag, names not yet skipped)
_ORIGINALS: dict = {}


def _guarded(name: str):  # noqa: ANN202
    def run(m, d, *args, **kwargs):  # noqa: ANN001, ANN202
        original = _ORIGINALS[name]
        guard = getattr(d, _ATTR, None)
        if guard is None or name not in guard[1]:
            return original(m, d, *args, **kwargs)
        guard[1].discard(name)  # only the step's first call: later ones see the positions this step moved
        wp.capture_if(guard[0], on_true=lambda: original(m, d, *args, **kwargs))
        return None

    run.__name__ = f"guarded_{name}"
    return run


def install() -> None:
    """Wrap MuJoCo-Warp's three kinematics passes (once per process)."""
    from mujoco_warp._src import forward, smooth

    if getattr(forward, "smooth", None) is not smooth or not all(callable(getattr(smooth, n, None)) for n in _SEAMS):
        raise RuntimeError("sim.reuse_kinematics: this mujoco-warp version has no forward.smooth.kinematics / "
                           "com_pos / com_vel seam (expected 4.0.x); set sim.reuse_kinematics: false")
    if _ORIGINALS:
        return
    for name in _SEAMS:
        _ORIGINALS[name] = getattr(smooth, name)
        setattr(smooth, name, _guarded(name))


@contextmanager
def reusing(d, stale: wp.array) -> Iterator[None]:  # noqa: ANN001
    """Launch (or capture) one ``mjw.step`` of ``d`` whose kinematics passes run only if ``stale[0]`` is non-zero."""
    if not _ORIGINALS:
        raise RuntimeError("kinematics_seam.install() must run before reusing()")
    setattr(d, _ATTR, (stale, set(_SEAMS)))
    try:
        yield
    finally:
        setattr(d, _ATTR, None)


@wp.kernel
def kinematics_stale_kernel(
    valid: wp.array[int],
    qpos: wp.array2d[float],
    qpos_at_refresh: wp.array2d[float],
    qvel: wp.array2d[float],
    qvel_at_refresh: wp.array2d[float],
    stale: wp.array[int],
):
    """``stale[0] = 1`` if no refresh since the last step, or any world's qpos/qvel differ from the refresh's."""
    world, i = wp.tid()
    changed = valid[0] == 0
    if i < qpos.shape[1]:
        if qpos[world, i] != qpos_at_refresh[world, i]:  # NaN compares unequal too: recomputed
            changed = True
    if i < qvel.shape[1]:
        if qvel[world, i] != qvel_at_refresh[world, i]:
            changed = True
    if changed:
        stale[0] = 1
