"""Person candidates from the non-ground points of one sweep.

1. ``connected_clusters``: connected components in x, y of the points between the ground
   and ``max_height_m`` (link distance ``link_dist_m``). Points are first reduced to one
   representative per ``link_dist_m / 4`` cell, so the neighbour search costs the number
   of occupied cells, not the square of a close person's thousands of returns.
   ``attach_fragments`` then joins small pieces (a raised arm) to the person next to them.
2. ``split_cluster``: a cluster that holds the predicted positions of two or more tracks
   (people walking into each other) is split by k-means seeded at those predictions; a
   cluster longer than one person can be (people entering side by side) is split into
   ``ceil(extent / max_person_extent_m)`` parts seeded along its long axis.
3. ``is_person``: size and height gates of one (part of a) cluster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from freecap_graph.frontend.lidar.params import ClusterParams

SplitKind = Literal["none", "tracks", "size"]


@dataclass(frozen=True)
class Cluster:
    """One person candidate.

    Attributes:
        indices: (M,) int64 indices of its points in the sweep's (finite) point array.
        centroid_w: (3,) float64 mean of the points, world frame, metres.
        top_height_m: height of the highest point above the ground plane.
        extent_m: horizontal extent along the cluster's long axis (max - min).
        width_range_m: how much the cluster's width changes with height: the widths
            (extent along the long axis) of horizontal slabs ``profile_slab_m`` thick,
            counted down from the top, max minus min over slabs with 3+ points; NaN with
            fewer than two such slabs. About 0 for a pole or a bin; a person's head is
            narrower than the shoulders.
        split: ``none``, or how it was cut out of a merged cluster (``tracks``: by the
            predicted positions of the tracks inside it; ``size``: by its length).
        occluded: another cluster nearer to the sensor covers or touches it in azimuth
            (``mark_occluded``), so part of it may be hidden.
    """

    indices: np.ndarray
    centroid_w: np.ndarray
    top_height_m: float
    extent_m: float
    width_range_m: float = float("nan")
    split: SplitKind = "none"
    occluded: bool = False

    @property
    def num_points(self) -> int:
        return len(self.indices)


def horizontal_extent_m(xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Extent of (M, 2) points along their principal axis, and that unit axis (2,)."""
    if len(xy) < 2:
        return 0.0, np.array([1.0, 0.0])
    c = xy - xy.mean(axis=0)
    cov = c.T @ c
    _, v = np.linalg.eigh(cov)
    axis = v[:, 1]
    proj = c @ axis
    return float(proj.max() - proj.min()), axis


def connected_clusters(xy: np.ndarray, link_dist_m: float) -> tuple[np.ndarray, int]:
    """Connected components of (N, 2) points, linked when closer than ``link_dist_m``.

    Points are binned into cells of ``link_dist_m / 4``; cells (represented by the mean of
    their points) closer than ``link_dist_m`` are linked, so the link distance holds to
    about a cell.

    Returns:
        labels (N,) int64 component per point, and the number of components.
    """
    n = len(xy)
    if n == 0:
        return np.zeros(0, np.int64), 0
    cell = link_dist_m / 4.0
    keys = np.floor(xy / cell).astype(np.int64)
    _, cell_of, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cell_of = cell_of.ravel()
    m = len(counts)
    rep = np.zeros((m, 2))
    np.add.at(rep, cell_of, xy)
    rep /= counts[:, None]
    pairs = cKDTree(rep).query_pairs(link_dist_m, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs), np.int8), (pairs[:, 0], pairs[:, 1])),
                       shape=(m, m))
    num, cell_label = connected_components(graph, directed=False)
    return cell_label[cell_of].astype(np.int64), int(num)


def width_range_m(proj_m: np.ndarray, heights_m: np.ndarray, slab_m: float) -> float:
    """Max minus min width of horizontal slabs (see ``Cluster.width_range_m``).

    Args:
        proj_m: (M,) position of each point along the cluster's long axis.
        heights_m: (M,) height of each point above the ground.
        slab_m: slab thickness.
    """
    if len(proj_m) < 6:
        return float("nan")
    slab = np.floor((heights_m.max() - heights_m) / slab_m).astype(np.int64)
    order = np.argsort(slab, kind="stable")
    slab, proj = slab[order], proj_m[order]
    starts = np.flatnonzero(np.r_[True, slab[1:] != slab[:-1]])
    counts = np.diff(np.r_[starts, len(slab)])
    lo = np.minimum.reduceat(proj, starts)
    hi = np.maximum.reduceat(proj, starts)
    w = (hi - lo)[counts >= 3]
    return float(w.max() - w.min()) if len(w) >= 2 else float("nan")


