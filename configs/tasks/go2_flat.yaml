# Go2 fault-tolerant locomotion on flat ground: go2_rough on a plane.
inherit: [go2_rough.yaml]

terrain:
  kind: plane

sim:
  njmax: 160
  terrain_contacts: mujoco   # the closed-form contacts are for a heightfield; a plane is MuJoCo's cheapest collision

curriculum:
  mode: fixed                # levels mean nothing on a plane

observations:
  height_scan:
    enabled: false
