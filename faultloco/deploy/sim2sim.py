"""MuJoCo sim-to-sim: an exported ONNX policy drives one Go2 in MuJoCo's C engine (docs/sim2sim.md).

    faultloco-play --backend mujoco --onnx policy.onnx [--duration 10] [--sim-dt 0.002]
        [--faults "0:no_fail,3:LF,7:no_fail"] [--commands "0:0.3,0,0;5:0,0,0.3"] [--command-script s.yaml]
        [--keyboard] [--video out.mp4] [--out metrics.json] [--expert-override auto|label|K] [--seed S]

Loop (policy at 50 Hz, every policy_dt / sim_dt physics steps): observations from MuJoCo state -> ONNX ->
clip +-3 -> EMA 0.8 (with the previous clipped action) -> q* = default + 0.5 a (type-major; ctrl written
leg-major through the actuator ids) -> each physics step: PD + DC-motor clip (+ optional delay), failed
joints' torque x 0 -> mj_step. Same numbers as training, finer physics step (0.002 s vs 0.005 s).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen rendering; only effective before mujoco loads

import mujoco
import numpy as np

from faultloco.deploy.actuator import PDDCMotor
from faultloco.deploy.metrics import FALL_HEIGHT, Recorder
from faultloco.deploy.obs import FLAT_POLICY_DIM, ObservationBuilder, base_lin_vel_b
from faultloco.deploy.policy import OnnxPolicy
from faultloco.deploy.schedule import CommandSchedule, FaultSchedule, load_script, parse_commands, parse_faults
from faultloco.deploy.world import World, build_world
from faultloco.envs.faults import get_pattern, resolve_fault_set
from faultloco.envs.robot import DEFAULT_JOINT_POS_TYPE_MAJOR

__all__ = ["main", "build_parser", "Deployment", "run"]

KEY_FAULTS = ("no_fail", "LF", "RF", "LH", "RH", "LH+RH", "LF+RF", "LF_calf", "LH_calf")  # keys 1..9


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="faultloco-play --backend mujoco", description=__doc__.split("\n\n")[0])
    p.add_argument("--backend", default="mujoco", choices=["mujoco"], help=argparse.SUPPRESS)
    p.add_argument("--onnx", required=True, help="exported policy (faultloco-export / runner.export_policy_to_onnx)")
    p.add_argument("--task", default=None, help="task config for the numbers (default: go2_flat, go2_rough if P=385)")
    p.add_argument("--duration", type=float, default=None,
                   help="sim seconds (default 10; with --keyboard default 0 = until the viewer closes)")
    p.add_argument("--sim-dt", type=float, default=0.002)
    p.add_argument("--faults", default="0:no_fail", help='fault schedule "T:PATTERN,..." (faults.get_pattern names)')
    p.add_argument("--commands", default="0:0.3,0,0", help='command schedule "T:VX,VY,WZ;..." (body frame)')
    p.add_argument("--command-script", default=None, help="YAML {commands: [{t, cmd}], faults: [{t, pattern}]}")
    p.add_argument("--keyboard", action="store_true",
                   help="interactive viewer: arrows vx/vy, q/e yaw, space stop, 1-9 faults")
    p.add_argument("--video", default=None, help="MP4 path (offscreen, tracking camera)")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--out", default=None, help="metrics JSON path")
    p.add_argument("--expert-override", default="auto",
                   help="auto (classifier routes) | label (scheduled fault's expert) | K")
    p.add_argument("--terrain", default="plane", choices=["plane", "rough"])
    p.add_argument("--tile", default="0,0", help="rough terrain: spawn tile ROW,COL")
    p.add_argument("--kp", type=float, default=None, help="PD gain (default: task robot.kp)")
    p.add_argument("--kd", type=float, default=None, help="PD damping (default: task robot.kd)")
    p.add_argument("--delay-s", type=float, default=0.0, help="actuator torque delay (s, rounded to sim steps)")
    p.add_argument("--fault-classes", default=None, help="names of the policy's fault classes, comma-separated")
    p.add_argument("--yaw", type=float, default=0.0, help="initial base yaw (rad)")
    p.add_argument("--seed", type=int, default=0, help="seeds numpy (nothing in the loop is random by default)")
    return p


class Deployment:
    """One robot, one policy: ``reset()`` then ``step()`` per policy step; records metrics as it goes."""

    def __init__(self, world: World, policy: OnnxPolicy, task_cfg: dict, sim_dt: float, kp: float, kd: float,
                 delay_steps: int, faults: FaultSchedule, commands: CommandSchedule, override: str,
                 class_names: list[str]) -> None:
        self.world, self.policy = world, policy
        sim = task_cfg.get("sim", {})
        self.policy_dt = float(sim.get("physics_dt", 0.005)) * int(sim.get("decimation", 4))
        self.decimation = int(round(self.policy_dt / sim_dt))
        if abs(self.decimation * sim_dt - self.policy_dt) > 1e-9:
            raise ValueError(f"sim dt {sim_dt} does not divide the policy step {self.policy_dt}")
        act = task_cfg.get("actions", {})
        self.clip, self.alpha, self.scale = float(act.get("clip", 3.0)), float(act.get("ema_alpha", 0.8)), float(
            act.get("scale", 0.5))
        self.motor = PDDCMotor(kp, kd, delay_steps)
        rough = policy.proprio_dim > FLAT_POLICY_DIM
        point = task_cfg.get("env", {}).get("base_velocity_point", "com")
        self.obs = ObservationBuilder(world.model, world.index, height_scan=rough, height_fn=world.height_at,
                                      velocity_point=point)
        # MLP baseline: its input ends with the one-hot of the (oracle) fault expert, as in training
        self.onehot_dim = policy.policy_dim - policy.proprio_dim
        if self.obs.policy_dim != policy.proprio_dim or self.onehot_dim < 0 or (
            policy.estimator_dim and self.obs.estimator_dim != policy.estimator_dim
        ):
            raise ValueError(f"policy expects inputs ({policy.policy_dim}, {policy.estimator_dim}); this deployment "
                             f"builds ({self.obs.policy_dim} + {max(self.onehot_dim, 0)} one-hot, "
                             f"{self.obs.estimator_dim})")
        self.faults, self.commands, self.override = faults, commands, override
        self.recorder = Recorder(class_names, self.policy_dt)
        self.default = DEFAULT_JOINT_POS_TYPE_MAJOR.numpy().astype(np.float64)
        ix = world.index
        self._contact_bodies = set(int(b) for b in np.concatenate(([ix.base_body_id], ix.hip_body_ids)))
        self.key_fault: str | None = None  # keyboard overrides
        self.key_command: np.ndarray | None = None
        self.frame_hook = None  # called after every physics step (video)

    def reset(self, yaw: float = 0.0) -> None:
        self.world.reset(yaw)
        self.motor.reset()
        self.obs.reset()
        self.last_action = np.zeros(12)
        self.steps = 0

    @property
    def t(self) -> float:
        return self.steps * self.policy_dt

    def fault_now(self) -> str:
        return self.key_fault or self.faults.at(self.t)

    def command_now(self) -> np.ndarray:
        return self.key_command if self.key_command is not None else np.array(self.commands.at(self.t))

    def _override(self, fault: str) -> int:
        if self.override == "auto":
            return -1
        if self.override == "label":
            return get_pattern(fault).expert
        return int(self.override)

    def process_actions(self, raw: np.ndarray) -> np.ndarray:
        """Training's action path: clip, EMA with the previous clipped action, scale around the default pose."""
        clipped = np.clip(raw, -self.clip, self.clip)
        filtered = self.alpha * clipped + (1.0 - self.alpha) * self.last_action
        self.last_action = clipped
        return self.default + self.scale * filtered

    def step(self) -> None:
        w, ix, d = self.world, self.world.index, self.world.data
        fault, cmd = self.fault_now(), self.command_now()
        self.motor.set_failed(np.array(get_pattern(fault).mask))
        pol, est = self.obs.compute(d, cmd, self.last_action)
        self.last_obs = (pol, est)  # what the policy saw this step (tests compare it with training's)
        if self.onehot_dim:
            onehot = np.zeros(self.onehot_dim)
            onehot[min(get_pattern(fault).expert, self.onehot_dim - 1)] = 1.0
            out = self.policy(np.concatenate([pol, onehot]))
        else:
            out = self.policy(pol, est, self._override(fault))
        lin_vel = base_lin_vel_b(w.model, d, ix, self.obs.velocity_point)
        ang_z = float(d.qvel[ix.free_qvel_adr + 5])
        target = self.process_actions(out.actions)
        fallen = False
        for _ in range(self.decimation):
            tau = self.motor(target, d.qpos[ix.qpos_adr], d.qvel[ix.qvel_adr])
            d.ctrl[ix.actuator_ids] = tau
            mujoco.mj_step(w.model, d)
            fallen |= self._bad_contact()
            if self.frame_hook is not None:
                self.frame_hook(d)
        base = d.qpos[ix.free_qpos_adr : ix.free_qpos_adr + 3]
        fallen |= base[2] - float(w.height_at(base[:2])) < FALL_HEIGHT
        self.recorder.add(self.t, cmd, lin_vel, ang_z, base[2] - float(w.height_at(base[:2])), fault, fallen,
                          out.expert, out.fault_logits, out.base_lin_vel)
        self.steps += 1

    def _bad_contact(self) -> bool:
        """Base or hip touching anything (the training terminations' body set)."""
        d, m = self.world.data, self.world.model
        if d.ncon == 0:
            return False
        bodies = m.geom_bodyid[d.contact.geom[: d.ncon]].ravel()
        return bool(self._contact_bodies.intersection(bodies.tolist()))


