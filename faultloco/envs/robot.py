"""The Go2 model: loading ``robots/go2/go2.xml`` and the index bookkeeping every other module needs.

Joint orders (docs/architecture.md):

- **type-major** (observations, actions, every ``[N, 12]`` tensor):
  ``FL_hip, FR_hip, RL_hip, RR_hip, FL_thigh, ..., RR_thigh, FL_calf, ..., RR_calf``;
- **leg-major** (MuJoCo's qpos / qvel / ctrl order and the XML): ``FL hip, thigh, calf, FR ..., RL ..., RR ...``.

Type-major index ``k = type * 4 + leg``; leg-major index ``i = leg * 3 + type``.
``x_tm = x_lm[..., TYPE_MAJOR_FROM_LEG_MAJOR]`` and ``x_lm = x_tm[..., LEG_MAJOR_FROM_TYPE_MAJOR]``.

The index constants are CPU ``torch.long`` tensors (usable on numpy arrays too); move them with
``.to(device)`` once if you index device tensors in a hot loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import torch

from faultloco.paths import GO2_XML, require

__all__ = [
    "LEGS",
    "JOINT_TYPES",
    "JOINT_NAMES_LEG_MAJOR",
    "JOINT_NAMES_TYPE_MAJOR",
    "ACTUATOR_NAMES_TYPE_MAJOR",
    "TYPE_MAJOR_FROM_LEG_MAJOR",
    "LEG_MAJOR_FROM_TYPE_MAJOR",
    "DEFAULT_JOINT_POS_PER_TYPE",
    "DEFAULT_JOINT_POS_TYPE_MAJOR",
    "TORQUE_LIMIT_PER_TYPE",
    "VELOCITY_LIMIT_PER_TYPE",
    "TORQUE_LIMITS_TYPE_MAJOR",
    "VELOCITY_LIMITS_TYPE_MAJOR",
    "FOOT_RADIUS",
    "HOME_KEYFRAME",
    "load_go2_spec",
    "RobotIndex",
]

LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
JOINT_TYPES: tuple[str, ...] = ("hip", "thigh", "calf")
NUM_LEGS = len(LEGS)
NUM_JOINTS = NUM_LEGS * len(JOINT_TYPES)

JOINT_NAMES_LEG_MAJOR: tuple[str, ...] = tuple(f"{leg}_{t}_joint" for leg in LEGS for t in JOINT_TYPES)
JOINT_NAMES_TYPE_MAJOR: tuple[str, ...] = tuple(f"{leg}_{t}_joint" for t in JOINT_TYPES for leg in LEGS)
ACTUATOR_NAMES_TYPE_MAJOR: tuple[str, ...] = tuple(f"{leg}_{t}" for t in JOINT_TYPES for leg in LEGS)

# type-major k = t*4 + l  <->  leg-major i = l*3 + t
TYPE_MAJOR_FROM_LEG_MAJOR: torch.Tensor = torch.tensor(
    [(k % NUM_LEGS) * len(JOINT_TYPES) + k // NUM_LEGS for k in range(NUM_JOINTS)], dtype=torch.long
)
LEG_MAJOR_FROM_TYPE_MAJOR: torch.Tensor = torch.tensor(
    [(i % len(JOINT_TYPES)) * NUM_LEGS + i // len(JOINT_TYPES) for i in range(NUM_JOINTS)], dtype=torch.long
)

DEFAULT_JOINT_POS_PER_TYPE = {"hip": 0.0, "thigh": 0.9, "calf": -1.8}
TORQUE_LIMIT_PER_TYPE = {"hip": 23.7, "thigh": 23.7, "calf": 45.43}  # N*m (go2.md §4.1, reference.md §1)
VELOCITY_LIMIT_PER_TYPE = {"hip": 30.1, "thigh": 30.1, "calf": 15.7}  # rad/s (DC-motor v_max)


def _per_type(values: dict[str, float]) -> torch.Tensor:
    return torch.tensor([values[t] for t in JOINT_TYPES for _ in LEGS], dtype=torch.float32)


DEFAULT_JOINT_POS_TYPE_MAJOR: torch.Tensor = _per_type(DEFAULT_JOINT_POS_PER_TYPE)
TORQUE_LIMITS_TYPE_MAJOR: torch.Tensor = _per_type(TORQUE_LIMIT_PER_TYPE)
VELOCITY_LIMITS_TYPE_MAJOR: torch.Tensor = _per_type(VELOCITY_LIMIT_PER_TYPE)

FOOT_RADIUS = 0.0175
HOME_KEYFRAME = "home"


def load_go2_spec(path: str | Path | None = None) -> mujoco.MjSpec:
    """Parse the Go2 MJCF (default ``robots/go2/go2.xml``) into an editable :class:`mujoco.MjSpec`.

    The spec has no floor: add the ground with :meth:`faultloco.envs.terrain.Terrain.add_to_spec`.
    """
    xml = require(GO2_XML if path is None else path, "Go2 MJCF")
    return mujoco.MjSpec.from_file(str(xml))


def _id(m: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    if i < 0:
        raise KeyError(f"Go2 model has no {obj.name.removeprefix('mjOBJ_').lower()} named {name!r}")
    return int(i)


def _ids(m: mujoco.MjModel, obj: mujoco.mjtObj, names) -> np.ndarray:
    return np.array([_id(m, obj, n) for n in names], dtype=np.int64)


@dataclass(frozen=True)
class RobotIndex:
    """Indices into a compiled Go2 ``MjModel`` (one robot per world; ids are valid in MuJoCo-Warp too).

    Per-joint arrays are type-major ``[12]``; per-leg arrays are ``[4]`` in leg order FL, FR, RL, RR.
    """

    joint_ids: np.ndarray  # [12] hinge joint ids, type-major
    qpos_adr: np.ndarray  # [12] qpos addresses, type-major
    qvel_adr: np.ndarray  # [12] qvel (dof) addresses, type-major
    actuator_ids: np.ndarray  # [12] actuator ids, type-major (actuator_ids[k] drives joint_ids[k])
    free_joint_id: int
    free_qpos_adr: int  # base position qpos[a:a+3], quaternion (w,x,y,z) qpos[a+3:a+7]
    free_qvel_adr: int  # linear velocity (world) qvel[a:a+3], angular velocity (local) qvel[a+3:a+6]
    base_body_id: int
    hip_body_ids: np.ndarray  # [4]
    thigh_body_ids: np.ndarray  # [4]
    calf_body_ids: np.ndarray  # [4]
    foot_body_ids: np.ndarray  # [4] massless welded bodies that carry only the foot spheres
    foot_site_ids: np.ndarray  # [4] at the foot-sphere centres
    foot_geom_ids: np.ndarray  # [4] foot collision spheres
    collision_geom_ids: np.ndarray  # every robot collider (contype != 0), feet included
    imu_site_id: int
    imu_acc_adr: int  # sensordata[imu_acc_adr : +3]: accelerometer (specific force, site frame)
    imu_gyro_adr: int  # sensordata[imu_gyro_adr : +3]: gyro (site frame)
    home_key_id: int

    @property
    def body_contact_ids(self) -> np.ndarray:
        """[13] base, 4 hips, 4 thighs, 4 calves: the bodies of StepState.body_contact, in that order."""
        return np.concatenate(([self.base_body_id], self.hip_body_ids, self.thigh_body_ids, self.calf_body_ids))

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> RobotIndex:
        J, B, A, S, G = (
            mujoco.mjtObj.mjOBJ_JOINT,
            mujoco.mjtObj.mjOBJ_BODY,
            mujoco.mjtObj.mjOBJ_ACTUATOR,
            mujoco.mjtObj.mjOBJ_SITE,
            mujoco.mjtObj.mjOBJ_GEOM,
        )
        joint_ids = _ids(m, J, JOINT_NAMES_TYPE_MAJOR)
        for j, name in zip(joint_ids, JOINT_NAMES_TYPE_MAJOR):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"{name} is not a hinge joint")
        actuator_ids = _ids(m, A, ACTUATOR_NAMES_TYPE_MAJOR)
        trn = m.actuator_trnid[actuator_ids, 0]
        if not np.array_equal(trn, joint_ids) or not np.all(
            m.actuator_trntype[actuator_ids] == mujoco.mjtTrn.mjTRN_JOINT
        ):
            raise ValueError(f"actuator -> joint mapping does not match the joint order: {trn} vs {joint_ids}")

        free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if len(free) != 1:
            raise ValueError(f"expected exactly one free joint, found {len(free)}")
        base = _id(m, B, "base")
        if m.jnt_bodyid[free[0]] != base:
            raise ValueError("the free joint is not on the base body")

        def sensor_adr(name: str, typ: mujoco.mjtSensor) -> int:
            s = _id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
            if m.sensor_type[s] != typ or m.sensor_dim[s] != 3:
                raise ValueError(f"sensor {name} has the wrong type")
            return int(m.sensor_adr[s])

        robot_bodies = set()
        stack = [base]
        while stack:  # bodies of the robot subtree
            b = stack.pop()
            robot_bodies.add(b)
            stack.extend(int(c) for c in np.nonzero(m.body_parentid == b)[0] if c != b)
        colliders = np.array(
            [
                g
                for g in range(m.ngeom)
                if m.geom_bodyid[g] in robot_bodies and (m.geom_contype[g] or m.geom_conaffinity[g])
            ],
            dtype=np.int64,
        )

        return cls(
            joint_ids=joint_ids,
            qpos_adr=m.jnt_qposadr[joint_ids].astype(np.int64),
            qvel_adr=m.jnt_dofadr[joint_ids].astype(np.int64),
            actuator_ids=actuator_ids,
            free_joint_id=int(free[0]),
            free_qpos_adr=int(m.jnt_qposadr[free[0]]),
            free_qvel_adr=int(m.jnt_dofadr[free[0]]),
            base_body_id=base,
            hip_body_ids=_ids(m, B, [f"{leg}_hip" for leg in LEGS]),
            thigh_body_ids=_ids(m, B, [f"{leg}_thigh" for leg in LEGS]),
            calf_body_ids=_ids(m, B, [f"{leg}_calf" for leg in LEGS]),
            foot_body_ids=_ids(m, B, [f"{leg}_foot" for leg in LEGS]),
            foot_site_ids=_ids(m, S, [f"{leg}_foot" for leg in LEGS]),
            foot_geom_ids=_ids(m, G, [f"{leg}_foot_collision" for leg in LEGS]),
            collision_geom_ids=colliders,
            imu_site_id=_id(m, S, "imu"),
            imu_acc_adr=sensor_adr("imu_acc", mujoco.mjtSensor.mjSENS_ACCELEROMETER),
            imu_gyro_adr=sensor_adr("imu_gyro", mujoco.mjtSensor.mjSENS_GYRO),
            home_key_id=_id(m, mujoco.mjtObj.mjOBJ_KEY, HOME_KEYFRAME),
        )
