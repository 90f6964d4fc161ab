"""Person candidates from the non-ground points of one sweep.

1. ``connected_clusters``: connected components in x, y of the points between the ground
   and ``max_height_m`` (link distance ``link_dist_m``). Points are first reduced to one
   representative per ``link_dist_m / 4`` cell, so the neighbour search costs the number
   of occupied cells, not the square of a close person's thousands of returns.
2. ``split_cluster``: a cluster that holds the predicted positions of two or more tracks
   (people walking into each other) is split by k-means seeded at those predictions; a
   cluster longer than one person can be (people entering side by side) is split into
   ``ceil(extent / max_person_extent_m)`` parts seeded along its long axis.
3. ``is_person``: size and height gates of one (part of a) cluster.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
        split: ``none``, or how it was cut out of a merged cluster (``tracks``: by the
            predicted positions of the tracks inside it; ``size``: by its length).
    """

    indices: np.ndarray
    centroid_w: np.ndarray
    top_height_m: float
    extent_m: float
    split: SplitKind = "none"

    @property
    def num_points(self) -> int:
        return len(self.indices)


def horizontal_extent_m(xy: np.ndarray) -> tuple[float, np.ndarray]:
    """Extent of (M, 2) points along their principal axis, and that unit axis (2,)."""
    if len(xy) < 2:
        return 0.0, np.array([1.0, 0.0])
    c = xy - xy.mean(axis=0)
    cov = c.T @ c
    w, v = np.linalg.eigh(cov)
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


def make_cluster(points_w: np.ndarray, heights_m: np.ndarray, indices: np.ndarray,
                 split: SplitKind = "none") -> Cluster:
    """A ``Cluster`` of the points ``indices`` of a sweep (``heights_m`` above ground)."""
    p = points_w[indices]
    extent, _ = horizontal_extent_m(p[:, :2].astype(np.float64))
    return Cluster(np.asarray(indices, np.int64), p.mean(axis=0).astype(np.float64),
                   float(heights_m[indices].max()), extent, split)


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
    out = [make_cluster(points_w, heights_m, cluster.indices[part == k], kind)
           for k in range(len(seeds)) if np.any(part == k)]
    return out if len(out) >= 2 else [cluster]


def is_person(cluster: Cluster, params: ClusterParams) -> bool:
    """Size and height gates of one person (``min_points``, top height, extent)."""
    return (cluster.num_points >= params.min_points
            and params.min_top_height_m <= cluster.top_height_m <= params.max_top_height_m
            and cluster.extent_m <= params.max_person_extent_m)
