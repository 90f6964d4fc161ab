"""Typed parameters of the LiDAR person front-end (ground, clusters, tracker).

Defaults equal ``configs/frontend/lidar.yaml``; load that file with
:func:`load_lidar_frontend_params` (an ``InputError`` names the file and the key on a bad
value). Every threshold carries its unit in its name; counts say so (``min_points``,
``max_coast_frames``). The core never sees a config dict.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from freecap_graph.io.config import (
    CONFIG_DIR,
    check_non_negative,
    check_positive,
    load_params,
    require,
)

DEFAULT_CONFIG = CONFIG_DIR / "frontend" / "lidar.yaml"


@dataclass(frozen=True)
class GroundParams:
    """RANSAC ground plane, fitted per sweep (the previous sweep's plane competes).

    Attributes:
        inlier_dist_m: points closer to the plane than this are ground (and inliers).
        max_tilt_deg: the plane normal must lie within this angle of world +z.
        iterations: RANSAC hypotheses per sweep.
        max_score_points: hypotheses are scored on at most this many random points.
        min_inliers: a plane with fewer inliers (among the scored points) is rejected; the
            previous sweep's plane, else ``fallback_height_m``, is used instead.
        fallback_height_m: ground height ``z`` assumed until a plane is found.
        seed: seed of the hypothesis draws (sweep ``f`` draws from ``(seed, f)``).
    """

    inlier_dist_m: float = 0.1
    max_tilt_deg: float = 10.0
    iterations: int = 60
    max_score_points: int = 4000
    min_inliers: int = 30
    fallback_height_m: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        require(self.inlier_dist_m > 0, "inlier_dist_m", "must be > 0")
        require(0 < self.max_tilt_deg < 90, "max_tilt_deg", "must be in (0, 90)")
        require(self.iterations >= 1, "iterations", "must be >= 1")
        require(self.max_score_points >= 3, "max_score_points", "must be >= 3")
        require(self.min_inliers >= 3, "min_inliers", "must be >= 3")
        check_non_negative(self, "seed")


@dataclass(frozen=True)
class ClusterParams:
    """Person candidates: connected components of the non-ground points, in x, y.

    Attributes:
        max_height_m: points higher than this above the ground are ignored (canopies,
            ceilings); points lower than ``GroundParams.inlier_dist_m`` are ground.
        link_dist_m: two points closer than this (horizontally) join one cluster.
        min_points: smaller clusters (and split parts) are not people.
        min_top_height_m: a person's highest point is at least this high (a deep squat
            is about 1.1 m).
        max_top_height_m: and at most this high.
        max_person_extent_m: the longest horizontal extent of one person (arms included);
            a larger cluster is split by size (k-means, ``ceil(extent / this)`` parts).
        max_cluster_extent_m: larger clusters are background (walls, cars), not crowds.
        merge_capture_dist_m: a track whose predicted position lies within this of a
            cluster point (and nearer this cluster than any other) is inside the cluster;
            two or more tracks inside one cluster split it.
        min_merged_extent_m: a cluster smaller than this is never split by tracks (two
            people side by side span more; a stale track inside one person does not split
            it).
        kmeans_iterations: Lloyd iterations of a split.
    """

    max_height_m: float = 2.5
    link_dist_m: float = 0.2
    min_points: int = 10
    min_top_height_m: float = 0.8
    max_top_height_m: float = 2.4
    max_person_extent_m: float = 1.3
    max_cluster_extent_m: float = 6.0
    merge_capture_dist_m: float = 0.3
    min_merged_extent_m: float = 0.75
    kmeans_iterations: int = 10
    profile_slab_m: float = 0.25
    fragment_dist_m: float = 0.4
    fragment_max_points: int = 25
    fragment_max_extent_m: float = 0.4
    fragment_max_frac: float = 0.5

    def __post_init__(self) -> None:
        for n in ("max_height_m", "link_dist_m", "min_top_height_m", "max_person_extent_m",
                  "merge_capture_dist_m", "profile_slab_m"):
            require(getattr(self, n) > 0, n, "must be > 0")
        check_positive(self, "max_top_height_m", "max_cluster_extent_m")
        require(self.min_points >= 1, "min_points", "must be >= 1")
        require(self.min_top_height_m <= self.max_top_height_m, "min_top_height_m",
                "must be <= max_top_height_m")
        require(self.max_person_extent_m <= self.max_cluster_extent_m,
                "max_person_extent_m", "must be <= max_cluster_extent_m")
        require(self.kmeans_iterations >= 1, "kmeans_iterations", "must be >= 1")
        check_non_negative(self, "min_merged_extent_m", "fragment_dist_m",
                           "fragment_max_points", "fragment_max_extent_m")
        require(0.0 <= self.fragment_max_frac <= 1.0, "fragment_max_frac",
                f"must be in [0, 1], got {self.fragment_max_frac!r}")


@dataclass(frozen=True)
class TrackerParams:
    """Constant-velocity Kalman tracks of cluster centroids (x, y) with Hungarian matching.

    Attributes:
        accel_sigma_m_per_s2: white-noise acceleration of a person (process noise).
        meas_sigma_m: noise of a cluster centroid (pose changes, partial views).
        init_vel_sigma_m_per_s: velocity uncertainty of a new track.
        gate_dist_m: a cluster farther than this from a track's prediction cannot match it.
        gate_chi2: nor one whose squared Mahalanobis distance (innovation covariance)
            exceeds this (2 degrees of freedom; 13.8 is the 99.9 % quantile).
        max_coast_frames: a track unmatched for more sweeps than this ends; up to then it
            coasts on its prediction and keeps its id.
        min_track_separation_m: two confirmed tracks inside one cluster whose last matched
            centroids are closer than this follow one person; the one with fewer hits ends.
        confirm_hits: a track is reported once it has this many matched sweeps (all its
            sweeps are labelled then); a tentative track that misses a sweep ends.
        static_window_frames: a confirmed track is checked for being a static column
            (pole, bin, post) over its last this many matched sweeps (0 disables it).
        static_max_motion_m: it is one if the median distance of its centroids from their
            median is at most this (it stays put; the median ignores sweeps where a
            passer-by hides part of it), and
        column_max_width_range_m: the 25th percentile of its clusters'
            ``width_range_m`` is at most this (its width does not change with height; a
            person's head is 0.2-0.3 m narrower than the shoulders). Static columns keep
            their id but are not reported (labels -1) from the start of that window on.
            Only sweeps in which the track is in full view count towards the window:
        occlusion_margin_deg: a cluster nearer by ``occlusion_min_range_gap_m`` (median
            range) with a point within this angle of the track's azimuth x elevation box
            may hide part of it (a person behind another shows a narrow, column-like
            strip);
        sensor_origin_w: (x, y, z) optical centre of the LiDAR in the world frame, metres,
            for those angles: the origin when the world is the LiDAR frame; the simulator
            puts the ground at z = 0 and the sensor at ``(0, 0, mount_height_m)``.
    """

    accel_sigma_m_per_s2: float = 4.0
    meas_sigma_m: float = 0.08
    init_vel_sigma_m_per_s: float = 1.5
    gate_dist_m: float = 1.0
    gate_chi2: float = 13.8
    max_coast_frames: int = 5
    min_track_separation_m: float = 0.4
    confirm_hits: int = 3
    static_window_frames: int = 10
    static_max_motion_m: float = 0.05
    column_max_width_range_m: float = 0.1
    occlusion_margin_deg: float = 0.5
    occlusion_min_range_gap_m: float = 0.3
    sensor_origin_w: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for n in ("accel_sigma_m_per_s2", "meas_sigma_m", "init_vel_sigma_m_per_s",
                  "gate_dist_m", "gate_chi2", "min_track_separation_m"):
            require(getattr(self, n) > 0, n, "must be > 0")
        require(self.max_coast_frames >= 0, "max_coast_frames", "must be >= 0")
        require(self.confirm_hits >= 1, "confirm_hits", "must be >= 1")
        require(self.static_window_frames >= 0, "static_window_frames", "must be >= 0")
        check_non_negative(self, "static_max_motion_m", "column_max_width_range_m",
                           "occlusion_margin_deg", "occlusion_min_range_gap_m")


@dataclass(frozen=True)
class LidarFrontendParams:
    """The whole LiDAR person front-end."""

    ground: GroundParams = field(default_factory=GroundParams)
    cluster: ClusterParams = field(default_factory=ClusterParams)
    tracker: TrackerParams = field(default_factory=TrackerParams)


def load_lidar_frontend_params(source: str | Path | dict | None = DEFAULT_CONFIG
                               ) -> LidarFrontendParams:
    """Load the front-end parameters from YAML (default: ``configs/frontend/lidar.yaml``).

    Raises:
        InputError: unreadable YAML, unknown key, wrong type or out-of-range value.
    """
    return load_params(LidarFrontendParams, source)
