"""Small batched math shared by the task terms (quaternions are (w, x, y, z); world z up).

Every function works on leading batch dimensions and any device, and never syncs with the host.
"""

from __future__ import annotations

import torch

POSE_SCAN_NX = 4
"""Points per row of the pose scan (x fastest, back to front); see observations.pose_scan_points."""
POSE_SCAN_RES = 0.2
"""Pose-scan spacing (m)."""


def quat_rotate_inverse(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Express world vectors `v` [..., 3] in the frame of orientation `q` [..., 4] (applies R(q)^T)."""
    w = q[..., :1]
    u = q[..., 1:]
    uv = torch.cross(u, v, dim=-1)
    return v * (2.0 * w * w - 1.0) - 2.0 * w * uv + 2.0 * u * (u * v).sum(-1, keepdim=True)


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate frame-`q` vectors `v` [..., 3] into the world frame (applies R(q))."""
    w = q[..., :1]
    u = q[..., 1:]
    uv = torch.cross(u, v, dim=-1)
    return v * (2.0 * w * w - 1.0) + 2.0 * w * uv + 2.0 * u * (u * v).sum(-1, keepdim=True)


def roll_pitch_yaw(q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Z-Y-X Euler angles of `q`, each in (-pi, pi] (pitch in [-pi/2, pi/2]; positive pitch = nose down)."""
    w, x, y, z = q.unbind(-1)
    roll = torch.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = torch.asin((2.0 * (w * y - z * x)).clamp(-1.0, 1.0))
    yaw = torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def roll_pitch_from_gravity(g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The roll and pitch of :func:`roll_pitch_yaw` from the projected gravity ``g`` = R^T (0, 0, -1) [..., 3].

    ``g`` is minus the third row of R, so roll = atan2(R21, R22) = atan2(-g_y, -g_z) and pitch = asin(-R20) =
    asin(g_x): the same angles in every orientation, from a vector the state already holds (a handful of kernels
    instead of the quaternion algebra).
    """
    roll = torch.atan2(-g[..., 1], -g[..., 2])
    pitch = torch.asin(g[..., 0].clamp(-1.0, 1.0))
    return roll, pitch


def yaw_of(q: torch.Tensor) -> torch.Tensor:
    """Heading angle of `q` [..., 4]: the yaw-only frame used by scanners and feet-to-hip distances."""
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotate_xy(xy: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate planar vectors `xy` [..., 2] by `angle` (broadcast against xy[..., 0])."""
    c, s = torch.cos(angle), torch.sin(angle)
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack((c * x - s * y, s * x + c * y), dim=-1)


def pose_scan_halves(pose_scan_h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean terrain height of the back (x-index 0, 1) and front (x-index 2, 3) halves of the 4x4 pose scan."""
    grid = pose_scan_h.reshape(*pose_scan_h.shape[:-1], -1, POSE_SCAN_NX)  # [..., y, x]
    half = POSE_SCAN_NX // 2
    return grid[..., :half].mean(dim=(-1, -2)), grid[..., half:].mean(dim=(-1, -2))


def terrain_pitch(pose_scan_h: torch.Tensor) -> torch.Tensor:
    """Pitch the base should have to follow the terrain: -atan2(front - back, 0.4 m) (note A, same sign as pitch)."""
    back, front = pose_scan_halves(pose_scan_h)
    return -torch.atan2(front - back, torch.full_like(front, (POSE_SCAN_NX // 2) * POSE_SCAN_RES))
