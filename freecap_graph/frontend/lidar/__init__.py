"""LiDAR person front-end: ground removal, person clustering, Kalman tracking.

``track_scans(scans, load_lidar_frontend_params())`` labels every point of every sweep with
a person track id (-1 background) and returns per-track centroids and point counts;
``evaluate.evaluate_labels`` scores the labels against simulator ground truth (MOTA).
numpy / scipy / filterpy only.
"""

from freecap_graph.frontend.lidar.frontend import (
    LidarTrackingResult,
    LidarTrackingStats,
    LidarTracks,
    track_scans,
)
from freecap_graph.frontend.lidar.params import (
    ClusterParams,
    GroundParams,
    LidarFrontendParams,
    TrackerParams,
    load_lidar_frontend_params,
)
from freecap_graph.frontend.lidar.tracker import LidarTracker

__all__ = [
    "ClusterParams", "GroundParams", "LidarFrontendParams", "LidarTracker",
    "LidarTrackingResult", "LidarTrackingStats", "LidarTracks", "TrackerParams",
    "load_lidar_frontend_params", "track_scans",
]
