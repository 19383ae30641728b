"""One shared terrain for all worlds: a single MuJoCo heightfield (or a plane) plus a torch height lookup.

Layout
    ``num_rows x num_cols`` square tiles of ``tile_size`` metres, surrounded by a flat border of
    ``border_width`` metres, centred on the world origin. Rows run along world x, columns along world y.
    Columns are sub-terrain types, allocated by proportion (in the order of ``sub_terrains``); row ``r`` is a
    difficulty level: each tile of row ``r`` draws ``d ~ U[r/R, (r+1)/R)`` (mapped into
    ``difficulty_range``), and each ranged parameter is ``lo + d * (hi - lo)``. Everything random comes from
    one ``numpy.random.Generator(seed)``, so the terrain is a pure function of its config.

Sub-terrain types (defaults = reference.md §1, the seed paper's rough terrain)
    ``flat``            zero height.
    ``random_grid``     square cells of ``grid_width``; each cell top ~ U(-h, h), h from ``grid_height_range``;
                        a ``platform_width`` square in the middle at +h (IsaacLab's MeshRandomGrid: the robot
                        spawns on the top and steps down); leftover margin flat at 0.
    ``random_uniform``  every vertex ~ uniform choice of {lo, lo+step, ..., hi} (``noise_range``,
                        ``noise_step``), flat ``border_width`` rim. As in IsaacLab's HfRandomUniform, the noise
                        does **not** depend on difficulty.
    ``pyramid_slope``   IsaacLab's HfPyramidSloped: h = H xx yy inside a flat ``border_width`` rim, xx and yy
                        falling linearly from 1 on the centre lines to 0 at the rim, H = slope x half the inner
                        width (slope from ``slope_range``), clipped at the height of the ``platform_width``
                        platform's corner, in steps of ``vertical_scale``; ``inverted`` makes it a pit.
    ``pyramid_stairs``  IsaacLab's MeshPyramidStairs: (tile - 2 border - platform) // (2 step_width) + 1
                        concentric square steps of ``step_width``, rise from ``step_height_range``, then the
                        platform (at most ``platform_width`` wide) one step higher; flat ``border_width`` rim;
                        ``inverted`` goes down instead of up.

Why one heightfield
    A heightfield is one geom, hence one collision pair per robot collider. Building stairs and grids from
    boxes needs hundreds of box geoms, and MuJoCo-Warp's NXN broadphase then checks robot colliders x
    terrain geoms in every world at every step. The price: a heightfield cannot hold a vertical face, so a
    stair edge (or a grid-cell edge) becomes a short ramp one cell (``horizontal_scale``) wide. At 0.1 m
    cells and <= 0.10 m risers that is a 45 degree (or gentler) ramp; the foot still has to lift. Box edges
    of the random grid that do not fall on a vertex are moved to the next vertex.
    The one geom's box reaches the tallest tile, so every robot sphere is a broadphase pair at every substep.
    ``hfield_block_tiles`` K > 0 cuts the same surface into one heightfield per block of K x K tiles, each
    boxed by its own highest sample (a what-if for speed, :meth:`Terrain.add_to_spec`; on an H100 it was no
    faster, docs/benchmarks.md).

MuJoCo heightfield conventions used here (and why ``heights`` match MuJoCo exactly)
    ``nrow`` samples run along y, ``ncol`` along x; sample (r, c) sits at
    ``(-size[0] + c*2*size[0]/(ncol-1), -size[1] + r*2*size[1]/(nrow-1))`` in the geom frame; the compiler
    normalises the elevation data to [0, 1]; the surface is ``geom_z + data * size[2]``; ``size[3]`` is the
    base depth below ``geom_z``. We pass data already normalised, ``(H - Hmin) / (Hmax - Hmin)`` (so the
    compiler's normalisation is an identity), set ``size[2] = Hmax - Hmin`` and ``geom_z = Hmin`` (so
    negative heights of pits and inverted stairs work), and store ``heights`` recomputed from the float32
    data: the world surface height MuJoCo collides against, at float32 precision.

    Each cell is split into two triangles along the diagonal from sample (r, c) to (r+1, c+1), i.e. from
    (x0, y0) to (x1, y1) (found by dropping spheres on a one-cell heightfield with MuJoCo 4.0; tested in
    tests/test_terrain.py). :meth:`Terrain.height_at` interpolates on that triangle.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, fields
from typing import Any

import mujoco
import numpy as np
import torch
import warp as wp

from faultloco.envs.terrain_kernel import sample_around_kernel

__all__ = [
    "SUB_TERRAIN_TYPES",
    "DEFAULT_SUB_TERRAINS",
    "TerrainCfg",
    "Terrain",
]

# Every parameter a sub-terrain type accepts, with its default. "*_range" parameters scale with difficulty.
SUB_TERRAIN_TYPES: dict[str, dict[str, Any]] = {
    "flat": {},
    "random_grid": {"grid_width": 0.45, "grid_height_range": (0.02, 0.10), "platform_width": 2.0},
    "random_uniform": {"noise_range": (0.02, 0.06), "noise_step": 0.02, "border_width": 0.25},
    "pyramid_slope": {"slope_range": (0.2, 0.4), "platform_width": 2.0, "border_width": 0.25, "inverted": False,
                      "vertical_scale": 0.005},
    "pyramid_stairs": {
        "step_height_range": (0.02, 0.10),
        "step_width": 0.30,
        "platform_width": 3.0,
        "border_width": 1.0,
        "inverted": False,
    },
}

# reference.md §1 (Rough-Blind / Rough-Vision); dict order = column order.
DEFAULT_SUB_TERRAINS: dict[str, dict[str, Any]] = {
    "flat": {"type": "flat", "proportion": 0.20},
    "boxes": {"type": "random_grid", "proportion": 0.20},
    "random_rough": {"type": "random_uniform", "proportion": 0.10},
    "hf_pyramid_slope": {"type": "pyramid_slope", "proportion": 0.10},
    "hf_pyramid_slope_inv": {"type": "pyramid_slope", "proportion": 0.10, "inverted": True},
    "pyramid_stairs": {"type": "pyramid_stairs", "proportion": 0.15},
    "pyramid_stairs_inv": {"type": "pyramid_stairs", "proportion": 0.15, "inverted": True},
}

_KINDS = ("heightfield", "plane")
_EPS = 1e-6


def _resolve_sub_terrain(name: str, entry: dict[str, Any]) -> dict[str, Any]:
    """Fill one sub-terrain entry with its type's defaults; unknown keys are a ValueError naming the key."""
    if not isinstance(entry, dict):
        raise ValueError(f"terrain.sub_terrains.{name}: expected a mapping, got {type(entry).__name__}")
    entry = dict(entry)
    typ = entry.pop("type", DEFAULT_SUB_TERRAINS.get(name, {}).get("type"))
    if typ is None:
        raise ValueError(f"terrain.sub_terrains.{name}: missing 'type' (one of {sorted(SUB_TERRAIN_TYPES)})")
    if typ not in SUB_TERRAIN_TYPES:
        raise ValueError(f"terrain.sub_terrains.{name}.type: unknown type {typ!r} (one of {sorted(SUB_TERRAIN_TYPES)})")
    if "proportion" not in entry:
        raise ValueError(f"terrain.sub_terrains.{name}: missing 'proportion'")
    proportion = float(entry.pop("proportion"))
    if not proportion > 0:
        raise ValueError(f"terrain.sub_terrains.{name}.proportion must be > 0, got {proportion}")
    params = copy.deepcopy(SUB_TERRAIN_TYPES[typ])
    # the default-named entries carry their own overrides (e.g. inverted=True) under the user's
    if name in DEFAULT_SUB_TERRAINS and DEFAULT_SUB_TERRAINS[name]["type"] == typ:
        params.update({k: v for k, v in DEFAULT_SUB_TERRAINS[name].items() if k not in ("type", "proportion")})
    for key, value in entry.items():
        if key not in params:
            raise ValueError(
                f"terrain.sub_terrains.{name}: unknown key {key!r} for type {typ!r} "
                f"(known: type, proportion, {', '.join(sorted(params))})"
            )
        if key.endswith("_range"):
            lo, hi = (float(v) for v in value)
            if lo > hi:
                raise ValueError(f"terrain.sub_terrains.{name}.{key}: lower bound {lo} > upper bound {hi}")
            value = (lo, hi)
        elif isinstance(params[key], bool):
            value = bool(value)
        else:
            value = float(value)
        params[key] = value
    return {"type": typ, "proportion": proportion, **params}


