"""The kinematics the env's state reads, without the two passes it does not: the refresh before the rewards.

Why: after the physics the env recomputes the kinematics from the new ``qpos``/``qvel`` twice: once for the
terminations and rewards, once after the resets for the observations. The first pass feeds only the state
(body and site positions, the subtree COM, ``cvel``); it needs neither the geom poses nor the composite inertias,
which the resets then invalidate anyway and the second, full refresh recomputes for the next step. Leaving them
out saves two of MuJoCo-Warp's larger kernels over every world: about 0.07 ms per policy step at 16,384 worlds
on an H100 (``_geom_local_to_global`` and ``_cinert``; docs/benchmarks.md, "Thirtieth session").

How: the same MuJoCo-Warp kernels that ``mjw.kinematics`` and ``mjw.com_pos`` launch, with the same inputs, in the
same order, less those two; then ``mjw.com_vel``. Pinned to mujoco-warp 4.0.x: ``tests/test_kinematics_reuse.py``
checks every field the state reads against the full refresh, bit for bit.
"""

from __future__ import annotations

import mujoco_warp as mjw
import warp as wp
from mujoco_warp._src import smooth


def state_kinematics(m, d) -> None:  # noqa: ANN001
    """``xpos``, ``xquat``, ``xmat``, ``xipos``, ``site_xpos``, ``subtree_com``, ``cdof`` and ``cvel`` from ``qpos`` and
    ``qvel``, as ``mjw.kinematics`` + ``mjw.com_pos`` + ``mjw.com_vel`` compute them; ``geom_xpos``/``geom_xmat``
    and ``cinert`` are left as they were."""
    wp.launch(
        smooth._kinematics_branch,
        dim=(d.nworld, m.nbranch),
        inputs=[m.qpos0, m.body_parentid, m.body_mocapid, m.body_jntnum, m.body_jntadr, m.body_pos, m.body_quat,
                m.jnt_type, m.jnt_qposadr, m.jnt_pos, m.jnt_axis, m.body_branches, m.body_branch_start, d.qpos,
                d.mocap_pos, d.mocap_quat],
        outputs=[d.xpos, d.xquat, d.xanchor, d.xaxis],
    )
    wp.launch(smooth._compute_body_matrices, dim=(d.nworld, m.nbody), inputs=[d.xquat], outputs=[d.xmat])
    wp.launch(smooth._compute_body_inertial_frames, dim=(d.nworld, m.nbody),
              inputs=[m.body_ipos, m.body_iquat, d.xpos, d.xquat], outputs=[d.xipos, d.ximat])
    wp.launch(smooth._site_local_to_global, dim=(d.nworld, m.nsite),
              inputs=[m.site_bodyid, m.site_pos, m.site_quat, d.xpos, d.xquat], outputs=[d.site_xpos, d.site_xmat])
    wp.launch(smooth._subtree_com, dim=(d.nworld, m.nbody),
              inputs=[m.body_mass, m.body_subtreemass, m.body_subtreenum, d.xipos], outputs=[d.subtree_com])
    wp.launch(smooth._subtree_com_world, dim=d.nworld,
              inputs=[m.nbody, m.body_mass, m.body_subtreemass, m.body_subtreenum, d.xipos, d.subtree_com],
              outputs=[d.subtree_com])
    wp.launch(smooth._cdof, dim=(d.nworld, m.njnt),
              inputs=[m.body_rootid, m.jnt_type, m.jnt_dofadr, m.jnt_bodyid, d.xmat, d.xanchor, d.xaxis,
                      d.subtree_com],
              outputs=[d.cdof])
    mjw.com_vel(m, d)
