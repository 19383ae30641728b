"""Observation groups built from MuJoCo state, index for index the training layout (docs/observations.md).

Written independently of faultloco.envs.observations on purpose: the test compares the two vectors for the
same state, so a disagreement is a real deployment bug rather than shared code agreeing with itself.

    policy    = base_lin_vel, H x (base_ang_vel, projected_gravity, joint_pos_rel, joint_vel, last_action),
                commands[, height_scan]                                             216 flat / 385 rough
    estimator = H x (imu_lin_acc, base_ang_vel, projected_gravity, commands, joint_pos_rel, joint_vel,
                last_action)                                                         240

History: oldest frame first; after ``reset()`` the next frame fills every slot (no zeros). Values are clean
(no observation noise: this is evaluation). Joints are type-major.
"""

from __future__ import annotations

from collections.abc import Callable

import mujoco
import numpy as np

from faultloco.envs.robot import DEFAULT_JOINT_POS_TYPE_MAJOR, RobotIndex

__all__ = ["ObservationBuilder", "POLICY_HISTORY_TERMS", "ESTIMATOR_HISTORY_TERMS", "scan_grid", "quat_rotate_inv"]

HISTORY = 5
POLICY_HISTORY_TERMS = ("base_ang_vel", "projected_gravity", "joint_pos_rel", "joint_vel", "last_action")
ESTIMATOR_HISTORY_TERMS = (
    "imu_lin_acc", "base_ang_vel", "projected_gravity", "commands", "joint_pos_rel", "joint_vel", "last_action",
)
FLAT_POLICY_DIM = 3 + HISTORY * (3 + 3 + 12 + 12 + 12) + 3  # 216
SCAN_OFFSET, SCAN_CLIP = 0.5, 1.0


def quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate world vector v into the frame of unit quaternion q = (w, x, y, z)."""
    w, u = q[0], -q[1:4]
    return v * (2 * w * w - 1) + 2 * w * np.cross(u, v) + 2 * u * np.dot(u, v)


def yaw_of(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def scan_grid(size: float = 1.2, resolution: float = 0.1) -> np.ndarray:
    """[M, 2] base-yaw-frame points, x fastest, back (-x) to front, then -y to +y (13 x 13 by default)."""
    n = int(round(size / resolution)) + 1
    xs = np.linspace(-size / 2, size / 2, n)
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    return np.stack((gx, gy), -1).reshape(-1, 2)


class _History:
    def __init__(self, length: int) -> None:
        self.length = length
        self.frames: list[np.ndarray] = []

    def push(self, frame: np.ndarray) -> np.ndarray:
        if not self.frames:
            self.frames = [frame] * self.length  # first frame after reset fills every slot
        else:
            self.frames = self.frames[1:] + [frame]
        return np.concatenate(self.frames)


def base_lin_vel_b(model: mujoco.MjModel, data: mujoco.MjData, ix: RobotIndex, point: str = "com") -> np.ndarray:
    """Base linear velocity in the base frame, at the base COM (IsaacLab's root_lin_vel_b, as the env's
    ``env.base_velocity_point: com``) or at the base frame's origin (``origin``)."""
    if point not in ("com", "origin"):
        raise ValueError(f"base velocity point must be 'com' or 'origin', got {point!r}")
    a, v = ix.free_qpos_adr, ix.free_qvel_adr
    lin = quat_rotate_inv(data.qpos[a + 3 : a + 7], data.qvel[v : v + 3])  # free-joint linear vel is world frame
    if point == "com":  # ... angular vel is the body frame's
        lin = lin + np.cross(data.qvel[v + 3 : v + 6], model.body_ipos[ix.base_body_id])
    return lin


class ObservationBuilder:
    """Turns (MjData, command, last action) into the ``policy`` and ``estimator`` vectors of one robot.

    ``height_fn(xy [M, 2]) -> heights [M]`` gives the terrain under the scan points; it is used only when
    ``height_scan=True`` (a policy whose input is 385 wide).
    """

    def __init__(
        self, model: mujoco.MjModel, index: RobotIndex, height_scan: bool = False,
        height_fn: Callable[[np.ndarray], np.ndarray] | None = None, velocity_point: str = "com",
    ) -> None:
        self.model, self.ix = model, index
        self.velocity_point = velocity_point
        self.height_scan = height_scan
        self.height_fn = height_fn or (lambda xy: np.zeros(len(xy)))
        self.default_joint_pos = DEFAULT_JOINT_POS_TYPE_MAJOR.numpy().astype(np.float64)
        self._grid = scan_grid()
        self.policy_dim = FLAT_POLICY_DIM + (len(self._grid) if height_scan else 0)
        self.estimator_dim = HISTORY * (3 + 3 + 3 + 3 + 12 + 12 + 12)
        self.reset()

    def reset(self) -> None:
        """New episode: the next frame fills every history slot."""
        self._policy_hist = _History(HISTORY)
        self._est_hist = _History(HISTORY)

    def terms(self, data: mujoco.MjData, command: np.ndarray, last_action: np.ndarray) -> dict[str, np.ndarray]:
        """Every observation term (SI units, base frame, type-major joints) for the current state."""
        ix = self.ix
        a = ix.free_qpos_adr
        quat = data.qpos[a + 3 : a + 7]
        v = ix.free_qvel_adr
        t = {
            "base_lin_vel": base_lin_vel_b(self.model, data, ix, self.velocity_point),
            "base_ang_vel": data.qvel[v + 3 : v + 6].copy(),  # ... angular vel already the body frame
            "projected_gravity": quat_rotate_inv(quat, np.array([0.0, 0.0, -1.0])),
            "imu_lin_acc": data.sensordata[ix.imu_acc_adr : ix.imu_acc_adr + 3].copy(),
            "commands": np.asarray(command, dtype=np.float64),
            "joint_pos_rel": data.qpos[ix.qpos_adr] - self.default_joint_pos,
            "joint_vel": data.qvel[ix.qvel_adr].copy(),
            "last_action": np.asarray(last_action, dtype=np.float64),
        }
        if self.height_scan:
            t["height_scan"] = self.scan(data.qpos[a : a + 3], quat)
        return t

    def scan(self, base_pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """base_z - terrain_h - 0.5 on the yaw-aligned grid, nan -> 0, clipped to +-1."""
        yaw = yaw_of(quat)
        c, s = np.cos(yaw), np.sin(yaw)
        g = self._grid
        xy = base_pos[:2] + np.stack((c * g[:, 0] - s * g[:, 1], s * g[:, 0] + c * g[:, 1]), -1)
        x = base_pos[2] - np.asarray(self.height_fn(xy), dtype=np.float64) - SCAN_OFFSET
        return np.clip(np.nan_to_num(x, nan=0.0, posinf=SCAN_CLIP, neginf=-SCAN_CLIP), -SCAN_CLIP, SCAN_CLIP)

    def compute(
        self, data: mujoco.MjData, command: np.ndarray, last_action: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(policy [P], estimator [E]) float32; pushes one frame into both histories."""
        t = self.terms(data, command, last_action)
        pol_hist = self._policy_hist.push(np.concatenate([t[k] for k in POLICY_HISTORY_TERMS]))
        est_hist = self._est_hist.push(np.concatenate([t[k] for k in ESTIMATOR_HISTORY_TERMS]))
        parts = [t["base_lin_vel"], pol_hist, t["commands"]]
        if self.height_scan:
            parts.append(t["height_scan"])
        return np.concatenate(parts).astype(np.float32), est_hist.astype(np.float32)
