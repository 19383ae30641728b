"""FaultLocoEnv: the Go2 fault-locomotion task as an rsl-rl ``VecEnv`` on MuJoCo-Warp.

One policy step (docs/architecture.md):

    actions -> noise, clip, EMA, scale -> joint targets (locked joints: their brake targets)
      -> captured graph: decimation x (actuator kernel; mjw.step; contact peaks), the first mjw.step reusing
         the last full refresh's kinematics where qpos/qvel are unchanged (sim.reuse_kinematics)
      -> untrusted worlds flagged (non-finite, |qvel| > sim.max_qvel, overflowed) -> state-only kinematics refresh
      -> StepState (contacts, timers, terrain heights)
      -> fault onsets -> terminations -> rewards -> reset done worlds (curriculum, faults,
         randomization, commands) -> command schedule -> pushes -> full kinematics refresh
      -> observation groups (TensorDict)

Everything per step is batched torch or Warp on the env's device, with no host sync; the only sync is the
overflow check every ``env.overflow_check_interval`` steps with ``sim.on_overflow: raise``.
"""

from __future__ import annotations

import math
import warnings

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from faultloco.config import check_keys
from faultloco.envs import robot as go2
from faultloco.envs.commands import CommandManager
from faultloco.envs.contacts import FootTimers
from faultloco.envs.curriculum import TerrainCurriculum
from faultloco.envs.faults import FaultManager
from faultloco.envs.inplace import masked_assign
from faultloco.envs.math import quat_rotate, quat_rotate_inverse, yaw_of
from faultloco.envs.observations import ObservationManager, foot_scan_points, pose_scan_points
from faultloco.envs.packed_log import PackedLog
from faultloco.envs.randomization import DomainRandomizer
from faultloco.envs.rewards import RewardManager
from faultloco.envs.saved_state import load_tensor_state, tensor_state
from faultloco.envs.sim import ActuatorLayout, SimCfg, Simulation
from faultloco.envs.state import StepState
from faultloco.envs.step_random import StepRandom
from faultloco.envs.terminations import time_out
from faultloco.envs.terminations import TerminationManager
from faultloco.envs.terrain import Terrain, TerrainCfg

ENV_KEYS = {"episode_length_s", "overflow_check_interval", "seed", "init_height", "spawn_xy_range", "cuda_graph",
            "compile_rewards", "compile_step", "base_velocity_point"}
ROBOT_KEYS = {"kp", "kd"}
ACTION_KEYS = {"clip", "ema_alpha", "scale"}
TOP_KEYS = {
    "sim", "terrain", "env", "robot", "actions", "observations", "rewards", "faults", "commands",
    "terminations", "randomization", "curriculum", "name",
}


def _quat_from_yaw(yaw: torch.Tensor) -> torch.Tensor:
    half = 0.5 * yaw
    z = torch.zeros_like(yaw)
    return torch.stack((torch.cos(half), z, z, torch.sin(half)), dim=-1)


