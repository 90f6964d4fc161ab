"""LiDAR ray casting: hits on the mesh surface, agreement with embree, occlusion, ground."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from freecap_graph.sim.lidar import (
    GROUND,
    LidarGeometry,
    MeshObject,
    add_range_noise,
    cast_sweep,
    expand_pairs,
)
from freecap_graph.sim.params import LidarParams
from freecap_graph.sim.scene import R_YUP_TO_ZUP


def _person(model, xy, yaw=0.0, owner=0, arm_deg=0.0):
    """A standing body at ``xy`` in the z-up world (the model is y-up)."""
    theta = np.zeros((1, 24, 3))
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    from scipy.spatial.transform import Rotation

    theta[0, 0] = Rotation.from_matrix(Rz @ R_YUP_TO_ZUP).as_rotvec()
    theta[0, 16, 2] = np.deg2rad(-70 + arm_deg)  # arms down
    theta[0, 17, 2] = np.deg2rad(70 - arm_deg)
    out = model.forward(theta, np.zeros(10), np.zeros((1, 3)), return_vertices=True)
    v = np.asarray(out.vertices[0], np.float64)
    pelvis = np.asarray(out.joints[0, 0])
    v = v + np.array([xy[0] - pelvis[0], xy[1] - pelvis[1], -v[:, 2].min()])
    return MeshObject(v, np.asarray(model.faces, np.int64), owner)


def _point_triangle_distance(p, tri):
    closest = trimesh.triangles.closest_point(tri, p)
    return np.linalg.norm(closest - p, axis=1)


@pytest.fixture(scope="module")
def geom_params():
    lp = LidarParams(range_noise_sigma_m=0.0)
    return LidarGeometry.from_params(lp), lp


def test_hits_lie_on_the_mesh_surface(body_model, geom_params):
    geom, lp = geom_params
    objs = [_person(body_model, (4.0, 0.5), 0.3, 0), _person(body_model, (9.0, -1.0), 2.0, 1)]
    sw = cast_sweep(geom, lp, objs, "none", np.random.default_rng(0))
    on_mesh = sw.owner >= 0
    assert on_mesh.sum() > 500
    for k, ob in enumerate(objs):
        m = sw.owner == k
        tri = ob.vertices_w[ob.faces[sw.face[m]]]
        d = _point_triangle_distance(sw.points_w[m], tri)
        assert d.max() < 1e-4, d.max()
        # and on the ray: range = distance from the optical centre
        np.testing.assert_allclose(np.linalg.norm(sw.points_w[m] - geom.origin_w, axis=1),
                                   sw.range_m[m], atol=1e-9)


def test_caster_agrees_with_embree(body_model, geom_params):
    geom, lp = geom_params
    objs = [_person(body_model, (5.0, 0.0), 0.0, 0), _person(body_model, (7.0, 0.4), 1.0, 1)]
    sw = cast_sweep(geom, lp, objs, "none", np.random.default_rng(0))
    mesh = trimesh.util.concatenate([trimesh.Trimesh(o.vertices_w, o.faces, process=False)
                                     for o in objs])
    # Every ray of the sector around the people, cast with embree through trimesh.
    b = np.arange(geom.num_beams)
    a = np.arange(-100, 101) % geom.num_columns
    rays = (b[:, None] * geom.num_columns + a[None]).ravel()
    d = geom.directions(rays)
    loc, idx, _ = RayMeshIntersector(mesh).intersects_location(
        np.repeat(geom.origin_w[None], len(d), 0), d, multiple_hits=False)
    mine = {int(r): p for r, p in zip(sw.ray_id[sw.owner >= 0], sw.points_w[sw.owner >= 0])}
    theirs = {int(rays[i]): p for i, p in zip(idx, loc)}
    common = set(mine) & set(theirs)
    # Rays grazing an edge may be decided differently by float32 embree; allow a handful.
    assert len(common) >= 0.995 * max(len(mine), len(theirs))
    err = max(np.linalg.norm(mine[r] - theirs[r]) for r in common)
    assert err < 1e-5


def test_an_occluded_person_gets_fewer_points(body_model, geom_params):
    geom, lp = geom_params
    back = _person(body_model, (9.0, 0.0), 0.0, 1)
    alone = cast_sweep(geom, lp, [back], "none", np.random.default_rng(0))
    front = _person(body_model, (5.0, 0.1), 0.0, 0)
    both = cast_sweep(geom, lp, [front, back], "none", np.random.default_rng(0))
    n_alone = int(np.sum(alone.owner == 1))
    n_both = int(np.sum(both.owner == 1))
    assert n_alone > 100
    assert n_both < 0.6 * n_alone
    k = list(both.owners).index(1)
    assert both.occluded_frac()[k] > 0.3
    assert alone.occluded_frac()[0] == 0.0


def test_density_falls_with_range(body_model, geom_params):
    geom, lp = geom_params
    n = [int(np.sum(cast_sweep(geom, lp, [_person(body_model, (r, 0.0), 0.0, 0)], "none",
                               np.random.default_rng(0)).owner == 0)) for r in (4, 8, 16)]
    assert n[0] > 2.5 * n[1] > 2.5 * 2.5 * n[2] * 0.8, n


def test_ground_returns_are_on_the_plane_and_people_hide_them(body_model, geom_params):
    geom, lp = geom_params
    person = _person(body_model, (3.0, 0.0), 0.0, 0)
    empty = cast_sweep(geom, lp, [], "all", np.random.default_rng(0))
    sw = cast_sweep(geom, lp, [person], "all", np.random.default_rng(0))
    g = sw.owner == GROUND
    assert np.all(sw.points_w[g, 2] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(sw.points_w[g] - geom.origin_w, axis=1),
                               sw.range_m[g], rtol=1e-9)
    hidden = np.setdiff1d(empty.ray_id, sw.ray_id[g])
    assert len(hidden) > 0 and np.all(np.isin(hidden, sw.ray_id[sw.owner == 0]))
    thin = cast_sweep(geom, lp, [], "thin", np.random.default_rng(0))
    assert abs(len(thin.ray_id) / len(empty.ray_id) - lp.ground_keep_frac) < 0.005


def test_range_noise_moves_points_along_the_ray(body_model, geom_params):
    geom, lp = geom_params
    sw = cast_sweep(geom, lp, [_person(body_model, (5.0, 0.0))], "none",
                    np.random.default_rng(0))
    noisy = add_range_noise(geom, sw, 0.02, np.random.default_rng(1)).astype(np.float64)
    dr = np.linalg.norm(noisy - geom.origin_w, axis=1) - sw.range_m
    assert 0.015 < dr.std() < 0.025
    cos = np.sum((noisy - geom.origin_w) * geom.directions(sw.ray_id), 1) / np.linalg.norm(
        noisy - geom.origin_w, axis=1)
    assert cos.min() > 1 - 1e-9


def test_expand_pairs_enumerates_boxes():
    tri, r, c = expand_pairs(np.array([0, 2, 1]), np.array([1, 1, 1]), np.array([5, 0, 3]),
                             np.array([6, 0, 3]))
    assert list(tri) == [0, 0, 0, 0, 2]
    assert list(zip(r, c)) == [(0, 5), (0, 6), (1, 5), (1, 6), (1, 3)]
