# Termination terms (faultloco/envs/terminations.py; reference.md §6). The 1000-step time-out
# (episode_length >= max_episode_length - 1) is handled by the env.
terminations:
  terms:
    illegal_contact:         # base or any hip in contact (> sim.contact_force_threshold, peak over sim.contact_history physics steps)
      enabled: true
      params:
        min_legs_down: 2     # from this many legs down the base may touch ...
        gated_hips: healthy  # ... and only the hips of healthy legs terminate (= front hips for LH+RH)
    bad_orientation:         # not in the reference
      enabled: false
      params: {limit_angle: 1.0}   # rad between base z and world z
    base_too_low:            # not in the reference
      enabled: false
      params: {min_height: 0.05, relative_to_terrain: true}  # m
