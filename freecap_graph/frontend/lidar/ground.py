"""Ground removal: a RANSAC plane per sweep, points labelled by their height above it.

The plane is ``n . x = d`` with a unit normal ``n`` pointing up (``n_z > 0``); the height
of a point above it is ``n . x - d``. Hypotheses come from random point triples whose
normal lies within ``max_tilt_deg`` of +z (walls and people's torsos are rejected); the
previous sweep's plane is scored as one more hypothesis, so a sweep with little ground in
view keeps a good plane. The winner is refined by least squares on its inliers among the
scored points.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from freecap_graph.frontend.lidar.params import GroundParams

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GroundPlane:
    """A ground plane ``normal . x = offset_m`` in the world frame.

    Attributes:
        normal: (3,) float64 unit normal, ``normal[2] > 0``.
        offset_m: signed distance of the plane from the origin along ``normal``.
        num_inliers: inliers among the scored points (0 for a fallback plane).
        fitted: False when the plane is the previous sweep's or the fallback.
    """

    normal: np.ndarray
    offset_m: float
    num_inliers: int = 0
    fitted: bool = True

    @staticmethod
    def horizontal(height_m: float) -> GroundPlane:
        """The plane ``z = height_m`` (not fitted)."""
        return GroundPlane(np.array([0.0, 0.0, 1.0]), float(height_m), 0, False)

    def height_m(self, points_w: np.ndarray) -> np.ndarray:
        """(N,) float64 signed height of (N, 3) points above the plane."""
        return np.asarray(points_w, np.float64) @ self.normal - self.offset_m


def _plane_from_triples(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Planes through (H, 3, 3) point triples: normals (H, 3) (up), offsets (H,), ok (H,)."""
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n / np.where(ok, norm, 1.0)[:, None]
    n *= np.where(n[:, 2] < 0, -1.0, 1.0)[:, None]
    return n, np.einsum("ha,ha->h", n, p[:, 0]), ok


def _refine(points: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Least-squares plane through (M >= 3, 3) points (smallest principal axis)."""
    c = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - c, full_matrices=False)
    if s[1] < 1e-9:  # collinear
        return None
    n = vt[2] * (1.0 if vt[2, 2] >= 0 else -1.0)
    return n, float(n @ c)


def fit_ground_plane(points_w: np.ndarray, params: GroundParams, rng: np.random.Generator,
                     previous: GroundPlane | None = None) -> GroundPlane:
    """Fit the ground plane of one sweep.

    Args:
        points_w: (N, 3) finite world-frame points, metres (any N, 0 included).
        params: RANSAC settings.
        rng: draws the triples and the scored subset.
        previous: the last plane; scored as one more hypothesis and returned (with
            ``fitted=False``) when no hypothesis has ``min_inliers``.

    Returns:
        The plane; ``GroundPlane.horizontal(params.fallback_height_m)`` when nothing fits
        and there is no previous plane.
    """
    fallback = previous if previous is not None else GroundPlane.horizontal(
        params.fallback_height_m)
    fallback = GroundPlane(fallback.normal, fallback.offset_m, 0, False)
    pts = np.asarray(points_w, np.float64)
    if len(pts) < 3:
        return fallback
    score_idx = (rng.choice(len(pts), params.max_score_points, replace=False)
                 if len(pts) > params.max_score_points else np.arange(len(pts)))
    sp = pts[score_idx]
    tri = pts[rng.integers(0, len(pts), size=(params.iterations, 3))]
    normals, offsets, ok = _plane_from_triples(tri)
    ok &= normals[:, 2] >= np.cos(np.deg2rad(params.max_tilt_deg))
    normals, offsets = normals[ok], offsets[ok]
    if previous is not None:
        normals = np.vstack([normals, previous.normal[None]])
        offsets = np.append(offsets, previous.offset_m)
    if len(normals) == 0:
        return fallback
    dist = np.abs(sp @ normals.T - offsets[None])  # (S, H)
    counts = np.count_nonzero(dist < params.inlier_dist_m, axis=0)
    best = int(np.argmax(counts))
    if counts[best] < params.min_inliers:
        return fallback
    inl = sp[dist[:, best] < params.inlier_dist_m]
    refined = _refine(inl)
    if refined is None:
        return fallback
    n, d = refined
    if n[2] < np.cos(np.deg2rad(params.max_tilt_deg)):
        n, d = normals[best], float(offsets[best])
    return GroundPlane(n, d, int(counts[best]), True)


def levelling_transform(points: np.ndarray, params: GroundParams, max_tilt_deg: float = 45.0,
                        seed: int = 0) -> tuple[np.ndarray, GroundPlane]:
    """The rigid transform that puts the ground of a (possibly tilted) LiDAR level at z = 0.

    Args:
        points: (N, 3) points in the sensor frame, from several sweeps (metres).
        params: RANSAC settings; ``max_tilt_deg`` replaces its tilt bound (a mounted sensor
            may lean more than the per-sweep fit allows).

    Returns:
        ``T`` (4, 4) with world = T @ sensor (a rotation taking the ground normal to +z by
        the smallest turn, so the heading is kept, then a shift putting the ground at
        z = 0), and the plane it was fitted from.

    Raises:
        ValueError: no ground plane found (``GroundPlane.fitted`` False).
    """
    from dataclasses import replace

    from freecap_graph.core.rotations import min_rotation

    p = replace(params, max_tilt_deg=max_tilt_deg)
    plane = fit_ground_plane(points, p, np.random.default_rng(seed))
    if not plane.fitted:
        raise ValueError(f"no ground plane among {len(points)} points (tilt up to "
                         f"{max_tilt_deg:g} deg, inliers within {p.inlier_dist_m:g} m)")
    T = np.eye(4)
    T[:3, :3] = min_rotation(plane.normal, np.array([0.0, 0.0, 1.0]))
    T[2, 3] = -plane.offset_m   # (R x)_z = n . x, so z' = n . x - d: the height above it
    return T, plane