def attach_fragments(xy: np.ndarray, clusters: list[np.ndarray], params: ClusterParams
                     ) -> list[np.ndarray]:
    """Join small fragments (a raised arm, a half-occluded leg) to a nearby larger cluster.

    A cluster is a fragment when it has at most ``fragment_max_points`` points and a
    horizontal extent of at most ``fragment_max_extent_m``; it joins the largest cluster
    that comes within ``fragment_dist_m`` of it and has at least ``1 / fragment_max_frac``
    times its points. (A whole person, even a far one, is larger or farther away.)

    Args:
        xy: (N, 2) horizontal coordinates of the points.
        clusters: index arrays into ``xy``, one per cluster.
        params: fragment settings.
    Returns:
        The clusters after joining (order: receivers first in input order, then the rest).
    """
    sizes = np.array([len(c) for c in clusters])
    small = np.flatnonzero(sizes <= params.fragment_max_points)
    if len(clusters) < 2 or params.fragment_max_frac <= 0 or len(small) == 0:
        return clusters
    owner = np.full(len(xy), -1, np.int64)
    for k, c in enumerate(clusters):
        owner[c] = k
    idx_all = np.concatenate(clusters)
    tree = cKDTree(xy[idx_all])
    parent = np.arange(len(clusters))
    for k in small[np.argsort(sizes[small], kind="stable")]:
        c = clusters[k]
        if horizontal_extent_m(xy[c])[0] > params.fragment_max_extent_m:
            continue
        near = tree.query_ball_point(xy[c], params.fragment_dist_m)
        others = {int(owner[idx_all[j]]) for lst in near for j in lst} - {int(k)}
        big = [o for o in others if sizes[k] <= params.fragment_max_frac * sizes[o]]
        if big:
            parent[k] = max(big, key=lambda o: (sizes[o], -o))
    # Follow chains (a fragment of a fragment) to the final receiver.
    for k in range(len(parent)):
        r = k
        while parent[r] != r:
            r = parent[r]
        parent[k] = r
    groups: dict[int, list[np.ndarray]] = {}
    for k in range(len(clusters)):
        groups.setdefault(int(parent[k]), []).append(clusters[k])
    return [np.concatenate(groups[r]) for r in sorted(groups)]


def make_cluster(points_w: np.ndarray, heights_m: np.ndarray, indices: np.ndarray,
                 split: SplitKind = "none", profile_slab_m: float = 0.25) -> Cluster:
    """A ``Cluster`` of the points ``indices`` of a sweep (``heights_m`` above ground)."""
    p = points_w[indices]
    xy = p[:, :2].astype(np.float64)
    extent, axis = horizontal_extent_m(xy)
    h = heights_m[indices]
    wr = width_range_m((xy - xy.mean(axis=0)) @ axis, h, profile_slab_m)
    return Cluster(np.asarray(indices, np.int64), p.mean(axis=0).astype(np.float64),
                   float(h.max()), extent, wr, split)


def kmeans_xy(xy: np.ndarray, centres: np.ndarray, iterations: int) -> np.ndarray:
    """Lloyd's k-means on (M, 2) points from (k, 2) seeds; returns (M,) part per point.

    A part that loses all its points keeps its last centre (and stays empty).
    """
    c = np.array(centres, np.float64)
    part = np.zeros(len(xy), np.int64)
    for _ in range(iterations):
        d2 = ((xy[:, None, :] - c[None]) ** 2).sum(-1)
        new = np.argmin(d2, axis=1)
        if _ > 0 and np.array_equal(new, part):
            break
        part = new
        for k in range(len(c)):
            sel = part == k
            if np.any(sel):
                c[k] = xy[sel].mean(axis=0)
    return part


