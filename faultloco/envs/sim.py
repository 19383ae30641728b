"""A thin MuJoCo-Warp layer: N worlds of one model, the decimated physics loop in one CUDA graph.

What it owns and why:
- ``Model``/``Data`` with explicit ``nconmax``/``njmax`` (MuJoCo-Warp's defaults balloon with a heightfield).
- Per-world model fields for domain randomization, expanded *before* any graph is captured (a graph bakes
  array pointers; replacing an array afterwards would make it read stale memory).
- The step graph: ``decimation x (actuator kernel -> mjw.step -> contact-sensor kernel)``, then one
  kinematics refresh graph after resets so that body/site positions match ``qpos``. On CPU the same
  launches run as a plain loop (Warp runs on both; one code path).
- Zero-copy torch views of the state (``wp.to_torch``) and of the actuator parameters, so the env writes
  targets, gains and resets in place, with no host sync.
- Overflow bits (contacts, constraint rows, CCD, heightfield) are checked on request and raise a clear error:
  an overflow silently drops contacts and corrupts physics.
"""

from __future__ import annotations

import gc
from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from faultloco.envs import contact_filter, kinematics_seam
from faultloco.envs.actuator import MAX_DELAY, pd_dc_motor_kernel
from faultloco.envs.contact_sensor import contact_sensor_kernel
from faultloco.envs.inplace import masked_assign
from faultloco.envs.sphere_terrain import SphereTerrainContacts
from faultloco.envs.state_kinematics import state_kinematics
from faultloco.envs.terrain import Terrain

wp.config.enable_backward = False  # no autodiff through the simulator: compiles faster
wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING  # no per-module load lines (hundreds of MuJoCo-Warp kernels)

# Overflow bits that mean physics was dropped; ITERATIONS/LS_ITERATIONS only say the solver hit its cap.
_FATAL_OVERFLOW = {
    "NEFC (constraint rows > njmax)": int(mjw.OverflowType.NEFC),
    "BROADPHASE": int(mjw.OverflowType.BROADPHASE),
    "NARROWPHASE (contacts > nconmax pool)": int(mjw.OverflowType.NARROWPHASE),
    "CCD": int(mjw.OverflowType.CCD),
    "HFIELD (>= 50 heightfield prisms per pair)": int(mjw.OverflowType.HFIELD),
    "EPA_HORIZON": int(mjw.OverflowType.EPA_HORIZON),
}


_FATAL_MASK = 0
for _bit in _FATAL_OVERFLOW.values():
    _FATAL_MASK |= _bit


class SimulationOverflowError(RuntimeError):
    """Raised when MuJoCo-Warp dropped contacts or constraints: the physics of those worlds is wrong."""


