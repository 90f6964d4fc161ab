"""The aligned camera frames a PCM core holds, and which tracks are present in which.

:class:`FrameStore` keeps the chunks of :class:`~freecap_graph.matching.alignment.CameraFrames`
given to the core (in stream order), their camera-clock stamps and the presence of every
LiDAR and camera track (:class:`Presence`). Frame indices are global: a live stream frees
the oldest frames with :meth:`FrameStore.forget_before`, after which frame
``first_frame + j`` is column j of the presence matrices and of every per-frame array the
core returns.
"""

from __future__ import annotations

import bisect
import dataclasses
from typing import NamedTuple

import numpy as np

from freecap_graph.matching.alignment import CameraFrames
from freecap_graph.matching.optmatch import FrameInputs, frame_inputs
from freecap_graph.matching.params import PcmParams

#: a (LiDAR track id, camera track id) pair
Pair = tuple[int, int]


class TrackPresence(NamedTuple):
    """The tracks present in the frames held and where.

    Attributes:
        lids: (P,) sorted LiDAR track ids. cids: (M,) sorted camera track ids.
        pl: (P, F) bool, LiDAR track present (at least ``pnp.min_pair_points`` joints).
        pc: (M, F) bool, camera track present (as many keypoints).

    Column j is frame ``first_frame + j`` of the store (F = frames held).
    """

    lids: np.ndarray
    cids: np.ndarray
    pl: np.ndarray
    pc: np.ndarray


def slice_frames(cf: CameraFrames, a: int, b: int) -> CameraFrames:
    """Frames a..b-1 of ``cf`` (copies, so that the rest can be freed; same track ids)."""
    return dataclasses.replace(
        cf, timestamps_s=cf.timestamps_s[a:b].copy(), frame_index=cf.frame_index[a:b].copy(),
        **{k: getattr(cf, k)[:, a:b].copy()
           for k in ("X", "X24", "lidar_bp", "x", "xf", "camera_bp")})


class Presence:
    """Which track ids are present in which frames (a growable bool matrix).

    Column j of the matrix is frame ``first_frame + j``: :meth:`forget_before` drops the
    oldest columns (and the rows of tracks absent from all the others), so a stream that
    forgets as it goes keeps a matrix of bounded size while frame indices keep growing.
    """

    _MIN_COLUMNS = 256

    def __init__(self) -> None:
        self.rows: dict[int, int] = {}
        self._a = np.zeros((0, self._MIN_COLUMNS), bool)
        self.first_frame = 0
        self.num_frames = 0
        self._per_frame: list[np.ndarray] = []     # frames first_frame .. num_frames - 1

    def add(self, ids: np.ndarray, present: np.ndarray) -> None:
        """Append frames: ``present`` is (len(ids), F_new) bool."""
        F0, Fn = self.num_frames - self.first_frame, present.shape[1]
        for v in ids.tolist():
            if v not in self.rows:
                self.rows[v] = len(self.rows)
        R, cap = len(self.rows), self._a.shape[1]
        while cap < F0 + Fn:
            cap *= 2
        if self._a.shape != (R, cap):
            b = np.zeros((max(R, self._a.shape[0]), cap), bool)
            b[:self._a.shape[0], :self._a.shape[1]] = self._a
            self._a = b
        r = np.array([self.rows[v] for v in ids.tolist()], np.int64)
        if len(r):
            self._a[r, F0:F0 + Fn] = present
        for k in range(Fn):
            self._per_frame.append(ids[present[:, k]])
        self.num_frames += Fn

    def copy(self) -> Presence:
        p = Presence()
        p.rows, p._a, p._per_frame = dict(self.rows), self._a.copy(), list(self._per_frame)
        p.first_frame, p.num_frames = self.first_frame, self.num_frames
        return p

    def ids_at(self, f: int) -> np.ndarray:
        """Sorted ids present in frame ``f`` (global index, not forgotten)."""
        if not self.first_frame <= f < self.num_frames:
            raise IndexError(f"frame {f} is not held (frames {self.first_frame}.."
                             f"{self.num_frames - 1}; earlier ones were forgotten)")
        return self._per_frame[f - self.first_frame]

    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """Sorted ids present in at least one held frame and their (len(ids), F) matrix,
        F = ``num_frames - first_frame`` (column j: frame ``first_frame + j``)."""
        F = self.num_frames - self.first_frame
        ids = np.array(sorted(self.rows), np.int64)
        if len(ids) == 0:
            return ids, np.zeros((0, F), bool)
        r = np.array([self.rows[v] for v in ids.tolist()], np.int64)
        m = self._a[r, :F]
        keep = m.any(axis=1)
        return ids[keep], m[keep]

    def forget_before(self, f: int) -> None:
        """Drop frames < ``f`` (clamped to the frames held); rebuilds the matrix with the
        remaining columns and only the rows present in one of them."""
        f = min(int(f), self.num_frames)
        drop = f - self.first_frame
        if drop <= 0:
            return
        live = self.num_frames - f
        m = self._a[:, drop:drop + live]
        alive = m.any(axis=1)
        kept = [(v, r) for v, r in self.rows.items() if alive[r]]
        cap = self._MIN_COLUMNS
        while cap < live:
            cap *= 2
        a = np.zeros((len(kept), cap), bool)
        if kept:
            a[:, :live] = m[[r for _, r in kept]]
        self.rows = {v: k for k, (v, _) in enumerate(kept)}
        self._a = a
        del self._per_frame[:drop]
        self.first_frame = f