class VideoWriter:
    """Offscreen frames at ``fps`` of sim time from a camera tracking the base, into an MP4."""

    def __init__(self, path: str, world: World, fps: int, width: int, height: int) -> None:
        import imageio

        _ensure_offscreen_gl()
        self.renderer = mujoco.Renderer(world.model, height=height, width=width)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self.cam.trackbodyid = world.index.base_body_id
        self.cam.distance, self.cam.azimuth, self.cam.elevation = 1.6, 135.0, -20.0
        self.writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=16)
        self.dt, self.next_t, self.frames = 1.0 / fps, 0.0, 0

    def __call__(self, data: mujoco.MjData) -> None:
        if data.time + 1e-9 >= self.next_t:
            self.renderer.update_scene(data, camera=self.cam)
            self.writer.append_data(self.renderer.render())
            self.frames += 1
            self.next_t += self.dt

    def close(self) -> None:
        self.writer.close()
        self.renderer.close()


def _ensure_offscreen_gl() -> None:
    """Use EGL when no display is present even if mujoco was imported before MUJOCO_GL could be set."""
    from mujoco.rendering.classic import gl_context

    if os.environ.get("DISPLAY") or os.environ.get("MUJOCO_GL", "").lower() in ("osmesa",):
        return
    if getattr(gl_context, "GLContext", None) is None or "egl" not in gl_context.GLContext.__module__:
        from mujoco.egl import GLContext

        gl_context.GLContext = GLContext


