"""Terrain generator, MuJoCo heightfield export and the torch height lookup (classic MuJoCo, CPU)."""

import math

import mujoco
import numpy as np
import pytest
import torch

from faultloco.envs.terrain import Terrain, TerrainCfg

SMALL = {
    "num_rows": 2,
    "num_cols": 3,
    "tile_size": 4.0,
    "border_width": 1.0,
    "seed": 7,
    "sub_terrains": {
        "pyramid_stairs": {"proportion": 1.0, "platform_width": 1.0, "border_width": 0.5,
                           "step_height_range": [0.05, 0.10]},
        "hf_pyramid_slope": {"proportion": 1.0, "platform_width": 1.0, "slope_range": [0.3, 0.4]},
        "random_rough": {"proportion": 1.0},
    },
}


@pytest.fixture(scope="module")
def small():
    return Terrain(SMALL)


def test_deterministic_for_a_seed(small):
    again = Terrain(SMALL)
    assert np.array_equal(small.heights, again.heights)
    assert np.array_equal(small.tile_origins, again.tile_origins)
    other = Terrain({**SMALL, "seed": 8})
    assert not np.array_equal(small.heights, other.heights)


def test_default_layout():
    t = Terrain(TerrainCfg())
    assert (t.num_rows, t.num_cols) == (10, 20)
    assert t.heights.shape == (20 * 80 + 160 + 1, 10 * 80 + 160 + 1) and t.heights.dtype == np.float32
    counts = {n: t.type_names.count(n) for n in t.sub_terrain_names}
    assert counts == {"flat": 4, "boxes": 4, "random_rough": 2, "hf_pyramid_slope": 2,
                      "hf_pyramid_slope_inv": 2, "pyramid_stairs": 3, "pyramid_stairs_inv": 3}
    assert t.type_names == sorted(t.type_names, key=t.sub_terrain_names.index)  # contiguous, in order
    # row r draws its difficulty from [r/R, (r+1)/R)
    assert np.all(t.difficulty >= t.row_difficulty[:, :1]) and np.all(t.difficulty < t.row_difficulty[:, 1:])
    # stairs grow with the row: step height and the platform height at the spawn point
    col = t.type_names.index("pyramid_stairs")
    steps = [t.tile_params[r][col]["step_height"] for r in range(10)]
    assert np.all(np.diff(steps) > 0) and 0.02 <= steps[0] < 0.03 and 0.09 <= steps[-1] <= 0.10
    assert np.all(np.diff(t.tile_origins[:, col, 2]) > 0)
    inv = t.type_names.index("pyramid_stairs_inv")
    assert np.all(np.diff(t.tile_origins[:, inv, 2]) < 0) and t.tile_origins[0, inv, 2] < 0
    slope = t.type_names.index("hf_pyramid_slope")
    assert [t.tile_params[r][slope]["slope"] for r in (0, 9)] == [pytest.approx(0.2, abs=0.02),
                                                               pytest.approx(0.4, abs=0.02)]
    flat = t.type_names.index("flat")
    assert np.all(t.tile_origins[:, flat, 2] == 0)
    # tile centres, and the flat border
    assert np.allclose(t.tile_origins[0, 0, :2], [-40 + 4, -80 + 4])
    assert np.all(t.heights[:80, :] == 0) and np.all(t.heights[:, -80:] == 0)


def test_cfg_rejects_unknown_keys():
    with pytest.raises(ValueError, match="bogus"):
        TerrainCfg.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="step_hight_range"):
        TerrainCfg.from_dict({"sub_terrains": {"pyramid_stairs": {"proportion": 1, "step_hight_range": [0, 1]}}})
    with pytest.raises(ValueError, match="type"):
        TerrainCfg.from_dict({"sub_terrains": {"mystery": {"proportion": 1}}})
    with pytest.raises(ValueError, match="kind"):
        TerrainCfg.from_dict({"kind": "mesh"})


def test_height_at_vertices_exact(small):
    t = small
    iy, ix = np.meshgrid(np.arange(t.ny), np.arange(t.nx), indexing="ij")
    xy = torch.from_numpy(np.stack([t.x0 + ix * t.h, t.y0 + iy * t.h], -1))  # float64
    h = t.height_at(xy)
    assert torch.equal(h.float(), torch.from_numpy(t.heights))
    # float32 queries agree to float32 precision
    assert torch.equal(t.height_at(xy.float()), torch.from_numpy(t.heights))
    # outside the grid: clamped to the edge
    far = torch.tensor([[1e3, 1e3], [-1e3, 0.0]], dtype=torch.float64)
    assert torch.all(t.height_at(far) == 0)
    with pytest.raises(ValueError, match="float16"):
        t.height_at(far.half())


