"""The terrain lookup of the env's state pass as one Warp kernel (:meth:`faultloco.envs.terrain.Terrain.sample_around`).

Why: in torch, rotating the scan points by the yaw, adding the anchors and interpolating the heightfield is about
40 elementwise kernels over [N, P] points per state pass; at 16k envs each costs more in launch and memory traffic
than the arithmetic (about 1.3 ms per step on an H100). The kernel does it all per (env, point) in registers.

It computes what ``anchor + rotate_xy(offset, yaw)`` followed by ``Terrain.height_at`` does in float32, in the same
order of operations, so the two agree to float32 rounding (vertices exactly).
"""

from __future__ import annotations

import warp as wp

wp.set_module_options({"enable_backward": False})  # no autodiff through the lookup: compiles faster


@wp.func
def _grid_coordinate(p: float, origin: float, h: float, last: int, snap: float):
    """Position along one grid axis in cell units, clamped to [0, last]; within ``snap`` of a grid line it is put
    on the line, so a vertex returns its stored height exactly (as ``height_at``)."""
    u = wp.clamp((p - origin) / h, 0.0, float(last))
    nearest = wp.rint(u)
    if wp.abs(u - nearest) < snap:
        u = nearest
    return u


@wp.kernel
def sample_around_kernel(
    grid: wp.array(dtype=float),
    x0: float,
    y0: float,
    h: float,
    nx: int,
    ny: int,
    snap: float,
    anchors: wp.array2d(dtype=wp.vec2),
    yaw: wp.array(dtype=float),
    offsets: wp.array(dtype=wp.vec2),
    anchor_of_point: wp.array(dtype=int),
    heights: wp.array2d(dtype=float),
):
    """One thread per (env, point): the surface height at ``anchors[env, anchor_of_point[j]] + R(yaw[env]) @
    offsets[j]`` on the row-major ``[ny, nx]`` height grid with vertex (0, 0) at (x0, y0) and spacing h.

    Each cell is two triangles split along its (0,0)-(1,1) diagonal, as MuJoCo's heightfield; outside the grid
    the nearest edge's height. Nothing is read out of bounds: an anchor index outside ``[0, A)`` gives NaN, and
    cell indices are clamped, for non-finite points too.
    """
    n, j = wp.tid()
    k = anchor_of_point[j]
    if k < 0 or k >= anchors.shape[1]:
        heights[n, j] = wp.nan
        return
    c = wp.cos(yaw[n])
    s = wp.sin(yaw[n])
    o = offsets[j]
    a = anchors[n, k]
    u = _grid_coordinate(a[0] + (c * o[0] - s * o[1]), x0, h, nx - 1, snap)
    v = _grid_coordinate(a[1] + (s * o[0] + c * o[1]), y0, h, ny - 1, snap)
    col = wp.clamp(int(wp.floor(u)), 0, nx - 2)
    row = wp.clamp(int(wp.floor(v)), 0, ny - 2)
    fx = u - float(col)
    fy = v - float(row)
    base = row * nx + col
    h00 = grid[base]
    h10 = grid[base + 1]
    h01 = grid[base + nx]
    h11 = grid[base + nx + 1]
    if fx >= fy:  # lower-right triangle (0,0) (1,0) (1,1)
        heights[n, j] = h00 + fx * (h10 - h00) + fy * (h11 - h10)
    else:  # upper-left triangle (0,0) (0,1) (1,1)
        heights[n, j] = h00 + fy * (h01 - h00) + fx * (h11 - h01)
