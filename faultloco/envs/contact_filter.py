"""Drop impossible contacts between MuJoCo-Warp's collision detection and its constraint assembly.

Why: MuJoCo-Warp 4.0's sphere-heightfield collision sometimes reports a foot sphere (radius 1.75 cm) lying
on a flat patch of the heightfield as penetrating it by 3 to 8 m. Real contacts a few millimetres deep sit
right next to it. The solver pushes that "penetration" out in one step and launches the robot; its state
blows up about 20 steps later (docs/benchmarks.md, "Physics buffers and stability";
``benchmarks/runaway_probe.py``). Upstream calls its deep heightfield contacts unreliable (mujoco_warp PR
#831). No contact of a Go2 on this terrain can be deeper than a few centimetres, so contacts deeper than
``max_depth`` are made inactive: their ``dist`` is set far beyond the margin, which ``make_constraint`` skips.

How: ``mujoco_warp._src.forward`` calls ``collision_driver.collision(m, d)`` inside ``mjw.step``. We wrap that
module function once per process. The wrapper runs the original, then our kernel, for the models that asked
for it (others pass through untouched). The filter is therefore part of every step, and of captured step
graphs. Pinned to mujoco-warp 4.0.x; :func:`install` raises if the seam is not there.
"""

from __future__ import annotations

import warp as wp

_ATTR = "_faultloco_contact_filter"  # set on the mjw.Data to filter: (max_depth, dropped counter)
_ORIGINAL = None

INACTIVE_DIST = 1.0e6  # far beyond any margin: make_constraint emits no rows for it


@wp.kernel
def drop_deep_contacts_kernel(
    nacon: wp.array[int],
    worldid: wp.array[int],
    max_depth: float,
    dist: wp.array[float],
    dropped: wp.array[int],
):
    i = wp.tid()
    if i >= nacon[0]:
        return
    if dist[i] < -max_depth:
        dist[i] = INACTIVE_DIST
        wp.atomic_add(dropped, worldid[i], 1)


def drop_deep_contacts(d, max_depth: float, dropped: wp.array) -> None:
    """Make every contact of ``d`` deeper than ``max_depth`` inactive; count them per world in ``dropped``."""
    wp.launch(
        drop_deep_contacts_kernel,
        dim=d.contact.dist.shape[0],
        inputs=[d.nacon, d.contact.worldid, float(max_depth)],
        outputs=[d.contact.dist, dropped],
    )


def _collision_then_filter(m, d, *args, **kwargs):
    out = _ORIGINAL(m, d, *args, **kwargs)
    settings = getattr(d, _ATTR, None)
    if settings is not None:
        drop_deep_contacts(d, *settings)
    return out


def install(d, max_depth: float, dropped: wp.array) -> None:
    """Filter the contacts of MuJoCo-Warp data ``d`` in every ``mjw.step`` from now on."""
    global _ORIGINAL
    from mujoco_warp._src import collision_driver, forward

    if getattr(forward, "collision_driver", None) is not collision_driver or not callable(
        getattr(collision_driver, "collision", None)
    ):
        raise RuntimeError(
            "sim.max_contact_depth: this mujoco-warp version has no forward.collision_driver.collision seam "
            "(expected 4.0.x); set sim.max_contact_depth: null to run without the contact filter"
        )
    if _ORIGINAL is None:
        _ORIGINAL = collision_driver.collision
        collision_driver.collision = _collision_then_filter
    setattr(d, _ATTR, (float(max_depth), dropped))
