# Reward terms of the released policies (reference.md §5; identical in YAML-PPO and YAML-MOE).
# Each term: weight (0 = not evaluated), params (term kwargs; defaults are the reference values),
# legs_down: num_legs_down values where the term is active (default: all, 0..4),
# legs_down_scale: {num_legs_down: factor} (default 1). Per step: weight * gate * scale * term * dt.
rewards:
  # --- task
  track_lin_vel_xy_exp:
    weight: 2.0
    params: {scale: 0.05}
    legs_down_scale: {1: 1.5, 2: 2.0}
  track_ang_vel_z_exp:
    weight: 0.5
    params: {scale: 0.25}
    legs_down_scale: {1: 1.5, 2: 2.0}
  track_height_exp:
    weight: 1.0
    params: {target: 0.30, scale: 0.01}
    legs_down: [0, 1]
  two_legs_track_height_exp:
    weight: 1.0
    params: {target: 0.25, scale: 0.01}
    legs_down: [2, 3, 4]
  track_lin_vel_z_l2:
    weight: -2.0
    legs_down: [0, 1]
  track_orientation_l2:        # roll always; pitch (target terrain pitch -/+ 0.05) only while n <= 1
    weight: -5.0
    params: {pitch_offset: 0.05, max_legs_down_pitch: 1}
  track_ang_vel_xy_l2:
    weight: -0.25
  # --- contacts
  undesired_contacts:          # base (only n <= 1) + hips, thighs, calves of healthy legs
    weight: -1.0
    params: {max_legs_down_base: 1}
  feet_vertical_surface_contacts:
    weight: -2.5
    params: {ratio: 4.0, max_tilt: 0.7}
  stance_contact_suggestion:
    weight: 0.5
  # --- regularisation (failed joints excluded)
  action_rate_l2:
    weight: -0.01
  action_smoothness_l2:
    weight: -0.001
  joints_hip_pos_l2:           # dead in the releases (n >= 3 never happens)
    weight: -0.1
    legs_down: [3, 4]
  joints_thigh_pos_l2:
    weight: -0.1
    legs_down: [3, 4]
  joints_calf_pos_l2:
    weight: -0.1
    legs_down: [3, 4]
  joints_acc_l2:
    weight: -2.5e-7
  joints_torques_l2:
    weight: -2.5e-6
  joints_energy_l1:
    weight: -1.0e-4
  # --- gait (healthy feet only)
  feet_air_time:
    weight: 0.5
    params: {contact_target: 0.47, air_target: 0.25}
  feet_air_time_variance:
    weight: -1.0
    params: {max_time: 0.5}
  feet_height_clearance:       # code name feet_height_clearance_aperiodic
    weight: 0.5
    params: {target: 0.05, overshoot_factor: 0.5, max_error: 0.05, scale: 0.01}
  feet_slide:
    weight: -0.25
  feet_to_hip_distance:        # code name feet_to_hip_distance_l2; term <= 0, so +1.5 is a penalty
    weight: 1.5
    params: {offset_y: 0.095, offset_x: 0.0}
    legs_down: [0, 1, 2]
  com_support_polygon:
    weight: 1.0
    params: {margin: 0.03}
    legs_down: [1]
