# Domain randomisation (faultloco/envs/randomization.py; reference.md §6 and §1 action pipeline).
# mode: startup = drawn once per env at construction (the reference for friction, masses, COM);
#       reset   = redrawn for every resetting env.
# An evaluation run with everything off: randomization.enabled=false (or preset("eval") in Python).
randomization:
  enabled: true                 # master switch
  friction:                     # absolute sliding friction of the robot geoms, U(range)
    enabled: true
    mode: startup
    range: [0.2, 1.25]
    per: foot                   # foot: each foot its own value (IsaacLab draws a material bucket per collision
                                # shape), one more for the robot's other colliders; env: one value for all
  base_mass:                    # kg added to the base (applied before link_mass scaling)
    enabled: true
    mode: startup
    add: [-5.0, 5.0]
  link_mass:                    # every body mass x U(scale); inertia scales with the mass ratio
    enabled: true
    mode: startup
    scale: [0.9, 1.1]
  base_com:                     # base COM offset, m, per axis
    enabled: true
    mode: startup
    offset: [-0.03, 0.03]
  joint_friction:               # Coulomb friction (frictionloss) x U(scale), per joint
    enabled: true
    mode: reset
    scale: [0.8, 1.2]
  joint_damping:                # viscous damping x U(scale), per joint
    enabled: true
    mode: reset
    scale: [0.8, 1.2]
  joint_armature:               # armature x U(scale), per joint
    enabled: true
    mode: reset
    scale: [0.8, 1.2]
  kp:                           # PD stiffness x U(scale), per joint
    enabled: true
    mode: reset
    scale: [0.8, 1.2]
  kd:                           # PD damping x U(scale), per joint
    enabled: true
    mode: reset
    scale: [0.8, 1.2]
  torque_delay:                 # physics steps, integer U{lo..hi}, per env
    enabled: true
    mode: reset
    steps: [0, 2]
  external_wrench:              # constant base wrench per episode, base frame, per axis
    enabled: true
    mode: reset
    force: [-5.0, 5.0]          # N
    torque: [-5.0, 5.0]         # N m
  push:                         # per-env timer, running across episodes (IsaacLab interval event): every U(interval_s) s add U(range) to the root velocity
    enabled: true
    interval_s: [10.0, 15.0]
    lin_vel: [-0.5, 0.5]        # m/s, x y z (world)
    ang_vel: [-0.5, 0.5]        # rad/s, x y z (world)
  action_noise:                 # a + N(0, std) each step + N(0, bias_std) per episode
    enabled: true
    std: 0.05
    bias_std: 0.015
