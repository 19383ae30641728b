# go2_rough on the terrain of the authors' released MoE policies (reference.md §1 "Terrain" and §11): every reset
# re-draws each robot's level uniformly in {0, 1} (difficulty below 0.2), whatever its fault. The paper's figures
# most likely come from this setting; go2_rough's own `game` curriculum sinks to level 0 (docs/results.md, eighth
# session), and `tracking` climbs the rows.
inherit: [go2_rough.yaml]

curriculum:
  mode: random_capped
  max_init_level: 1
  level_caps: {healthy: 1, front_leg: 1, rear_leg: 1, rear_pair: 1, front_pair: 1}
