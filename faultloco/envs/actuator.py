"""The Go2 actuator model as Warp kernels that run inside the captured physics graph.

reference.md §1: an explicit PD law per joint, the IsaacLab DC-motor four-quadrant torque-speed clip, and a
torque delay of 0-2 physics steps. It runs every physics substep, so it lives in a Warp kernel launched before
each ``mjw.step`` (no Python between substeps). All parameters are per (world, joint) arrays that the env
writes in place through torch views: a failed joint is ``kp = kd = 0`` (passive, only the engine's joint
friction, damping and armature act on it), a weak motor has its torque limits scaled, a locked joint is a stiff
brake toward its lock position.
"""

from __future__ import annotations

import warp as wp

MAX_DELAY = 2  # physics steps; the delay buffer holds MAX_DELAY + 1 torques per joint


@wp.kernel
def pd_dc_motor_kernel(
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    qpos_adr: wp.array(dtype=int),
    dof_adr: wp.array(dtype=int),
    actuator_id: wp.array(dtype=int),
    target: wp.array2d(dtype=float),
    kp: wp.array2d(dtype=float),
    kd: wp.array2d(dtype=float),
    saturation: wp.array2d(dtype=float),
    effort_limit: wp.array2d(dtype=float),
    velocity_limit: wp.array(dtype=float),
    delay: wp.array(dtype=int),
    torque_history: wp.array3d(dtype=float),
    torque_primed: wp.array2d(dtype=int),
    ctrl: wp.array2d(dtype=float),
    applied_torque: wp.array2d(dtype=float),
):
    """One thread per (world, joint); joint index j is type-major, the address arrays map it into MuJoCo."""
    world, j = wp.tid()
    q = qpos[world, qpos_adr[j]]
    qd = qvel[world, dof_adr[j]]
    tau = kp[world, j] * (target[world, j] - q) - kd[world, j] * qd

    # IsaacLab DCMotor: the torque available shrinks linearly with speed, capped by the effort limit.
    sat = saturation[world, j]
    lim = effort_limit[world, j]
    vmax = velocity_limit[j]
    if sat > 0.0:
        vclip = vmax * (1.0 + lim / sat)
        qd_c = wp.clamp(qd, -vclip, vclip)
        tau_max = wp.clamp(sat * (1.0 - qd_c / vmax), 0.0, lim)
        tau_min = wp.clamp(sat * (-1.0 - qd_c / vmax), -lim, 0.0)
        tau = wp.clamp(tau, tau_min, tau_max)
    else:
        tau = 0.0

    # Delay line: shift by one physics step, then read the sample `delay` steps old. The first torque after a
    # reset fills the whole line (IsaacLab's CircularBuffer on its first push), so a delayed joint is not limp.
    if torque_primed[world, j] == 0:
        for k in range(MAX_DELAY + 1):
            torque_history[world, k, j] = tau
        torque_primed[world, j] = 1
    else:
        for k in range(MAX_DELAY, 0, -1):
            torque_history[world, k, j] = torque_history[world, k - 1, j]
        torque_history[world, 0, j] = tau
    out = torque_history[world, wp.clamp(delay[world], 0, MAX_DELAY), j]
    ctrl[world, actuator_id[j]] = out
    applied_torque[world, j] = out