@dataclass
class TerrainCfg:
    """Terrain settings (task YAML section ``terrain``). Build from a dict with :meth:`from_dict`."""

    kind: str = "heightfield"  # "heightfield" | "plane"
    num_rows: int = 10  # difficulty levels (along x)
    num_cols: int = 20  # sub-terrain columns (along y)
    tile_size: float = 8.0  # m, square tiles
    border_width: float = 8.0  # m, flat rim around all tiles
    horizontal_scale: float = 0.1  # m, heightfield cell size
    base_depth: float = 1.0  # m, heightfield solid below its lowest point (MuJoCo size[3])
    friction: float = 1.0  # sliding friction of the ground (torsion/rolling: MuJoCo defaults)
    difficulty_range: tuple[float, float] = (0.0, 1.0)
    seed: int = 0
    hfield_block_tiles: int = 0  # 0: one heightfield; K: one per block of K x K tiles (tighter broadphase boxes)
    sub_terrains: dict[str, dict[str, Any]] = field(default_factory=lambda: copy.deepcopy(DEFAULT_SUB_TERRAINS))

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"terrain.kind: unknown kind {self.kind!r} (one of {_KINDS})")
        self.num_rows, self.num_cols, self.seed = int(self.num_rows), int(self.num_cols), int(self.seed)
        self.hfield_block_tiles = int(self.hfield_block_tiles)
        if self.hfield_block_tiles < 0:
            raise ValueError("terrain.hfield_block_tiles must be >= 0 (0: one heightfield)")
        if self.num_rows < 1 or self.num_cols < 1:
            raise ValueError("terrain.num_rows and terrain.num_cols must be >= 1")
        for name in ("tile_size", "horizontal_scale", "base_depth"):
            if not float(getattr(self, name)) > 0:
                raise ValueError(f"terrain.{name} must be > 0")
        if float(self.border_width) < 0:
            raise ValueError("terrain.border_width must be >= 0")
        for name in ("tile_size", "border_width"):
            cells = float(getattr(self, name)) / float(self.horizontal_scale)
            if abs(cells - round(cells)) > 1e-6:
                raise ValueError(
                    f"terrain.{name} ({getattr(self, name)}) must be a whole number of horizontal_scale "
                    f"({self.horizontal_scale}) cells"
                )
        lo, hi = (float(v) for v in self.difficulty_range)
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"terrain.difficulty_range must satisfy 0 <= lo <= hi <= 1, got {self.difficulty_range}")
        self.difficulty_range = (lo, hi)
        if not self.sub_terrains:
            raise ValueError("terrain.sub_terrains must name at least one sub-terrain")
        self.sub_terrains = {str(n): _resolve_sub_terrain(str(n), e) for n, e in self.sub_terrains.items()}

    @classmethod
    def from_dict(cls, cfg: dict[str, Any] | None) -> TerrainCfg:
        """Build from a plain dict. Unknown keys (also inside ``sub_terrains``) raise a ValueError naming them.

        A given ``sub_terrains`` mapping replaces the default set as a whole; inside it, each entry needs
        ``proportion`` and (unless its name is one of the defaults) ``type``; omitted parameters take the
        type's defaults.
        """
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        for key in cfg:
            if key not in known:
                raise ValueError(f"terrain: unknown key {key!r} (known: {', '.join(sorted(known))})")
        if "difficulty_range" in cfg:
            cfg["difficulty_range"] = tuple(cfg["difficulty_range"])
        return cls(**cfg)


