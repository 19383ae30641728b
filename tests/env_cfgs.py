"""Config overrides shared by the env tests."""

# A small rough terrain: 2 x 3 tiles of 4 m with a 1 m border (the full 10 x 20 terrain is for training).
SMALL_ROUGH = {
    "terrain.num_rows": 2,
    "terrain.num_cols": 3,
    "terrain.tile_size": 4.0,
    "terrain.border_width": 1.0,
}

NO_RANDOMIZATION = {"randomization.enabled": False}

# MuJoCo-Warp's own heightfield collision (go2_rough's default is the closed-form sphere contacts), for the tests of
# that path: its pairs, blocks and contacts.
MUJOCO_CONTACTS = {"sim.terrain_contacts": "mujoco"}