@dataclass
class SimCfg:
    """Physics settings (configs/tasks/*.yaml, section ``sim``)."""

    physics_dt: float = 0.005
    decimation: int = 4
    nconmax: int = 32
    njmax: int = 160
    solver_iterations: int = 10
    ls_iterations: int = 20
    ccd_iterations: int = 35  # GJK/EPA iterations of convex and heightfield collisions (MuJoCo's default)
    # Newton solver and line-search tolerances; null keeps MuJoCo's defaults (1e-8, 0.01). In a captured step the
    # solver loop runs until every world has converged or hit solver_iterations, so the slowest world sets the cost.
    tolerance: float | None = None
    ls_tolerance: float | None = None
    cone: str = "pyramidal"
    integrator: str = "implicitfast"
    impratio: float = 1.0
    use_cuda_graph: bool = True
    # A world whose step is not to be trusted is reset, gets zero reward and is counted in the env's log:
    # non-finite state, any |qvel| above max_qvel (m/s or rad/s: 3x the Go2's joint speed limit; a contact
    # blow-up launches the robot before it turns NaN), or (on_overflow: reset) a dropped contact/constraint.
    # on_overflow: raise stops the run at the next overflow check instead.
    max_qvel: float = 100.0
    on_overflow: str = "reset"
    # Contacts deeper than this (m) are dropped before the solver sees them: MuJoCo-Warp's heightfield collision
    # sometimes reports metres of penetration for a resting foot (faultloco/envs/contact_filter.py). null: off.
    max_contact_depth: float | None = None
    # Robot-sphere x heightfield contacts: "mujoco" (MuJoCo-Warp's heightfield CCD) or "spheres" (closed form,
    # one contact per face direction the sphere touches; faultloco/envs/sphere_terrain.py). Off by default: no
    # run has trained with it yet.
    terrain_contacts: str = "mujoco"
    # Contact forces count over the last contact_history physics steps of a policy step (the max of their norms),
    # as IsaacLab's ContactSensor with history_length 3 (the reference's), updated at every physics step. A
    # history longer than the policy step (decimation) counts the whole policy step.
    contact_history: int = 3
    # A watched body is in contact above this net force (N), for its air and contact timers (IsaacLab's
    # ContactSensor force_threshold) and for the env's contact flags.
    contact_force_threshold: float = 1.0
    # Policy steps between recomputes of MuJoCo's inertia-derived constants (set_const: the joint and body inverse
    # weights that scale the constraints' softness) after the resets' armature draws; 0: at startup only.
    constants_refresh_interval: int = 24
    # The first physics step of a policy step skips MuJoCo-Warp's kinematics passes (body poses, subtree COM,
    # cdof, cvel) when the refresh at the end of the last policy step computed them from the same qpos and qvel;
    # a device-side check recomputes them if either changed since (faultloco/envs/kinematics_seam.py). The
    # physics is bit-identical on CPU; tests/test_kinematics_reuse.py holds the CUDA path to the GPU's own
    # run-to-run spread. false: every mjw.step computes them. Off on CUDA without use_cuda_graph, where the
    # check would be read back to the host at every step.
    reuse_kinematics: bool = True
    batched_fields: list[str] = field(
        default_factory=lambda: [
            "geom_friction", "body_mass", "body_ipos", "body_inertia",
            "dof_damping", "dof_frictionloss", "dof_armature",
        ]
    )

    @classmethod
    def from_dict(cls, cfg: dict) -> SimCfg:
        known = set(cls.__dataclass_fields__)
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"unknown key(s) in sim config: {sorted(unknown)}; valid keys: {sorted(known)}")
        out = cls(**cfg)
        if out.terrain_contacts not in ("mujoco", "spheres"):
            raise ValueError(f"sim.terrain_contacts must be 'mujoco' or 'spheres', got {out.terrain_contacts!r}")
        if out.on_overflow not in ("reset", "raise"):
            raise ValueError(f"sim.on_overflow must be 'reset' or 'raise', got {out.on_overflow!r}")
        if not out.max_qvel > 0:
            raise ValueError(f"sim.max_qvel must be positive, got {out.max_qvel!r}")
        if out.max_contact_depth is not None and not out.max_contact_depth > 0:
            raise ValueError(f"sim.max_contact_depth must be positive or null, got {out.max_contact_depth!r}")
        if not isinstance(out.reuse_kinematics, bool):
            raise ValueError(f"sim.reuse_kinematics must be true or false, got {out.reuse_kinematics!r}")
        if not (isinstance(out.contact_history, int) and out.contact_history >= 1):
            raise ValueError(f"sim.contact_history must be a whole number of physics steps >= 1, "
                             f"got {out.contact_history!r}")
        for key in ("tolerance", "ls_tolerance"):
            value = getattr(out, key)
            if value is not None and not (isinstance(value, (int, float)) and value > 0):
                raise ValueError(f"sim.{key} must be positive or null, got {value!r}")
        if not (isinstance(out.contact_force_threshold, (int, float)) and out.contact_force_threshold >= 0):
            raise ValueError(f"sim.contact_force_threshold must be a force >= 0 (N), "
                             f"got {out.contact_force_threshold!r}")
        interval = out.constants_refresh_interval
        if not (isinstance(interval, int) and not isinstance(interval, bool) and interval >= 0):
            raise ValueError(f"sim.constants_refresh_interval must be a whole number of policy steps >= 0, "
                             f"got {interval!r}")
        return out


@dataclass
class ActuatorLayout:
    """Where each of the 12 type-major joints lives in MuJoCo."""

    qpos_adr: list[int]
    dof_adr: list[int]
    actuator_id: list[int]
    velocity_limit: list[float]


