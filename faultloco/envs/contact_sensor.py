"""IsaacLab's ContactSensor at the physics rate, as one Warp kernel launched after every ``mjw.step``.

It runs inside the captured physics graph, so the contact history and the feet's air and contact times resolve
single 5 ms physics steps without Python between substeps (reference.md §5: contact is a net force over 1 N, maxed
over a 3-step history; ``track_air_time`` timers).
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def contact_sensor_kernel(
    cfrc_ext: wp.array2d(dtype=wp.spatial_vector),
    xfrc_applied: wp.array2d(dtype=wp.spatial_vector),
    body_id: wp.array(dtype=int),
    timer_slot: wp.array(dtype=int),
    threshold: float,
    dt: float,
    peak_force: wp.array2d(dtype=float),
    last_force: wp.array2d(dtype=wp.vec3),
    air_time: wp.array2d(dtype=float),
    contact_time: wp.array2d(dtype=float),
    last_air_time: wp.array2d(dtype=float),
    last_contact_time: wp.array2d(dtype=float),
):
    """Per (world, watched body), after each physics step: IsaacLab's ContactSensor at the physics rate.

    - The net contact force of this physics step and its peak over the contact history. ``cfrc_ext`` is the
      com-based external wrench (rot:lin) = applied perturbation + contacts; subtracting ``xfrc_applied``'s
      force leaves the contact force alone (pushes and wrenches on the base do not count).
    - For a body with a timer slot (``timer_slot[k] >= 0``), the air and contact times of ``track_air_time``:
      in contact above ``threshold`` newtons; a phase's duration is kept as its last one when the next begins.
    """
    world, k = wp.tid()
    b = body_id[k]
    ext = cfrc_ext[world, b]
    app = xfrc_applied[world, b]
    f = wp.vec3(ext[3] - app[0], ext[4] - app[1], ext[5] - app[2])
    norm = wp.length(f)
    last_force[world, k] = f
    peak_force[world, k] = wp.max(peak_force[world, k], norm)
    slot = timer_slot[k]
    if slot >= 0:
        air = air_time[world, slot]
        touching = contact_time[world, slot]
        if norm > threshold:
            if air > 0.0:
                last_air_time[world, slot] = air + dt
            air_time[world, slot] = 0.0
            contact_time[world, slot] = touching + dt
        else:
            if touching > 0.0:
                last_contact_time[world, slot] = touching + dt
            contact_time[world, slot] = 0.0
            air_time[world, slot] = air + dt