class FrameStore:
    """The aligned frames of one camera held by a PCM core, in stream order.

    Attributes:
        chunks: the :class:`CameraFrames` given to :meth:`ingest` (the first and last
            possibly cut by :meth:`forget_before`); never modified, only replaced.
        starts: global index of each chunk's first frame.
        times: (F_chunk,) camera-clock stamps of each chunk's frames.
        num_frames: frames ingested so far (the next frame's index).
        first_frame: frames before this one were forgotten; 0: all held.
        lidar_presence, camera_presence: which tracks are present in which frames held.
    """

    def __init__(self) -> None:
        self.chunks: list[CameraFrames] = []
        self.starts: list[int] = []
        self.times: list[np.ndarray] = []
        self.num_frames = 0
        self.first_frame = 0
        self.lidar_presence = Presence()
        self.camera_presence = Presence()

    def ingest(self, cf: CameraFrames, camera_stamps_s: np.ndarray | None,
               min_pair_points: int) -> range:
        """Append ``cf`` (a track is present in a frame with at least ``min_pair_points``
        joints / keypoints); returns the indices of its frames."""
        k = min_pair_points
        start = self.num_frames
        lp = np.isfinite(cf.X).all(axis=-1).sum(axis=-1) >= k            # (P, F)
        cp = np.isfinite(cf.x).all(axis=-1).sum(axis=-1) >= k            # (M, F)
        self.lidar_presence.add(cf.lidar_ids, lp)
        self.camera_presence.add(cf.camera_ids, cp)
        self.chunks.append(cf)
        self.starts.append(start)
        self.times.append(cf.timestamps_s if camera_stamps_s is None
                          else np.asarray(camera_stamps_s, np.float64))
        self.num_frames += cf.num_frames
        return range(start, self.num_frames)

    def forget_before(self, f: int) -> list[CameraFrames]:
        """Free frames < ``f`` (clamped to ``num_frames``); returns the frames freed (as
        chunks, in order; empty when nothing was)."""
        f = min(int(f), self.num_frames)
        if f <= self.first_frame:
            return []
        chunks, starts, times, freed = [], [], [], []
        for cf, start, ts in zip(self.chunks, self.starts, self.times):
            n = min(cf.num_frames, f - start)          # frames of this chunk to free
            if n > 0:
                freed.append(cf if n == cf.num_frames else slice_frames(cf, 0, n))
                if n == cf.num_frames:
                    continue
                cf, ts, start = slice_frames(cf, n, cf.num_frames), ts[n:].copy(), start + n
            chunks.append(cf)
            starts.append(start)
            times.append(ts)
        self.chunks, self.starts, self.times = chunks, starts, times
        self.lidar_presence.forget_before(f)
        self.camera_presence.forget_before(f)
        self.first_frame = f
        return freed

    def copy(self) -> FrameStore:
        """A copy that later changes of this store do not reach (the frames are shared:
        they are never modified)."""
        s = FrameStore()
        s.chunks, s.starts, s.times = list(self.chunks), list(self.starts), list(self.times)
        s.num_frames, s.first_frame = self.num_frames, self.first_frame
        s.lidar_presence = self.lidar_presence.copy()
        s.camera_presence = self.camera_presence.copy()
        return s

    def check_held(self, frames: np.ndarray) -> None:
        """Raise IndexError if a frame of ``frames`` (sorted) was forgotten."""
        if len(frames) and frames[0] < self.first_frame:
            raise IndexError(f"frame {int(frames[0])} was forgotten (frames from "
                             f"{self.first_frame} are held)")

    def locate(self, f: int) -> tuple[CameraFrames, int]:
        """The chunk holding frame ``f`` and its local index there."""
        if f < self.first_frame:
            self.check_held(np.array([f]))                 # (raises)
        c = bisect.bisect_right(self.starts, f) - 1
        return self.chunks[c], f - self.starts[c]

    def frame_inputs(self, f: int, params: PcmParams) -> FrameInputs:
        cf, local = self.locate(f)
        return frame_inputs(cf, local, params)

    def frame_time(self, f: int) -> float:
        cf, local = self.locate(f)
        return float(cf.timestamps_s[local])

    def timestamps(self) -> np.ndarray:
        """(F,) stamps on the camera's clock of the frames held (all, unless forgotten)."""
        return np.concatenate(self.times) if self.times else np.zeros(0)

    def presence(self) -> TrackPresence:
        """The tracks present in any frame held and their presence matrices."""
        lids, pl = self.lidar_presence.dense()
        cids, pc = self.camera_presence.dense()
        return TrackPresence(lids, cids, pl, pc)

    def gather(self, pairs: tuple[Pair, ...], frames: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, len(frames), J, 3) LiDAR joints, (n, len(frames), J, 2) keypoints and mirrored
        keypoints of each pair at ``frames`` (sorted global indices; NaN where absent)."""
        self.check_held(frames)
        n = len(pairs)
        J = self.chunks[0].X.shape[2]
        Xp = np.full((n, len(frames), J, 3), np.nan)
        xp = np.full((n, len(frames), J, 2), np.nan)
        xfp = np.full((n, len(frames), J, 2), np.nan)
        la = np.array([a for a, _ in pairs], np.int64)
        ca = np.array([b for _, b in pairs], np.int64)
        chunk_of = np.searchsorted(np.asarray(self.starts), frames, side="right") - 1
        for c in np.unique(chunk_of).tolist():
            cf = self.chunks[c]
            sel = np.flatnonzero(chunk_of == c)
            local = frames[sel] - self.starts[c]
            ri = np.searchsorted(cf.lidar_ids, la)
            ri_ok = (ri < len(cf.lidar_ids)) & (cf.lidar_ids[np.minimum(ri, len(cf.lidar_ids) - 1)]
                                                == la) if len(cf.lidar_ids) else np.zeros(n, bool)
            ci = np.searchsorted(cf.camera_ids, ca)
            ci_ok = (ci < len(cf.camera_ids)) & (cf.camera_ids[np.minimum(
                ci, len(cf.camera_ids) - 1)] == ca) if len(cf.camera_ids) else np.zeros(n, bool)
            for k in range(n):
                if ri_ok[k]:
                    Xp[k, sel] = cf.X[ri[k], local]
                if ci_ok[k]:
                    xp[k, sel] = cf.x[ci[k], local]
                    xfp[k, sel] = cf.xf[ci[k], local]
        return Xp, xp, xfp

    def dense_tracks(self, lids: np.ndarray, cids: np.ndarray, frames: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, f, J, 3) LiDAR joints and (M, f, J, 2) keypoints (detected, mirrored) of the
        given tracks at ``frames`` (sorted indices; NaN where absent). Only the chunks
        holding those frames are read, so a windowed decision costs the same however long
        the stream has run."""
        frames = np.asarray(frames, np.int64)
        self.check_held(frames)
        n = len(frames)
        J = self.chunks[0].X.shape[2]
        X = np.full((len(lids), n, J, 3), np.nan)
        x = np.full((len(cids), n, J, 2), np.nan)
        xf = np.full((len(cids), n, J, 2), np.nan)
        if n == 0:
            return X, x, xf
        c0 = bisect.bisect_right(self.starts, int(frames[0])) - 1
        c1 = bisect.bisect_right(self.starts, int(frames[-1]))
        for cf, start in zip(self.chunks[c0:c1], self.starts[c0:c1]):
            a, b = np.searchsorted(frames, [start, start + cf.num_frames])
            if a == b:
                continue
            local = frames[a:b] - start
            if len(cf.lidar_ids):
                ri = np.searchsorted(cf.lidar_ids, lids)
                ok = (ri < len(cf.lidar_ids)) & (cf.lidar_ids[np.minimum(
                    ri, len(cf.lidar_ids) - 1)] == lids)
                X[ok, a:b] = cf.X[ri[ok]][:, local]
            if len(cf.camera_ids):
                ci = np.searchsorted(cf.camera_ids, cids)
                ok = (ci < len(cf.camera_ids)) & (cf.camera_ids[np.minimum(
                    ci, len(cf.camera_ids) - 1)] == cids)
                x[ok, a:b] = cf.x[ci[ok]][:, local]
                xf[ok, a:b] = cf.xf[ci[ok]][:, local]
        return X, x, xf
