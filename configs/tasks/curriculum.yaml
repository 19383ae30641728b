# Terrain curriculum (faultloco/envs/curriculum.py; reference.md §1 "Terrain").
curriculum:
  # game: promote / demote by walked distance (legged_gym rule; the reference has none).
  # random_capped: re-draw the level uniformly in [0, cap] at every reset (the reference behaviour;
  #   with all caps 1 it is the released moe_blind policy, caps 9/4/4/1 the vision PPO).
  # fixed: levels stay where reset_levels put them (evaluation).
  mode: game
  max_init_level: 5                # initial level uniform in [0, min(this, cap)]
  promote_fraction_of_tile: 0.5    # promote if walked > 0.5 x tile size (8 m tiles: 4 m)
  demote_fraction_of_command: 0.5  # demote if walked < 0.5 x |cmd| x episode time
  beyond_top: redraw               # above the cap: redraw uniform in [0, cap], or stay (at the cap)
  level_caps:                      # max level per expert (reference: 10 rows -> 9 / 4 / 1)
    healthy: 9
    front_leg: 4
    rear_leg: 4
    rear_pair: 1
    front_pair: 1
  pattern_caps: {}                 # per pattern name, overrides its expert's cap, e.g. {LF_calf: 6}
