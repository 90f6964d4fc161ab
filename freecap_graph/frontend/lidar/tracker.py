"""Multi-person LiDAR tracker: per sweep, segment people and link them to Kalman tracks.

Per sweep (``LidarTracker.step``):

1. drop NaN/inf points (counted and logged);
2. fit the ground (``ground.fit_ground_plane``) and keep the points between
   ``ground.inlier_dist_m`` and ``cluster.max_height_m`` above it;
3. predict every track (filterpy ``KalmanFilter``, constant velocity in x, y, state
   ``[x, y, vx, vy]``, metres and metres per second);
4. cluster the points (``cluster.connected_clusters``, small fragments such as a raised
   arm joined to the person next to them); a cluster holding the predictions of two or
   more confirmed tracks is a merged cluster and is split by k-means seeded at those
   predictions, one longer than a person can be is split by size (both counted); two
   confirmed tracks inside one cluster that follow the same person end in one;
5. gate the parts (``cluster.is_person``: points, top height, extent) into detections and
   match them with the Hungarian method (``scipy.optimize.linear_sum_assignment``) on the
   distance from the prediction, gated by distance and by the Mahalanobis distance under
   the innovation covariance: confirmed tracks first, then tentative ones;
6. update matched tracks; an unmatched confirmed track coasts on its prediction (keeps
   its id) for up to ``max_coast_frames`` sweeps; an unmatched detection starts a
   tentative track, which ends at its first miss.

Tracks that reach ``confirm_hits`` matched sweeps are confirmed; tracks of static columns
(poles, bins: the centroid stays put and the width does not change with height over
``static_window_frames`` matched sweeps in which no nearer cluster touches the track in
the sensor's view, since a partly hidden person can look like a column) are flagged static
and are not reported from the start of that window on. Which tracks are reported is only
known after the fact, so ``step`` returns internal ids;
``freecap_graph.frontend.lidar.frontend.track_scans`` maps them to the reported ids over a
whole session.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from freecap_graph.frontend.lidar.cluster import (
    Cluster,
    attach_fragments,
    connected_clusters,
    is_person,
    make_cluster,
    mark_occluded,
    split_cluster,
)
from freecap_graph.frontend.lidar.ground import GroundPlane, fit_ground_plane
from freecap_graph.frontend.lidar.params import LidarFrontendParams, TrackerParams

logger = logging.getLogger(__name__)

_H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class FrameStats:
    """Counts of one sweep.

    Attributes:
        num_points: points in the sweep, non-finite included.
        num_nonfinite: points dropped for a NaN/inf coordinate.
        num_ground: ground points.
        num_candidates: connected clusters with at least ``min_points`` points.
        num_merged_tracks: clusters split because they held 2+ confirmed tracks.
        num_merged_size: clusters split because they were longer than one person.
        num_background: clusters longer than ``max_cluster_extent_m`` (not people).
        num_detections: person detections after splitting and gating.
        num_split_detections: detections cut out of a merged cluster.
        ground_fitted: False when the previous (or fallback) ground plane was used.
    """

    num_points: int
    num_nonfinite: int
    num_ground: int
    num_candidates: int
    num_merged_tracks: int
    num_merged_size: int
    num_background: int
    num_detections: int
    num_split_detections: int
    ground_fitted: bool


@dataclass(frozen=True)
class Observation:
    """A track's detection in one sweep.

    Attributes:
        track: internal track id.
        centroid_w: (3,) cluster centroid, metres.
        num_points: cluster size.
        split: the detection was cut out of a merged cluster.
    """

    track: int
    centroid_w: np.ndarray
    num_points: int
    split: bool


@dataclass(frozen=True)
class FrameOutput:
    """What ``LidarTracker.step`` found in one sweep.

    Attributes:
        labels: (N,) int64 internal track id per input point (-1 background, ground,
            non-finite, or a cluster no track took).
        observations: the matched detections.
        plane: the ground plane used.
        stats: counts.
    """

    labels: np.ndarray
    observations: tuple[Observation, ...]
    plane: GroundPlane
    stats: FrameStats


@dataclass
class _Track:
    """Mutable state of one track (private to the tracker)."""

    tid: int
    kf: KalmanFilter
    hits: int = 1
    misses: int = 0
    confirmed: bool = False
    static_from_frame: int | None = None
    last_t_s: float = 0.0
    last_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))  # last matched centroid
    history: deque = field(default_factory=deque)  # (frame, centroid (3,), width_range_m)


def _new_kf(xy: np.ndarray, p: TrackerParams) -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([xy[0], xy[1], 0.0, 0.0])
    kf.H = _H.copy()
    kf.R = np.eye(2) * p.meas_sigma_m ** 2
    kf.P = np.diag([p.meas_sigma_m ** 2] * 2 + [p.init_vel_sigma_m_per_s ** 2] * 2)
    return kf


def _predict(kf: KalmanFilter, dt_s: float, p: TrackerParams) -> None:
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt_s
    kf.F = F
    kf.Q = Q_discrete_white_noise(dim=2, dt=dt_s, var=p.accel_sigma_m_per_s2 ** 2,
                                  block_size=2, order_by_dim=False)
    kf.predict()


def gated_assignment(cost: np.ndarray, feasible: np.ndarray) -> list[tuple[int, int]]:
    """Hungarian assignment of rows to columns over the feasible pairs only.

    Args:
        cost: (R, C) finite costs.
        feasible: (R, C) bool gate.
    Returns:
        (row, col) pairs, each feasible, each row and column at most once.
    """
    if cost.size == 0 or not feasible.any():
        return []
    big = 1.0 + 2.0 * float(np.abs(cost[feasible]).max()) * max(cost.shape)
    r, c = linear_sum_assignment(np.where(feasible, cost, big))
    return [(int(i), int(j)) for i, j in zip(r, c) if feasible[i, j]]


class LidarTracker:
    """Stateful sweep-by-sweep tracker (see the module docstring).

    Args:
        params: front-end parameters.
    """

    def __init__(self, params: LidarFrontendParams) -> None:
        self.params = params
        self._tracks: dict[int, _Track] = {}
        self._ended: dict[int, _Track] = {}
        self._next_id = 0
        self._frame = -1
        self._plane: GroundPlane | None = None
        self._now = 0.0
        self._num_duplicates = 0

    # --- public -------------------------------------------------------------------------

    def step(self, timestamp_s: float, points_w: np.ndarray) -> FrameOutput:
        """Process one sweep.

        Args:
            timestamp_s: sweep time (strictly increasing over calls).
            points_w: (N, 3) world-frame points, metres; NaN/inf rows are dropped.

        Raises:
            ValueError: ``timestamp_s`` does not increase, or ``points_w`` is not (N, 3).
        """
        if self._frame >= 0 and not timestamp_s > self._now:
            raise ValueError(f"timestamp_s: must increase, got {timestamp_s} after {self._now}")
        self._frame += 1
        self._now = float(timestamp_s)
        f = self._frame
        pts_all = np.asarray(points_w)
        if pts_all.ndim != 2 or pts_all.shape[1] != 3:
            raise ValueError(f"points_w: expected shape (N, 3), got {pts_all.shape}")
        n_all = len(pts_all)
        finite = np.all(np.isfinite(pts_all), axis=1)
        n_bad = int(n_all - np.count_nonzero(finite))
        if n_bad:
            logger.info("sweep %d: dropped %d of %d points with NaN/inf coordinates", f,
                        n_bad, n_all)
        finite_idx = np.flatnonzero(finite)
        pts = pts_all[finite_idx].astype(np.float64)

        gp = self.params.ground
        plane = fit_ground_plane(pts, gp, np.random.default_rng((gp.seed, f)), self._plane)
        if plane.fitted:
            self._plane = plane
        h = plane.height_m(pts)
        for tr in self._tracks.values():  # predict every live track to this sweep
            _predict(tr.kf, self._now - tr.last_t_s, self.params.tracker)
            tr.last_t_s = self._now
        dets, counts = self._detect(pts, h)
        matches = self._associate(dets)

        labels = np.full(n_all, -1, np.int64)
        obs = []
        for tid, cl in matches:
            labels[finite_idx[cl.indices]] = tid
            obs.append(Observation(tid, cl.centroid_w, cl.num_points, cl.split != "none"))
        stats = FrameStats(n_all, n_bad, int(np.count_nonzero(np.abs(h) <= gp.inlier_dist_m)),
                           *counts, len(dets), sum(c.split != "none" for c in dets),
                           plane.fitted)
        return FrameOutput(labels, tuple(obs), plane, stats)

    @property
    def num_duplicates_ended(self) -> int:
        """Confirmed tracks ended because another track followed the same person."""
        return self._num_duplicates

    def track_summaries(self) -> dict[int, tuple[bool, int | None]]:
        """Internal id -> (confirmed, first frame of its static window or None), for every
        track so far (live and ended)."""
        out = {}
        for tid, tr in {**self._ended, **self._tracks}.items():
            out[tid] = (tr.confirmed, tr.static_from_frame)
        return out

    # --- private ------------------------------------------------------------------------

    def _detect(self, pts: np.ndarray, h: np.ndarray
                ) -> tuple[list[Cluster], tuple[int, int, int, int]]:
        """Person detections of one sweep (tracks already predicted).

        Returns:
            The detections, and (candidates, merged by tracks, merged by size, background).
        """
        gp, cp, tp = self.params.ground, self.params.cluster, self.params.tracker
        band = np.flatnonzero((h > gp.inlier_dist_m) & (h <= cp.max_height_m))
        comp, ncomp = connected_clusters(pts[band, :2], cp.link_dist_m)
        order = np.argsort(comp, kind="stable")
        bounds = np.searchsorted(comp[order], np.arange(ncomp + 1))
        clusters = [band[order[bounds[k]:bounds[k + 1]]] for k in range(ncomp)]
        clusters = attach_fragments(pts[:, :2], clusters, cp)
        occluders = [idx for idx in clusters if len(idx) >= 3]  # stray points hide nothing
        cand = [k for k, idx in enumerate(occluders) if len(idx) >= cp.min_points]

        captured = self._captured_tracks(pts, [occluders[k] for k in cand])
        dets: list[Cluster] = []
        sources: list[int] = []  # index in ``occluders`` of each detection's cluster
        n_tracks = n_size = n_bg = 0
        for i, k in enumerate(cand):
            cl = make_cluster(pts, h, occluders[k], profile_slab_m=cp.profile_slab_m)
            if cl.extent_m > cp.max_cluster_extent_m:
                n_bg += 1
                continue
            pred = np.array([self._tracks[t].kf.x[:2] for t in captured.get(i, [])])
            parts = split_cluster(pts, h, cl, pred.reshape(-1, 2), cp)
            if len(parts) > 1:
                n_tracks += parts[0].split == "tracks"
                n_size += parts[0].split == "size"
            keep = [c for c in parts if is_person(c, cp)]
            dets.extend(keep)
            sources.extend([k] * len(keep))
        if tp.static_window_frames > 0:
            dets = mark_occluded(pts, dets, sources, occluders,
                                 np.asarray(tp.sensor_origin_w, np.float64),
                                 tp.occlusion_margin_deg, tp.occlusion_min_range_gap_m)
        return dets, (len(cand), n_tracks, n_size, n_bg)

    def _captured_tracks(self, pts: np.ndarray, raw: list[np.ndarray]) -> dict[int, list[int]]:
        """Cluster index -> confirmed tracks whose prediction lies inside that cluster."""
        conf = [t for t in self._tracks.values() if t.confirmed]
        if not raw or not conf:
            return {}
        idx = np.concatenate(raw)
        owner = np.repeat(np.arange(len(raw)), [len(r) for r in raw])
        pred = np.array([t.kf.x[:2] for t in conf])
        d, j = cKDTree(pts[idx, :2]).query(pred)
        out: dict[int, list[int]] = {}
        for t, dist, jj in zip(conf, d, j):
            if dist <= self.params.cluster.merge_capture_dist_m:
                out.setdefault(int(owner[jj]), []).append(t.tid)
        return {k: self._drop_duplicates(tids) for k, tids in out.items()}

    def _drop_duplicates(self, tids: list[int]) -> list[int]:
        """Of confirmed tracks inside one cluster whose last matched centroids are closer
        than ``min_track_separation_m`` (one person followed twice), end all but the one
        with the most hits (then the oldest). Last centroids, not predictions: two people
        walking towards each other are predicted to overlap."""
        sep = self.params.tracker.min_track_separation_m
        keep = sorted(tids, key=lambda t: (-self._tracks[t].hits, t))
        out: list[int] = []
        for t in keep:
            xy = self._tracks[t].last_xy
            if all(np.linalg.norm(xy - self._tracks[o].last_xy) >= sep for o in out):
                out.append(t)
            else:
                logger.debug("sweep %d: track %d duplicates another, ended", self._frame, t)
                self._ended[t] = self._tracks.pop(t)
                self._num_duplicates += 1
        return out

    def _cost(self, tids: list[int], dets: list[Cluster]) -> tuple[np.ndarray, np.ndarray]:
        """Distance of each detection from each track's prediction, and the gate."""
        tp = self.params.tracker
        cost = np.zeros((len(tids), len(dets)))
        feasible = np.zeros((len(tids), len(dets)), bool)
        if not tids or not dets:
            return cost, feasible
        z = np.array([c.centroid_w[:2] for c in dets])  # (D, 2)
        for i, tid in enumerate(tids):
            kf = self._tracks[tid].kf
            y = z - kf.x[:2]
            S = _H @ kf.P @ _H.T + kf.R
            m2 = np.einsum("da,ab,db->d", y, np.linalg.inv(S), y)
            cost[i] = np.linalg.norm(y, axis=1)
            feasible[i] = (cost[i] <= tp.gate_dist_m) & (m2 <= tp.gate_chi2)
        return cost, feasible

    def _associate(self, dets: list[Cluster]) -> list[tuple[int, Cluster]]:
        """Match detections to tracks (confirmed tracks first, then tentative ones), update,
        coast or end the tracks, start new ones."""
        tp = self.params.tracker
        f = self._frame
        free = list(range(len(dets)))
        pairs: list[tuple[int, int]] = []
        for stage in (True, False):
            tids = [t for t, tr in self._tracks.items() if tr.confirmed == stage]
            cost, feasible = self._cost(tids, [dets[j] for j in free])
            got = gated_assignment(cost, feasible)
            pairs += [(tids[i], free[j]) for i, j in got]
            taken = {free[j] for _, j in got}
            free = [j for j in free if j not in taken]
        matched_t = {t for t, _ in pairs}
        out = []
        for tid, j in pairs:
            tr = self._tracks[tid]
            cl = dets[j]
            tr.kf.update(cl.centroid_w[:2])
            tr.last_xy = cl.centroid_w[:2].copy()
            tr.hits += 1
            tr.misses = 0
            if tr.hits >= tp.confirm_hits:
                tr.confirmed = True
            self._remember(tr, f, cl)
            out.append((tr.tid, cl))
        for tid in list(self._tracks):
            if tid in matched_t:
                continue
            tr = self._tracks[tid]
            tr.misses += 1
            if (not tr.confirmed) or tr.misses > tp.max_coast_frames:
                self._ended[tid] = self._tracks.pop(tid)
        for j in free:
            cl = dets[j]
            tr = _Track(self._next_id, _new_kf(cl.centroid_w[:2], tp), last_t_s=self._now,
                        last_xy=cl.centroid_w[:2].copy())
            tr.confirmed = tr.hits >= tp.confirm_hits
            self._next_id += 1
            self._remember(tr, f, cl)
            self._tracks[tr.tid] = tr
            out.append((tr.tid, cl))
        return out

    def _remember(self, tr: _Track, f: int, cl: Cluster) -> None:
        tp = self.params.tracker
        w = tp.static_window_frames
        if w <= 0:
            return
        if cl.occluded:  # a partly hidden person can look like a column; judge in view only
            return
        tr.history.append((f, cl.centroid_w, cl.width_range_m))
        while len(tr.history) > w:
            tr.history.popleft()
        if tr.static_from_frame is not None or len(tr.history) < w or not tr.confirmed:
            return
        c = np.array([hh[1][:2] for hh in tr.history])
        motion = float(np.median(np.linalg.norm(c - np.median(c, axis=0), axis=1)))
        wr = np.array([hh[2] for hh in tr.history])
        wr = wr[np.isfinite(wr)]
        if len(wr) < w // 2:
            return
        width_change = float(np.percentile(wr, 25))
        if motion <= tp.static_max_motion_m and width_change <= tp.column_max_width_range_m:
            tr.static_from_frame = int(tr.history[0][0])
            logger.debug("track %d is a static column from sweep %d (motion %.3f m, width "
                         "range %.3f m)", tr.tid, tr.static_from_frame, motion, width_change)