# ---------------------------------------------------------------------------------------------------------
# Sub-terrain generators. Each gets the tile's vertex coordinates relative to the tile centre
# (lx along x, ly along y, both [n+1, n+1] with rows = y), the difficulty d, the resolved parameters
# and the generator; it returns the heights and the parameter values it used.


def _lerp(rng_pair: tuple[float, float], d: float) -> float:
    lo, hi = rng_pair
    return lo + d * (hi - lo)


def _gen_flat(lx, ly, d, p, tile, rng):
    return np.zeros_like(lx), {}


def _gen_random_grid(lx, ly, d, p, tile, rng):
    gh = _lerp(p["grid_height_range"], d)
    gw = p["grid_width"]
    nb = int(math.floor(tile / gw + _EPS))
    if nb < 1:
        raise ValueError(f"random_grid: grid_width {gw} does not fit the tile ({tile} m)")
    margin = 0.5 * (tile - nb * gw)
    tops = rng.uniform(-gh, gh, size=(nb, nb))  # [cell_y, cell_x]
    bx = np.floor((lx + 0.5 * tile - margin) / gw + _EPS).astype(np.int64)
    by = np.floor((ly + 0.5 * tile - margin) / gw + _EPS).astype(np.int64)
    inside = (bx >= 0) & (bx < nb) & (by >= 0) & (by < nb)
    h = np.where(inside, tops[np.clip(by, 0, nb - 1), np.clip(bx, 0, nb - 1)], 0.0)
    half_pf = 0.5 * p["platform_width"]
    # IsaacLab's platform (and spawn origin) is at the top of the cells' range: the robot steps down from it
    h[(np.abs(lx) <= half_pf + _EPS) & (np.abs(ly) <= half_pf + _EPS)] = gh
    return h, {"grid_height": gh}


