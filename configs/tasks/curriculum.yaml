# Terrain curriculum (faultloco/envs/curriculum.py; reference.md §1 "Terrain").
curriculum:
  # game: promote / demote by walked distance (legged_gym rule; the reference has none).
  #   With go2_rough's commands (no heading command, yaw rates curve the path) it demotes a perfect tracker in
  #   45 % of its episodes and promotes it in 4 % (results/scripts/curriculum_tracker.py), so the levels sink to
  #   about 0; the committed runs trained so (docs/results.md, eighth session).
  # tracking: the game rule against the commanded path integrated from the spawn heading: promote a timed-out
  #   episode that got promote_fraction_of_path of the commanded displacement away (if that is at least
  #   min_path_for_promotion), demote below demote_fraction_of_path or on termination. Never demotes a
  #   perfect tracker, promotes it in 83 % of its episodes. Not yet trained with on a GPU.
  # random_capped: re-draw the level uniformly in [0, cap] at every reset (the reference behaviour;
  #   with all caps 1 it is the released moe_blind policy, caps 9/4/4/1 the vision PPO).
  # fixed: levels stay where reset_levels put them (evaluation).
  mode: game
  max_init_level: 5                # initial level uniform in [0, min(this, cap)]
  promote_fraction_of_tile: 0.5    # promote if walked > 0.5 x tile size (8 m tiles: 4 m)
  demote_fraction_of_command: 0.5  # demote if walked < 0.5 x |cmd| x episode length (20 s, also after an early fall)
  promote_fraction_of_path: 0.8    # tracking: promote if walked >= 0.8 x the commanded displacement ...
  min_path_for_promotion: 1.0      # ... of at least 1 m (m)
  demote_fraction_of_path: 0.5     # tracking: demote if walked < 0.5 x the commanded displacement
  beyond_top: redraw               # above the cap: redraw uniform in [0, cap], or stay (at the cap)
  level_caps:                      # max level per expert (reference: 10 rows -> 9 / 4 / 1)
    healthy: 9
    front_leg: 4
    rear_leg: 4
    rear_pair: 1
    front_pair: 1
  pattern_caps: {}                 # per pattern name, overrides its expert's cap, e.g. {LF_calf: 6}
