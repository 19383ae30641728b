# Velocity commands (faultloco/envs/commands.py; reference.md §4). Base frame, no heading command.
commands:
  ranges:                    # U(lo, hi) per component (reference: U(-1, 1) x (0.3, 0.25, 0.3))
    lin_vel_x: [-0.3, 0.3]   # m/s
    lin_vel_y: [-0.25, 0.25] # m/s
    ang_vel_z: [-0.3, 0.3]   # rad/s
  resample_steps: [550, 800] # episode steps at which a new command is drawn (also one at reset)
  stand_steps: [700, 800]    # command is zero for start <= t < end
  standing_fraction: 0.048828125  # envs always standing, chosen at construction (500 / 10240)
  num_standing_envs: null    # an exact count instead of the fraction
  move_threshold: 0.01       # should_move = |cmd| > threshold