def _gen_random_uniform(lx, ly, d, p, tile, rng):
    lo, hi = p["noise_range"]
    step = p["noise_step"]
    levels = lo + step * np.arange(int(math.floor((hi - lo) / step + _EPS)) + 1) if step > 0 else np.array([lo])
    h = rng.choice(levels, size=lx.shape)
    inner = 0.5 * tile - p["border_width"]
    h[(np.abs(lx) > inner + _EPS) | (np.abs(ly) > inner + _EPS)] = 0.0
    return h, {"noise_range": (lo, hi)}


def _gen_pyramid_slope(lx, ly, d, p, tile, rng):
    """IsaacLab's HfPyramidSloped on its pixel grid (our vertices): inside the border, h = H * xx * yy with xx,
    yy falling linearly from 1 on the centre lines to 0 at the border, H = slope x half the inner width, clipped
    at the height of the platform's corner and rounded to ``vertical_scale``. So the slope is ``slope`` only on
    the centre lines and gentler towards the corners."""
    slope = _lerp(p["slope_range"], d) * (-1.0 if p["inverted"] else 1.0)
    hs, vs = tile / (lx.shape[1] - 1), p["vertical_scale"]
    border_px = int(p["border_width"] / hs) + 1  # IsaacLab's height_field_to_mesh border
    inner_px = lx.shape[1] - 2 * border_px
    h_max = int(slope * inner_px * hs / 2 / vs)  # in vertical_scale units, truncated as IsaacLab does
    centre = inner_px // 2
    j = np.rint((lx + 0.5 * tile) / hs).astype(np.int64) - border_px  # inner pixel index along x
    i = np.rint((ly + 0.5 * tile) / hs).astype(np.int64) - border_px
    inside = (j >= 0) & (j < inner_px) & (i >= 0) & (i < inner_px)
    ramp = lambda k: (centre - np.abs(centre - k)) / centre  # noqa: E731
    raw = h_max * ramp(j) * ramp(i)
    corner = inner_px // 2 - int(p["platform_width"] / hs / 2)
    z_pf = h_max * ramp(np.array(corner)) ** 2
    raw = np.clip(raw, min(0.0, z_pf), max(0.0, z_pf))
    h = np.where(inside, np.rint(raw) * vs, 0.0)
    return h, {"slope": abs(slope), "height": float(np.rint(z_pf) * vs)}


