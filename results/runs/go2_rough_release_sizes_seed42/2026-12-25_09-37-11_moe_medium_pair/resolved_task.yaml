faults:
  set: paper
  kind: zero_torque
  locked:
    kp: 200.0
    kd: 5.0
    torque_limit: 200.0
  weak:
    range:
    - 0.2
    - 0.6
  onset:
    mode: reset
    min_s: 1.0
    max_s: 16.0
    probability: 0.5
  resample_on_reset: true
  num_experts: 4
commands:
  ranges:
    lin_vel_x:
    - -0.3
    - 0.3
    lin_vel_y:
    - -0.25
    - 0.25
    ang_vel_z:
    - -0.3
    - 0.3
  resample_steps:
  - 550
  - 800
  stand_steps:
  - 700
  - 800
  standing_fraction: 0.048828125
  num_standing_envs: null
  move_threshold: 0.01
observations:
  height_scan:
    enabled: true
    size:
    - 1.2
    - 1.2
    resolution: 0.1
  noise:
    base_lin_vel:
      std: 0.05
      bias_std: 0.01
    base_ang_vel:
      std: 0.05
      bias_std: 0.01
    projected_gravity:
      std: 0.05
      bias_std: 0.01
    commands:
      std: 0.01
      bias_std: 0.01
    joint_pos_rel:
      std: 0.01
      bias_std: 0.01
    joint_vel:
      std: 0.1
      bias_std: 0.01
    last_action:
      std: 0.01
      bias_std: 0.01
    height_scan:
      std: 0.02
      bias_std: 0.01
    imu_lin_acc:
      std: 0.1
      bias_std: 0.02
    joint_health:
      std: 0.0
      bias_std: 0.0
  params:
    height_scan:
      offset: 0.5
      clip: 1.0
    pose_scan:
      offset: 0.5
      clip: 1.0
  groups:
    policy:
      noise: true
      blocks:
      - terms:
        - base_lin_vel
      - terms:
        - base_ang_vel
        - projected_gravity
        - joint_pos_rel
        - joint_vel
        - last_action
        history: 5
      - terms:
        - commands
      - terms:
        - height_scan
    estimator:
      noise: true
      blocks:
      - terms:
        - imu_lin_acc
        - base_ang_vel
        - projected_gravity
        - commands
        - joint_pos_rel
        - joint_vel
        - last_action
        history: 5
    critic:
      noise: false
      blocks:
      - terms:
        - base_lin_vel
      - terms:
        - base_ang_vel
        - projected_gravity
        - joint_pos_rel
        - joint_vel
        - last_action
        history: 5
      - terms:
        - commands
      - terms:
        - kp_scale
        - kd_scale
        - base_height_error
        - terrain_pitch
        - foot_contact
        - foot_air_time
        - foot_contact_time
        - foot_height_error
        - pose_scan
        - joint_health
      - terms:
        - height_scan
    base_lin_vel:
      label: base_lin_vel
    fault_class:
      label: fault_class
    expert:
      label: expert
    joint_health:
      label: joint_health
    fault_onehot:
      label: fault_onehot
rewards:
  track_lin_vel_xy_exp:
    weight: 2.0
    params:
      scale: 0.05
    legs_down_scale:
      1: 1.5
      2: 2.0
  track_ang_vel_z_exp:
    weight: 0.5
    params:
      scale: 0.25
    legs_down_scale:
      1: 1.5
      2: 2.0
  track_height_exp:
    weight: 1.0
    params:
      target: 0.3
      scale: 0.01
    legs_down:
    - 0
    - 1
  two_legs_track_height_exp:
    weight: 1.0
    params:
      target: 0.25
      scale: 0.01
    legs_down:
    - 2
    - 3
    - 4
  track_lin_vel_z_l2:
    weight: -2.0
    legs_down:
    - 0
    - 1
  track_orientation_l2:
    weight: -5.0
    params:
      pitch_offset: 0.05
      max_legs_down_pitch: 1
  track_ang_vel_xy_l2:
    weight: -0.25
  undesired_contacts:
    weight: -1.0
    params:
      max_legs_down_base: 1
  feet_vertical_surface_contacts:
    weight: -2.5
    params:
      ratio: 4.0
      max_tilt: 0.7
  stance_contact_suggestion:
    weight: 0.5
  action_rate_l2:
    weight: -0.01
  action_smoothness_l2:
    weight: -0.001
  joints_hip_pos_l2:
    weight: -0.1
    legs_down:
    - 3
    - 4
  joints_thigh_pos_l2:
    weight: -0.1
    legs_down:
    - 3
    - 4
  joints_calf_pos_l2:
    weight: -0.1
    legs_down:
    - 3
    - 4
  joints_acc_l2:
    weight: -2.5e-07
  joints_torques_l2:
    weight: -2.5e-06
  joints_energy_l1:
    weight: -0.0001
  feet_air_time:
    weight: 0.5
    params:
      contact_target: 0.47
      air_target: 0.25
  feet_air_time_variance:
    weight: -1.0
    params:
      max_time: 0.5
  feet_height_clearance:
    weight: 0.5
    params:
      target: 0.05
      overshoot_factor: 0.5
      max_error: 0.05
      scale: 0.01
  feet_slide:
    weight: -0.25
  feet_to_hip_distance:
    weight: 1.5
    params:
      offset_y: 0.095
      offset_x: 0.0
    legs_down:
    - 0
    - 1
    - 2
  com_support_polygon:
    weight: 1.0
    params:
      margin: 0.03
    legs_down:
    - 1