def _class_names(arg: str | None, policy: OnnxPolicy, task_cfg: dict) -> list[str]:
    """Fault class names: CLI, ONNX metadata ``fault_class_names``, else the task's fault set if sizes agree."""
    if arg:
        return [s.strip() for s in arg.split(",") if s.strip()]
    meta = policy.metadata.get("fault_class_names")
    if isinstance(meta, list):
        return [str(x) for x in meta]
    entries = resolve_fault_set(task_cfg.get("faults", {}).get("set", "paper"))
    names = [e["pattern"] for e in entries]
    if len(names) == policy.num_fault_classes:
        return names
    return [f"class_{k}" for k in range(policy.num_fault_classes)]


def _schedules(args) -> tuple[FaultSchedule, CommandSchedule]:
    faults, commands = parse_faults(args.faults), parse_commands(args.commands)
    if args.command_script:
        script_cmds, script_faults = load_script(args.command_script)
        commands = script_cmds or commands
        faults = script_faults or faults
    return faults, commands


def run(args: argparse.Namespace) -> dict:
    """Run one deployment episode; writes the video / JSON asked for and returns the metrics dict."""
    from faultloco.envs import make_task_cfg

    np.random.seed(args.seed)
    if args.duration is None:
        args.duration = 0.0 if args.keyboard else 10.0
    policy = OnnxPolicy(args.onnx)
    task = args.task or policy.metadata.get("task") or (
        "go2_rough" if policy.proprio_dim > FLAT_POLICY_DIM else "go2_flat"
    )
    task_cfg = make_task_cfg(task)
    tile = tuple(int(v) for v in args.tile.split(","))
    world = build_world(task_cfg, args.sim_dt, args.terrain, tile)
    robot = task_cfg.get("robot", {})
    kp = args.kp if args.kp is not None else float(robot.get("kp", 20.0))
    kd = args.kd if args.kd is not None else float(robot.get("kd", 1.5))
    delay_steps = int(round(args.delay_s / args.sim_dt))
    faults, commands = _schedules(args)
    names = _class_names(args.fault_classes, policy, task_cfg)
    dep = Deployment(world, policy, task_cfg, args.sim_dt, kp, kd, delay_steps, faults, commands,
                     args.expert_override, names)
    dep.reset(args.yaw)
    video = VideoWriter(args.video, world, args.fps, args.width, args.height) if args.video else None
    dep.frame_hook = video
    n_steps = int(round(args.duration / dep.policy_dt))
    wall = time.perf_counter()
    try:
        if args.keyboard:
            _run_keyboard(dep, n_steps)
        else:
            for _ in range(n_steps):
                dep.step()
    finally:
        if video is not None:
            video.close()
    wall = time.perf_counter() - wall
    duration = dep.steps * dep.policy_dt
    result = {
        "config": {
            "onnx": os.path.abspath(args.onnx), "task": task, "terrain": args.terrain, "sim_dt": args.sim_dt,
            "policy_dt": dep.policy_dt, "decimation": dep.decimation, "duration": duration, "kp": kp, "kd": kd,
            "delay_steps": delay_steps, "expert_override": args.expert_override, "fault_classes": names,
            "fault_schedule": [{"t": t, "pattern": p} for t, p in faults.events],
            "command_schedule": [{"t": t, "cmd": list(c)} for t, c in commands.events],
            "policy_dim": policy.policy_dim, "estimator_dim": policy.estimator_dim, "seed": args.seed,
        },
        "summary": {**dep.recorder.summary(faults.events, duration), "wall_time_s": wall,
                    "video_frames": video.frames if video else 0},
        "series": dep.recorder.rows,
    }
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)) or ".", exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(result, f)
    return result


