# Actuator faults (faultloco/envs/faults.py; reference.md §2).
faults:
  # Active fault set: a file name in configs/tasks/faults/ (paper, mirrored, single_joint, ...) or an
  # inline list of {pattern, weight, kind (optional)}. Class label = index in this list.
  set: paper
  # Default kind for entries without one: zero_torque (paper: Kp = Kd = 0, passive joint),
  # locked (stiff brake at the onset position), weak (torque scaled by weak.range).
  kind: zero_torque
  locked:              # brake that realises a locked joint
    kp: 200.0          # Nm/rad, toward the joint position at onset
    kd: 5.0            # Nm s/rad
    torque_limit: 200.0  # Nm, replaces the motor limit on locked joints
  weak:
    range: [0.2, 0.6]  # torque factor, U(lo, hi) per env and episode
  onset:
    mode: reset        # reset: fault from the first step (paper); random: mid-episode onsets
    min_s: 1.0         # random onset time, uniform in [min_s, max_s] s of the episode
    max_s: 16.0
    probability: 0.5   # share of faulty episodes with a mid-episode onset (mode random)
  resample_on_reset: true  # a fresh draw at every reset (the same shares; each env meets every fault); false: one pattern per env for the whole run (the reference, §2)
  num_experts: 4       # at least this many experts (max expert of the set + 1 if larger)
