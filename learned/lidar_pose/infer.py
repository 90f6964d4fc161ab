"""Inference: a session's LiDAR sweeps + per-point track labels -> ``LidarPeople`` (numpy).

``LidarPoseEstimator.load(path).predict(scans, labels=None)``:

1. ``data.extract_tracks``: the points of every track label in every sweep (NaN/inf points
   dropped and counted; ``labels`` replaces ``scans.labels``, e.g. the tracker's).
2. A (track, sweep) with at least ``min_points`` points (from the checkpoint, 5) is
   present: its points are resampled to N (evenly strided over the scan order, so the
   result is deterministic), moved to the view frame and encoded once.
3. Each track's span of sweeps is cut into windows of the checkpoint's length with
   half-window overlap; windows without a present frame are skipped. Overlapping outputs
   are blended with a Hann weight (window centres count most): joint positions, 6D
   rotations and log sigmas.
4. Back to the world: ``keypoints_w = centroid + Rz(psi) @ joints_view``; body pose as
   axis-angle; ``keypoint_conf = clip(sigma_ref_m / sigma, 0.05, 1)`` with sigma the
   predicted per-joint error (so the graph's ``sigma_m / conf`` follows the net's own
   estimate). Absent (track, sweep): NaN keypoints and body pose, confidence 0;
   ``num_points`` is the finite point count in every case.

Timing of the last call is kept in ``last_timing`` (seconds, person-frames).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from freecap_graph.body.model import BodyModel
from freecap_graph.core.rotations import matrix_to_axis_angle
from freecap_graph.core.types import LidarPeople, LidarScans
from learned.lidar_pose.checkpoint import load_checkpoint
from learned.lidar_pose.data import TrackClouds, extract_tracks, frame_point_sets, world_from_view
from learned.lidar_pose.net import (
    NUM_BODY,
    NUM_JOINTS,
    LidarPoseNet,
    WindowInputs,
    matrix_to_rot6d,
    rot6d_to_matrix,
)

logger = logging.getLogger(__name__)

_ENCODE_CHUNK = 1024   # person-frames encoded at once
_WINDOW_CHUNK = 256    # windows through the transformer at once


def set_num_threads(n: int) -> None:
    """Set torch's intra-op threads (benchmarks on a shared machine use 1)."""
    torch.set_num_threads(int(n))


@dataclass(frozen=True)
class InferenceTiming:
    """Wall time of one ``predict`` call.

    Attributes:
        total_s: whole call (extraction, encoding, windows, assembly).
        net_s: the network alone (encoder + transformer).
        person_frames: present (track, sweep) pairs that got an estimate.
        frames: sweeps in the session.
        num_nonfinite: NaN/inf points dropped.
    """

    total_s: float
    net_s: float
    person_frames: int
    frames: int
    num_nonfinite: int


def track_windows(present: np.ndarray, window: int, stride: int) -> np.ndarray:
    """(W, 3) int64 rows (track, first frame, unused 0) of windows covering every track.

    Windows cover each track's span from its first to its last present frame; the last
    window of a span ends at its end (a span shorter than a window gets one window that
    starts with it; frames past the session end are masked); windows with no present
    frame are dropped.
    """
    K = present.shape[0]
    rows = []
    for k in range(K):
        f = np.flatnonzero(present[k])
        if not len(f):
            continue
        a, b = int(f[0]), int(f[-1]) + 1
        last = max(a, b - window)
        starts = list(range(a, last + 1, stride))
        if starts[-1] != last:
            starts.append(last)
        for s in starts:
            if present[k, s:s + window].any():
                rows.append((k, s, 0))
    return np.asarray(rows, np.int64).reshape(-1, 3)