class Simulation:
    """N MuJoCo-Warp worlds stepping one policy step (``decimation`` physics steps) per ``step()``."""

    def __init__(
        self,
        mjm: mujoco.MjModel,
        num_worlds: int,
        device: str | torch.device,
        cfg: SimCfg,
        actuators: ActuatorLayout,
        contact_bodies: list[int],
        timed_bodies: Sequence[int] = (),
        terrain: Terrain | None = None,
    ) -> None:
        """``contact_bodies``: MuJoCo body ids whose net contact force is watched. ``timed_bodies``: positions in
        ``contact_bodies`` whose air and contact times are kept at every physics step (the feet). ``terrain``: the
        ground, which ``sim.terrain_contacts: spheres`` collides the robot's spheres with."""
        self.cfg = cfg
        self.num_worlds = num_worlds
        self.torch_device = torch.device(device)
        wp.config.quiet = True
        wp.init()
        self.wp_device = wp.device_from_torch(self.torch_device)
        self.decimation = cfg.decimation
        self._configure_options(mjm, cfg)
        self.mjm = mjm
        self.sphere_terrain = self._sphere_terrain(mjm, cfg, terrain)
        self.use_graph = cfg.use_cuda_graph and self.wp_device.is_cuda and wp.is_mempool_enabled(self.wp_device)

        with wp.ScopedDevice(self.wp_device):
            batch = {name: num_worlds for name in (*cfg.batched_fields, *self._PER_WORLD_CONSTANTS)}
            self.model = mjw.put_model(mjm, batch_sizes=batch)
            self.model.opt.iterations = cfg.solver_iterations
            self.model.opt.ls_iterations = cfg.ls_iterations
            self.model.opt.warn_overflow = _FATAL_MASK  # solver-iteration caps are routine; do not print them
            mjd = mujoco.MjData(mjm)
            if mjm.nkey > 0:
                mujoco.mj_resetDataKeyframe(mjm, mjd, 0)
            mujoco.mj_forward(mjm, mjd)
            self.data = mjw.put_data(
                mjm, mjd, nworld=num_worlds, nconmax=cfg.nconmax, njmax=cfg.njmax
            )
            self._make_actuator_arrays(actuators)
            self._make_contact_arrays(contact_bodies, list(timed_bodies))
            self._dropped_contacts = wp.zeros(num_worlds, dtype=int)
            if self.sphere_terrain is not None:
                self.sphere_terrain.install(self.data)
            if cfg.max_contact_depth is not None:
                contact_filter.install(self.data, cfg.max_contact_depth, self._dropped_contacts)
            # uncaptured on CUDA the skip's condition would be read back to the host at every step: no reuse there
            self._make_kinematics_reuse(cfg.reuse_kinematics and (self.use_graph or not self.wp_device.is_cuda))
        self._make_views()
        self._graphs: dict[object, object] = {}  # the captured Warp graphs: "step", "bare", ("refresh", state_only)
        self.external_capture = False  # True while an outer CUDA graph (the env's) records our launches

    # ------------------------------------------------------------------ setup
    def _sphere_terrain(self, mjm: mujoco.MjModel, cfg: SimCfg,
                        terrain: Terrain | None) -> SphereTerrainContacts | None:
        """The closed-form sphere-terrain contacts if ``cfg`` asks for them; MuJoCo's own terrain pairs are then
        switched off in ``mjm`` (before the model goes to the device)."""
        if cfg.terrain_contacts == "mujoco":
            return None
        with wp.ScopedDevice(self.wp_device):
            contacts = SphereTerrainContacts.for_terrain(mjm, terrain, self.torch_device)
        SphereTerrainContacts.disable_mujoco_pairs(mjm, contacts.terrain_geoms)
        return contacts

    @staticmethod
    def _configure_options(mjm: mujoco.MjModel, cfg: SimCfg) -> None:
        cones = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
        integrators = {
            "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
            "euler": mujoco.mjtIntegrator.mjINT_EULER,
            "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
        }
        if cfg.cone not in cones:
            raise ValueError(f"sim.cone must be one of {sorted(cones)}, got {cfg.cone!r}")
        if cfg.integrator not in integrators:
            raise ValueError(f"sim.integrator must be one of {sorted(integrators)}, got {cfg.integrator!r}")
        mjm.opt.timestep = cfg.physics_dt
        mjm.opt.cone = cones[cfg.cone]
        mjm.opt.integrator = integrators[cfg.integrator]
        mjm.opt.impratio = cfg.impratio
        mjm.opt.iterations = cfg.solver_iterations
        mjm.opt.ls_iterations = cfg.ls_iterations
        mjm.opt.ccd_iterations = cfg.ccd_iterations
        if cfg.tolerance is not None:
            mjm.opt.tolerance = cfg.tolerance
        if cfg.ls_tolerance is not None:
            mjm.opt.ls_tolerance = cfg.ls_tolerance
        # The actuator kernel clips torques itself (a locked-joint brake may exceed the motor's rating).
        mjm.actuator_ctrllimited[:] = 0

    def _make_actuator_arrays(self, layout: ActuatorLayout) -> None:
        n, j = self.num_worlds, len(layout.qpos_adr)
        self.num_joints = j
        self._qpos_adr = wp.array(layout.qpos_adr, dtype=int)
        self._dof_adr = wp.array(layout.dof_adr, dtype=int)
        self._actuator_id = wp.array(layout.actuator_id, dtype=int)
        self._velocity_limit = wp.array(layout.velocity_limit, dtype=float)
        self._target = wp.zeros((n, j), dtype=float)
        self._kp = wp.zeros((n, j), dtype=float)
        self._kd = wp.zeros((n, j), dtype=float)
        self._saturation = wp.zeros((n, j), dtype=float)
        self._effort = wp.zeros((n, j), dtype=float)
        self._delay = wp.zeros(n, dtype=int)
        self._torque_history = wp.zeros((n, MAX_DELAY + 1, j), dtype=float)
        self._torque_primed = wp.zeros((n, j), dtype=int)  # 0: the next torque fills the delay line (after a reset)
        self._applied = wp.zeros((n, j), dtype=float)

    def _make_contact_arrays(self, bodies: list[int], timed: list[int]) -> None:
        if any(not 0 <= k < len(bodies) for k in timed) or len(set(timed)) != len(timed):
            raise ValueError(f"timed_bodies must be distinct positions in contact_bodies (0..{len(bodies) - 1}), "
                             f"got {timed}")
        self.num_contact_bodies = len(bodies)
        self._contact_bodies = wp.array(bodies, dtype=int)
        self._peak_force = wp.zeros((self.num_worlds, len(bodies)), dtype=float)
        self._last_force = wp.zeros((self.num_worlds, len(bodies)), dtype=wp.vec3)
        slot = [-1] * len(bodies)
        for i, k in enumerate(timed):
            slot[k] = i
        self._timer_slot = wp.array(slot, dtype=int)
        shape = (self.num_worlds, max(len(timed), 1))  # a zero-width array would not launch; slot -1 skips it
        self._timers = {name: wp.zeros(shape, dtype=float)
                        for name in ("air_time", "contact_time", "last_air_time", "last_contact_time")}
        self._num_timed = len(timed)

    def _make_kinematics_reuse(self, enabled: bool) -> None:
        """The refresh's qpos/qvel, whether no step ran since it, and the flag the first substep's check sets."""
        self._reuse_kinematics = enabled
        if not enabled:
            return
        kinematics_seam.install()
        d = self.data
        self._qpos_at_refresh = wp.zeros_like(d.qpos)
        self._qvel_at_refresh = wp.zeros_like(d.qvel)
        self._kinematics_valid = wp.zeros(1, dtype=int)  # 1: the refresh's kinematics are in d, no step since
        self._kinematics_stale = wp.zeros(1, dtype=int)

    def _make_views(self) -> None:
        t = wp.to_torch
        d, m = self.data, self.model
        self.qpos = t(d.qpos)
        self.qvel = t(d.qvel)
        self._qvel_prev_physics_step = wp.zeros_like(d.qvel)
        # qvel before the last mjw.step of a step: written by every step before anything reads it, so resets,
        # sanitizing and the saved state leave it alone
        self.qvel_prev_physics_step = t(self._qvel_prev_physics_step)
        self.qacc_warmstart = t(d.qacc_warmstart)
        self.ctrl = t(d.ctrl)
        self.xpos = t(d.xpos)
        self.xquat = t(d.xquat)
        self.xipos = t(d.xipos)
        self.site_xpos = t(d.site_xpos)
        self.subtree_com = t(d.subtree_com)
        self.cvel = t(d.cvel)
        self.xfrc_applied = t(d.xfrc_applied)
        self.sensordata = t(d.sensordata)
        self.overflow = t(d.overflow)
        self.time = t(d.time)
        # actuator parameters (type-major joints)
        self.target = t(self._target)
        self.kp = t(self._kp)
        self.kd = t(self._kd)
        self.saturation = t(self._saturation)
        self.effort_limit = t(self._effort)
        self.delay = t(self._delay)
        self.torque_history = t(self._torque_history)
        self.torque_primed = t(self._torque_primed)
        self.applied_torque = t(self._applied)
        # contacts
        self.dropped_contacts = t(self._dropped_contacts)  # per world, since construction (contact filter)
        self.peak_contact_force = t(self._peak_force)
        self.contact_force = t(self._last_force)
        # air and contact times of the timed bodies, [N, len(timed_bodies)], advanced at every physics step
        self.contact_timers = {name: t(arr)[:, : self._num_timed] for name, arr in self._timers.items()}
        # per-world model fields (only those listed in cfg.batched_fields have a world dimension)
        self.model_fields = {name: t(getattr(m, name)) for name in self.cfg.batched_fields}

    # ------------------------------------------------------------------ stepping
    def _launch_step(self) -> None:
        m, d = self.model, self.data
        first_counted = max(0, self.decimation - self.cfg.contact_history)
        for substep in range(self.decimation):
            if substep == first_counted:
                self._peak_force.zero_()
            if substep == self.decimation - 1:  # joint accelerations are differenced over one physics step
                wp.copy(self._qvel_prev_physics_step, d.qvel)
            wp.launch(
                pd_dc_motor_kernel,
                dim=(self.num_worlds, self.num_joints),
                inputs=[
                    d.qpos, d.qvel, self._qpos_adr, self._dof_adr, self._actuator_id, self._target,
                    self._kp, self._kd, self._saturation, self._effort, self._velocity_limit, self._delay,
                    self._torque_history, self._torque_primed,
                ],
                outputs=[d.ctrl, self._applied],
            )
            if substep == 0 and self._reuse_kinematics:
                self._step_reusing_kinematics()
            else:
                mjw.step(m, d)
            wp.launch(
                contact_sensor_kernel,
                dim=(self.num_worlds, self.num_contact_bodies),
                inputs=[d.cfrc_ext, d.xfrc_applied, self._contact_bodies, self._timer_slot,
                        self.cfg.contact_force_threshold, self.cfg.physics_dt],
                outputs=[self._peak_force, self._last_force, *self._timers.values()],
            )

    def _step_reusing_kinematics(self) -> None:
        """One mjw.step whose kinematics passes run only if qpos/qvel changed since the last refresh."""
        m, d = self.model, self.data
        self._kinematics_stale.zero_()
        wp.launch(
            kinematics_seam.kinematics_stale_kernel,
            dim=(self.num_worlds, max(m.nq, m.nv)),
            inputs=[self._kinematics_valid, d.qpos, self._qpos_at_refresh, d.qvel, self._qvel_at_refresh],
            outputs=[self._kinematics_stale],
        )
        with kinematics_seam.reusing(d, self._kinematics_stale):
            mjw.step(m, d)
        self._kinematics_valid.zero_()

    def _launch_refresh(self) -> None:
        """Body and site poses and velocities from the current qpos/qvel (mjw.step leaves them one substep old)."""
        m, d = self.model, self.data
        mjw.kinematics(m, d)
        mjw.com_pos(m, d)
        mjw.com_vel(m, d)
        if self._reuse_kinematics:  # the next step's first substep may skip recomputing them
            wp.copy(self._qpos_at_refresh, d.qpos)
            wp.copy(self._qvel_at_refresh, d.qvel)
            self._kinematics_valid.fill_(1)

    def _invalidate_kinematics(self) -> None:
        if self._reuse_kinematics:
            self._kinematics_valid.zero_()

    def _capture(self, fn):
        """Run ``fn`` once, then record it into a Warp graph without running it again. The run is the calling
        step's work (and compiles and loads every kernel outside the capture), so the caller must not also launch
        the new graph: replaying it after this run doubled the first physics step of every process."""
        fn()
        gc_was_enabled = gc.isenabled()
        gc.disable()  # a GC finalizer during capture corrupts the graph (mjlab #821)
        try:
            with wp.ScopedCapture(device=self.wp_device) as capture:
                fn()
        finally:
            if gc_was_enabled:
                gc.enable()
        return capture.graph

    def _run_graphed(self, key: object, launch, capture=None) -> None:  # noqa: ANN001
        """``launch``'s work once: replayed from its Warp graph, or, the first time on CUDA, run and recorded
        (``capture``, default :meth:`_capture`); uncaptured without ``use_graph`` and inside the env's own capture."""
        if self.external_capture:
            launch()
            return
        with wp.ScopedDevice(self.wp_device):
            if key in self._graphs:
                wp.capture_launch(self._graphs[key])
            elif self.use_graph:
                self._graphs[key] = (capture or self._capture)(launch)
            else:
                launch()

    def step(self) -> None:
        """Advance every world by one policy step (``decimation`` physics steps)."""
        self._run_graphed("step", self._launch_step, self._capture_step)

    def _capture_step(self, launch):  # noqa: ANN001, ANN202
        try:
            return self._capture(launch)
        except Exception as err:
            if not self._reuse_kinematics:
                raise
            raise RuntimeError(
                f"capturing the physics step failed ({type(err).__name__}: {err}); sim.reuse_kinematics puts a "
                "conditional node (wp.capture_if, CUDA 12.4+) in it: retry with task.sim.reuse_kinematics=false"
            ) from err

    def _launch_bare(self) -> None:
        for _ in range(self.decimation):
            mjw.step(self.model, self.data)

    def bare_physics_step(self) -> None:
        """Only ``decimation`` x ``mjw.step`` (captured on GPU): the physics ceiling benchmarks compare against."""
        self._run_graphed("bare", self._launch_bare)

    def synchronize(self) -> None:
        wp.synchronize_device(self.wp_device)

    @torch.compiler.disable  # MuJoCo-Warp launches: torch.compile of the env step runs them as they are
    def refresh(self, state_only: bool = False) -> None:
        """Recompute kinematics so that xpos/site_xpos/cvel match qpos/qvel (after a step and after resets).
        ``state_only``: only what the env's state reads, without the geom poses and composite inertias
        (:mod:`faultloco.envs.state_kinematics`): for a pass that a full refresh follows before the next step."""
        self._run_graphed(("refresh", state_only), self._launch_state_refresh if state_only else self._launch_refresh)

    def _launch_state_refresh(self) -> None:
        state_kinematics(self.model, self.data)

    def set_constants(self) -> None:
        """Recompute mass-dependent constants after body masses / COMs changed (domain randomization)."""
        with wp.ScopedDevice(self.wp_device):
            mjw.set_const(self.model, self.data)
            self._invalidate_kinematics()  # it ran kinematics at qpos0 (and restored them): recompute to be safe

    def refresh_inertia_constants(self) -> None:
        """Recompute the constants that follow the armature (set_const's INERT0 group) for every world. About 300
        launches, eager (allocating, so not captured): run it every so many steps, not at every one. The state is
        as before: the next step recomputes everything it reads from qpos and qvel."""
        with wp.ScopedDevice(self.wp_device):
            mjw.set_const(self.model, self.data, groups=mjw.SetConstGroup.INERT0)
            self._invalidate_kinematics()

    # ------------------------------------------------------------------ state for exact resume
    # Everything a step reads that an earlier step wrote: the solver's warm start, the actuator's delay line and
    # gains, the per-world model fields (randomized at startup and at resets). Kinematics is recomputed.
    _STATE = ("qpos", "qvel", "qacc_warmstart", "ctrl", "time", "xfrc_applied", "sensordata", "overflow", "target",
              "kp", "kd", "saturation", "effort_limit", "delay", "torque_history", "torque_primed", "applied_torque",
              "dropped_contacts", "peak_contact_force", "contact_force")

    # set_const's outputs, as they were: between refreshes they lag the resets' armature draws, so recomputing them
    # at a resume would change the physics
    _CONSTANTS = ("body_subtreemass", "body_invweight0", "dof_invweight0", "tendon_invweight0", "actuator_acc0")
    # the constants the constraint kernels read, one row per world: with one shared row, set_const writes world 0's
    # (its masses and armature) for every world
    _PER_WORLD_CONSTANTS = ("body_invweight0", "dof_invweight0")

    def _state_tensors(self) -> dict[str, torch.Tensor]:
        tensors = {name: getattr(self, name) for name in self._STATE}
        tensors.update({f"model/{k}": v for k, v in self.model_fields.items()})
        tensors.update({f"const/{k}": wp.to_torch(getattr(self.model, k)) for k in self._CONSTANTS
                        if getattr(self.model, k, None) is not None})
        return tensors

    def get_state(self) -> dict[str, torch.Tensor]:
        """Copies of the per-world buffers, model fields and derived constants that carry over between steps."""
        return {name: t.clone() for name, t in self._state_tensors().items()}

    def set_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore get_state() output in place (a captured graph keeps these buffers), then the kinematics."""
        own = self._state_tensors()
        if "torque_primed" not in state:  # saved before the first-push fill: every line was full
            state = {**state, "torque_primed": torch.ones_like(self.torque_primed)}
        if set(state) != set(own):
            raise ValueError(f"simulation state keys differ: missing {sorted(set(own) - set(state))}, "
                             f"unknown {sorted(set(state) - set(own))}")
        shared = {f"const/{k}" for k in self._PER_WORLD_CONSTANTS}
        stale = False
        for key, value in state.items():
            if key in shared and value.shape[0] == 1 < own[key].shape[0]:
                stale = True  # saved before these constants had a row per world: recomputed below
                continue
            if own[key].shape != value.shape:
                raise ValueError(f"simulation state {key!r} has shape {tuple(value.shape)}, "
                                 f"the simulation {tuple(own[key].shape)}")
            own[key].copy_(value.to(own[key].device))
        if stale:
            self.set_constants()
        self.refresh()

    # ------------------------------------------------------------------ resets and checks
    def reset_worlds(self, mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Put the masked worlds in the given state; the others stay bit-identical. No host sync."""
        m = mask.unsqueeze(-1)
        masked_assign(self.qpos, m, qpos)
        masked_assign(self.qvel, m, qvel)
        self.qacc_warmstart.masked_fill_(m, 0.0)
        self.ctrl.masked_fill_(m, 0.0)
        self.torque_history.masked_fill_(mask.view(-1, 1, 1), 0.0)
        self.torque_primed.masked_fill_(m, 0)
        self.applied_torque.masked_fill_(m, 0.0)
        # sensors are computed inside mjw.step: a reset world reads 0 (free fall) until its next physics step
        self.sensordata.masked_fill_(m, 0.0)

    def sanitize_worlds(self, mask: torch.Tensor, qpos: torch.Tensor) -> None:
        """Replace every per-world buffer that a non-finite step may have poisoned (state, sensors, forces)."""
        m = mask.unsqueeze(-1)
        masked_assign(self.qpos, m, qpos)
        for t in (self.qvel, self.qacc_warmstart, self.ctrl, self.sensordata, self.applied_torque,
                  self.peak_contact_force):
            t.masked_fill_(m, 0.0)
        self.contact_force.masked_fill_(mask.view(-1, 1, 1), 0.0)
        self.torque_history.masked_fill_(mask.view(-1, 1, 1), 0.0)
        self.torque_primed.masked_fill_(m, 0)

    def nonfinite_worlds(self) -> torch.Tensor:
        """Bool [N]: worlds whose state is NaN/inf (they must be reset, never left to poison the batch)."""
        return ~(torch.isfinite(self.qpos).all(-1) & torch.isfinite(self.qvel).all(-1))

    def runaway_worlds(self) -> torch.Tensor:
        """Bool [N]: finite worlds with some |qvel| > cfg.max_qvel (a blow-up in progress)."""
        return (self.qvel.abs() > self.cfg.max_qvel).any(-1)

    def overflowed_worlds(self) -> torch.Tensor:
        """Bool [N]: worlds that dropped contacts/constraints since their flags were last cleared."""
        return (self.overflow & _FATAL_MASK) != 0

    def clear_overflow(self, mask: torch.Tensor) -> None:
        """Clear the overflow flags of the masked worlds (they are being reset). No host sync."""
        self.overflow.masked_fill_(mask, 0)

    def check_overflow(self) -> None:
        """Raise if any world overflowed a contact/constraint buffer since the last check (one host sync).

        The env calls it only with ``on_overflow: raise``; with ``reset`` it resets such worlds every step.
        """
        flags = self.overflow.clone()
        self.overflow.zero_()
        bad = (flags & _FATAL_MASK) != 0
        if bool(bad.any()):
            worlds = torch.nonzero(bad).flatten()[:8].tolist()
            bits = int(np.bitwise_or.reduce(flags[bad].cpu().numpy()))
            names = [name for name, bit in _FATAL_OVERFLOW.items() if bits & bit]
            raise SimulationOverflowError(
                f"MuJoCo-Warp overflow in {int(bad.sum())} world(s) (first: {worlds}): {', '.join(names)}. "
                f"Contacts or constraints were dropped; raise sim.nconmax (now {self.cfg.nconmax}) or "
                f"sim.njmax (now {self.cfg.njmax}), or coarsen the heightfield."
            )
