"""The LiDAR person front-end over a session: raw sweeps in, labelled sweeps and tracks out.

``track_scans(scans, params)`` runs ``LidarTracker`` sweep by sweep and then decides which
tracks are reported: confirmed tracks, minus the sweeps from which a track was found to be a
static object. Reported tracks get ids ``0 .. M-1`` in the order of their first sweep.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from freecap_graph.core.types import LidarScans, ShapeError
from freecap_graph.frontend.lidar.params import LidarFrontendParams
from freecap_graph.frontend.lidar.tracker import FrameStats, LidarTracker

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class LidarTracks:
    """Reported LiDAR person tracks, dense over (track, sweep).

    Attributes:
        timestamps_s: (F,) sweep times.
        track_ids: (M,) int64 reported ids ``0 .. M-1``.
        centroid_w: (M, F, 3) float64 centroid of the track's points, world frame, metres;
            NaN where the track has no points (not yet born, coasting, ended).
        num_points: (M, F) int64 points labelled with the track (0 where absent).
        split: (M, F) bool, the track's cluster was cut out of a merged cluster.
    """

    timestamps_s: np.ndarray
    track_ids: np.ndarray
    centroid_w: np.ndarray
    num_points: np.ndarray
    split: np.ndarray

    def __post_init__(self) -> None:
        M, F = len(self.track_ids), len(self.timestamps_s)
        if self.centroid_w.shape != (M, F, 3) or self.num_points.shape != (M, F) or \
                self.split.shape != (M, F):
            raise ShapeError(f"LidarTracks: arrays must be (M={M}, F={F}[, 3])")

    @property
    def present(self) -> np.ndarray:
        """(M, F) bool: the track has points in that sweep."""
        return self.num_points > 0


@dataclass(frozen=True)
class LidarTrackingStats:
    """Counts over a session.

    Attributes:
        num_frames: sweeps.
        num_empty_frames: sweeps without a finite point.
        num_nonfinite_dropped: points dropped for NaN/inf coordinates.
        num_ground_fallback_frames: sweeps where no ground plane was fitted (the previous
            or fallback plane was used).
        num_candidates: connected clusters with at least ``min_points`` points.
        num_merged_tracks: clusters split because they held 2+ confirmed tracks.
        num_merged_size: clusters split because they were longer than one person.
        num_background_clusters: clusters too long to be people.
        num_detections: person detections.
        num_split_detections: detections cut out of merged clusters.
        num_tracks_started: internal tracks started (tentative ones included).
        num_tracks_reported: reported tracks.
        num_static_tracks: confirmed tracks found to be static objects.
        num_duplicates_ended: confirmed tracks ended for following a person another track
            already followed.
    """

    num_frames: int
    num_empty_frames: int
    num_nonfinite_dropped: int
    num_ground_fallback_frames: int
    num_candidates: int
    num_merged_tracks: int
    num_merged_size: int
    num_background_clusters: int
    num_detections: int
    num_split_detections: int
    num_tracks_started: int
    num_tracks_reported: int
    num_static_tracks: int
    num_duplicates_ended: int

    @property
    def merged_cluster_frac(self) -> float:
        """Share of candidate clusters that were merged people (split by tracks or size)."""
        return (self.num_merged_tracks + self.num_merged_size) / max(self.num_candidates, 1)


@dataclass(frozen=True)
class LidarTrackingResult:
    """Output of ``track_scans``.

    Attributes:
        scans: the input sweeps with ``labels`` replaced: the reported track id per point,
            -1 for background, ground, non-finite points and unreported tracks.
        tracks: per-track per-sweep centroids and point counts.
        stats: session counts.
        frame_stats: per-sweep counts.
    """

    scans: LidarScans
    tracks: LidarTracks
    stats: LidarTrackingStats
    frame_stats: tuple[FrameStats, ...]


def track_scans(scans: LidarScans, params: LidarFrontendParams) -> LidarTrackingResult:
    """Segment and track people in every sweep of a session.

    Args:
        scans: raw sweeps (their ``labels`` are ignored); points may hold NaN/inf.
        params: front-end parameters (``load_lidar_frontend_params``).

    Returns:
        Labelled sweeps, reported tracks and counts.
    """
    tracker = LidarTracker(params)
    F = scans.num_frames
    labels = np.full(len(scans.points_w), -1, np.int64)
    obs_rows = []  # (frame, internal id, centroid, num_points, split)
    frame_stats = []
    for f in range(F):
        s, e = int(scans.offsets[f]), int(scans.offsets[f + 1])
        out = tracker.step(float(scans.timestamps_s[f]), scans.points_w[s:e])
        labels[s:e] = out.labels
        frame_stats.append(out.stats)
        for o in out.observations:
            obs_rows.append((f, o.track, o.centroid_w, o.num_points, o.split))

    summaries = tracker.track_summaries()

    # Reported: confirmed tracks, each up to (not including) its static window.
    def _kept(tid: int, f: int) -> bool:
        confirmed, static_from = summaries[tid]
        return confirmed and (static_from is None or f < static_from)

    kept_first: dict[int, int] = {}
    for f, tid, *_ in obs_rows:
        if _kept(tid, f):
            kept_first.setdefault(tid, f)
    reported = sorted(kept_first, key=lambda t: (kept_first[t], t))
    new_id = {tid: i for i, tid in enumerate(reported)}
    M = len(reported)
    centroid = np.full((M, F, 3), np.nan)
    npts = np.zeros((M, F), np.int64)
    split = np.zeros((M, F), bool)
    for f, tid, c, n, sp in obs_rows:
        if tid in new_id and _kept(tid, f):
            m = new_id[tid]
            centroid[m, f], npts[m, f], split[m, f] = c, n, sp
    # Relabel points: internal id -> reported id, per sweep (a static track's later sweeps
    # and unconfirmed tracks become -1).
    out_labels = np.full(len(labels), -1, np.int32)
    for f in range(F):
        s, e = int(scans.offsets[f]), int(scans.offsets[f + 1])
        lab = labels[s:e]
        for tid in np.unique(lab[lab >= 0]):
            if tid in new_id and _kept(int(tid), f):
                out_labels[s:e][lab == tid] = new_id[int(tid)]

    static = sum(1 for c, s_ in summaries.values() if c and s_ is not None)
    fs = frame_stats
    stats = LidarTrackingStats(
        num_frames=F,
        num_empty_frames=sum(1 for x in fs if x.num_points - x.num_nonfinite == 0),
        num_nonfinite_dropped=sum(x.num_nonfinite for x in fs),
        num_ground_fallback_frames=sum(1 for x in fs if not x.ground_fitted),
        num_candidates=sum(x.num_candidates for x in fs),
        num_merged_tracks=sum(x.num_merged_tracks for x in fs),
        num_merged_size=sum(x.num_merged_size for x in fs),
        num_background_clusters=sum(x.num_background for x in fs),
        num_detections=sum(x.num_detections for x in fs),
        num_split_detections=sum(x.num_split_detections for x in fs),
        num_tracks_started=len(summaries),
        num_tracks_reported=M,
        num_static_tracks=static,
        num_duplicates_ended=tracker.num_duplicates_ended)
    if stats.num_nonfinite_dropped:
        logger.info("dropped %d points with NaN/inf coordinates in %d sweeps",
                    stats.num_nonfinite_dropped, F)
    logger.info("LiDAR front-end: %d sweeps, %d tracks reported (%d started, %d static), "
                "%d of %d clusters merged", F, M, stats.num_tracks_started,
                stats.num_static_tracks, stats.num_merged_tracks + stats.num_merged_size,
                stats.num_candidates)
    tracks = LidarTracks(np.asarray(scans.timestamps_s, float), np.arange(M, dtype=np.int64),
                         centroid, npts, split)
    return LidarTrackingResult(replace(scans, labels=out_labels), tracks, stats,
                               tuple(frame_stats))