class FaultLocoEnv(VecEnv):
    """N Go2 robots on one terrain, each with its own fault, commands and randomized physics."""

    def __init__(self, cfg: dict, num_envs: int, device: str | torch.device = "cpu") -> None:
        if not isinstance(num_envs, int) or num_envs <= 0:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        check_keys(cfg, TOP_KEYS, "task config")
        self.cfg = cfg
        self.num_envs = num_envs
        self.device = torch.device(device)
        if self.device.type == "cuda" and self.device.index is None:
            self.device = torch.device("cuda", torch.cuda.current_device())
        env_cfg = dict(cfg.get("env", {}))
        check_keys(env_cfg, ENV_KEYS, "task config section 'env'")
        self.num_actions = 12
        self.sim_cfg = SimCfg.from_dict(cfg.get("sim", {}))
        self.step_dt = self.sim_cfg.physics_dt * self.sim_cfg.decimation
        self.max_episode_length = int(round(env_cfg.get("episode_length_s", 20.0) / self.step_dt))
        self.overflow_check_interval = int(env_cfg.get("overflow_check_interval", 100))
        self.init_height = float(env_cfg.get("init_height", 0.35))
        self.spawn_xy_range = float(env_cfg.get("spawn_xy_range", 0.0))
        point = env_cfg.get("base_velocity_point", "com")
        if point not in ("com", "origin"):
            raise ValueError(f"env.base_velocity_point must be 'com' or 'origin', got {point!r}")
        self._velocity_at_com = point == "com"
        seed = int(env_cfg.get("seed", 42))
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)

        self._build_world(cfg, seed)
        self._build_managers(cfg)
        self._allocate_buffers()
        self.common_step_counter = 0
        self._use_env_graph = self.device.type == "cuda" and bool(env_cfg.get("cuda_graph", True))
        self._graph = None
        self._graph_log: PackedLog | None = None  # the captured step's log, copied out once per step
        self._eager_steps = 0
        self._setup_step_compile(env_cfg.get("compile_step", "auto"))
        self._reset_all()

    # ------------------------------------------------------------------ construction
    def _build_world(self, cfg: dict, seed: int) -> None:
        terrain_cfg = dict(cfg.get("terrain", {"kind": "plane"}))
        terrain_cfg.setdefault("seed", seed)
        self.terrain = Terrain(TerrainCfg.from_dict(terrain_cfg))
        spec = go2.load_go2_spec()
        self.terrain.add_to_spec(spec)
        mjm = spec.compile()
        self.index = go2.RobotIndex.from_model(mjm)
        ix = self.index
        layout = ActuatorLayout(
            qpos_adr=ix.qpos_adr.tolist(),
            dof_adr=ix.qvel_adr.tolist(),
            actuator_id=ix.actuator_ids.tolist(),
            velocity_limit=go2.VELOCITY_LIMITS_TYPE_MAJOR.tolist(),
        )
        # Contact bodies watched by the contact-sensor kernel: base, hips, thighs, calves (the 13 of StepState), then
        # the feet, whose air and contact times it keeps at every physics step.
        self._contact_bodies = ix.body_contact_ids.tolist() + ix.foot_body_ids.tolist()
        n_body = len(ix.body_contact_ids)
        self._body_slots, self._foot_slots = slice(0, n_body), slice(n_body, len(self._contact_bodies))
        self.sim = Simulation(mjm, self.num_envs, self.device, self.sim_cfg, layout, self._contact_bodies,
                              timed_bodies=range(n_body, len(self._contact_bodies)), terrain=self.terrain)
        # device-side index tensors, built once (indexing with numpy arrays would copy them every step)
        as_idx = lambda a: torch.as_tensor(a, dtype=torch.long, device=self.device)  # noqa: E731
        self._i_qpos, self._i_qvel = as_idx(ix.qpos_adr), as_idx(ix.qvel_adr)
        self._i_foot_sites, self._i_foot_bodies = as_idx(ix.foot_site_ids), as_idx(ix.foot_body_ids)
        self._i_hips, self._i_thighs = as_idx(ix.hip_body_ids), as_idx(ix.thigh_body_ids)
        self._base = int(ix.base_body_id)
        self._base_com_b = self.sim.model_fields["body_ipos"][:, self._base]  # a view: follows the randomized COM
        self.mjm = mjm
        self.terrain.to(self.device)

    def _build_managers(self, cfg: dict) -> None:
        self.random = StepRandom(self.generator, self.device)  # every manager draws through it (step_random.py)
        n, dev, g = self.num_envs, self.device, self.random
        robot_cfg = dict(cfg.get("robot", {}))
        check_keys(robot_cfg, ROBOT_KEYS, "task config section 'robot'")
        self.kp_nominal = float(robot_cfg.get("kp", 20.0))
        self.kd_nominal = float(robot_cfg.get("kd", 1.5))
        act_cfg = dict(cfg.get("actions", {}))
        check_keys(act_cfg, ACTION_KEYS, "task config section 'actions'")
        self.action_clip = float(act_cfg.get("clip", 3.0))
        self.ema_alpha = float(act_cfg.get("ema_alpha", 0.8))
        self.action_scale = float(act_cfg.get("scale", 0.5))

        self.faults = FaultManager(
            cfg.get("faults", {}), n, dev, g, step_dt=self.step_dt,
            default_joint_pos=go2.DEFAULT_JOINT_POS_TYPE_MAJOR,
        )
        self.num_experts = self.faults.num_experts
        self.num_fault_classes = self.faults.num_fault_classes
        self.commands = CommandManager(cfg.get("commands", {}), n, dev, g)
        self.terminations = TerminationManager(cfg.get("terminations", {}))
        self.curriculum = TerrainCurriculum(
            cfg.get("curriculum", {}), n, self.terrain.num_rows, self.terrain.num_cols, dev, g,
            tile_size=self.terrain.tile_size,
        )
        self.curriculum.bind_fault_classes(self.faults.class_names)
        self.observations = ObservationManager(cfg.get("observations", {}), n, dev, self.num_experts, generator=g)
        self.rewards = RewardManager(
            cfg.get("rewards", {}), n, dev, self.step_dt, episode_length_s=self.max_episode_length * self.step_dt,
            **self._reward_compile_args(cfg.get("env", {}).get("compile_rewards", "auto")),
        )
        self.randomizer = DomainRandomizer(cfg.get("randomization", {}), n, dev, g, self._nominal_parameters())
        # set_const's constants follow the armature the resets draw, every so many steps (a refresh is about 300
        # launches over all worlds, so not at every step); a world runs at most that long on its previous ones
        self._constants_refresh_interval = (self.sim_cfg.constants_refresh_interval
                                            if self.randomizer.redrawn_at_reset("joint_armature") else 0)
        self._pose_points = pose_scan_points().to(dev)
        self._scan_points = self.observations.height_scan_points() if self.observations.height_scan_dim else (
            torch.zeros(0, 2, device=dev)
        )
        self._foot_points = foot_scan_points().to(dev)
        # one terrain lookup (Terrain.sample_around) for all three grids, each point an offset rotated by the base
        # yaw from an anchor: the feet's grids foot by foot (anchors 0..3), then the pose scan and the height scan
        # around the base (anchor 4); without the height scan it is the prefix up to the pose scan
        n_feet, base_points = len(self._i_foot_sites), torch.cat((self._pose_points, self._scan_points))
        self._lookup_offsets = torch.cat((self._foot_points.repeat(n_feet, 1), base_points))
        per_anchor = torch.tensor([len(self._foot_points)] * n_feet + [len(base_points)])
        self._lookup_anchor = torch.arange(n_feet + 1).repeat_interleave(per_anchor).to(dev, torch.int32)
        self._lookup_feet_end = n_feet * len(self._foot_points)  # the feet's points, then the pose scan's
        self._lookup_pose_end = self._lookup_feet_end + len(self._pose_points)  # then the height scan's
        # the spawn height through the same kernel: one point per env, at its anchor (about 30 torch ops less)
        self._spawn_offset = torch.zeros(1, 2, device=dev)
        self._spawn_anchor = torch.zeros(1, dtype=torch.int32, device=dev)
        self._spawn_yaw = torch.zeros(n, device=dev)

    def _setup_step_compile(self, setting) -> None:
        """env.compile_step: true, false or auto (the default: on when the env step is captured on CUDA).

        torch.compile fuses the torch work before and after the physics into fewer, larger kernels between its
        graph breaks (each Warp launch), where the eager step launches about 500: in a captured step every kernel is
        a graph node of a few µs however little it does. The random draws would break the graph too, so the
        compiled phases take them ahead (``step_random.py``). Outside a CUDA graph the compiled step would run its
        guards at every step, so auto leaves it eager there. The first step runs eagerly and records the draws;
        the second is the compile; under auto a compile that fails restores the state from before that step, warns
        and goes on eagerly."""
        if setting not in (True, False, "auto"):
            raise ValueError(f"env.compile_step must be true, false or auto, got {setting!r}")
        self.step_compiled = setting is True or (setting == "auto" and self._use_env_graph)
        """Whether the torch work of the step runs through torch.compile (False again after a fallback)."""
        self._compile_fallback = setting == "auto"
        self._compile_untried = self.step_compiled  # the first compiled step keeps a way back
        self._compiled_pre = torch.compile(self._pre_physics, dynamic=False) if self.step_compiled else None
        self._compiled_post = torch.compile(self._post_physics, dynamic=False) if self.step_compiled else None

    def _run_pre_physics(self, actions: torch.Tensor) -> None:
        self._run_phase("pre", self._pre_physics, self._compiled_pre, actions)

    def _run_post_physics(self) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        return self._run_phase("post", self._post_physics, self._compiled_post)

    def _run_phase(self, phase: str, eager, compiled, *args):  # noqa: ANN001, ANN202
        """The phase eagerly, or compiled with its random draws taken ahead (the first time eagerly, recording
        them: faultloco/envs/step_random.py)."""
        if not self.step_compiled:
            return eager(*args)
        if phase not in self.random.tapes:
            with self.random.recording(phase):
                return eager(*args)
        with self.random.ahead(phase):
            return compiled(*args)

    def _eager_step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """One step outside the env graph (compiled or not); the first compiled one may fall back (compile_step)."""
        saved = None
        if self._compile_untried and {"pre", "post"} <= self.random.tapes.keys():  # the first step only records
            self._compile_untried = False
            if self._compile_fallback:
                saved = (self.get_state(), self.get_sim_state())
        try:
            self._run_pre_physics(actions)
            self.sim.step()
            return self._run_post_physics()
        except Exception as e:  # noqa: BLE001 - any compiler failure: the eager step is the same function
            if saved is None:
                raise
            warnings.warn(f"torch.compile of the env step failed ({type(e).__name__}: {e}); stepping eagerly "
                          f"(set env.compile_step=false to skip the attempt)", stacklevel=3)
            self.set_state(saved[0])
            self.set_sim_state(saved[1])
            self.step_compiled = False
            return self._eager_step(actions)

    def _reward_compile_args(self, setting) -> dict:
        """env.compile_rewards: true (compile, and raise if it fails), false, or auto (the default: compile on
        CUDA, where the fused terms save about 0.3 ms of each captured step; eager, with a warning, if the
        compile fails; never on CPU, where it would only add the compile)."""
        if setting not in (True, False, "auto"):
            raise ValueError(f"env.compile_rewards must be true, false or auto, got {setting!r}")
        if setting == "auto":
            return {"compile_terms": self.device.type == "cuda", "compile_fallback": True}
        return {"compile_terms": setting, "compile_fallback": False}

    def _nominal_parameters(self) -> dict:
        """Nominal values the randomizer scales: masses of the 13 massive bodies, base COM, joint physics."""
        f, ix = self.sim.model_fields, self.index
        self._i_massive = torch.as_tensor(ix.body_contact_ids, dtype=torch.long, device=self.device)
        self._i_dofs = torch.as_tensor(ix.qvel_adr, dtype=torch.long, device=self.device)
        self._nominal_inertia = f["body_inertia"][0, self._i_massive].clone()
        return {
            "body_mass": f["body_mass"][0, self._i_massive].clone(),
            "base_body_index": 0,
            "base_com": f["body_ipos"][0, self._base].clone(),
            "joint_frictionloss": f["dof_frictionloss"][0, self._i_dofs].clone(),
            "joint_damping": f["dof_damping"][0, self._i_dofs].clone(),
            "joint_armature": f["dof_armature"][0, self._i_dofs].clone(),
        }

    def _allocate_buffers(self) -> None:
        n, dev = self.num_envs, self.device
        self.default_joint_pos = go2.DEFAULT_JOINT_POS_TYPE_MAJOR.to(dev)
        self.saturation_nominal = go2.TORQUE_LIMITS_TYPE_MAJOR.to(dev)
        self.episode_length = torch.zeros(n, dtype=torch.long, device=dev)
        # this step's actions, the last step's and the one's before, as views of one buffer: a step shifts it with one
        # copy (three chained copies between buffers are what inductor miscompiled, docs/benchmarks.md)
        self._action_history = torch.zeros(n, 3, 12, device=dev)
        self.actions, self.prev_actions, self.prev_prev_actions = self._action_history.unbind(1)
        self.kp_scale = torch.ones(n, 12, device=dev)
        self.kd_scale = torch.ones(n, 12, device=dev)
        self.spawn_xy = torch.zeros(n, 2, device=dev)
        self.ext_force_b = torch.zeros(n, 3, device=dev)
        self.ext_torque_b = torch.zeros(n, 3, device=dev)
        self.feet = FootTimers(self.sim.contact_timers)
        self.nonfinite_count = torch.zeros((), dtype=torch.long, device=dev)
        self.runaway_count = torch.zeros((), dtype=torch.long, device=dev)
        self.overflow_count = torch.zeros((), dtype=torch.long, device=dev)
        self._reset_overflow = self.sim_cfg.on_overflow == "reset"
        self._gravity_w = torch.tensor([0.0, 0.0, -1.0], device=dev).expand(n, 3)
        self.extras: dict = {"log": {}}
        ix = self.index
        self._qpos_home = torch.tensor(self.mjm.qpos0, dtype=torch.float32, device=dev)
        self._qpos_home[ix.qpos_adr.tolist()] = self.default_joint_pos
        self.state = StepState.zeros(n, dev, height_scan_dim=self._scan_points.shape[0], dt=self.step_dt)

    # ------------------------------------------------------------------ VecEnv API
    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.episode_length.copy_(value.to(self.device, torch.long))

    def get_observations(self) -> TensorDict:
        return self._obs

    def reset(self, env_ids: torch.Tensor | None = None) -> TensorDict:
        """Reset the given envs (all if None) and return fresh observations; rsl-rl never calls this."""
        mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        if env_ids is not None:
            mask = torch.zeros_like(mask)
            mask[torch.as_tensor(env_ids, device=self.device)] = True
        self._graph, self._graph_log, self._eager_steps = None, None, 0  # eager code rebinds buffers the graph holds
        self.extras = {"log": {}}
        self._reset_envs(mask, None)
        self.sim.refresh()
        self._update_state(advance_timers=False)
        self._obs = self.observations.compute(self.state)
        return self._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """One policy step for every env; done envs are reset and their obs are post-reset obs.

        On CUDA, after two eager warm-up steps, the torch work before and after the physics is captured into two
        CUDA graphs and replayed around MuJoCo-Warp's own physics graph (which keeps its conditional solver loop).
        The graphs write into static buffers, so every output is a copy: rsl-rl keeps a reference to the
        observations it acted on (``PPO.act``) and copies them into its storage only after the next ``step``,
        which would otherwise have overwritten them with the next observations.
        """
        if self._graph is not None:
            self._actions_in.copy_(actions)
            self._graph[0].replay()
            self.sim.step()
            self._graph[1].replay()
            obs, rewards, dones, extras = self._graph_out
            obs, rewards, dones = obs.clone(), rewards.clone(), dones.clone()
            extras = {"time_outs": extras["time_outs"].clone(), "log": self._graph_log.unpack()}
        else:
            obs, rewards, dones, extras = self._eager_step(actions.to(self.device))
            self._eager_steps += 1
            if self._use_env_graph and self._eager_steps >= 2:
                self._capture_step()
        self.common_step_counter += 1
        if self._constants_refresh_interval and self.common_step_counter % self._constants_refresh_interval == 0:
            self.sim.refresh_inertia_constants()  # the resets since the last refresh drew new armatures
        # on_overflow: reset handles overflowed worlds inside the step; only "raise" needs this host sync
        if (not self._reset_overflow and self.overflow_check_interval > 0
                and self.common_step_counter % self.overflow_check_interval == 0):
            self.sim.check_overflow()
        return obs, rewards, dones, extras

    def _pre_physics(self, actions: torch.Tensor) -> None:
        self._apply_actions(actions)
        self._apply_external_wrench()

    def _post_physics(self) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Everything after the physics as pure device work (no host sync, no per-step Python state)."""
        self.extras = {"log": {}}
        nonfinite = self.sim.nonfinite_worlds()
        runaway = self.sim.runaway_worlds() & ~nonfinite
        overflowed = self.sim.overflowed_worlds() if self._reset_overflow else torch.zeros_like(nonfinite)
        untrusted = nonfinite | runaway | overflowed
        self._sanitize(nonfinite)
        self.sim.refresh(state_only=True)  # for the rewards; the refresh after the resets is the full one
        self.episode_length += 1
        self._update_state(advance_timers=True, height_scan=False)
        self.faults.step(self.episode_length, self.state.joint_pos)  # onsets reach the actuator in _reset_envs
        self.curriculum.advance_paths(self.commands.command, self.step_dt)  # the command this step followed

        terminated, term_log = self.terminations.compute(self.state)
        terminated = terminated | untrusted
        time_outs = time_out(self.episode_length, self.max_episode_length)
        dones = terminated | time_outs
        rewards = self.rewards.compute(self.state)
        rewards = torch.where(untrusted, torch.zeros_like(rewards), rewards)

        self._reset_envs(dones, term_log, time_out=time_outs & ~terminated)
        # the schedule advances after the rewards, which judge the command the policy acted on (reference.md §1)
        self.commands.update(self.episode_length)
        if self._reset_overflow:
            self.sim.clear_overflow(overflowed)
        self.nonfinite_count += nonfinite.sum()
        self.runaway_count += runaway.sum()
        self.overflow_count += overflowed.sum()
        log = self.extras["log"]
        log["Sim/nonfinite_resets_total"] = self.nonfinite_count.float()
        log["Sim/runaway_resets_total"] = self.runaway_count.float()
        log["Sim/overflow_resets_total"] = self.overflow_count.float()
        log["Sim/dropped_deep_contacts_total"] = self.sim.dropped_contacts.sum().float()
        self._apply_pushes()
        self.sim.refresh()
        self._update_state(advance_timers=False)
        self._obs = self.observations.compute(self.state)
        self.extras["time_outs"] = time_outs & ~terminated
        return self._obs, rewards, dones.long(), self.extras

    def _capture(self, fn):
        """Record ``fn`` (torch ops and any MuJoCo-Warp kernels it launches) into a CUDA graph; nothing runs."""
        import warp as wp

        graph = torch.cuda.CUDAGraph()
        graph.register_generator_state(self.generator)
        wp.synchronize_device(self.sim.wp_device)  # nothing of Warp's own stream may be pending
        torch.cuda.synchronize(self.device)
        stream = torch.cuda.Stream(self.device)
        wp_stream = wp.stream_from_torch(stream)
        self.sim.external_capture = True
        try:
            with torch.cuda.graph(graph, stream=stream, capture_error_mode="thread_local"):
                wp.capture_begin(stream=wp_stream, external=True)
                try:
                    with wp.ScopedStream(wp_stream, sync_enter=False, sync_exit=False):
                        out = fn()
                finally:
                    wp_graph = wp.capture_end(stream=wp_stream)
        finally:
            self.sim.external_capture = False
        self._wp_graphs.append(wp_graph)  # keeps Warp's temporaries of the graph alive
        return graph, out

    def _capture_step(self) -> None:
        self._actions_in = torch.zeros(self.num_envs, self.num_actions, device=self.device)
        self._wp_graphs = []
        pre, _ = self._capture(lambda: self._run_pre_physics(self._actions_in))

        def post_physics():
            out = self._run_post_physics()
            return out, PackedLog(out[3]["log"])  # stacked inside the graph, so a step copies it out once

        post, (out, self._graph_log) = self._capture(post_physics)
        self._graph, self._graph_out = (pre, post), out

    # ------------------------------------------------------------------ actions and actuators
    def _apply_actions(self, raw: torch.Tensor) -> None:
        noisy = self.randomizer.action_noise(raw)
        clipped = noisy.clamp(-self.action_clip, self.action_clip)
        filtered = self.ema_alpha * clipped + (1.0 - self.ema_alpha) * self.actions
        self._action_history.copy_(torch.stack((clipped, self.actions, self.prev_actions), dim=1))
        target = self.default_joint_pos + self.action_scale * filtered
        f = self.faults
        torch.where(f.lock_mask, f.lock_pos, target, out=self.sim.target)

    def _write_actuator_gains(self) -> None:
        """Randomized gains x fault multipliers into the actuator kernel's arrays (see FaultManager.apply_actuator)."""
        kp = self.kp_nominal * self.kp_scale
        kd = self.kd_nominal * self.kd_scale
        limit = self.saturation_nominal.expand_as(kp)
        kp, kd, _, limit = self.faults.apply_actuator(kp, kd, self.sim.target, limit)
        self.sim.kp.copy_(kp)
        self.sim.kd.copy_(kd)
        self.sim.saturation.copy_(limit)
        self.sim.effort_limit.copy_(limit)

    def _apply_randomization(self, mask: torch.Tensor, startup: bool) -> None:
        """Write the randomizer's per-env values into the model (masses/COM/friction only at startup)."""
        v = self.randomizer.values(include_startup=startup)
        f, m = self.sim.model_fields, mask.unsqueeze(-1)
        if startup:
            ix = self.index
            friction = f["geom_friction"]
            robot_geoms = torch.as_tensor(ix.collision_geom_ids, device=self.device)
            feet = torch.as_tensor(ix.foot_geom_ids, device=self.device)
            if self.randomizer.enabled("friction"):
                friction[:, robot_geoms, 0] = v["body_friction"].unsqueeze(-1)
                friction[:, feet, 0] = v["foot_friction"]
            f["body_mass"][:, self._i_massive] = v["body_mass"]
            f["body_inertia"][:, self._i_massive] = self._nominal_inertia * v["body_inertia_scale"].unsqueeze(-1)
            f["body_ipos"][:, self._base] = v["base_com"]
        for name in ("frictionloss", "damping", "armature"):
            field = f[f"dof_{name}"]
            field[:, self._i_dofs] = torch.where(m, v[f"joint_{name}"], field[:, self._i_dofs])
        masked_assign(self.kp_scale, m, v["kp_scale"])
        masked_assign(self.kd_scale, m, v["kd_scale"])
        masked_assign(self.sim.delay, mask, v["torque_delay"].to(self.sim.delay.dtype))
        masked_assign(self.ext_force_b, m, v["ext_force_b"])
        masked_assign(self.ext_torque_b, m, v["ext_torque_b"])

    def _apply_external_wrench(self) -> None:
        """The episode's constant base-frame wrench, rotated into the world frame for xfrc_applied."""
        quat = self.sim.qpos[:, 3:7, None].transpose(1, 2)  # [N,1,4]: force and torque in one rotation
        wrench_b = torch.stack((self.ext_force_b, self.ext_torque_b), dim=1)  # [N,2,3]
        self.sim.xfrc_applied[:, self._base] = quat_rotate(quat, wrench_b).flatten(1)

    # ------------------------------------------------------------------ state
    def _update_state(self, advance_timers: bool, height_scan: bool = True) -> None:
        """Refresh ``self.state`` from the simulation. ``height_scan=False`` leaves ``height_scan_h`` as it is:
        only observations read it, and they are computed after the post-reset pass, so the pass before the
        rewards skips 169 of its 221 terrain lookups per robot (4 feet x 9, the pose scan 16, the height scan 169)."""
        s, sim, ix = self.state, self.sim, self.index
        qpos, qvel = sim.qpos, sim.qvel
        quat = qpos[:, 3:7]
        s.base_pos_w = qpos[:, 0:3]
        s.base_quat_w = quat
        # base velocity and gravity into the base frame in one rotation
        lin_vel_b, s.projected_gravity_b = quat_rotate_inverse(
            quat[:, None], torch.stack((qvel[:, 0:3], self._gravity_w), dim=1)).unbind(1)
        s.base_ang_vel_b = qvel[:, 3:6]
        if self._velocity_at_com:  # IsaacLab's root_lin_vel_b is the base COM's: the free joint's origin + w x com
            lin_vel_b = lin_vel_b + torch.cross(s.base_ang_vel_b, self._base_com_b, dim=-1)
        s.base_lin_vel_b = lin_vel_b
        s.imu_lin_acc_b = sim.sensordata[:, ix.imu_acc_adr : ix.imu_acc_adr + 3]
        s.joint_pos = qpos[:, self._i_qpos]
        joint_vel = qvel[:, self._i_qvel]
        if advance_timers:  # over the last physics step, as IsaacLab differences joint velocities
            s.joint_acc = (joint_vel - sim.qvel_prev_physics_step[:, self._i_qvel]) / self.sim_cfg.physics_dt
        s.joint_vel = joint_vel
        s.joint_torque = sim.applied_torque
        s.default_joint_pos = self.default_joint_pos
        s.actions, s.prev_actions, s.prev_prev_actions = self.actions, self.prev_actions, self.prev_prev_actions
        s.commands = self.commands.command
        s.should_move = self.commands.should_move

        foot_pos = sim.site_xpos[:, self._i_foot_sites]
        s.foot_pos_w = foot_pos
        s.foot_vel_w = self._point_velocity(self._i_foot_bodies, foot_pos)
        peak, threshold = sim.peak_contact_force, self.sim_cfg.contact_force_threshold
        s.foot_contact = peak[:, self._foot_slots] > threshold
        s.foot_force_w = sim.contact_force[:, self._foot_slots]
        s.body_contact = peak[:, self._body_slots] > threshold
        if advance_timers:
            self.feet.update(s.foot_contact, foot_pos[..., 2])
        s.foot_air_time, s.foot_contact_time = self.feet.air_time, self.feet.contact_time
        s.last_air_time, s.last_contact_time = self.feet.last_air_time, self.feet.last_contact_time
        s.foot_swing_peak_z = self.feet.swing_peak_z
        s.hip_pos_w = sim.xpos[:, self._i_hips]
        s.thigh_pos_w = sim.xpos[:, self._i_thighs]
        s.com_pos_w = sim.subtree_com[:, self._base]
        # one terrain lookup (one kernel) for the feet, the pose scan and the height scan
        s.base_yaw = yaw_of(quat)
        feet_end, pose_end = self._lookup_feet_end, self._lookup_pose_end
        n_points = self._lookup_offsets.shape[0] if height_scan else pose_end
        anchors = torch.cat((foot_pos[..., :2], s.base_pos_w[:, None, :2]), dim=1)  # [N, 5, 2]: feet, then base
        heights = self.terrain.sample_around(anchors, s.base_yaw, self._lookup_offsets[:n_points],
                                             self._lookup_anchor[:n_points])
        s.foot_terrain_h = heights[:, :feet_end].unflatten(1, (foot_pos.shape[1], -1)).mean(-1)
        s.pose_scan_h = heights[:, feet_end:pose_end]
        if height_scan:
            s.height_scan_h = heights[:, pose_end:]

        f = self.faults
        s.joint_health, s.leg_ok, s.num_legs_down = f.joint_health, f.leg_ok, f.num_legs_down
        s.expert, s.fault_class = f.expert, f.fault_class
        s.kp_scale = self.kp_scale * f.kp_mult
        s.kd_scale = self.kd_scale * f.kd_mult
        s.episode_length = self.episode_length

    def _point_velocity(self, bodies: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """World velocity of points fixed to bodies, from MuJoCo's com-based cvel (rot:lin at the root's COM)."""
        cvel = self.sim.cvel[:, bodies]
        root_com = self.sim.subtree_com[:, self._base].unsqueeze(1)
        return cvel[..., 3:6] + torch.cross(cvel[..., 0:3], points - root_com, dim=-1)

    # ------------------------------------------------------------------ resets
    def _reset_all(self) -> None:
        everyone = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._apply_randomization(everyone, startup=True)
        self.faults.reset(everyone)
        self.curriculum.reset_levels(everyone, self.faults.episode_expert, self.faults.pattern)
        self._reset_envs(everyone, None, first=True)
        self.sim.set_constants()  # from every world's masses, COM and first armature draw
        self.sim.refresh()
        self._update_state(advance_timers=False)
        self._obs = self.observations.compute(self.state)

    def _reset_envs(
        self, mask: torch.Tensor, term_log: dict | None, first: bool = False, time_out: torch.Tensor | None = None
    ) -> None:
        """Reset the masked envs in place (no host sync; unmasked envs are untouched). ``time_out``: which ending
        episodes timed out rather than terminated (the tracking curriculum reads it); None, for a reset asked
        from outside (``reset``), counts as a time-out, since nothing failed."""
        log = self.extras["log"]
        if term_log is not None:
            log.update(self.rewards.reset(mask))
            log.update(self.terminations.log(term_log, mask))
        if not first:
            # terrain level from the distance walked in the ending episode, capped by the next episode's fault
            distance = torch.linalg.norm(self.state.base_pos_w[:, :2] - self.spawn_xy, dim=-1)
            speed = torch.linalg.norm(self.commands.command[:, :2], dim=-1)
            self.faults.reset(mask)
            self.curriculum.update(mask, distance, speed, self.max_episode_length * self.step_dt,
                                   self.faults.episode_expert, self.faults.pattern,
                                   time_out=torch.ones_like(mask) if time_out is None else time_out)
        log["Curriculum/terrain_level"] = self.curriculum.mean_level
        origin = self.terrain.tile_origins_t[self.curriculum.levels, self.curriculum.cols]
        offset = self.random.rand(self.num_envs, 2) * 2 - 1
        xy = origin[:, :2] + offset * self.spawn_xy_range
        ground = self.terrain.sample_around(xy[:, None], self._spawn_yaw, self._spawn_offset, self._spawn_anchor)[:, 0]
        yaw = (self.random.rand(self.num_envs) * 2 - 1) * math.pi
        qpos = self._qpos_home.expand(self.num_envs, -1).clone()
        qpos[:, 0:2] = xy
        qpos[:, 2] = ground + self.init_height
        qpos[:, 3:7] = _quat_from_yaw(yaw)
        self.sim.reset_worlds(mask, qpos, torch.zeros_like(self.sim.qvel))
        masked_assign(self.spawn_xy, mask.unsqueeze(-1), xy)
        self.curriculum.start_paths(mask, yaw)

        self._action_history.masked_fill_(mask.view(-1, 1, 1), 0.0)
        self.episode_length.masked_fill_(mask, 0)
        self.feet.reset(mask, qpos[:, 2:3].expand(-1, 4) - self.init_height)
        self.randomizer.redraw_reset(mask)
        self._apply_randomization(mask, startup=False)
        self._write_actuator_gains()  # every env: new episodes' gains and this step's fault onsets
        self.commands.reset(mask)
        self.observations.reset(mask)

    def _sanitize(self, nonfinite: torch.Tensor) -> None:
        """Put worlds that went non-finite back at the home pose so they cannot poison shared reductions."""
        self.sim.sanitize_worlds(nonfinite, self._qpos_home.expand_as(self.sim.qpos))

    def _apply_pushes(self) -> None:
        """Add the due pushes' world-frame velocity change to the root. MuJoCo's free joint keeps its linear
        velocity in the world frame but its angular velocity in the body frame, so the angular part is rotated."""
        due, delta = self.randomizer.push_due(self.step_dt)
        delta = torch.where(due.unsqueeze(-1), delta, torch.zeros_like(delta))
        ang_b = quat_rotate_inverse(self.sim.qpos[:, 3:7], delta[:, 3:6])
        self.sim.qvel[:, 0:6] += torch.cat((delta[:, 0:3], ang_b), dim=1)

    # ------------------------------------------------------------------ fault tables for models and evaluation
    @property
    def fault_class_names(self) -> list[str]:
        return list(self.faults.class_names)

    @property
    def fault_class_experts(self) -> list[int]:
        return self.faults.class_experts.tolist()

    @property
    def fault_class_failed_joints(self) -> list[list[int]]:
        """Per fault class, the type-major joints it disables."""
        return [torch.nonzero(m).flatten().tolist() for m in self.faults.class_masks.cpu()]

    # ------------------------------------------------------------------ state for resume
    _BUFFERS = ("episode_length", "actions", "prev_actions", "prev_prev_actions", "kp_scale",
                "kd_scale", "spawn_xy", "ext_force_b", "ext_torque_b", "nonfinite_count", "runaway_count",
                "overflow_count")

    def get_state(self) -> dict:
        """The task's state (faults, commands, curriculum, generator): small, kept in every checkpoint."""
        return {
            "faults": self.faults.get_state(),
            "commands": self.commands.get_state(),
            "curriculum": self.curriculum.get_state(),
            "generator": self.generator.get_state(),
            "common_step_counter": self.common_step_counter,
        }

    def set_state(self, state: dict) -> None:
        """Restore get_state() output."""
        self.faults.set_state(state["faults"])
        self.commands.set_state(state["commands"])
        self.curriculum.set_state(state["curriculum"])
        self.generator.set_state(state["generator"].cpu())  # a checkpoint loaded with map_location=cuda moves it
        self.common_step_counter = int(state["common_step_counter"])

    def get_sim_state(self) -> dict:
        """The rest of what the next step depends on: the simulation, the env's buffers, every other manager and the
        last observations (about 12 kB per env). With get_state() a run steps on as if never stopped."""
        return {
            "sim": self.sim.get_state(),
            "buffers": tensor_state(self, self._BUFFERS),
            "feet": self.feet.get_state(),
            "randomizer": self.randomizer.get_state(),
            "observations": self.observations.get_state(),
            "rewards": self.rewards.get_state(),
            "obs": {k: v.clone() for k, v in self._obs.items()},
        }

    def set_sim_state(self, state: dict) -> None:
        """Restore get_sim_state() output (after set_state() of the same moment)."""
        saved = state["obs"]
        if set(saved) != set(self._obs.keys()):
            raise ValueError(f"saved observation groups {sorted(saved)} differ from the env's "
                             f"{sorted(self._obs.keys())}")
        self.sim.set_state(state["sim"])
        load_tensor_state(self, self._BUFFERS, state["buffers"])
        self.feet.set_state(state["feet"])
        self.randomizer.set_state(state["randomizer"])
        self.observations.set_state(state["observations"])
        self.rewards.set_state(state["rewards"])
        self._update_state(advance_timers=False)
        for key, value in saved.items():
            self._obs[key].copy_(value.to(self.device))

    def close(self) -> None:
        pass

