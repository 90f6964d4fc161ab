"""The LiDAR frames a streaming matcher has received, kept per frame and assembled into
dense ``LidarPeople`` over any run of them (``matching.streaming``)."""

from __future__ import annotations

import numpy as np

from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS, SMPL24
from freecap_graph.core.types import LidarPeople


class LidarBuffer:
    """LiDAR frames received so far (or since the last :meth:`forget_before`), as
    per-frame (ids, arrays) records."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.frames: list[tuple] = []   # (ids, kp (P,24,3), conf (P,24), bp (P,23,3), npts)

    def push(self, lp: LidarPeople) -> None:
        for f in range(len(lp.timestamps_s)):
            t = float(lp.timestamps_s[f])
            if self.times and not t > self.times[-1]:
                raise ValueError(f"LiDAR frames must arrive in time order ({t} after "
                                 f"{self.times[-1]})")
            has = np.isfinite(lp.keypoints_w[:, f]).any(axis=(1, 2)) | \
                np.isfinite(lp.body_pose[:, f]).any(axis=(1, 2))
            self.times.append(t)
            self.frames.append((lp.track_ids[has], lp.keypoints_w[has, f],
                                lp.keypoint_conf[has, f], lp.body_pose[has, f],
                                lp.num_points[has, f]))

    def forget_before(self, i: int) -> None:
        """Drop the frames before index ``i`` (indices then start at 0 again)."""
        del self.times[:i]
        del self.frames[:i]

    def people(self, i0: int, i1: int) -> LidarPeople:
        """Dense :class:`LidarPeople` of frames i0..i1 (inclusive), union of track ids."""
        frames = self.frames[i0:i1 + 1]
        ids = np.unique(np.concatenate([fr[0] for fr in frames])) if frames else \
            np.zeros(0, np.int64)
        P, F = len(ids), len(frames)
        kp = np.full((P, F, SMPL24.num_joints, 3), np.nan)
        conf = np.zeros((P, F, SMPL24.num_joints))
        bp = np.full((P, F, NUM_BODY_POSE_JOINTS, 3), np.nan)
        npts = np.zeros((P, F), np.int64)
        for f, (fid, k, c, b, n) in enumerate(frames):
            r = np.searchsorted(ids, fid)
            kp[r, f], conf[r, f], bp[r, f], npts[r, f] = k, c, b, n
        return LidarPeople(np.asarray(self.times[i0:i1 + 1], np.float64), ids.astype(np.int64),
                           kp, conf, bp, npts)
