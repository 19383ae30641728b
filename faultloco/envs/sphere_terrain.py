"""Sphere-on-heightfield contacts computed in closed form, in place of MuJoCo-Warp's general heightfield CCD
(``sim.terrain_contacts: spheres``, the rough tasks' default; ``mujoco`` brings MuJoCo-Warp's back).

Why: on an H100 MuJoCo-Warp's ``ccd_hfield_kernel`` is a third of the env step's kernel time (5.5 of 14.9 ms at
16,384 envs, docs/benchmarks.md), though a walking robot touches the terrain with about two of its 23 spheres.
It runs GJK/EPA on the triangular prisms under a sphere that reach it and keeps up to 50 candidate contacts per
pair in local memory. For a sphere the answer is elementary: the closest point of each triangle of the cells under it.

What: one thread per (world, robot sphere). The terrain is the env's own height grid (``Terrain.heights``, the
surface MuJoCo collides against, same triangulation: each cell split along its (x0, y0)-(x1, y1) diagonal).
The deepest triangle gives the first contact; further triangles that touch give a contact only if their normal
differs from every contact's so far by more than ``DISTINCT_NORMAL_COS`` (a sphere in a stair's inner corner
touches two faces), up to ``MAX_CONTACTS`` per sphere. On flat ground a sphere gets one contact, where MuJoCo's
prisms give 1.47 per foot in contact (47 % of feet two, a few millimetres apart; ``probe_contacts.py``). A
sphere whose centre is below the surface (deeper than its radius) is pushed out along the normal of the
triangle under its centre. The contacts' parameters come from MuJoCo-Warp's own ``contact_margin_gap`` and
``contact_material_params`` (priority, per-world friction) and are written with its ``write_contact``, with the
terrain as geom 1 and the sphere as geom 2, as its heightfield kernel orders them.

How: the terrain geoms collide with nothing in MuJoCo (contype = conaffinity = 0), and the kernel runs right
after MuJoCo-Warp's collision stage through the :mod:`faultloco.envs.collision_seam`, so it is part of every
``mjw.step`` and of captured graphs.
"""

from __future__ import annotations

import mujoco
import torch
import warp as wp
from mujoco_warp._src.collision_core import contact_margin_gap, contact_material_params, write_contact
from mujoco_warp._src.math import make_frame
from mujoco_warp._src.types import vec5

from faultloco.envs import collision_seam

MAX_CONTACTS = 4  # per sphere, as MuJoCo-Warp's heightfield kernel emits at most per pair
DISTINCT_NORMAL_COS = 0.99  # a further contact only where the surface turns by more than about 8 degrees
_BIG = 1.0e10