def test_heights_match_compiled_hfield(small):
    spec = mujoco.MjSpec()
    small.add_to_spec(spec)
    m = spec.compile()
    assert m.ngeom == 1 and m.nhfield == 1
    data = np.asarray(m.hfield_data, dtype=np.float64).reshape(m.hfield_nrow[0], m.hfield_ncol[0])
    world = data * m.hfield_size[0, 2] + m.geom_pos[0, 2]
    assert np.allclose(world, small.heights, atol=1e-6)
    assert small.heights.min() < 0 or small.heights.min() == pytest.approx(0)


def _alt_diagonal(t, xy):
    """Interpolation on the other diagonal, (x1,y0)-(x0,y1): what a wrong triangle choice would give."""
    u = (xy[:, 0] - t.x0) / t.h
    v = (xy[:, 1] - t.y0) / t.h
    i, j = np.floor(u).astype(int), np.floor(v).astype(int)
    fx, fy = u - i, v - j
    H = t.heights.astype(np.float64)
    h00, h10, h01, h11 = H[j, i], H[j, i + 1], H[j + 1, i], H[j + 1, i + 1]
    low = h00 + fx * (h10 - h00) + fy * (h01 - h00)
    up = h11 + (1 - fx) * (h01 - h11) + (1 - fy) * (h10 - h11)
    return np.where(fx + fy <= 1, low, up)


