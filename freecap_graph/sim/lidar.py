"""Spinning multi-beam LiDAR: ray casting against posed meshes and the ground plane.

Ray casting works on the sensor's ray grid (beam x azimuth column) rather than on a BVH:
each triangle's vertices are mapped to continuous grid coordinates, the grid rays inside
the triangle's bounding box become candidate (ray, triangle) pairs, and a vectorised
Moller-Trumbore test keeps the closest hit per ray. Only rays that can meet a triangle are
ever tested, so the cost follows the number of triangles and the people's angular size,
not the 262k rays of a sweep. (Building an embree scene through ``embreex`` costs about
0.45 s per 200k triangles on this machine, every sweep, since the bodies move; the grid
caster needs tens of milliseconds.) Hits are ``origin + t * direction`` with ``t`` from the
float64 triangle test, so they lie on the mesh surface to rounding. The ground ``z = 0``
is intersected analytically; people occlude each other, the clutter and the ground.

The same caster renders pinhole images (``freecap_graph.sim.render``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from freecap_graph.sim.params import LidarParams

GROUND = -1  # owner code of ground returns; clutter object k has owner -2 - k
_GRID_MARGIN = 0.02  # in grid units: covers the curvature of triangle edges on the sphere


# --- generic grid ray caster ------------------------------------------------------------

def expand_pairs(row_lo: np.ndarray, row_hi: np.ndarray, col_lo: np.ndarray,
                 col_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Enumerate the grid cells inside each triangle's integer bounding box.

    Args:
        row_lo, row_hi, col_lo, col_hi: (M,) inclusive integer ranges (empty if lo > hi).
    Returns:
        tri (K,), row (K,), col (K,) int64: one entry per candidate (triangle, ray) pair.
    """
    nr = np.maximum(row_hi - row_lo + 1, 0)
    nc = np.maximum(col_hi - col_lo + 1, 0)
    n = nr * nc
    tri = np.repeat(np.arange(len(n)), n)
    if len(tri) == 0:
        z = np.zeros(0, np.int64)
        return z, z, z
    start = np.cumsum(n) - n
    local = np.arange(len(tri)) - start[tri]
    ncol = nc[tri]
    return tri, row_lo[tri] + local // ncol, col_lo[tri] + local % ncol


def intersect_pairs(origin: np.ndarray, directions: np.ndarray, tri: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Moller-Trumbore ray/triangle test, float64, one ray per triangle.

    Args:
        origin: (3,) common ray origin.
        directions: (K, 3) unit ray directions.
        tri: (K, 3, 3) triangle vertices.
    Returns:
        hit (K,) bool, t (K,) distance along the ray (inf where no hit).
    """
    v0 = tri[:, 0]
    e1 = tri[:, 1] - v0
    e2 = tri[:, 2] - v0
    p = np.cross(directions, e2)
    det = np.einsum("ka,ka->k", e1, p)
    ok = np.abs(det) > 1e-15
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = origin - v0
    u = np.einsum("ka,ka->k", s, p) * inv
    q = np.cross(s, e1)
    v = np.einsum("ka,ka->k", directions, q) * inv
    t = np.einsum("ka,ka->k", e2, q) * inv
    hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > 0.0)
    return hit, np.where(hit, t, np.inf)


def _min_max3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Element-wise min and max of three arrays (much faster than reducing an axis of 3)."""
    return np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)