@wp.func
def closest_on_triangle(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec3:
    """The point of triangle abc closest to p (Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = wp.dot(ab, ap)
    d2 = wp.dot(ac, ap)
    if d1 <= 0.0 and d2 <= 0.0:
        return a
    bp = p - b
    d3 = wp.dot(ab, bp)
    d4 = wp.dot(ac, bp)
    if d3 >= 0.0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return a + ab * (d1 / (d1 - d3))
    cp = p - c
    d5 = wp.dot(ab, cp)
    d6 = wp.dot(ac, cp)
    if d6 >= 0.0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return a + ac * (d2 / (d2 - d6))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


@wp.func
def grid_vertex(grid: wp.array[float], x0: float, y0: float, h: float, nx: int, i: int, j: int) -> wp.vec3:
    """Vertex (row i along y, column j along x) of the height grid, in world coordinates."""
    return wp.vec3(x0 + float(j) * h, y0 + float(i) * h, grid[i * nx + j])


@wp.func
def cell_triangle(grid: wp.array[float], x0: float, y0: float, h: float, nx: int, i: int, j: int, t: int):
    """Triangle t (0: the +x side of the diagonal, 1: the +y side) of cell (i, j): its corners and upward unit
    normal."""
    v00 = grid_vertex(grid, x0, y0, h, nx, i, j)
    v11 = grid_vertex(grid, x0, y0, h, nx, i + 1, j + 1)
    other = grid_vertex(grid, x0, y0, h, nx, i, j + 1)
    if t == 1:
        other = grid_vertex(grid, x0, y0, h, nx, i + 1, j)
    n = wp.cross(other - v00, v11 - v00)
    if n[2] < 0.0:
        n = -n
    return v00, other, v11, wp.normalize(n)


@wp.func
def sphere_triangle(center: wp.vec3, radius: float, a: wp.vec3, b: wp.vec3, c: wp.vec3):
    """(signed distance, closest terrain point, unit normal from the terrain to the sphere) of a sphere whose
    centre is above the surface, against one triangle."""
    q = closest_on_triangle(center, a, b, c)
    offset = center - q
    length = wp.length(offset)
    if length < 1.0e-9:  # the centre on the triangle itself: no direction from the offset
        return -radius, q, wp.vec3(0.0, 0.0, 1.0)
    return length - radius, q, offset / length


@wp.func
def triangle_under(grid: wp.array[float], x0: float, y0: float, h: float, nx: int, ny: int, p: wp.vec3):
    """The cell (i, j) and triangle t under the point's xy (clamped to the grid), as Terrain.height_at picks it."""
    u = wp.clamp((p[0] - x0) / h, 0.0, float(nx - 1))
    v = wp.clamp((p[1] - y0) / h, 0.0, float(ny - 1))
    j = wp.min(int(wp.floor(u)), nx - 2)
    i = wp.min(int(wp.floor(v)), ny - 2)
    t = int(0)
    if u - float(j) < v - float(i):
        t = 1
    return i, j, t


@wp.kernel
def sphere_heightfield_kernel(
    # Model:
    naconmax: int,
    geom_condim: wp.array[int],
    geom_priority: wp.array[int],
    geom_solmix: wp.array2d[float],
    geom_solref: wp.array2d[wp.vec2],
    geom_solimp: wp.array2d[vec5],
    geom_friction: wp.array2d[wp.vec3],
    geom_adhesion: wp.array2d[float],
    geom_margin: wp.array2d[float],
    geom_gap: wp.array2d[float],
    geom_size: wp.array2d[wp.vec3],
    pair_dim: wp.array[int],
    pair_solref: wp.array2d[wp.vec2],
    pair_solreffriction: wp.array2d[wp.vec2],
    pair_solimp: wp.array2d[vec5],
    pair_margin: wp.array2d[float],
    pair_gap: wp.array2d[float],
    pair_adhesion: wp.array2d[float],
    pair_friction: wp.array2d[vec5],
    # Data in:
    geom_xpos: wp.array2d[wp.vec3],
    # Terrain:
    grid: wp.array[float],
    x0: float,
    y0: float,
    h: float,
    nx: int,
    ny: int,
    terrain_geom: int,
    spheres: wp.array[int],
    # Data out:
    contact_dist: wp.array[float],
    contact_pos: wp.array[wp.vec3],
    contact_frame: wp.array[wp.mat33],
    contact_includemargin: wp.array[float],
    contact_friction: wp.array[vec5],
    contact_solref: wp.array[wp.vec2],
    contact_solreffriction: wp.array[wp.vec2],
    contact_solimp: wp.array[vec5],
    contact_dim: wp.array[int],
    contact_geom: wp.array[wp.vec2i],
    contact_efc_address: wp.array2d[int],
    contact_worldid: wp.array[int],
    contact_type: wp.array[int],
    contact_geomcollisionid: wp.array[int],
    contact_adhesion: wp.array[float],
    nacon: wp.array[int],
):
    worldid, k = wp.tid()
    g = spheres[k]
    geoms = wp.vec2i(terrain_geom, g)
    center = geom_xpos[worldid, g]
    radius = geom_size[worldid % geom_size.shape[0], g][0]
    margin, gap = contact_margin_gap(geom_margin, geom_gap, pair_margin, pair_gap, geoms, -1, worldid)
    reach = radius + margin + gap

    # the cells under the sphere's box, clamped to the grid
    j0 = wp.clamp(int(wp.floor((center[0] - reach - x0) / h)), 0, nx - 2)
    j1 = wp.clamp(int(wp.floor((center[0] + reach - x0) / h)), 0, nx - 2)
    i0 = wp.clamp(int(wp.floor((center[1] - reach - y0) / h)), 0, ny - 2)
    i1 = wp.clamp(int(wp.floor((center[1] + reach - y0) / h)), 0, ny - 2)

    # cheap rejection: the sphere's bottom above every vertex of those cells
    top = float(-_BIG)
    for i in range(i0, i1 + 2):
        for j in range(j0, j1 + 2):
            top = wp.max(top, grid[i * nx + j])
    if center[2] - reach > top:
        return

    # the first contact: a centre below the surface goes out along the normal of the triangle under it (and gets
    # no other contact); otherwise the nearest triangle
    iu, ju, tu = triangle_under(grid, x0, y0, h, nx, ny, center)
    a, b, c, up = cell_triangle(grid, x0, y0, h, nx, iu, ju, tu)
    below = wp.dot(center - a, up)
    deep = below < 0.0
    best = below - radius
    best_q = center - up * below
    best_n = up
    if not deep:
        best = float(_BIG)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for t in range(2):
                    a, b, c, up = cell_triangle(grid, x0, y0, h, nx, i, j, t)
                    dist, q, n = sphere_triangle(center, radius, a, b, c)
                    if dist < best:
                        best = dist
                        best_q = q
                        best_n = n
    if best >= margin + gap:
        return
    condim, friction, solref, solreffriction, solimp, adhesion = contact_material_params(
        geom_condim, geom_priority, geom_solmix, geom_solref, geom_solimp, geom_friction, geom_adhesion,
        pair_dim, pair_solref, pair_solreffriction, pair_solimp, pair_adhesion, pair_friction, geoms, -1, worldid,
    )
    no_pair = wp.vec2i(-1, -1)
    write_contact(
        naconmax, 0, best, best_q + best_n * (0.5 * best), make_frame(best_n), margin, gap, condim, friction,
        solref, solreffriction, solimp, adhesion, geoms, no_pair, worldid,
        contact_dist, contact_pos, contact_frame, contact_includemargin, contact_friction, contact_solref,
        contact_solreffriction, contact_solimp, contact_dim, contact_geom, contact_efc_address, contact_worldid,
        contact_type, contact_geomcollisionid, contact_adhesion, nacon,
    )
    if deep:
        return

    # further faces the sphere touches, if they face another way (an inner corner)
    n1 = best_n
    n2 = wp.vec3(0.0)
    n3 = wp.vec3(0.0)
    count = int(1)
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            for t in range(2):
                a, b, c, up = cell_triangle(grid, x0, y0, h, nx, i, j, t)
                dist, q, n = sphere_triangle(center, radius, a, b, c)
                distinct = count < wp.static(MAX_CONTACTS) and dist < margin + gap
                distinct = distinct and wp.dot(n, n1) <= wp.static(DISTINCT_NORMAL_COS)
                distinct = distinct and (count < 2 or wp.dot(n, n2) <= wp.static(DISTINCT_NORMAL_COS))
                distinct = distinct and (count < 3 or wp.dot(n, n3) <= wp.static(DISTINCT_NORMAL_COS))
                if distinct:
                    write_contact(
                        naconmax, count, dist, q + n * (0.5 * dist), make_frame(n), margin, gap, condim,
                        friction, solref, solreffriction, solimp, adhesion, geoms, no_pair, worldid,
                        contact_dist, contact_pos, contact_frame, contact_includemargin, contact_friction,
                        contact_solref, contact_solreffriction, contact_solimp, contact_dim, contact_geom,
                        contact_efc_address, contact_worldid, contact_type, contact_geomcollisionid,
                        contact_adhesion, nacon,
                    )
                    if count == 1:
                        n2 = n
                    elif count == 2:
                        n3 = n
                    count += 1


def terrain_spheres(mjm: mujoco.MjModel, terrain_geoms: list[int]) -> list[int]:
    """The robot colliders that can touch the terrain geoms; each must be a sphere."""
    contype = int(mjm.geom_contype[terrain_geoms[0]])
    conaffinity = int(mjm.geom_conaffinity[terrain_geoms[0]])
    out = []
    for g in range(mjm.ngeom):
        if g in terrain_geoms or mjm.geom_bodyid[g] == 0:
            continue
        if not (mjm.geom_contype[g] & conaffinity or contype & mjm.geom_conaffinity[g]):
            continue
        if mjm.geom_type[g] != mujoco.mjtGeom.mjGEOM_SPHERE:
            name = mujoco.mj_id2name(mjm, mujoco.mjtObj.mjOBJ_GEOM, g) or str(g)
            raise ValueError(f"sim.terrain_contacts: spheres needs sphere colliders; geom {name!r} is not one")
        out.append(g)
    return out


class SphereTerrainContacts:
    """The kernel's fixed inputs for one simulation; :meth:`launch` adds the contacts of the current poses."""

    def __init__(self, mjm: mujoco.MjModel, terrain_geoms: list[int], grid: torch.Tensor, x0: float, y0: float,
                 h: float, nx: int, ny: int) -> None:
        if not terrain_geoms:
            raise ValueError("sim.terrain_contacts: spheres needs a heightfield terrain")
        if any(mjm.geom_type[g] != mujoco.mjtGeom.mjGEOM_HFIELD for g in terrain_geoms):
            raise ValueError("sim.terrain_contacts: spheres needs a heightfield terrain, not a plane")
        self.spheres_list = terrain_spheres(mjm, terrain_geoms)
        self.terrain_geoms = [int(g) for g in terrain_geoms]
        self.terrain_geom = self.terrain_geoms[0]
        self._grid_t = grid.to(torch.float32).contiguous().reshape(-1)  # kept alive: the Warp array is a view
        self.grid = wp.from_torch(self._grid_t)
        self.x0, self.y0, self.h, self.nx, self.ny = float(x0), float(y0), float(h), int(nx), int(ny)
        self.spheres = wp.array(self.spheres_list, dtype=int, device=self.grid.device)

    @classmethod
    def for_terrain(cls, mjm: mujoco.MjModel, terrain, device: torch.device | str) -> SphereTerrainContacts:  # noqa: ANN001
        """The kernel for the robot spheres of ``mjm`` on ``terrain`` (a :class:`~faultloco.envs.terrain.Terrain`
        whose geoms are in ``mjm``), its height grid on ``device``."""
        if terrain is None or terrain.kind != "heightfield":
            raise ValueError("sim.terrain_contacts: spheres needs a heightfield terrain")
        geoms = [mujoco.mj_name2id(mjm, mujoco.mjtObj.mjOBJ_GEOM, g.name) for g in terrain.geoms]
        grid = torch.as_tensor(terrain.heights, device=device)
        return cls(mjm, geoms, grid, terrain.x0, terrain.y0, terrain.h, terrain.nx, terrain.ny)

    @staticmethod
    def disable_mujoco_pairs(mjm: mujoco.MjModel, terrain_geoms: list[int]) -> None:
        """MuJoCo no longer collides the terrain geoms with anything (this kernel does, for the spheres)."""
        for g in terrain_geoms:
            mjm.geom_contype[g] = 0
            mjm.geom_conaffinity[g] = 0

    def launch(self, m, d) -> None:  # noqa: ANN001
        c = d.contact
        wp.launch(
            sphere_heightfield_kernel,
            dim=(d.nworld, len(self.spheres_list)),
            inputs=[
                d.naconmax, m.geom_condim, m.geom_priority, m.geom_solmix, m.geom_solref, m.geom_solimp,
                m.geom_friction, m.geom_adhesion, m.geom_margin, m.geom_gap, m.geom_size, m.pair_dim, m.pair_solref,
                m.pair_solreffriction, m.pair_solimp, m.pair_margin, m.pair_gap, m.pair_adhesion, m.pair_friction,
                d.geom_xpos, self.grid, self.x0, self.y0, self.h, self.nx, self.ny, self.terrain_geom, self.spheres,
            ],
            outputs=[c.dist, c.pos, c.frame, c.includemargin, c.friction, c.solref, c.solreffriction, c.solimp,
                     c.dim, c.geom, c.efc_address, c.worldid, c.type, c.geomcollisionid, c.adhesion, d.nacon],
        )

    def install(self, d) -> None:  # noqa: ANN001
        """Add the contacts right after MuJoCo-Warp's collision stage in every step of ``d`` from now on."""
        collision_seam.register(d, "sim.terrain_contacts", self.launch, order=0)
