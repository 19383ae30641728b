"""StepState: the named tensors every task term reads (the contract in docs/architecture.md).

The env fills one StepState after the physics of each policy step; tests build one with `StepState.zeros`
and edit fields. Shapes: N envs, 12 joints type-major, 4 legs (FL, FR, RL, RR), 13 contact bodies.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

NUM_JOINTS = 12
NUM_LEGS = 4
NUM_CONTACT_BODIES = 13
POSE_SCAN_DIM = 16
DEFAULT_JOINT_POS = (0.0, 0.0, 0.0, 0.0, 0.9, 0.9, 0.9, 0.9, -1.8, -1.8, -1.8, -1.8)
"""Type-major default pose (hip 0, thigh 0.9, calf -1.8)."""


@dataclass
class StepState:
    """Per-step tensors of N envs; see docs/architecture.md for the meaning of every field."""

    dt: float
    base_pos_w: torch.Tensor  # [N,3]
    base_quat_w: torch.Tensor  # [N,4] (w,x,y,z)
    base_lin_vel_b: torch.Tensor  # [N,3]
    base_ang_vel_b: torch.Tensor  # [N,3]
    projected_gravity_b: torch.Tensor  # [N,3]
    base_yaw: torch.Tensor  # [N] heading (rad)
    imu_lin_acc_b: torch.Tensor  # [N,3]
    joint_pos: torch.Tensor  # [N,12]
    joint_vel: torch.Tensor  # [N,12]
    joint_acc: torch.Tensor  # [N,12]
    joint_torque: torch.Tensor  # [N,12]
    default_joint_pos: torch.Tensor  # [12]
    actions: torch.Tensor  # [N,12]
    prev_actions: torch.Tensor  # [N,12]
    prev_prev_actions: torch.Tensor  # [N,12]
    commands: torch.Tensor  # [N,3]
    foot_pos_w: torch.Tensor  # [N,4,3]
    foot_vel_w: torch.Tensor  # [N,4,3]
    foot_contact: torch.Tensor  # [N,4] bool
    foot_force_w: torch.Tensor  # [N,4,3]
    foot_air_time: torch.Tensor  # [N,4]
    foot_contact_time: torch.Tensor  # [N,4]
    last_air_time: torch.Tensor  # [N,4]
    last_contact_time: torch.Tensor  # [N,4]
    foot_swing_peak_z: torch.Tensor  # [N,4]
    foot_terrain_h: torch.Tensor  # [N,4]
    hip_pos_w: torch.Tensor  # [N,4,3]
    thigh_pos_w: torch.Tensor  # [N,4,3]
    body_contact: torch.Tensor  # [N,13] bool
    com_pos_w: torch.Tensor  # [N,3]
    pose_scan_h: torch.Tensor  # [N,16]
    height_scan_h: torch.Tensor  # [N,M]; sampled after the resets only: observations may read it, rewards may not
    joint_health: torch.Tensor  # [N,12]
    leg_ok: torch.Tensor  # [N,4] bool
    num_legs_down: torch.Tensor  # [N] long
    expert: torch.Tensor  # [N] long
    fault_class: torch.Tensor  # [N] long
    kp_scale: torch.Tensor  # [N,12]
    kd_scale: torch.Tensor  # [N,12]
    should_move: torch.Tensor  # [N] bool
    episode_length: torch.Tensor  # [N] long

    @property
    def num_envs(self) -> int:
        """Batch size N."""
        return self.base_pos_w.shape[0]

    @classmethod
    def zeros(
        cls, num_envs: int, device: torch.device | str = "cpu", height_scan_dim: int = 0, dt: float = 0.02
    ) -> StepState:
        """A neutral state: upright and healthy at the default pose, everything else zero.

        Neutral (not literally zero) where zero would be unphysical: identity quaternion, gravity (0,0,-1),
        default joint pose, healthy joints and legs, nominal gains.
        """
        n = num_envs

        def z(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.zeros(n, *shape, dtype=dtype, device=device)

        quat = z(4)
        quat[:, 0] = 1.0
        gravity = z(3)
        gravity[:, 2] = -1.0
        default = torch.tensor(DEFAULT_JOINT_POS, device=device)
        ones12 = torch.ones(n, NUM_JOINTS, device=device)
        return cls(
            dt=dt,
            base_pos_w=z(3),
            base_quat_w=quat,
            base_lin_vel_b=z(3),
            base_ang_vel_b=z(3),
            projected_gravity_b=gravity,
            base_yaw=z(),
            imu_lin_acc_b=z(3),
            joint_pos=default.expand(n, NUM_JOINTS).clone(),
            joint_vel=z(NUM_JOINTS),
            joint_acc=z(NUM_JOINTS),
            joint_torque=z(NUM_JOINTS),
            default_joint_pos=default,
            actions=z(NUM_JOINTS),
            prev_actions=z(NUM_JOINTS),
            prev_prev_actions=z(NUM_JOINTS),
            commands=z(3),
            foot_pos_w=z(NUM_LEGS, 3),
            foot_vel_w=z(NUM_LEGS, 3),
            foot_contact=z(NUM_LEGS, dtype=torch.bool),
            foot_force_w=z(NUM_LEGS, 3),
            foot_air_time=z(NUM_LEGS),
            foot_contact_time=z(NUM_LEGS),
            last_air_time=z(NUM_LEGS),
            last_contact_time=z(NUM_LEGS),
            foot_swing_peak_z=z(NUM_LEGS),
            foot_terrain_h=z(NUM_LEGS),
            hip_pos_w=z(NUM_LEGS, 3),
            thigh_pos_w=z(NUM_LEGS, 3),
            body_contact=z(NUM_CONTACT_BODIES, dtype=torch.bool),
            com_pos_w=z(3),
            pose_scan_h=z(POSE_SCAN_DIM),
            height_scan_h=z(height_scan_dim),
            joint_health=ones12,
            leg_ok=torch.ones(n, NUM_LEGS, dtype=torch.bool, device=device),
            num_legs_down=z(dtype=torch.long),
            expert=z(dtype=torch.long),
            fault_class=z(dtype=torch.long),
            kp_scale=ones12.clone(),
            kd_scale=ones12.clone(),
            should_move=z(dtype=torch.bool),
            episode_length=z(dtype=torch.long),
        )

    def tensor_fields(self) -> dict[str, torch.Tensor]:
        """All tensor fields by name (for moving, checking or copying a state)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "dt"}
