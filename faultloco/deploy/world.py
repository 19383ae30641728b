"""The sim-to-sim scene: the training MJCF (robots/go2/go2.xml) + a plane or the faultloco terrain, compiled for
MuJoCo's C engine at the deployment time step, and the training spawn (home pose, base 0.35 m above ground).
"""

from __future__ import annotations

from dataclasses import dataclass
import mujoco
import numpy as np
import torch

from faultloco.envs.robot import DEFAULT_JOINT_POS_TYPE_MAJOR, RobotIndex, load_go2_spec
from faultloco.envs.terrain import Terrain, TerrainCfg

__all__ = ["World", "build_world"]


@dataclass
class World:
    model: mujoco.MjModel
    data: mujoco.MjData
    index: RobotIndex
    terrain: Terrain
    spawn_xy: np.ndarray
    init_height: float

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Terrain height under world points xy [..., 2] (0 for a plane), float64."""
        if self.terrain.kind == "plane":
            return np.zeros(np.shape(xy)[:-1])
        return self.terrain.height_at(torch.as_tensor(np.asarray(xy, dtype=np.float64))).numpy()

    def reset(self, yaw: float = 0.0) -> None:
        """Home joint pose, base ``init_height`` above the ground at the spawn point, at rest (as training)."""
        m, d, ix = self.model, self.data, self.index
        mujoco.mj_resetData(m, d)
        a = ix.free_qpos_adr
        d.qpos[a : a + 2] = self.spawn_xy
        d.qpos[a + 2] = float(self.height_at(self.spawn_xy)) + self.init_height
        d.qpos[a + 3 : a + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        d.qpos[ix.qpos_adr] = DEFAULT_JOINT_POS_TYPE_MAJOR.numpy()
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)


def _decorate(spec: mujoco.MjSpec, grounds: list[mujoco.MjsGeom]) -> None:
    """Visual only (no physics change): a checker floor to see the robot move, a light, a brighter headlight."""
    tex = spec.add_texture(name="s2s_grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                           rgb1=[0.32, 0.36, 0.42], rgb2=[0.22, 0.25, 0.3])
    mat = spec.add_material(name="s2s_grid", texrepeat=[1, 1], texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    for ground in grounds:  # one geom, or one per heightfield block
        ground.material = mat.name
        ground.rgba = [1, 1, 1, 1]
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                             diffuse=[0.6, 0.6, 0.6], castshadow=False)  # shadows are slow in software GL
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]


def build_world(task_cfg: dict, sim_dt: float, terrain: str = "plane", tile: tuple[int, int] = (0, 0)) -> World:
    """Compile the scene. ``terrain``: ``plane`` or ``rough`` (the task's heightfield config; spawn on ``tile``)."""
    tcfg = dict(task_cfg.get("terrain", {}))
    if terrain == "plane":
        tcfg = {"kind": "plane"}
    elif terrain == "rough":
        if tcfg.get("kind") != "heightfield":
            from faultloco.envs import make_task_cfg

            tcfg = dict(make_task_cfg("go2_rough")["terrain"])
    else:
        raise ValueError(f"terrain must be 'plane' or 'rough', got {terrain!r}")
    tcfg.setdefault("seed", int(task_cfg.get("env", {}).get("seed", 42)))
    ter = Terrain(TerrainCfg.from_dict(tcfg))
    spec = load_go2_spec()
    ter.add_to_spec(spec)
    _decorate(spec, ter.geoms)
    model = spec.compile()
    sim = task_cfg.get("sim", {})
    model.opt.timestep = float(sim_dt)
    model.opt.iterations = int(sim.get("solver_iterations", model.opt.iterations))
    model.opt.ls_iterations = int(sim.get("ls_iterations", model.opt.ls_iterations))
    model.actuator_ctrllimited[:] = 0  # the actuator model clips torques itself (as in training)
    if terrain == "plane":
        spawn = np.zeros(2)
    else:
        r, c = tile
        spawn = ter.tile_origins[r, c, :2].astype(np.float64)
    init_height = float(task_cfg.get("env", {}).get("init_height", 0.35))
    world = World(model, mujoco.MjData(model), RobotIndex.from_model(model), ter, spawn, init_height)
    world.reset()
    return world