def closest_per_ray(ray_id: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Indices of the closest pair for every distinct ray id (sorted by ray id)."""
    if len(ray_id) == 0:
        return np.zeros(0, np.int64)
    order = np.lexsort((t, ray_id))
    first = np.ones(len(order), bool)
    first[1:] = ray_id[order[1:]] != ray_id[order[:-1]]
    return order[first]


# --- the LiDAR --------------------------------------------------------------------------

@dataclass(frozen=True)
class LidarGeometry:
    """Beam and column layout of a spinning LiDAR.

    Attributes:
        origin_w: (3,) optical centre in the world, metres.
        elevations_rad: (B,) beam elevations, increasing.
        num_columns: azimuth columns per revolution; column ``a`` looks at azimuth
            ``2 pi a / num_columns`` (counter-clockwise from world +x).
        ray_directions: (B * A, 3) unit direction of each ray id, derived.
    """

    origin_w: np.ndarray
    elevations_rad: np.ndarray
    num_columns: int
    ray_directions: np.ndarray = field(repr=False, default=None)

    def __post_init__(self) -> None:
        if self.ray_directions is None:  # the (B * A, 3) table of unit ray directions
            el = self.elevations_rad[:, None]
            az = np.arange(self.num_columns)[None] * (2.0 * np.pi / self.num_columns)
            d = np.stack(np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                             np.sin(el)), axis=-1)
            object.__setattr__(self, "ray_directions", d.reshape(-1, 3))

    @staticmethod
    def from_params(p: LidarParams) -> LidarGeometry:
        el = np.deg2rad(np.linspace(p.vfov_min_deg, p.vfov_max_deg, p.beams))
        return LidarGeometry(np.array([0.0, 0.0, p.mount_height_m]), el, p.azimuth_steps)

    @property
    def num_beams(self) -> int:
        return len(self.elevations_rad)

    def directions(self, ray_id: np.ndarray) -> np.ndarray:
        """(K, 3) unit directions of rays ``beam * num_columns + column``."""
        return self.ray_directions[ray_id]

    def grid_coords(self, points_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (beam, column) coordinates of points, columns unwrapped around the
        points' mean azimuth (valid for an object that does not surround the sensor)."""
        rel = points_w - self.origin_w
        az = np.arctan2(rel[:, 1], rel[:, 0])
        mean = rel.mean(axis=0)
        az_c = np.arctan2(mean[1], mean[0])
        az = az_c + (az - az_c + np.pi) % (2.0 * np.pi) - np.pi
        el = np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1]))
        e = self.elevations_rad
        de = (e[-1] - e[0]) / max(len(e) - 1, 1)
        row = (el - e[0]) / de if len(e) > 1 else np.zeros_like(el)
        return row, az / (2.0 * np.pi / self.num_columns)


@dataclass(frozen=True)
class MeshObject:
    """A posed triangle mesh in one sweep.

    Attributes:
        vertices_w: (V, 3) world-frame vertices, metres.
        faces: (F, 3) int vertex indices.
        owner: person index (>= 0) or clutter code (-2 - k).
    """

    vertices_w: np.ndarray
    faces: np.ndarray
    owner: int


@dataclass(frozen=True)
class Sweep:
    """The returns of one sweep, before range noise, ordered by ray id.

    Attributes:
        ray_id: (N,) int64 ``beam * num_columns + column``.
        points_w: (N, 3) float64 exact hit points, metres.
        range_m: (N,) distance from the optical centre.
        owner: (N,) int32 person index, ``GROUND`` or clutter code.
        face: (N,) int64 triangle index within the owner's mesh (-1 for the ground).
        owners: (O,) owner codes of the sweep's mesh objects.
        visible_rays: (O,) rays that hit the object first.
        occluded_rays: (O,) rays that hit the object behind something else.
    """

    ray_id: np.ndarray
    points_w: np.ndarray
    range_m: np.ndarray
    owner: np.ndarray
    face: np.ndarray
    owners: np.ndarray
    visible_rays: np.ndarray
    occluded_rays: np.ndarray

    def occluded_frac(self) -> np.ndarray:
        """(O,) share of each object's rays blocked by something closer."""
        tot = self.visible_rays + self.occluded_rays
        return np.where(tot > 0, self.occluded_rays / np.maximum(tot, 1), 0.0)