def split_cluster(points_w: np.ndarray, heights_m: np.ndarray, cluster: Cluster,
                  predicted_xy: np.ndarray, params: ClusterParams) -> list[Cluster]:
    """Split a cluster that holds several people, or return it unchanged.

    Args:
        points_w: (N, 3) sweep points.
        heights_m: (N,) their heights above the ground.
        cluster: the cluster.
        predicted_xy: (k, 2) predicted positions of the tracks inside the cluster.
        params: ``max_person_extent_m``, ``min_merged_extent_m``, ``kmeans_iterations``.

    Returns:
        The parts (``split`` set to ``tracks`` or ``size``), or ``[cluster]``.
    """
    xy = points_w[cluster.indices, :2].astype(np.float64)
    k_tracks = len(predicted_xy)
    extent, axis = horizontal_extent_m(xy)
    k_size = math.ceil(extent / params.max_person_extent_m - 1e-9) if extent > 0 else 1
    if k_tracks >= 2 and extent >= params.min_merged_extent_m:
        seeds, kind = np.asarray(predicted_xy, np.float64), "tracks"
    elif k_size >= 2:
        mean = xy.mean(axis=0)
        proj = (xy - mean) @ axis
        q = np.quantile(proj, (np.arange(k_size) + 0.5) / k_size)
        seeds, kind = mean + q[:, None] * axis[None], "size"
    else:
        return [cluster]
    part = kmeans_xy(xy, seeds, params.kmeans_iterations)
    out = [make_cluster(points_w, heights_m, cluster.indices[part == k], kind,
                        params.profile_slab_m)
           for k in range(len(seeds)) if np.any(part == k)]
    return out if len(out) >= 2 else [cluster]


def _angles(points_w: np.ndarray, sensor_w: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray]:
    """Azimuth (rad), elevation (rad) and horizontal range (m) of points seen from the
    sensor."""
    rel = np.asarray(points_w, np.float64) - sensor_w
    rng = np.hypot(rel[:, 0], rel[:, 1])
    return np.arctan2(rel[:, 1], rel[:, 0]), np.arctan2(rel[:, 2], rng), rng


def mark_occluded(points_w: np.ndarray, clusters: list[Cluster], sources: list[int],
                  occluders: list[np.ndarray], sensor_w: np.ndarray, margin_deg: float,
                  min_range_gap_m: float) -> list[Cluster]:
    """Flag clusters that a nearer cluster covers or touches in the sensor's view.

    A cluster is occluded when some point of another cluster, nearer by at least
    ``min_range_gap_m`` (median horizontal ranges), lies inside the cluster's azimuth x
    elevation box grown by ``margin_deg`` on every side (a range-image neighbourhood: it
    hides part of the cluster or borders it).

    Args:
        points_w: (N, 3) sweep points.
        clusters: the detections.
        sources: for each detection, the index in ``occluders`` of the cluster it was cut
            from (it cannot occlude itself).
        occluders: index arrays of every cluster of the sweep.
        sensor_w: (3,) optical centre of the LiDAR in the world frame.
        margin_deg: angular margin.
        min_range_gap_m: an occluder is nearer by at least this.
    Returns:
        The clusters with ``occluded`` set.
    """
    if not clusters or not occluders:
        return clusters
    m = np.deg2rad(margin_deg)
    occ_pts = [_angles(points_w[i], sensor_w) for i in occluders]
    occ_rng = np.array([np.median(o[2]) for o in occ_pts])
    out = []
    for c, src in zip(clusters, sources):
        az, el, rng = _angles(points_w[c.indices], sensor_w)
        centre = float(np.arctan2(np.sin(az).mean(), np.cos(az).mean()))
        d = (az - centre + np.pi) % (2 * np.pi) - np.pi
        lo, hi = d.min() - m, d.max() + m
        el_lo, el_hi = el.min() - m, el.max() + m
        r = float(np.median(rng))
        hit = False
        for k in np.flatnonzero(occ_rng < r - min_range_gap_m):
            if k == src:
                continue
            oa, oe, _ = occ_pts[k]
            od = (oa - centre + np.pi) % (2 * np.pi) - np.pi
            if np.any((od >= lo) & (od <= hi) & (oe >= el_lo) & (oe <= el_hi)):
                hit = True
                break
        out.append(replace(c, occluded=hit))
    return out


def is_person(cluster: Cluster, params: ClusterParams) -> bool:
    """Size and height gates of one person (``min_points``, top height, extent)."""
    return (cluster.num_points >= params.min_points
            and params.min_top_height_m <= cluster.top_height_m <= params.max_top_height_m
            and cluster.extent_m <= params.max_person_extent_m)