class LidarPoseEstimator:
    """A loaded LiDAR pose network."""

    def __init__(self, net: LidarPoseNet, meta: dict) -> None:
        self.net = net
        self.meta = meta
        self.window = int(net.cfg.window)
        self.num_points = int(net.cfg.num_points)
        self.min_points = int(meta.get("min_points", 5))
        self.sigma_ref_m = float(meta.get("sigma_ref_m", 0.04))
        self.rate_hz = float(meta.get("rate_hz", 10.0))
        self.last_timing: InferenceTiming | None = None

    @classmethod
    def load(cls, path: str | Path, model: BodyModel | str = "anny24") -> LidarPoseEstimator:
        """Load a checkpoint (``CheckpointError`` if it does not fit)."""
        net, meta = load_checkpoint(path, model)
        return cls(net, meta)

    def predict(self, scans: LidarScans, labels: np.ndarray | None = None,
                stride: int | None = None) -> LidarPeople:
        """LiDAR front-end outputs of every track in ``scans``.

        Args:
            scans: raw sweeps (points may hold NaN/inf).
            labels: optional (N,) per-point labels replacing ``scans.labels``.
            stride: window stride (default half a window).
        Returns:
            LidarPeople over the labels >= 0 that occur, sorted by id.
        """
        t0 = time.perf_counter()
        if len(scans.timestamps_s) > 1:
            rate = 1.0 / float(np.median(np.diff(scans.timestamps_s)))
            if abs(rate / self.rate_hz - 1.0) > 0.2:
                logger.warning("LiDAR at %.1f Hz, the network was trained at %.1f Hz; the "
                               "temporal part may be off", rate, self.rate_hz)
        clouds = extract_tracks(scans, labels)
        out = self.predict_clouds(clouds, stride)
        tm = self.last_timing
        self.last_timing = InferenceTiming(time.perf_counter() - t0, tm.net_s, tm.person_frames,
                                           tm.frames, clouds.num_nonfinite)
        return out

    @torch.no_grad()
    def predict_clouds(self, clouds: TrackClouds, stride: int | None = None) -> LidarPeople:
        """As ``predict``, from already segmented points."""
        t0 = time.perf_counter()
        K, F = clouds.count.shape
        T, N = self.window, self.num_points
        present = clouds.count >= self.min_points
        kp = np.full((K, F, NUM_JOINTS, 3), np.nan)
        conf = np.zeros((K, F, NUM_JOINTS))
        bp = np.full((K, F, NUM_BODY, 3), np.nan)
        rows = np.argwhere(present)
        net_s = 0.0
        if len(rows):
            cen = clouds.centroids()
            feat = None
            for s in range(0, len(rows), _ENCODE_CHUNK):
                r = rows[s:s + _ENCODE_CHUNK]
                pts = torch.as_tensor(frame_point_sets(clouds, r, N))
                t2 = time.perf_counter()
                e = self.net.encode_frames(pts)
                net_s += time.perf_counter() - t2
                if feat is None:
                    feat = torch.zeros(K, F, e.shape[-1])
                feat[r[:, 0], r[:, 1]] = e
            wins = track_windows(present, T, stride or max(1, T // 2))
            hann = torch.as_tensor(np.hanning(T + 2)[1:-1], dtype=torch.float32)
            acc_j = torch.zeros(K, F, NUM_JOINTS, 3)
            acc_r = torch.zeros(K, F, NUM_BODY, 6)
            acc_s = torch.zeros(K, F, NUM_JOINTS)
            acc_w = torch.zeros(K, F)
            cen_t = torch.as_tensor(np.nan_to_num(cen), dtype=torch.float32)
            cnt_t = torch.as_tensor(clouds.count, dtype=torch.float32)
            pres_t = torch.as_tensor(present)
            for s in range(0, len(wins), _WINDOW_CHUNK):
                w = wins[s:s + _WINDOW_CHUNK]
                fr = w[:, 1:2] + np.arange(T)[None]                             # (W, T)
                inside = torch.as_tensor(fr < F)
                frc = np.minimum(fr, F - 1)
                kk = np.repeat(w[:, :1], T, axis=1)
                inp = WindowInputs(feat.new_zeros(0), cen_t[kk, frc], cnt_t[kk, frc],
                                   pres_t[kk, frc] & inside)
                t2 = time.perf_counter()
                o = self.net.temporal(feat[kk, frc], inp)
                net_s += time.perf_counter() - t2
                wt = hann[None].expand(len(w), T) * inp.present
                ki = torch.as_tensor(kk.reshape(-1))
                fi = torch.as_tensor(frc.reshape(-1))
                flat = wt.reshape(-1)
                acc_j.index_put_((ki, fi), (o.joints() * wt[..., None, None]).reshape(
                    -1, NUM_JOINTS, 3), accumulate=True)
                acc_r.index_put_((ki, fi), (matrix_to_rot6d(o.rot) * wt[..., None, None])
                                 .reshape(-1, NUM_BODY, 6), accumulate=True)
                acc_s.index_put_((ki, fi), (o.log_sigma * wt[..., None]).reshape(
                    -1, NUM_JOINTS), accumulate=True)
                acc_w.index_put_((ki, fi), flat, accumulate=True)
            got = (acc_w > 0).numpy() & present
            wsum = acc_w.clamp(min=1e-12)
            jv = (acc_j / wsum[..., None, None]).double().numpy()
            R = rot6d_to_matrix(acc_r / wsum[..., None, None]).double().numpy()
            sig = np.exp((acc_s / wsum[..., None]).double().numpy())
            kp[got] = world_from_view(jv[got], cen[got])
            bp[got] = matrix_to_axis_angle(R[got])
            conf[got] = np.clip(self.sigma_ref_m / sig[got], 0.05, 1.0)
            n_done = int(got.sum())
        else:
            n_done = 0
        few = int(np.sum((clouds.count > 0) & ~present))
        if few:
            logger.info("%d person-frames with 1..%d points left without an estimate", few,
                        self.min_points - 1)
        self.last_timing = InferenceTiming(time.perf_counter() - t0, net_s, n_done, F,
                                           clouds.num_nonfinite)
        return LidarPeople(clouds.timestamps_s.copy(), clouds.track_ids.copy(), kp, conf, bp,
                           clouds.count.copy())