def cast_sweep(geom: LidarGeometry, lp: LidarParams, objects: list[MeshObject],
               ground_keep: str, rng: np.random.Generator) -> Sweep:
    """Cast one sweep against mesh objects and the ground.

    Args:
        geom: LiDAR layout.
        lp: range limits.
        objects: posed meshes (people, clutter).
        ground_keep: ``all`` (every ground return), ``thin`` (a random
            ``lp.ground_keep_frac`` of them) or ``none``.
        rng: draws the thinning.
    """
    o = geom.origin_w
    A = geom.num_columns
    tri_all, ray_all, obj_all, face_all = [], [], [], []
    voff = np.cumsum([0] + [len(ob.vertices_w) for ob in objects])
    for k, ob in enumerate(objects):
        row, col = geom.grid_coords(ob.vertices_w)
        f = ob.faces
        rmin, rmax = _min_max3(row[f[:, 0]], row[f[:, 1]], row[f[:, 2]])
        cmin, cmax = _min_max3(col[f[:, 0]], col[f[:, 1]], col[f[:, 2]])
        r_lo = np.maximum(np.ceil(rmin - _GRID_MARGIN), 0).astype(np.int64)
        r_hi = np.minimum(np.floor(rmax + _GRID_MARGIN), geom.num_beams - 1).astype(np.int64)
        c_lo = np.ceil(cmin - _GRID_MARGIN).astype(np.int64)
        c_hi = np.floor(cmax + _GRID_MARGIN).astype(np.int64)
        t_idx, r, c = expand_pairs(r_lo, r_hi, c_lo, c_hi)
        tri_all.append(f[t_idx] + voff[k])
        face_all.append(t_idx)
        ray_all.append(r * A + np.mod(c, A))
        obj_all.append(np.full(len(t_idx), k, np.int64))
    owners = np.array([ob.owner for ob in objects], np.int64)
    if objects:
        ray_id = np.concatenate(ray_all)
        obj = np.concatenate(obj_all)
        face = np.concatenate(face_all)
        verts = np.concatenate([np.asarray(ob.vertices_w, np.float64) for ob in objects])
        tri = verts[np.concatenate(tri_all)]
        hit, t = intersect_pairs(o, geom.directions(ray_id), tri)
        ray_id, obj, face, t = ray_id[hit], obj[hit], face[hit], t[hit]
    else:
        ray_id = obj = face = np.zeros(0, np.int64)
        t = np.zeros(0)

    # Ground: beams below the horizon meet z = 0 at a fixed range on every column.
    el = geom.elevations_rad
    down = np.flatnonzero(el < 0)
    g_range = o[2] / np.sin(-el[down])
    ok = (g_range >= lp.min_range_m) & (g_range <= lp.max_range_m)
    down, g_range = down[ok], g_range[ok]
    if ground_keep == "none" or len(down) == 0:
        g_ray, g_t = np.zeros(0, np.int64), np.zeros(0)
    else:
        g_ray = (down[:, None] * A + np.arange(A)[None]).ravel()
        g_t = np.repeat(g_range, A)
        if ground_keep == "thin":
            keep = rng.random(len(g_ray)) < lp.ground_keep_frac
            g_ray, g_t = g_ray[keep], g_t[keep]
    # Every ground ray (kept or not) may hide a mesh hit behind it; mesh hits may hide the
    # ground. Compare per ray with the analytic ground range.
    ground_range_of = np.full(geom.num_beams, np.inf)
    ground_range_of[down] = g_range
    mesh_ground_t = ground_range_of[ray_id // A]
    in_front = t < mesh_ground_t
    sel = closest_per_ray(ray_id[in_front], t[in_front])
    idx = np.flatnonzero(in_front)[sel]
    # Occlusion statistics: per object, the rays meeting it that it is first on, and the
    # rays meeting it behind something else (another mesh or the ground).
    win_ray, win_obj = ray_id[idx], obj[idx]  # sorted by ray id
    nobj = max(len(objects), 1)
    vis = np.zeros(len(objects), np.int64)
    occ = np.zeros(len(objects), np.int64)
    if len(ray_id):
        r_u, o_u = np.divmod(np.unique(ray_id * nobj + obj), nobj)
        first = np.full(len(r_u), -1, np.int64)
        if len(win_ray):
            p = np.minimum(np.searchsorted(win_ray, r_u), len(win_ray) - 1)
            found = win_ray[p] == r_u
            first[found] = win_obj[p[found]]
        vis = np.bincount(o_u[first == o_u], minlength=len(objects))
        occ = np.bincount(o_u[first != o_u], minlength=len(objects))

    m_ray, m_t, m_obj, m_face = ray_id[idx], t[idx], obj[idx], face[idx]
    rng_ok = (m_t >= lp.min_range_m) & (m_t <= lp.max_range_m)
    m_ray, m_t, m_obj, m_face = m_ray[rng_ok], m_t[rng_ok], m_obj[rng_ok], m_face[rng_ok]
    # Ground rays whose mesh hit is closer are not ground returns.
    if len(g_ray):
        blocked = np.isin(g_ray, ray_id[idx])
        g_ray, g_t = g_ray[~blocked], g_t[~blocked]
    all_ray = np.concatenate([m_ray, g_ray])
    order = np.argsort(all_ray, kind="stable")
    all_ray = all_ray[order]
    all_t = np.concatenate([m_t, g_t])[order]
    all_owner = np.concatenate([owners[m_obj] if len(m_obj) else np.zeros(0, np.int64),
                                np.full(len(g_ray), GROUND)])[order].astype(np.int32)
    all_face = np.concatenate([m_face, np.full(len(g_ray), -1)])[order]
    pts = o + geom.directions(all_ray) * all_t[:, None]
    if len(g_ray):
        pts[all_owner == GROUND, 2] = 0.0  # exactly on the plane (rounding of the sine)
    return Sweep(all_ray, pts, all_t, all_owner, all_face, owners, vis, occ)


def add_range_noise(geom: LidarGeometry, sweep: Sweep, sigma_m: float,
                    rng: np.random.Generator) -> np.ndarray:
    """(N, 3) float32 points with Gaussian noise along each ray."""
    if sigma_m <= 0 or len(sweep.ray_id) == 0:
        return sweep.points_w.astype(np.float32)
    r = sweep.range_m + rng.normal(0.0, sigma_m, len(sweep.range_m))
    return (geom.origin_w + geom.directions(sweep.ray_id) * r[:, None]).astype(np.float32)
