# Observation groups (docs/observations.md has every index range). Blocks are concatenated in order;
# a block with history H keeps the last H frames, oldest first. Noise applies to groups with noise: true.
# Flat tasks: observations.height_scan.enabled=false removes every height_scan term (policy and critic).
observations:
  height_scan: {enabled: true, size: [1.2, 1.2], resolution: 0.1}   # 13 x 13 = 169 points
  # Per-term white-noise std and per-episode bias std (reference.md §3, YAML-MOE table).
  # imu_lin_acc is not in that table (the estimator was off in the releases): our choice.
  noise:
    base_lin_vel: {std: 0.05, bias_std: 0.01}
    base_ang_vel: {std: 0.05, bias_std: 0.01}
    projected_gravity: {std: 0.05, bias_std: 0.01}
    commands: {std: 0.01, bias_std: 0.01}
    joint_pos_rel: {std: 0.01, bias_std: 0.01}
    joint_vel: {std: 0.10, bias_std: 0.01}
    last_action: {std: 0.01, bias_std: 0.01}
    height_scan: {std: 0.02, bias_std: 0.01}
    imu_lin_acc: {std: 0.10, bias_std: 0.02}
    joint_health: {std: 0.0, bias_std: 0.0}
  params:
    height_scan: {offset: 0.5, clip: 1.0}
    pose_scan: {offset: 0.5, clip: 1.0}
  groups:
    policy:
      noise: true
      blocks:
        - terms: [base_lin_vel]              # replaced by the velocity estimator at deployment
        - terms: [base_ang_vel, projected_gravity, joint_pos_rel, joint_vel, last_action]
          history: 5
        - terms: [commands]
        - terms: [height_scan]               # rough tasks only
    estimator:
      noise: true
      blocks:
        - terms: [imu_lin_acc, base_ang_vel, projected_gravity, commands, joint_pos_rel, joint_vel, last_action]
          history: 5
    critic:
      noise: false
      blocks:
        - terms: [base_lin_vel]
        - terms: [base_ang_vel, projected_gravity, joint_pos_rel, joint_vel, last_action]
          history: 5
        - terms: [commands]
        - terms: [kp_scale, kd_scale, base_height_error, terrain_pitch, foot_contact, foot_air_time,
                  foot_contact_time, foot_height_error, pose_scan, joint_health]
        - terms: [height_scan]               # last, so flat and rough share every other index
    base_lin_vel: {label: base_lin_vel}
    fault_class: {label: fault_class}
    expert: {label: expert}
    joint_health: {label: joint_health}
    fault_onehot: {label: fault_onehot}