terminations:
  terms:
    illegal_contact:
      enabled: true
      params:
        min_legs_down: 2
        gated_hips: healthy
    bad_orientation:
      enabled: false
      params:
        limit_angle: 1.0
    base_too_low:
      enabled: false
      params:
        min_height: 0.05
        relative_to_terrain: true
randomization:
  enabled: true
  friction:
    enabled: true
    mode: startup
    range:
    - 0.2
    - 1.25
    per: foot
  base_mass:
    enabled: true
    mode: startup
    add:
    - -5.0
    - 5.0
  link_mass:
    enabled: true
    mode: startup
    scale:
    - 0.9
    - 1.1
  base_com:
    enabled: true
    mode: startup
    offset:
    - -0.03
    - 0.03
  joint_friction:
    enabled: true
    mode: reset
    scale:
    - 0.8
    - 1.2
  joint_damping:
    enabled: true
    mode: reset
    scale:
    - 0.8
    - 1.2
  joint_armature:
    enabled: true
    mode: reset
    scale:
    - 0.8
    - 1.2
  kp:
    enabled: true
    mode: reset
    scale:
    - 0.8
    - 1.2
  kd:
    enabled: true
    mode: reset
    scale:
    - 0.8
    - 1.2
  torque_delay:
    enabled: true
    mode: reset
    steps:
    - 0
    - 2
  external_wrench:
    enabled: true
    mode: reset
    force:
    - -5.0
    - 5.0
    torque:
    - -5.0
    - 5.0
  push:
    enabled: true
    interval_s:
    - 10.0
    - 15.0
    lin_vel:
    - -0.5
    - 0.5
    ang_vel:
    - -0.5
    - 0.5
  action_noise:
    enabled: true
    std: 0.05
    bias_std: 0.015
curriculum:
  mode: random_capped
  max_init_level: 1
  promote_fraction_of_tile: 0.5
  demote_fraction_of_command: 0.5
  promote_fraction_of_path: 0.8
  min_path_for_promotion: 1.0
  demote_fraction_of_path: 0.5
  beyond_top: redraw
  level_caps:
    healthy: 1
    front_leg: 1
    rear_leg: 1
    rear_pair: 1
    front_pair: 1
  pattern_caps: {}
sim:
  physics_dt: 0.005
  decimation: 4
  nconmax: 48
  njmax: 512
  solver_iterations: 6
  ls_iterations: 20
  ccd_iterations: 35
  tolerance: null
  ls_tolerance: null
  cone: pyramidal
  integrator: implicitfast
  impratio: 1.0
  use_cuda_graph: true
  max_qvel: 100.0
  on_overflow: reset
  max_contact_depth: 0.1
  terrain_contacts: mujoco
  contact_history: 3
  contact_force_threshold: 1.0
  constants_refresh_interval: 24
  reuse_kinematics: true
terrain:
  kind: heightfield
  num_rows: 10
  num_cols: 20
  tile_size: 8.0
  border_width: 8.0
  horizontal_scale: 0.1
  hfield_block_tiles: 0
  sub_terrains:
    flat:
      type: flat
      proportion: 0.2
    boxes:
      type: random_grid
      proportion: 0.2
      grid_width: 0.45
      grid_height_range:
      - 0.02
      - 0.1
      platform_width: 2.0
    random_rough:
      type: random_uniform
      proportion: 0.1
      noise_range:
      - 0.02
      - 0.06
      noise_step: 0.02
      border_width: 0.25
    hf_pyramid_slope:
      type: pyramid_slope
      proportion: 0.1
      slope_range:
      - 0.2
      - 0.4
      platform_width: 2.0
      border_width: 0.25
    hf_pyramid_slope_inv:
      type: pyramid_slope
      proportion: 0.1
      slope_range:
      - 0.2
      - 0.4
      platform_width: 2.0
      border_width: 0.25
      inverted: true
    pyramid_stairs:
      type: pyramid_stairs
      proportion: 0.15
      step_height_range:
      - 0.02
      - 0.1
      step_width: 0.3
      platform_width: 3.0
      border_width: 1.0
    pyramid_stairs_inv:
      type: pyramid_stairs
      proportion: 0.15
      step_height_range:
      - 0.02
      - 0.1
      step_width: 0.3
      platform_width: 3.0
      border_width: 1.0
      inverted: true
env:
  episode_length_s: 20.0
  init_height: 0.35
  spawn_xy_range: 0.0
  overflow_check_interval: 100
  cuda_graph: true
  base_velocity_point: com
  compile_rewards: auto
  compile_step: auto
  seed: 42
robot:
  kp: 20.0
  kd: 1.5
actions:
  clip: 3.0
  ema_alpha: 0.8
  scale: 0.5
name: go2_rough_release
