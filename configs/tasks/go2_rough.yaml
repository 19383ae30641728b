# Go2 fault-tolerant locomotion on rough terrain, with the 13 x 13 heightmap in the actor (the paper's observation; the released moe_blind policies had none: observations.height_scan.enabled=false).
# Task terms live in the inherited files; this file holds the simulation, terrain, robot and action settings.
inherit: [faults.yaml, commands.yaml, observations.yaml, rewards.yaml, terminations.yaml, randomization.yaml, curriculum.yaml]

sim:
  physics_dt: 0.005          # reference.md §1: 200 Hz physics
  decimation: 4              # 50 Hz policy
  nconmax: 48                # contacts per world (pool = nconmax x worlds)
  njmax: 512                 # rows per world: a fallen robot on the heightfield reaches >256 (up to 4 contacts per sphere-hfield pair, 4 rows each; measured, docs/benchmarks.md)
  solver_iterations: 6       # Newton cap (10 before): same gait and reward, env step +8 % (docs/benchmarks.md)
  ls_iterations: 20
  ccd_iterations: 35         # GJK/EPA iterations of the sphere-heightfield collisions
  tolerance: null            # Newton solver tolerance; null: MuJoCo's 1e-8 (the captured loop waits for the slowest world)
  ls_tolerance: null         # line-search tolerance; null: MuJoCo's 0.01
  cone: pyramidal
  integrator: implicitfast
  impratio: 1.0
  use_cuda_graph: true
  max_qvel: 100.0            # m/s | rad/s: a world above it is reset (a contact blow-up launches the robot before NaN)
  on_overflow: reset         # reset | raise: a world that dropped contacts/constraints is reset and counted
  max_contact_depth: 0.1     # m: deeper contacts are bogus (MuJoCo-Warp hfield collision) and dropped; null: off
  terrain_contacts: spheres  # spheres: closed-form sphere-heightfield contacts (faultloco/envs/sphere_terrain.py; env step +33 %, same rewards: docs/benchmarks.md) | mujoco: MuJoCo-Warp's heightfield CCD (runs made before 2026-12-24, whose resolved_task.yaml lacks the key)
  contact_history: 3         # physics steps of contact-force history (IsaacLab's ContactSensor history_length)
  contact_force_threshold: 1.0  # N: a body is in contact above it (contact flags, feet air/contact timers)
  constants_refresh_interval: 24  # policy steps between recomputes of set_const's inverse weights after the resets' armature draws; 0: startup only
  reuse_kinematics: true     # the first physics step reuses the post-reset refresh's kinematics (bit-identical on CPU; a device check recomputes them if qpos/qvel changed): -0.17 ms per step at 16,384 envs on an H200, env / bare 0.793 -> 0.802 (docs/benchmarks.md, thirty-first session)

terrain:
  kind: heightfield          # one shared heightfield (see faultloco/envs/terrain.py for why not boxes)
  num_rows: 10               # difficulty levels
  num_cols: 20               # sub-terrain columns, allocated by proportion
  tile_size: 8.0
  border_width: 8.0
  horizontal_scale: 0.1
  hfield_block_tiles: 0      # 0: one heightfield; K: one per block of K x K tiles, the same surface with tighter broadphase boxes (CPU: 0.42x the sphere pairs at K=3; H100: no faster, docs/benchmarks.md)
  # reference.md §1 sub-terrains: columns by proportion, difficulty rising along the rows
  sub_terrains:
    flat: {type: flat, proportion: 0.2}
    boxes: {type: random_grid, proportion: 0.2, grid_width: 0.45, grid_height_range: [0.02, 0.10], platform_width: 2.0}
    random_rough: {type: random_uniform, proportion: 0.1, noise_range: [0.02, 0.06], noise_step: 0.02, border_width: 0.25}
    hf_pyramid_slope: {type: pyramid_slope, proportion: 0.1, slope_range: [0.2, 0.4], platform_width: 2.0, border_width: 0.25}
    hf_pyramid_slope_inv: {type: pyramid_slope, proportion: 0.1, slope_range: [0.2, 0.4], platform_width: 2.0, border_width: 0.25, inverted: true}
    pyramid_stairs: {type: pyramid_stairs, proportion: 0.15, step_height_range: [0.02, 0.10], step_width: 0.30, platform_width: 3.0, border_width: 1.0}
    pyramid_stairs_inv: {type: pyramid_stairs, proportion: 0.15, step_height_range: [0.02, 0.10], step_width: 0.30, platform_width: 3.0, border_width: 1.0, inverted: true}

env:
  episode_length_s: 20.0
  init_height: 0.35          # base spawn height above the terrain (m); the robot settles to ~0.30
  spawn_xy_range: 0.0        # uniform offset from the tile centre (m); 0: at the centre, as the reference (legged_gym: 1.0, the runs before the fifteenth session)
  overflow_check_interval: 100
  # CUDA: capture the torch work around the physics graph (two more graphs) after two eager steps. Checked on an
  # H200: the replay stays as close to the eager step as a second eager run does (docs/benchmarks.md).
  cuda_graph: true
  base_velocity_point: com   # com: the base COM's velocity, IsaacLab's root_lin_vel_b (the reference); origin: the base frame's origin (runs before the fifteenth session)
  compile_rewards: auto      # torch.compile the reward terms into fused kernels: auto = on CUDA only (H100: env step +2 %, first step +15-25 s), true, false
  compile_step: auto         # torch.compile the torch work around the physics (about 500 kernels -> about 190; H200: env step +6 %, first step +11-48 s): auto = when the step is captured on CUDA, true, false
  seed: 42

robot:
  kp: 20.0                   # reference.md §1 PD gains (per joint, randomized x U(0.8, 1.2))
  kd: 1.5

actions:
  clip: 3.0
  ema_alpha: 0.8
  scale: 0.5