def _drop_spheres(t, points, radius=0.02, seconds=1.5):
    """Drop one slide-jointed (non-rolling) sphere per xy point; return contact positions after settling."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    t.add_to_spec(spec)
    for k, (x, y) in enumerate(points):
        z0 = float(t.height_at(torch.tensor([x, y], dtype=torch.float64))) + 0.05
        b = spec.worldbody.add_body(name=f"ball{k}", pos=[x, y, z0])
        for a, axis in enumerate(np.eye(3)):
            b.add_joint(name=f"ball{k}_{a}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, damping=0.3)
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius], mass=0.05, condim=3, friction=[1.0, 0.005, 0.0001])
    m = spec.compile()
    d = mujoco.MjData(m)
    for _ in range(int(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
    assert np.abs(d.qvel).max() < 2e-2, "spheres did not settle"
    pos = np.array([d.contact[c].pos for c in range(d.ncon)])
    assert d.ncon >= len(points)
    return pos


def _tile_centre(t, name, row=1):
    col = t.type_names.index(name)
    return t.tile_origins[row, col, :2].astype(np.float64)


def _check_contacts(t, pos, tol=2e-3):
    h = t.height_at(torch.from_numpy(pos[:, :2])).numpy()
    err = np.abs(pos[:, 2] - h)
    assert err.max() < tol, f"contact z vs height_at: max error {err.max():.4f} m"
    return err


def test_height_at_matches_mujoco_on_stairs_and_slope(small):
    t = small
    cs = _tile_centre(t, "pyramid_stairs")
    half = 0.5 * t.tile_size - 0.5  # outer stair edge (stairs border 0.5 m)
    # ramps of the outer step edge (x side), an inner edge (y side) and the stair corner region
    pts = [cs + [half + 0.05, 0.1], cs + [0.2, half - 0.25], cs + [-half + 0.27, -half + 0.33]]
    c_sl = _tile_centre(t, "hf_pyramid_slope")
    pts += [c_sl + [1.0, 0.3], c_sl + [-0.3, -0.9], c_sl + [0.77, 0.73]]  # faces and the diagonal ridge
    pos = _drop_spheres(t, pts)
    _check_contacts(t, pos)
    # the spheres really sit on raised ground
    assert pos[:, 2].min() > 0.01


def test_height_at_matches_mujoco_on_rough_and_triangle_orientation(small):
    t = small
    c = _tile_centre(t, "random_rough")
    rng = np.random.default_rng(0)
    pts = [c + rng.uniform(-1.5, 1.5, size=2) for _ in range(8)]
    pos = _drop_spheres(t, pts)
    _check_contacts(t, pos)
    # the other diagonal would be clearly wrong for some of these contacts: the test discriminates
    alt = np.abs(pos[:, 2] - _alt_diagonal(t, pos[:, :2]))
    assert alt.max() > 4e-3


def test_heightfield_blocks_hold_the_same_surface_with_tight_boxes(small):
    """hfield_block_tiles=1: one heightfield per 40-cell block; every vertex is in some block at its height, and
    each block's geom box reaches its own highest sample, not the terrain's."""
    t = Terrain({**SMALL, "hfield_block_tiles": 1})
    assert np.array_equal(t.heights, small.heights)  # the torch lookup does not change
    spec = mujoco.MjSpec()
    assert t.add_to_spec(spec) is t.geoms[0]
    m = spec.compile()
    assert m.ngeom == m.nhfield == len(t.geoms) == 3 * 4  # 100 x 140 cells in blocks of 40 (last ones shorter)
    covered = np.zeros(t.heights.shape, dtype=bool)
    tops = []
    for g in range(m.ngeom):
        k = m.geom_dataid[g]
        nrow, ncol, adr = m.hfield_nrow[k], m.hfield_ncol[k], m.hfield_adr[k]
        surface = m.hfield_data[adr : adr + nrow * ncol].reshape(nrow, ncol).astype(np.float64) * m.hfield_size[k, 2]
        surface += m.geom_pos[g, 2]
        j0 = int(round((m.geom_pos[g, 0] - m.hfield_size[k, 0] - t.x0) / t.h))
        i0 = int(round((m.geom_pos[g, 1] - m.hfield_size[k, 1] - t.y0) / t.h))
        assert np.allclose(surface, t.heights[i0 : i0 + nrow, j0 : j0 + ncol], atol=1e-6)
        covered[i0 : i0 + nrow, j0 : j0 + ncol] = True
        top = m.geom_pos[g, 2] + m.hfield_size[k, 2]
        assert -1e-6 <= top - surface.max() <= 1e-3 + 1e-6  # a flat block's box is 1 mm tall
        tops.append(top)
    assert covered.all() and max(tops) - min(tops) > 0.1  # the boxes differ: that is the point
    with pytest.raises(ValueError, match="hfield_block_tiles"):
        TerrainCfg.from_dict({"hfield_block_tiles": -1})


def test_spheres_settle_on_block_seams_at_the_surface_height():
    """Contacts across a block seam (an edge and a corner of four blocks, on slopes and stairs) sit on the same
    surface as with one heightfield."""
    t = Terrain({**SMALL, "hfield_block_tiles": 1})
    seam_x, seam_y = t.x0 + 40 * t.h, t.y0 + 40 * t.h  # first block edges, inside the first row of tiles
    pts = [np.array([seam_x, y]) for y in np.linspace(t.y0 + 2.0, t.y0 + 13.0, 6)]
    pts += [np.array([seam_x + 0.01, seam_y - 0.01]), np.array([seam_x - 0.3, seam_y + 0.015])]
    pos = _drop_spheres(t, pts)
    _check_contacts(t, pos)


def test_plane_kind():
    t = Terrain({"kind": "plane", "num_rows": 2, "num_cols": 2, "tile_size": 4.0, "border_width": 1.0})
    xy = torch.randn(5, 7, 2) * 10
    assert torch.equal(t.height_at(xy), torch.zeros(5, 7))
    assert np.all(t.tile_origins[..., 2] == 0) and t.type_names == ["plane", "plane"]
    spec = mujoco.MjSpec()
    geom = t.add_to_spec(spec)
    m = spec.compile()
    assert m.geom_type[0] == mujoco.mjtGeom.mjGEOM_PLANE and m.nhfield == 0
    assert geom.friction[0] == pytest.approx(1.0)


def test_to_device_and_batch_shape(small):
    t = small.to("cpu")
    xy = torch.zeros(4, 3, 2)
    assert t.height_at(xy).shape == (4, 3)
    assert t.tile_origins_t.shape == (2, 3, 3)


def _one_tile(sub_terrain: dict, d: float) -> Terrain:
    """A single 8 m tile of one sub-terrain at difficulty d (IsaacLab's tile, reference.md §1)."""
    return Terrain({"num_rows": 1, "num_cols": 1, "tile_size": 8.0, "border_width": 1.0, "seed": 3,
                    "difficulty_range": [d, d], "sub_terrains": {"only": {"proportion": 1.0, **sub_terrain}}})


def _heights(t: Terrain, local_xy: list[tuple[float, float]]) -> np.ndarray:
    xy = torch.tensor(t.tile_origins[0, 0, :2]) + torch.tensor(local_xy, dtype=torch.float64)
    return t.height_at(xy.float()).numpy()


def test_stairs_have_isaaclabs_step_count_and_platform():
    """MeshPyramidStairs: (8 - 2 x 1 - 3) // (2 x 0.3) + 1 = 6 steps; the platform, 2.4 m wide, is at 7 steps."""
    for inverted, sign in ((False, 1.0), (True, -1.0)):
        t = _one_tile({"type": "pyramid_stairs", "step_height_range": [0.05, 0.05], "inverted": inverted}, 0.0)
        assert t.tile_params[0][0]["num_steps"] == 6
        # border (1 m) at 0, step k (0.3 m wide from 1 m in) at (k + 1) h, the platform (|x| < 1.2 m) at 7 h
        h = _heights(t, [(3.5, 0.0), (2.85, 0.0), (1.35, 0.0), (1.15, 0.0), (0.0, 0.0)])
        np.testing.assert_allclose(h, sign * 0.05 * np.array([0, 1, 6, 7, 7]), atol=1e-5)


def test_slopes_have_isaaclabs_bilinear_pyramid():
    """HfPyramidSloped: h = H (1 - |x|/3.7)(1 - |y|/3.7) inside the 0.25 m border (3 pixels), H = slope x 3.75 m,
    clipped at the platform corner (1 m from the centre lines), in steps of 0.005 m."""
    t = _one_tile({"type": "pyramid_slope", "slope_range": [0.4, 0.4]}, 0.0)
    big_h = int(0.4 * (75 * 0.1) / 2 / 0.005) * 0.005  # IsaacLab's expression: 75 inner pixels of 0.1 m
    expected = [big_h * (1 - 2.0 / 3.7), big_h * (1 - 2.0 / 3.7) ** 2, big_h * (1 - 1.0 / 3.7) ** 2, 0.0]
    h = _heights(t, [(2.0, 0.0), (2.0, 2.0), (0.0, 0.0), (3.9, 0.0)])
    np.testing.assert_allclose(h, expected, atol=0.003)  # rounding to 0.005 m
    assert t.tile_params[0][0]["height"] == pytest.approx(0.80, abs=0.005)


def test_box_grid_platform_is_at_the_top_of_the_cells():
    """MeshRandomGrid: the 2 m platform (and the spawn origin) is at +grid_height, the cells in [-h, h]."""
    t = _one_tile({"type": "random_grid", "grid_height_range": [0.08, 0.08]}, 0.0)
    assert _heights(t, [(0.0, 0.0), (0.9, -0.9)]).tolist() == pytest.approx([0.08, 0.08], abs=1e-6)
    assert t.tile_origins[0, 0, 2] == pytest.approx(0.08, abs=1e-6)


# ---------------------------------------------------------------------------------------------------------
# Terrain.sample_around: the env's rotated scans as one Warp kernel (CPU here), checked against height_at


def _torch_sample_around(t, anchors, yaw, offsets, anchor_of_point):
    """The torch chain sample_around replaces: anchor + rotate_xy(offset, yaw), then height_at."""
    from faultloco.envs.math import rotate_xy

    return t.height_at(anchors[:, anchor_of_point.long()] + rotate_xy(offsets[None], yaw[:, None]))


def test_sample_around_matches_height_at_over_stairs_slope_rough_and_outside(small):
    """Per env: one anchor on a stairs / slope / rough tile, one anywhere on the grid, one up to 3 m outside it;
    each env its own yaw; offsets up to 1.5 m; some points exactly on grid lines."""
    t, g = small, torch.Generator().manual_seed(3)
    centres = [torch.from_numpy(_tile_centre(t, name, row)).float() for name in t.sub_terrain_names for row in (0, 1)]
    n, p = len(centres), 64
    lo, size = torch.tensor([t.x0, t.y0]), torch.tensor([t.size_x, t.size_y])
    on_tile = torch.stack(centres) + torch.rand(n, 2, generator=g) * 2 - 1
    anywhere = lo + torch.rand(n, 2, generator=g) * size
    outside = lo + size + 1.5 + torch.rand(n, 2, generator=g)  # past the +x, +y corner with all offsets
    anchors = torch.stack((on_tile, anywhere, outside), dim=1)
    anchors[:, 1, 0] = lo[0] + torch.randint(0, t.nx, (n,), generator=g) * t.h  # on a vertical grid line
    yaw = torch.tensor([0.0, 0.7, -2.2, math.pi, 1.3, -0.4])[:n]
    offsets = torch.rand(p, 2, generator=g) * 3 - 1.5
    anchor_of_point = torch.randint(0, 3, (p,), generator=g, dtype=torch.int32)
    h = t.sample_around(anchors, yaw, offsets, anchor_of_point)
    expected = _torch_sample_around(t, anchors, yaw, offsets, anchor_of_point)
    assert h.shape == (n, p) and h.dtype == torch.float32
    torch.testing.assert_close(h, expected, atol=1e-5, rtol=0)
    assert float(expected.std()) > 0.02, "the points must sample uneven ground"
    assert torch.equal(h[:, anchor_of_point == 2], torch.zeros(n, int((anchor_of_point == 2).sum())))  # edge: 0
    # discriminating: the other rotation sense or one anchor for all would be far off
    wrong = _torch_sample_around(t, anchors, -yaw, offsets, anchor_of_point)
    assert float((wrong - h).abs().max()) > 0.01
    out = torch.full((n, p), float("nan"))
    assert t.sample_around(anchors, yaw, offsets, anchor_of_point, out=out) is out and torch.equal(out, h)


def test_sample_around_outside_the_grid_takes_the_nearest_edge():
    """A rough tile with no flat rim: points off each side and corner read the (uneven) edge next to them."""
    t = Terrain({"num_rows": 1, "num_cols": 1, "tile_size": 2.0, "border_width": 0.0, "seed": 1,
                 "sub_terrains": {"rough": {"type": "random_uniform", "proportion": 1.0, "border_width": 0.0}}})
    g = torch.Generator().manual_seed(0)
    sides = torch.tensor([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    anchors = (sides * 1.8)[:, None]  # [6, 1, 2]: 0.8 m or more beyond the 1 m half-width
    yaw = torch.rand(6, generator=g) * 6 - 3
    offsets = torch.rand(32, 2, generator=g) * 1.2 - 0.6
    index = torch.zeros(32, dtype=torch.int32)
    h = t.sample_around(anchors, yaw, offsets, index)
    torch.testing.assert_close(h, _torch_sample_around(t, anchors, yaw, offsets, index), atol=1e-5, rtol=0)
    assert float(h[:4].std(dim=1).min()) > 0.005, "each side's points must read different edge heights"


def test_sample_around_returns_vertex_heights_exactly(small):
    """Anchors on every vertex (env = grid row, anchor = grid column): offsets of zero give ``heights`` bit for
    bit at any yaw; an offset of (0, -h) turned by +90 degrees steps one vertex along +x (the edge column stays)."""
    t = small
    iy, ix = torch.meshgrid(torch.arange(t.ny), torch.arange(t.nx), indexing="ij")
    anchors = torch.stack((t.x0 + ix * t.h, t.y0 + iy * t.h), -1).float()  # [ny, nx, 2]
    columns = torch.arange(t.nx, dtype=torch.int32)
    yaw = torch.linspace(-math.pi, math.pi, t.ny)
    h = t.sample_around(anchors, yaw, torch.zeros(t.nx, 2), columns)
    assert torch.equal(h, torch.from_numpy(t.heights))
    step = torch.tensor([[0.0, -t.h]]).expand(t.nx, 2)
    h = t.sample_around(anchors, torch.full((t.ny,), math.pi / 2), step, columns)
    shifted = np.concatenate((t.heights[:, 1:], t.heights[:, -1:]), axis=1)
    assert torch.equal(h, torch.from_numpy(shifted))
    assert not np.array_equal(shifted, t.heights)


def test_sample_around_plane_is_zero_and_bad_inputs_are_named(small):
    plane = Terrain({"kind": "plane", "num_rows": 1, "num_cols": 1, "tile_size": 4.0, "border_width": 1.0})
    anchors, yaw, offsets = torch.randn(3, 2, 2) * 5, torch.randn(3), torch.randn(4, 2)
    index = torch.tensor([0, 1, 1, 0], dtype=torch.int32)
    assert torch.equal(plane.sample_around(anchors, yaw, offsets, index), torch.zeros(3, 4))
    with pytest.raises(ValueError, match="anchors_xy must be torch.float32"):
        small.sample_around(anchors.double(), yaw, offsets, index)
    with pytest.raises(ValueError, match="anchor_of_point must be torch.int32"):
        small.sample_around(anchors, yaw, offsets, index.long())
    with pytest.raises(ValueError, match=r"yaw must have shape \[N\]"):
        small.sample_around(anchors, yaw[:2], offsets, index)
    with pytest.raises(ValueError, match="anchor_of_point must have shape"):
        small.sample_around(anchors, yaw, offsets, index[:3])
    with pytest.raises(ValueError, match="out must have shape"):
        small.sample_around(anchors, yaw, offsets, index, out=torch.empty(3, 5))
    # an anchor index outside [0, A) cannot be checked on the host without a sync: NaN, never a stray read
    h = small.sample_around(anchors, yaw, offsets, torch.tensor([0, 2, -1, 1], dtype=torch.int32))
    assert torch.isnan(h[:, 1:3]).all() and torch.isfinite(h[:, [0, 3]]).all()