def _gen_pyramid_stairs(lx, ly, d, p, tile, rng):
    step_h = _lerp(p["step_height_range"], d)
    width = p["step_width"]
    half = 0.5 * tile - p["border_width"]  # half-width of the outermost step
    # IsaacLab's MeshPyramidStairs count (so the platform is at most platform_width wide: 2.4 m of 3.0 here)
    n_steps = max(int((tile - 2 * p["border_width"] - p["platform_width"]) // (2 * width)) + 1, 0)
    n_steps = min(n_steps, int(math.floor(half / width + _EPS)))  # the platform cannot be narrower than nothing
    inward = half - np.maximum(np.abs(lx), np.abs(ly))
    # ring k (1..n_steps) covers inward in [(k-1)w, kw); the platform (inward >= n*w) is level n_steps+1
    level = np.clip(np.floor(inward / width + _EPS) + 1, 0, n_steps + 1)
    level[inward < -_EPS] = 0
    h = step_h * level
    if p["inverted"]:
        h = -h
    return h, {"step_height": step_h, "num_steps": n_steps}


_GENERATORS = {
    "flat": _gen_flat,
    "random_grid": _gen_random_grid,
    "random_uniform": _gen_random_uniform,
    "pyramid_slope": _gen_pyramid_slope,
    "pyramid_stairs": _gen_pyramid_stairs,
}


def _quantise(heights: np.ndarray, flat_scale: float) -> tuple[np.ndarray, float, float]:
    """(data, geom_z, size[2]) of a MuJoCo heightfield holding ``heights``: float32 data normalised to [0, 1]
    (min 0 and max 1 exactly, so the compiler's own normalisation is an identity), surface = geom_z + data *
    size[2] in double. geom_z is chosen so that height 0 survives the round trip exactly (flat ground is exactly
    0). A flat grid gets size[2] = ``flat_scale``, the height of its geom's bounding box."""
    hmin, hmax = float(heights.min()), float(heights.max())
    zscale = hmax - hmin if hmax - hmin > 1e-9 else flat_scale
    data = ((heights - hmin) / zscale).astype(np.float32)
    zero_level = np.float32((0.0 - hmin) / zscale) if hmin <= 0.0 <= hmax else np.float32(0.0)
    z = hmin if zero_level == 0 else -(float(zero_level) * zscale)
    return data, z, zscale


def _warp_view(t: torch.Tensor, dtype: type | None = None):
    """Zero-copy Warp descriptor of ``t`` for a launch (cheaper to build than a ``wp.array``)."""
    return wp.from_torch(t, dtype=dtype, return_ctype=True)


def _check_sample_args(anchors_xy, yaw, offsets, anchor_of_point, out, device: torch.device) -> None:
    """Shapes, dtypes and devices of :meth:`Terrain.sample_around`'s arguments; a ValueError names the first that
    is off. Reads no tensor data (on a GPU that would sync): the values of ``anchor_of_point`` are checked in the
    kernel."""
    n = anchors_xy.shape[0] if anchors_xy.dim() == 3 else -1
    p = offsets.shape[0] if offsets.dim() == 2 else -1
    expected = {
        "anchors_xy": (anchors_xy, torch.float32, "[N, A, 2]", anchors_xy.dim() == 3 and anchors_xy.shape[2] == 2),
        "yaw": (yaw, torch.float32, "[N]", tuple(yaw.shape) == (n,)),
        "offsets": (offsets, torch.float32, "[P, 2]", p >= 0 and offsets.shape[1] == 2),
        "anchor_of_point": (anchor_of_point, torch.int32, "[P]", tuple(anchor_of_point.shape) == (p,)),
    }
    if out is not None:
        expected["out"] = (out, torch.float32, "[N, P]", tuple(out.shape) == (n, p))
    for name, (t, dtype, shape, shape_ok) in expected.items():
        if t.dtype != dtype:
            raise ValueError(f"sample_around: {name} must be {dtype}, got {t.dtype}")
        if not shape_ok:
            raise ValueError(f"sample_around: {name} must have shape {shape} (N={n}, P={p}), got {list(t.shape)}")
        if t.device != device:
            raise ValueError(f"sample_around: {name} on {t.device} but the terrain grid on {device}; "
                             f"call terrain.to(device) once")


def _allocate_columns(proportions: np.ndarray, num_cols: int) -> np.ndarray:
    """Column j gets the first sub-terrain whose cumulative proportion exceeds j/num_cols (IsaacLab rule)."""
    cum = np.cumsum(proportions / proportions.sum())
    cols = np.array([int(np.argmax(j / num_cols + 0.001 < cum)) for j in range(num_cols)], dtype=np.int64)
    return cols


class Terrain:
    """The generated terrain: height grid, tile layout and spawn origins, MuJoCo export and torch lookup.

    Attributes
        heights        float32 ``[ny, nx]`` world surface heights (m) at the grid vertices; row i is
                       ``y = y0 + i*h``, column j is ``x = x0 + j*h``.
        x0, y0         world coordinates of vertex (0, 0); ``h`` = horizontal scale.
        tile_origins   float32 ``[rows, cols, 3]``: tile centres with the surface height there (spawn points);
                       ``tile_origins_t`` is the same as a torch tensor on ``device`` (``heights_t``: the grid).
        hfield_z, hfield_zscale  the heightfield geom's z and MuJoCo ``size[2]`` (world = z + data * zscale).
        difficulty     float64 ``[rows, cols]``: the difficulty each tile was generated with.
        type_of_col    int ``[cols]`` index into ``sub_terrain_names``; ``type_names[c]`` = its name.
        tile_params    ``tile_params[r][c]``: dict of the parameter values used for that tile.
        level_of_row   int ``[rows]``: the difficulty level of each row (= row index).
        row_difficulty ``[rows, 2]``: the difficulty interval each row draws from.
    """

    def __init__(self, cfg: TerrainCfg | dict[str, Any] | None = None):
        if not isinstance(cfg, TerrainCfg):
            cfg = TerrainCfg.from_dict(cfg)
        self.cfg = cfg
        self.kind = cfg.kind
        self.num_rows, self.num_cols = cfg.num_rows, cfg.num_cols
        self.tile_size = float(cfg.tile_size)
        self.h = float(cfg.horizontal_scale)
        self.sub_terrain_names: list[str] = list(cfg.sub_terrains)
        R, C, T = self.num_rows, self.num_cols, self.tile_size

        self.level_of_row = np.arange(R, dtype=np.int64)
        lo, hi = cfg.difficulty_range
        self.row_difficulty = np.stack([lo + (hi - lo) * np.arange(R) / R, lo + (hi - lo) * np.arange(1, R + 1) / R], 1)

        n_tile = int(round(T / self.h))
        n_border = int(round(cfg.border_width / self.h))
        self.nx = R * n_tile + 2 * n_border + 1
        self.ny = C * n_tile + 2 * n_border + 1
        self.size_x = (self.nx - 1) * self.h
        self.size_y = (self.ny - 1) * self.h
        self.x0 = -0.5 * self.size_x
        self.y0 = -0.5 * self.size_y

        rng = np.random.default_rng(cfg.seed)
        heights = np.zeros((self.ny, self.nx), dtype=np.float64)
        self.difficulty = np.zeros((R, C), dtype=np.float64)
        self.tile_params: list[list[dict[str, Any]]] = [[{} for _ in range(C)] for _ in range(R)]
        if cfg.kind == "heightfield":
            props = np.array([cfg.sub_terrains[n]["proportion"] for n in self.sub_terrain_names])
            self.type_of_col = _allocate_columns(props, C)
        else:
            self.type_of_col = np.zeros(C, dtype=np.int64)
        self.type_names: list[str] = (
            [self.sub_terrain_names[k] for k in self.type_of_col] if cfg.kind == "heightfield" else ["plane"] * C
        )

        local = (np.arange(n_tile + 1) - 0.5 * n_tile) * self.h
        lx, ly = np.meshgrid(local, local)  # [n+1, n+1], rows = y
        for r in range(R):
            for c in range(C):
                d = lo + (hi - lo) * (r + rng.uniform()) / R
                self.difficulty[r, c] = d
                if cfg.kind != "heightfield":
                    continue
                sub = cfg.sub_terrains[self.type_names[c]]
                tile_h, used = _GENERATORS[sub["type"]](lx, ly, d, sub, T, rng)
                self.tile_params[r][c] = {"type": sub["type"], "difficulty": d, **used}
                ix0 = n_border + r * n_tile
                iy0 = n_border + c * n_tile
                heights[iy0 : iy0 + n_tile + 1, ix0 : ix0 + n_tile + 1] = tile_h

        # Quantise exactly as MuJoCo will see it (``_quantise``): ``heights`` is the surface MuJoCo collides with.
        self._hfield_data, self.hfield_z, self.hfield_zscale = _quantise(heights, flat_scale=1.0)
        self.heights = (self._hfield_data.astype(np.float64) * self.hfield_zscale + self.hfield_z).astype(np.float32)
        if cfg.kind == "plane":
            self.heights[:] = 0.0

        self.device = torch.device("cpu")
        self._grid = torch.from_numpy(self.heights.copy()).reshape(-1)  # flat [ny*nx]
        self._wp_grid = None  # Warp view of _grid for sample_around, made on first use (Warp need not be loaded)
        self._make_lookup_consts()

        cx = (np.arange(R) + 0.5) * T - 0.5 * R * T
        cy = (np.arange(C) + 0.5) * T - 0.5 * C * T
        org = np.zeros((R, C, 3), dtype=np.float64)
        org[..., 0], org[..., 1] = np.meshgrid(cx, cy, indexing="ij")
        org[..., 2] = self.height_at(torch.from_numpy(org[..., :2])).numpy()
        self.tile_origins = org.astype(np.float32)
        self.tile_origins_t = torch.from_numpy(self.tile_origins.copy())

    # ------------------------------------------------------------------------------------------------------
    def to(self, device: torch.device | str) -> Terrain:
        """Move the torch copies (height grid, tile origins) to ``device``; returns self."""
        self.device = torch.device(device)
        self._grid = self._grid.to(self.device)
        self.tile_origins_t = self.tile_origins_t.to(self.device)
        self._make_lookup_consts()
        if self._wp_grid is not None:
            self._bind_warp_grid()
        return self

    def _torch_current_stream(self) -> wp.Stream:
        """Torch's current stream on the grid's CUDA device, as a Warp stream, so the launch orders with the torch
        ops around it. Inside ``FaultLocoEnv._capture`` that is Warp's current stream too, and it must be reused:
        Warp keeps one record per stream handle, and a temporary ``wp.stream_from_torch`` of it would delete that
        record (with the capture begun on it) when dropped."""
        torch_stream = torch.cuda.current_stream(self.device)
        current = wp.get_stream(self._wp_device)
        return current if current.cuda_stream == torch_stream.cuda_stream else wp.stream_from_torch(torch_stream)

    def _bind_warp_grid(self) -> None:
        """The Warp view of the height grid on its device (zero-copy), and that Warp device, for the kernel."""
        wp.init()  # a no-op once Warp is up (the simulation starts it); the lookup may come first in tests
        self._wp_device = wp.device_from_torch(self.device)
        self._wp_grid = wp.from_torch(self._grid)

    def _make_lookup_consts(self) -> None:
        """Constants of :meth:`height_at` per query dtype, made once on the device: a captured CUDA graph may
        not copy host data, so the lookup must not build them per call."""
        def consts(dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
            lo = torch.tensor((self.x0, self.y0), dtype=dtype, device=self.device)  # grid origin (m)
            top = torch.tensor((self.nx - 1, self.ny - 1), dtype=dtype, device=self.device)  # last vertex index
            corners = torch.tensor((0, 1, self.nx, self.nx + 1), device=self.device)  # (0,0) (+x) (+y) (+x+y)
            return lo, torch.zeros_like(top), top, corners

        self._lookup_consts = {dtype: consts(dtype) for dtype in (torch.float32, torch.float64)}

    @property
    def heights_t(self) -> torch.Tensor:
        """The height grid as a torch tensor ``[ny, nx]`` on ``self.device`` (a view, do not modify)."""
        return self._grid.view(self.ny, self.nx)

    def height_at(self, xy: torch.Tensor) -> torch.Tensor:
        """Terrain surface height under world points ``xy[..., 2]`` -> ``[...]``.

        Reproduces MuJoCo's heightfield surface: the cell's two triangles split along the (x0,y0)-(x1,y1)
        diagonal, linear on each. Points outside the grid take the height of the nearest edge. Computes in
        ``xy``'s dtype (float32: ~1e-5 m; float64: vertex heights bit-exact); no host sync. ``xy`` must be
        on ``self.device`` (see :meth:`to`).
        """
        if self.kind == "plane":
            return torch.zeros(xy.shape[:-1], dtype=xy.dtype, device=xy.device)
        if self._grid.device != xy.device:
            raise ValueError(f"height_at: points on {xy.device} but the terrain grid on {self._grid.device}; "
                             f"call terrain.to(device) once")
        # u (along x) and v (along y) in cell units, processed together: one kernel per step, not two
        if xy.dtype not in self._lookup_consts:
            raise ValueError(f"height_at: points must be float32 or float64, got {xy.dtype}")
        lo, zero, top, corners = self._lookup_consts[xy.dtype]
        uv = ((xy - lo) / self.h).clamp(zero, top)
        # snap coordinates within rounding noise of a grid line onto it, so vertices return their stored
        # height exactly (changes the result by < 1e-4 cell * slope)
        snap = 2.0 * torch.finfo(uv.dtype).eps * max(self.nx, self.ny)
        nearest = uv.round()
        uv = torch.where((uv - nearest).abs() < snap, nearest, uv)
        ij = torch.minimum(uv.floor(), top - 1)
        f = uv - ij
        fx, fy = f[..., 0], f[..., 1]
        cell = ij.long()
        base = cell[..., 1] * self.nx + cell[..., 0]
        h00, h10, h01, h11 = self._grid[base[..., None] + corners].to(xy.dtype).unbind(-1)
        # lower-right triangle (fx >= fy): (0,0) (1,0) (1,1); upper-left (fx < fy): (0,0) (0,1) (1,1)
        lower = h00 + fx * (h10 - h00) + fy * (h11 - h10)
        upper = h00 + fy * (h01 - h00) + fx * (h11 - h01)
        return torch.where(fx >= fy, lower, upper)

    @torch.compiler.disable  # a Warp kernel: torch.compile of the env step calls it as it is
    def sample_around(
        self,
        anchors_xy: torch.Tensor,
        yaw: torch.Tensor,
        offsets: torch.Tensor,
        anchor_of_point: torch.Tensor,
        out: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Heights ``[N, P]`` at ``anchors_xy[n, anchor_of_point[j]] + rotate_xy(offsets[j], yaw[n])``, in one Warp
        kernel (:mod:`faultloco.envs.terrain_kernel`) instead of ~40 torch ops: the env's scans around its feet and
        base.

        Float32 only: ``anchors_xy`` ``[N, A, 2]``, ``yaw`` ``[N]``, ``offsets`` ``[P, 2]``, ``anchor_of_point``
        int32 ``[P]`` with values in ``[0, A)`` (a point with another value gets NaN: checking on the host would
        sync). Equal to :meth:`height_at` of those points to float32 rounding; writes into ``out`` ``[N, P]`` if
        given. No host sync and no allocation with host data, so it can be recorded in a CUDA graph: on CUDA it
        launches on torch's current stream, which orders it with the torch ops around it (and is the capture
        stream while one records).
        """
        _check_sample_args(anchors_xy, yaw, offsets, anchor_of_point, out, self._grid.device)
        n, p = anchors_xy.shape[0], offsets.shape[0]
        if out is None:
            out = torch.empty(n, p, dtype=torch.float32, device=anchors_xy.device)
        if self.kind == "plane":
            return out.zero_()
        if self._wp_grid is None:
            self._bind_warp_grid()
        stream = self._torch_current_stream() if self.device.type == "cuda" else None
        snap = 2.0 * torch.finfo(torch.float32).eps * max(self.nx, self.ny)  # height_at's, in cell units
        wp.launch(
            sample_around_kernel,
            dim=(n, p),
            inputs=[self._wp_grid, self.x0, self.y0, self.h, self.nx, self.ny, snap,
                    _warp_view(anchors_xy.contiguous(), wp.vec2), _warp_view(yaw),
                    _warp_view(offsets.contiguous(), wp.vec2), _warp_view(anchor_of_point)],
            outputs=[_warp_view(out)],
            device=self._wp_device,
            stream=stream,
        )
        return out

    # ------------------------------------------------------------------------------------------------------
    def add_to_spec(self, spec: mujoco.MjSpec, name: str = "terrain") -> mujoco.MjsGeom:
        """Add the ground to ``spec``: one heightfield asset + geom named ``name``, or a plane; returns the geom.

        With ``hfield_block_tiles`` K > 0 the grid goes in as one heightfield per block of K x K tiles (the
        border in blocks of the same size, the last ones shorter), named ``name_<i>_<j>``; neighbours share their
        edge samples, so the surface is the same (to float32 rounding of each block's own scale, under 1e-6 m).
        Each block's geom box reaches only its own highest sample, so MuJoCo-Warp's broadphase passes a robot
        sphere only to the blocks under it that it can touch, not the whole terrain's (docs/benchmarks.md,
        "Twenty-first session"). ``geoms`` lists every geom added; the first is returned.

        Each geom has friction (cfg.friction, 0.005, 0.0001), condim 3, contype = conaffinity = 1 (robot
        colliders have contype 1 / conaffinity 0, so they touch it but not each other), group 0.
        """
        friction = [float(self.cfg.friction), 0.005, 0.0001]
        common = dict(friction=friction, condim=3, contype=1, conaffinity=1, group=0)
        if self.kind == "plane":
            self.geoms = [spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], name=name,
                                                  rgba=[0.5, 0.55, 0.6, 1.0], **common)]
            return self.geoms[0]
        if self.cfg.hfield_block_tiles == 0:
            blocks = [(name, slice(0, self.ny), slice(0, self.nx), self._hfield_data, self.hfield_z, self.hfield_zscale)]
        else:
            n = self.cfg.hfield_block_tiles * int(round(self.tile_size / self.h))
            blocks = []
            for i in range(-(-(self.ny - 1) // n)):
                for j in range(-(-(self.nx - 1) // n)):
                    rows, cols = slice(i * n, min((i + 1) * n, self.ny - 1) + 1), slice(j * n, min((j + 1) * n, self.nx - 1) + 1)
                    data, z, zscale = _quantise(self.heights[rows, cols].astype(np.float64), flat_scale=1e-3)
                    blocks.append((f"{name}_{i}_{j}", rows, cols, data, z, zscale))
        self.geoms = []
        for geom_name, rows, cols, data, z, zscale in blocks:
            nrow, ncol = data.shape
            sx, sy = 0.5 * (ncol - 1) * self.h, 0.5 * (nrow - 1) * self.h
            spec.add_hfield(name=geom_name, nrow=nrow, ncol=ncol, size=[sx, sy, zscale, float(self.cfg.base_depth)],
                            userdata=data.reshape(-1))
            x = self.x0 + cols.start * self.h + sx
            y = self.y0 + rows.start * self.h + sy
            self.geoms.append(spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=geom_name,
                                                      name=geom_name, pos=[x, y, z], rgba=[0.45, 0.5, 0.55, 1.0],
                                                      **common))
        return self.geoms[0]

    # ------------------------------------------------------------------------------------------------------
    def tile_of(self, xy: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(row, col) long tensors of the tile under ``xy[..., 2]``, clamped to the tile range."""
        T = self.tile_size
        r = torch.floor((xy[..., 0] + 0.5 * self.num_rows * T) / T).long().clamp(0, self.num_rows - 1)
        c = torch.floor((xy[..., 1] + 0.5 * self.num_cols * T) / T).long().clamp(0, self.num_cols - 1)
        return r, c

    def __repr__(self) -> str:
        return (
            f"Terrain(kind={self.kind!r}, rows={self.num_rows}, cols={self.num_cols}, tile={self.tile_size} m, "
            f"grid={self.ny}x{self.nx} @ {self.h} m, types={self.type_names})"
        )