def _run_keyboard(dep: Deployment, n_steps: int) -> None:
    """Interactive: the passive viewer's key callback edits the command / fault; real-time pacing."""
    import mujoco.viewer

    cmd = np.array(dep.commands.at(0.0), dtype=float)
    dep.key_command = cmd
    steps = {265: (0, 0.1), 264: (0, -0.1), 263: (1, 0.1), 262: (1, -0.1), ord("Q"): (2, 0.1), ord("E"): (2, -0.1)}

    def on_key(key: int) -> None:
        if key in steps:
            i, dv = steps[key]
            cmd[i] = round(cmd[i] + dv, 3)
        elif key == ord(" "):
            cmd[:] = 0.0
        elif ord("1") <= key <= ord("9"):
            dep.key_fault = KEY_FAULTS[key - ord("1")]
        print(f"command {cmd.tolist()}  fault {dep.fault_now()}", flush=True)

    w = dep.world
    with mujoco.viewer.launch_passive(w.model, w.data, key_callback=on_key) as viewer:
        while viewer.is_running() and (n_steps <= 0 or dep.steps < n_steps):
            start = time.perf_counter()
            with viewer.lock():
                dep.step()
            viewer.sync()
            time.sleep(max(0.0, dep.policy_dt - (time.perf_counter() - start)))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    result = run(args)
    s = result["summary"]
    print(f"sim-to-sim: {s['num_steps']} policy steps, falls {s['falls']}, "
          f"RMS lin-vel error {s['rms_lin_vel_error']:.3f} m/s, video frames {s['video_frames']}"
          + (f", metrics -> {args.out}" if args.out else ""))
    for e in s["fault_events"]:
        print(f"  t={e['t']:.2f}s {e['from']} -> {e['to']}: detection delay {e['detection_delay_s']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
