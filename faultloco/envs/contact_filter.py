"""Drop impossible contacts between MuJoCo-Warp's collision detection and its constraint assembly.

Why: MuJoCo-Warp 4.0's sphere-heightfield collision sometimes reports a foot sphere (radius 1.75 cm) lying
on a flat patch of the heightfield as penetrating it by 3 to 8 m. Real contacts a few millimetres deep sit
right next to it. The solver pushes that "penetration" out in one step and launches the robot; its state
blows up about 20 steps later (docs/benchmarks.md, "Physics buffers and stability";
``benchmarks/runaway_probe.py``). Upstream calls its deep heightfield contacts unreliable (mujoco_warp PR
#831). No contact of a Go2 on this terrain can be deeper than a few centimetres, so contacts deeper than
``max_depth`` are made inactive: their ``dist`` is set far beyond the margin, which ``make_constraint`` skips.

How: a pass of :mod:`faultloco.envs.collision_seam`, right after MuJoCo-Warp's collision stage (and after the
closed-form sphere-terrain contacts, when they are on), so it is part of every step and of captured graphs.
"""

from __future__ import annotations

import warp as wp

from faultloco.envs import collision_seam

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


def install(d, max_depth: float, dropped: wp.array) -> None:
    """Filter the contacts of MuJoCo-Warp data ``d`` in every ``mjw.step`` from now on."""
    collision_seam.register(d, "sim.max_contact_depth", lambda m, data: drop_deep_contacts(data, max_depth, dropped),
                            order=1)
