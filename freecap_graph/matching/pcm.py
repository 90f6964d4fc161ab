"""PCM, pose-aware cross-sensor matching (FreeCap Alg. 1), for one camera at a time.

Pipeline (batch, :func:`run_pcm`; the streaming matcher in ``streaming.py`` feeds the same
core frame by frame and ends in the same decision):

0. **Clock.** The camera's clock offset is estimated from the lag that maximises body-pose
   similarity (``clock.py``) and its frames are aligned to LiDAR time with it.
1. **Similarity.** Mean cosine similarity of LiDAR and camera body poses over the camera
   frames both are present in (Eq. 1); a Hungarian with a no-match option on it gives the
   initial matching C_init (tracks may take several non-overlapping partners, see
   :func:`~freecap_graph.matching.similarity.assign_tracks`).
2. **Gate.** Per-frame PnP on C_init's pairs gives M_init (on every
   ``gate.stride_frames``-th frame). C_init is accepted when the camera centre's jitter
   (variance about its running median, cm^2) is at most ``gate.translation_var_cm2``
   *and* no C_init pair fails the rejection test of step 4 on those frames.
   (The paper gates on translation variance alone; we add the second condition because a
   swap of two people with similar poses reprojects badly yet can leave a smooth track.)
3. **OptMatch** (only if the gate fails): on every ``optmatch.stride_frames``-th frame, the
   frame-level matching of ``optmatch.py``; its winning pairs vote into Q, and a final
   Hungarian on Q gives the sequence-level matching (pairs need ``optmatch.min_votes``
   votes and ``optmatch.min_vote_fraction`` of the frames they were co-visible in, and
   body poses that do not disagree, see step 5).
   **Contests.** Where a camera track sees few people with similar body poses, any of
   them fits a single-pair PnP in a frame where it is alone, so OptMatch's votes for its
   partner split between them and the winner of Q is a coin flip; and since a pair is
   otherwise only ever judged under poses it helped to estimate, a wrong one looks
   consistent wherever it is alone or dominant (and can push a right one out). A pair
   whose votes do not clearly beat a rival's (sign test, ``optmatch.contested_z``) is
   therefore re-decided: each candidate partner is posed together with the uncontested
   pairs on frames where they share the image, and the one that agrees best with them
   wins (``optmatch.resolve_contested``). A camera track left unmatched only because its
   votes split the same way gets the best candidate if that reprojects there.
4. **Rejection.** Per-frame PnP on the chosen pairs (every ``rejection.stride_frames``-th
   frame, without LM refinement); each pair's per-frame reprojection errors are smoothed by
   a running median and averaged; a pair above ``rejection.max_reproj_m`` is dropped (a
   person seen by one sensor only stays unmatched). The test is repeated on every frame
   for the final pairs (after step 5).
5. **Completion.** With the camera poses of the accepted pairs, every LiDAR track is
   scored against every camera track by its median reprojection error over the frames
   where both are present and the pose is valid, and a Hungarian (respecting the tracks'
   temporal overlaps) adds the pairs below ``rejection.max_reproj_m`` whose body poses do
   not disagree (mean similarity, as such or with one pose mirrored left/right, not below
   ``similarity.min_cosine`` where known: two people one behind the other reproject
   alike, and body pose cannot tell left from right); the rejection test is repeated on the
   result (``assignment.complete``). This recovers short tracks that
   OptMatch saw in too few of its frames, e.g. after an id switch.
6. **Trajectory.** The per-frame poses of the final pairs form the coarse ``wTc`` per
   camera frame, valid where PnP succeeded and the mean error is below
   ``pnp.max_pose_err_m``; NaN where there is no pose at all.

Costs and thresholds are in metres at the person's depth (see ``optmatch.py``); the
per-frame RMS of the trajectory is reported in pixels.
"""

from __future__ import annotations

import bisect
import copy
import dataclasses
import functools
import itertools
import logging
from dataclasses import dataclass
from enum import Enum
from typing import Literal

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS
from freecap_graph.core.types import (
    Association,
    CameraIntrinsics,
    CameraStream,
    CameraTrajectory,
    LidarPeople,
    Session,
)
from freecap_graph.matching.alignment import CameraFrames, align_camera_frames
from freecap_graph.matching.bodypose import BodyPoseJoints
from freecap_graph.matching.clock import (
    NO_OFFSET,
    OffsetEstimate,
    estimate_time_offset,
    shift_camera,
)
from freecap_graph.matching.optmatch import (
    BodyPoseFrame,
    FrameInputs,
    FrameMatch,
    body_pose_frames,
    focal_px,
    frame_inputs,
    optmatch_frame,
)
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.posing import FramePoses, frame_poses, project_per_frame
from freecap_graph.matching.similarity import (
    assign_tracks,
    frame_cosine_similarity,
    mean_similarity,
    mirror_unit_pose,
    normalise_body_pose,
    overlap_frames,
    pair_compatible,
    paired_cosine_similarity,
    quantise_sum,
)

logger = logging.getLogger(__name__)

Pair = tuple[int, int]


class PcmStatus(str, Enum):
    """Overall outcome of PCM for one camera."""

    OK = "ok"
    NO_FRAMES = "no_frames"
    NO_CAMERA_PEOPLE = "no_camera_people"
    NO_LIDAR_PEOPLE = "no_lidar_people"
    NO_MATCHES = "no_matches"


@dataclass(frozen=True, eq=False)
class PcmDiagnostics:
    """How PCM reached its answer (for logs, tests and the benchmark).

    Attributes:
        path: ``c_init`` (gate passed), ``optmatch`` (gate failed) or ``none`` (nothing to
            match).
        lidar_ids, camera_ids: (P,), (M,) sorted ids of the tracks present in the camera's
            frames; index the matrices below.
        similarity: (P, M) mean cosine similarity of body poses (NaN where fewer than
            ``similarity.min_common_frames`` common frames).
        c_init: pairs of the initial matching.
        gate_translation_var_cm2: camera-centre jitter under C_init (NaN if not computed).
        gate_passed: C_init was accepted.
        votes: (P, M) int64 accumulator Q (OptMatch wins per pair); zeros if not run.
        copresent: (P, M) int64 OptMatch frames in which the pair was co-visible.
        optmatch_frames: number of frames OptMatch ran on.
        rejected: pairs dropped by the reprojection test, with their score (metres).
        completed: pairs added by the completion step (step 5).
        resolved: OptMatch pairs replaced by a better-agreeing partner of their camera
            track (contests, step 3).
    """

    path: Literal["c_init", "optmatch", "none"]
    lidar_ids: np.ndarray
    camera_ids: np.ndarray
    similarity: np.ndarray
    c_init: tuple[Pair, ...]
    gate_translation_var_cm2: float
    gate_passed: bool
    votes: np.ndarray
    copresent: np.ndarray
    optmatch_frames: int
    rejected: tuple[tuple[int, int, float], ...]
    completed: tuple[Pair, ...] = ()
    resolved: tuple[Pair, ...] = ()


@dataclass(frozen=True, eq=False)
class PcmResult:
    """PCM output for one camera.

    Attributes:
        camera_id: the camera.
        associations: matched (LiDAR track, camera track) pairs, sorted. ``cost`` is the
            pair's smoothed reprojection error in metres at the person's depth;
            ``confidence`` the fraction of its co-visible frames with an error below
            ``rejection.max_reproj_m``.
        trajectory: coarse ``wTc`` per camera frame (camera clock), ``valid`` where the
            PnP pose is trusted; NaN where there is no pose.
        reproj_rms_px: (F,) RMS reprojection error of each frame's pose, pixels (NaN where
            no pose).
        status: overall outcome.
        diagnostics: how the result came about.
        time_offset_s: estimated clock offset, added to the camera stamps to get LiDAR time
            (``trajectory.timestamps_s`` stay on the camera clock).
        offset: details of that estimate.
    """

    camera_id: str
    associations: tuple[Association, ...]
    trajectory: CameraTrajectory
    reproj_rms_px: np.ndarray
    status: PcmStatus
    diagnostics: PcmDiagnostics
    time_offset_s: float = 0.0
    offset: OffsetEstimate = NO_OFFSET

    def pairs(self) -> set[Pair]:
        """The associations as a set of (lidar_track, camera_track)."""
        return {(a.lidar_track, a.camera_track) for a in self.associations}


@functools.lru_cache(maxsize=4)
def _load_body_model(name: str):
    from freecap_graph.body.model import load_body_model

    return load_body_model(name)


# --- accumulators -----------------------------------------------------------------------

def _slice_frames(cf: CameraFrames, a: int, b: int) -> CameraFrames:
    """Frames a..b-1 of ``cf`` (copies, so that the rest can be freed; same track ids)."""
    return dataclasses.replace(
        cf, timestamps_s=cf.timestamps_s[a:b].copy(), frame_index=cf.frame_index[a:b].copy(),
        **{k: getattr(cf, k)[:, a:b].copy()
           for k in ("X", "X24", "lidar_bp", "x", "xf", "camera_bp")})


def _mirror_units(lidar_bp: np.ndarray, camera_bp: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(P, F, 69) mirrored unit LiDAR body poses and (M, F, 69) unit camera ones of
    (P, F, 23, 3), (M, F, 23, 3) body poses, C-contiguous (the inputs made C-contiguous
    first: each row is then normalised the same way, whatever array it came in)."""
    lu = mirror_unit_pose(normalise_body_pose(np.ascontiguousarray(lidar_bp)))
    cu = normalise_body_pose(np.ascontiguousarray(camera_bp))
    return np.ascontiguousarray(lu), np.ascontiguousarray(cu)


def _mirror_sums(cf: CameraFrames, pairs: list[Pair]) -> tuple[np.ndarray, np.ndarray]:
    """(n,) quantised sums and counts over ``cf``'s frames of the cosine similarity of
    each pair's body poses with the LiDAR one mirrored left/right (0 for a pair whose
    tracks ``cf`` does not hold). The same bit for bit however the frames are split into
    chunks and however many pairs are asked for
    (:func:`~freecap_graph.matching.similarity.paired_cosine_similarity`), so
    ``PcmCore.forget_before`` can sum the frames it frees ahead of time."""
    mq = np.zeros(len(pairs), np.int64)
    mn = np.zeros(len(pairs), np.int64)
    lrow = {int(v): k for k, v in enumerate(cf.lidar_ids)}
    crow = {int(v): k for k, v in enumerate(cf.camera_ids)}
    sel = [k for k, (a, b) in enumerate(pairs) if a in lrow and b in crow]
    if sel:
        r, ri = np.unique([lrow[pairs[k][0]] for k in sel], return_inverse=True)
        c, ci = np.unique([crow[pairs[k][1]] for k in sel], return_inverse=True)
        lu, cu = _mirror_units(cf.lidar_bp[r], cf.camera_bp[c])
        sim, valid = paired_cosine_similarity(lu[ri], cu[ci])                 # (s, F)
        q, n = quantise_sum(sim.T[:, :, None], valid.T[:, :, None])        # (s, 1)
        mq[sel], mn[sel] = q[:, 0], n[:, 0]
    return mq, mn


class _Grid:
    """int64 matrices over (LiDAR id, camera id) that grow as new ids appear."""

    def __init__(self, names: tuple[str, ...]) -> None:
        self._l: dict[int, int] = {}
        self._c: dict[int, int] = {}
        self._a = {n: np.zeros((0, 0), np.int64) for n in names}

    def _rows(self, ids, table: dict[int, int]) -> np.ndarray:
        out = np.empty(len(ids), np.int64)
        for k, v in enumerate(np.asarray(ids).tolist()):
            r = table.get(v)
            if r is None:
                r = table[v] = len(table)
            out[k] = r
        return out

    def _fit(self) -> None:
        P, M = len(self._l), len(self._c)
        for n, a in self._a.items():
            if a.shape != (P, M):
                b = np.zeros((max(P, a.shape[0]), max(M, a.shape[1])), np.int64)
                b[:a.shape[0], :a.shape[1]] = a
                self._a[n] = b

    def add(self, name: str, lids, cids, values: np.ndarray) -> None:
        """Add a (len(lids), len(cids)) matrix."""
        r, c = self._rows(lids, self._l), self._rows(cids, self._c)
        self._fit()
        if len(r) and len(c):
            self._a[name][np.ix_(r, c)] += values

    def add_pairs(self, name: str, lids, cids) -> None:
        """Add 1 at each (lids[k], cids[k])."""
        r, c = self._rows(lids, self._l), self._rows(cids, self._c)
        self._fit()
        np.add.at(self._a[name], (r, c), 1)

    def get_pairs(self, name: str, lids, cids) -> np.ndarray:
        """(n,) values at each (lids[k], cids[k]), 0 for ids never added."""
        a = self._a[name]
        r = np.array([self._l.get(v, -1) for v in np.asarray(lids).tolist()], np.int64)
        c = np.array([self._c.get(v, -1) for v in np.asarray(cids).tolist()], np.int64)
        ok = (r >= 0) & (c >= 0)
        out = np.zeros(len(r), np.int64)
        out[ok] = a[r[ok], c[ok]]
        return out

    def copy(self) -> _Grid:
        g = _Grid(())
        g._l, g._c = dict(self._l), dict(self._c)
        g._a = {n: a.copy() for n, a in self._a.items()}
        return g

    def get(self, name: str, lids, cids) -> np.ndarray:
        """(len(lids), len(cids)) values, 0 for ids never added."""
        a = self._a[name]
        r = np.array([self._l.get(v, -1) for v in np.asarray(lids).tolist()], np.int64)
        c = np.array([self._c.get(v, -1) for v in np.asarray(cids).tolist()], np.int64)
        out = np.zeros((len(r), len(c)), np.int64)
        rr, cc = r >= 0, c >= 0
        if rr.any() and cc.any():
            out[np.ix_(rr, cc)] = a[np.ix_(r[rr], c[cc])]
        return out


class _Presence:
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

    def copy(self) -> _Presence:
        p = _Presence()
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


@dataclass(frozen=True, eq=False)
class _PairEval:
    """Per-frame poses for a set of pairs and each pair's per-frame error.

    Attributes:
        pairs: the (sorted) pairs. status: (F,) int8 pose status (0 ok; -1 no pair present).
        R_cw, t_cw: (F, 3, 3), (F, 3). rms_px, mean_err_m: (F,).
        err_m: (n, F) each pair's error, metres at depth (NaN where absent / unusable).

    F is the number of frames the core holds: entry j is frame ``PcmCore.first_frame + j``
    (all frames, from 0, unless some were forgotten).
    """

    pairs: tuple[Pair, ...]
    status: np.ndarray
    R_cw: np.ndarray
    t_cw: np.ndarray
    rms_px: np.ndarray
    mean_err_m: np.ndarray
    err_m: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == 0


def running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Running median along axis 0 with a centred odd window, edges padded by repetition."""
    if window <= 1 or len(x) == 0:
        return x.copy()
    h = window // 2
    pad = [(h, h)] + [(0, 0)] * (x.ndim - 1)
    xp = np.pad(x, pad, mode="edge")
    return np.median(sliding_window_view(xp, window, axis=0), axis=-1)


class PcmCore:
    """Incremental state of PCM for one camera (shared by batch and streaming).

    Aligned frames are added with :meth:`ingest` (in stream order); :meth:`decide` runs
    steps 1-4 on everything so far and :meth:`build_result` makes the
    :class:`PcmResult`. Per-frame poses are cached per (frame, pairs present), so deciding
    again after new frames only computes what changed.

    A live stream frees the per-frame state of old frames with :meth:`forget_before`
    (aligned frames, OptMatch results, cached poses, presence columns); frame indices stay
    global and the per-pair sums (body-pose similarity, OptMatch votes and co-presence)
    keep every frame, so a decision on a window of the frames still held is unchanged.

    Args:
        camera_id: the camera's id.
        intrinsics: its intrinsics (keypoints are undistorted during alignment).
        params: PCM parameters.
        body_model: body model for OptMatch's body-pose error; ``None`` loads
            ``optmatch.body_model`` on first use (not needed when ``lambda0 == 0``).
    """

    def __init__(self, camera_id: str, intrinsics: CameraIntrinsics, params: PcmParams,
                 body_model=None, offset: OffsetEstimate = NO_OFFSET) -> None:
        self.camera_id = camera_id
        self.offset = offset
        self.intrinsics = intrinsics
        self.K = intrinsics.K
        self.params = params
        self._body_model = body_model
        self._body_joints: BodyPoseJoints | None = None
        self._chunks: list[CameraFrames] = []
        self._starts: list[int] = []
        self._times: list[np.ndarray] = []
        self.num_frames = 0
        #: frames before this one were forgotten (:meth:`forget_before`); 0: all held
        self.first_frame = 0
        self._optmatch_forgotten = 0            # OptMatch frames among the forgotten ones
        # per (LiDAR, camera) track pair: body-pose similarity sums, OptMatch votes and
        # co-presence over all frames; mirrored similarity sums of the forgotten frames
        self.grid = _Grid(("sim_q", "sim_n", "votes", "copresent", "mirror_q", "mirror_n"))
        self.matches: dict[int, FrameMatch] = {}
        self._pose_cache: dict[tuple, tuple] = {}
        self._mirror: dict[tuple, float] = {}   # ((lidar, camera), frames) -> similarity
        self._params_other: PcmParams | None = None
        self.lidar_presence = _Presence()
        self.camera_presence = _Presence()

    # -- ingestion -----------------------------------------------------------------------
    def ingest(self, cf: CameraFrames, camera_stamps_s: np.ndarray | None = None) -> range:
        """Add aligned camera frames (the next ones in the stream); returns their indices.

        Args:
            cf: the frames, aligned on the LiDAR clock (camera stamps + offset).
            camera_stamps_s: their stamps on the camera's own clock, for the trajectory
                (default ``cf.timestamps_s``).
        """
        if cf.num_frames == 0:
            return range(self.num_frames, self.num_frames)
        sim, valid = frame_cosine_similarity(normalise_body_pose(cf.lidar_bp),
                                             normalise_body_pose(cf.camera_bp))
        q, n = quantise_sum(sim, valid)
        self.grid.add("sim_q", cf.lidar_ids, cf.camera_ids, q)
        self.grid.add("sim_n", cf.lidar_ids, cf.camera_ids, n)
        k = self.params.pnp.min_pair_points
        start = self.num_frames
        lp = np.isfinite(cf.X).all(axis=-1).sum(axis=-1) >= k            # (P, F)
        cp = np.isfinite(cf.x).all(axis=-1).sum(axis=-1) >= k            # (M, F)
        self.lidar_presence.add(cf.lidar_ids, lp)
        self.camera_presence.add(cf.camera_ids, cp)
        self._chunks.append(cf)
        self._starts.append(start)
        self._times.append(cf.timestamps_s if camera_stamps_s is None
                           else np.asarray(camera_stamps_s, np.float64))
        self.num_frames += cf.num_frames
        return range(start, self.num_frames)

    def forget_before(self, f: int) -> None:
        """Free the per-frame state of frames < ``f`` (clamped to ``num_frames``): aligned
        frames, OptMatch results, cached poses and presence columns.

        Frame indices stay global (``first_frame`` becomes ``f``). What is kept per track
        pair is not touched: body-pose similarity, OptMatch votes and co-presence (``grid``)
        already sum over every frame, and the mirrored body-pose similarity (summed on
        demand over the frames held) of the frames freed here is added to per-pair sums
        first (exactly: see ``_mirror_sums``). So :meth:`frame_time`,
        :meth:`frame_inputs`, :meth:`frame_pose` and :meth:`decide` on a window inside the
        frames held give exactly what they give without forgetting; a frame or window
        before ``first_frame`` raises, and so does a decision on all frames (the streaming
        matcher with ``streaming.retain_all_frames`` off calls this as it goes).
        """
        f = min(int(f), self.num_frames)
        if f <= self.first_frame:
            return
        chunks, starts, times, freed = [], [], [], []
        for cf, start, ts in zip(self._chunks, self._starts, self._times):
            n = min(cf.num_frames, f - start)          # frames of this chunk to free
            if n > 0:
                freed.append(cf if n == cf.num_frames else _slice_frames(cf, 0, n))
                if n == cf.num_frames:
                    continue
                cf, ts, start = _slice_frames(cf, n, cf.num_frames), ts[n:].copy(), start + n
            chunks.append(cf)
            starts.append(start)
            times.append(ts)
        self._chunks, self._starts, self._times = chunks, starts, times
        self._fold_mirror(freed)
        old = [g for g in self.matches if g < f]
        for g in old:
            del self.matches[g]
        self._optmatch_forgotten += len(old)
        self._pose_cache = {k: v for k, v in self._pose_cache.items() if k[0] >= f}
        # (keyed by the frame count they were computed at: only the newest can be used again)
        self._mirror = {k: v for k, v in self._mirror.items() if k[1] == self.num_frames}
        self.lidar_presence.forget_before(f)
        self.camera_presence.forget_before(f)
        self.first_frame = f

    def snapshot(self) -> PcmCore:
        """A copy of the state now that later :meth:`ingest`, :meth:`run_optmatch`,
        :meth:`forget_before` and cache updates of this core do not change, for a decision
        in a background thread (``decide`` on it gives what it gives here now). The
        aligned frames are shared (they are never modified, only replaced); the containers
        that change in place are copied: the per-pair sums and presence matrices, the
        lists of frames and the memo caches (references only). With
        ``streaming.retain_all_frames`` off these are bounded by the re-check window (a
        few hundred KB); kept, they grow with the stream, and so does each copy."""
        s = copy.copy(self)
        s._chunks, s._starts, s._times = list(self._chunks), list(self._starts), \
            list(self._times)
        s.grid = self.grid.copy()
        s.matches = dict(self.matches)
        s._pose_cache = dict(self._pose_cache)
        s._mirror = dict(self._mirror)
        s.lidar_presence = self.lidar_presence.copy()
        s.camera_presence = self.camera_presence.copy()
        return s

    def _fold_mirror(self, freed: list[CameraFrames]) -> None:
        """Add the mirrored body-pose similarity sums of the ``freed`` frames, every pair of
        their tracks at once (the same values as ``_mirror_sums``: each frame's value only
        depends on the two poses), to the grid."""
        if not freed:
            return
        lids = np.unique(np.concatenate([cf.lidar_ids for cf in freed]))
        cids = np.unique(np.concatenate([cf.camera_ids for cf in freed]))
        P, M, F = len(lids), len(cids), sum(cf.num_frames for cf in freed)
        if P == 0 or M == 0:
            return
        # the freed frames as one chunk over the union of their tracks (NaN: absent)
        lbp = np.full((P, F, NUM_BODY_POSE_JOINTS, 3), np.nan)
        cbp = np.full((M, F, NUM_BODY_POSE_JOINTS, 3), np.nan)
        t = 0
        for cf in freed:
            lbp[np.searchsorted(lids, cf.lidar_ids), t:t + cf.num_frames] = cf.lidar_bp
            cbp[np.searchsorted(cids, cf.camera_ids), t:t + cf.num_frames] = cf.camera_bp
            t += cf.num_frames
        q = np.zeros((P, M), np.int64)
        n = np.zeros((P, M), np.int64)
        step = max(1, 2 ** 14 // (P * M))                # (bounded temporaries)
        for t0 in range(0, F, step):
            lu, cu = _mirror_units(lbp[:, t0:t0 + step], cbp[:, t0:t0 + step])
            sim, valid = paired_cosine_similarity(lu[:, None], cu[None])     # (P, M, f)
            dq, dn = quantise_sum(sim.transpose(2, 0, 1), valid.transpose(2, 0, 1))
            q += dq
            n += dn
        self.grid.add("mirror_q", lids, cids, q)
        self.grid.add("mirror_n", lids, cids, n)

    def _check_held(self, frames: np.ndarray) -> None:
        """Raise IndexError if a frame of ``frames`` (sorted) was forgotten."""
        if len(frames) and frames[0] < self.first_frame:
            raise IndexError(f"frame {int(frames[0])} was forgotten (frames from "
                             f"{self.first_frame} are held)")

    def _locate(self, f: int) -> tuple[CameraFrames, int]:
        if f < self.first_frame:
            self._check_held(np.array([f]))                 # (raises)
        c = bisect.bisect_right(self._starts, f) - 1
        return self._chunks[c], f - self._starts[c]

    def frame_inputs(self, f: int) -> FrameInputs:
        cf, local = self._locate(f)
        return frame_inputs(cf, local, self.params)

    def frame_time(self, f: int) -> float:
        cf, local = self._locate(f)
        return float(cf.timestamps_s[local])

    def timestamps(self) -> np.ndarray:
        """(F,) stamps on the camera's clock of the frames held (all, unless forgotten)."""
        return np.concatenate(self._times) if self._times else np.zeros(0)

    def body_joints(self) -> BodyPoseJoints | None:
        if self.params.optmatch.lambda0 <= 0:
            return None
        if self._body_joints is None:
            model = self._body_model
            if model is None:
                model = _load_body_model(self.params.optmatch.body_model)
            self._body_joints = BodyPoseJoints(model)
        return self._body_joints

    # -- OptMatch ------------------------------------------------------------------------
    def optmatch_due(self, f: int) -> bool:
        return f % self.params.optmatch.stride_frames == 0

    def run_optmatch(self, f: int, fi: FrameInputs | None = None,
                     body_frame: BodyPoseFrame | None = None) -> FrameMatch:
        """OptMatch at frame ``f`` (cached); its winning pairs vote into Q."""
        fm = self.matches.get(f)
        if fm is not None:
            return fm
        fi = self.frame_inputs(f) if fi is None else fi
        fm = optmatch_frame(fi, self.K, self.params, self.body_joints(), body_frame=body_frame)
        self.matches[f] = fm
        if len(fm.candidates):
            self.grid.add_pairs("copresent", fm.candidates[:, 0], fm.candidates[:, 1])
        if len(fm.pairs):
            self.grid.add_pairs("votes", fm.pairs[:, 0], fm.pairs[:, 1])
        return fm

    def ensure_optmatch(self, frames: range | None = None) -> None:
        """OptMatch on every due frame not done yet (body poses posed in one batch)."""
        todo = [f for f in (range(self.first_frame, self.num_frames) if frames is None
                            else frames)
                if self.optmatch_due(f) and f not in self.matches]
        if not todo:
            return
        fis = [self.frame_inputs(f) for f in todo]
        bj = self.body_joints()
        bpfs = body_pose_frames(fis, bj) if bj is not None else [None] * len(fis)
        for f, fi, bpf in zip(todo, fis, bpfs):
            self.run_optmatch(f, fi, bpf)

    # -- presence ------------------------------------------------------------------------
    def presence(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sorted ids present in any frame held and their (P, F), (M, F) presence matrices
        (F = ``num_frames - first_frame``; column j is frame ``first_frame + j``)."""
        lids, pl = self.lidar_presence.dense()
        cids, pc = self.camera_presence.dense()
        return lids, cids, pl, pc

    # -- per-frame poses -----------------------------------------------------------------
    def _gather(self, pairs: tuple[Pair, ...], frames: np.ndarray):
        """(n, len(frames), J, .) LiDAR joints and keypoints of each pair at ``frames``."""
        self._check_held(frames)
        n = len(pairs)
        J = self._chunks[0].X.shape[2]
        Xp = np.full((n, len(frames), J, 3), np.nan)
        xp = np.full((n, len(frames), J, 2), np.nan)
        xfp = np.full((n, len(frames), J, 2), np.nan)
        la = np.array([a for a, _ in pairs], np.int64)
        ca = np.array([b for _, b in pairs], np.int64)
        chunk_of = np.searchsorted(np.asarray(self._starts), frames, side="right") - 1
        for c in np.unique(chunk_of).tolist():
            cf = self._chunks[c]
            sel = np.flatnonzero(chunk_of == c)
            local = frames[sel] - self._starts[c]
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

    def _params_for(self, refine: bool) -> PcmParams:
        if refine == self.params.pnp.refine_lm:
            return self.params
        if self._params_other is None:
            self._params_other = dataclasses.replace(self.params, pnp=dataclasses.replace(
                self.params.pnp, refine_lm=refine))
        return self._params_other

    def evaluate(self, pairs: list[Pair], lids: np.ndarray, cids: np.ndarray,
                 pl: np.ndarray, pc: np.ndarray, frames: np.ndarray | None = None,
                 refine: bool | None = None) -> _PairEval:
        """Per-frame poses of ``pairs`` and each pair's per-frame error (metres).

        Only ``frames`` (sorted frame indices; default all held) are posed; the others come
        back with status -1 and NaN. ``refine`` (default ``pnp.refine_lm``) runs the LM
        refinement; the decision's intermediate evaluations skip it and only the final one
        refines. ``pl``, ``pc`` and the result are over the frames held (see
        :meth:`presence`).
        """
        refine = self.params.pnp.refine_lm if refine is None else bool(refine)
        pairs_t = tuple(sorted(pairs))
        f0 = self.first_frame
        F = self.num_frames - f0
        n = len(pairs_t)
        status = np.full(F, -1, np.int8)
        R = np.full((F, 3, 3), np.nan)
        t = np.full((F, 3), np.nan)
        rms = np.full(F, np.nan)
        mean_err = np.full(F, np.nan)
        err = np.full((n, F), np.nan)
        if n == 0:
            return _PairEval(pairs_t, status, R, t, rms, mean_err, err)
        r = np.searchsorted(lids, [a for a, _ in pairs_t])
        c = np.searchsorted(cids, [b for _, b in pairs_t])
        present = pl[r] & pc[c]                                             # (n, F)
        fr = np.arange(f0, f0 + F) if frames is None else np.asarray(frames, np.int64)
        self._check_held(fr)
        fr = fr[present[:, fr - f0].any(axis=0)]
        keys, missing = {}, []
        for f in fr.tolist():
            key = (f, tuple(pairs_t[k] for k in np.flatnonzero(present[:, f - f0]).tolist()),
                   refine)
            keys[f] = key
            if key not in self._pose_cache:
                missing.append(f)
        if missing:
            missing_a = np.asarray(missing, np.int64)
            self._compute(pairs_t, missing_a, present[:, missing_a - f0], keys, refine)
        for f, key in keys.items():
            st, Rf, tf, rf, mf, ef = self._pose_cache[key][:6]
            j = f - f0
            status[j], R[j], t[j], rms[j], mean_err[j] = st, Rf, tf, rf, mf
            err[present[:, j], j] = ef
        return _PairEval(pairs_t, status, R, t, rms, mean_err, err)

    def _compute(self, pairs_t: tuple[Pair, ...], frames: np.ndarray, pres: np.ndarray,
                 keys: dict, refine: bool) -> None:
        """Pose ``frames`` for ``pairs_t`` and cache each frame under ``keys[f]``
        (``pres``: (n, len(frames)) which pairs are present at each).

        Cache records are ``(status, R_cw, t_cw, rms_px, mean_err_m, pair_err_m, used,
        flipped)`` over the pairs present at that frame. A refined pose starts from the
        cached unrefined one of the same frame and pairs where there is one (exactly the
        same result, one PnP and the flip/outlier steps fewer)."""
        Xp, xp, xfp = self._gather(pairs_t, frames)
        groups = [(np.arange(len(frames)), None)]
        if refine:
            base = [(f, keys[f][1], False) for f in frames.tolist()]
            has = np.array([b in self._pose_cache for b in base], bool)
            if has.any():
                n = len(pairs_t)
                st = np.zeros(int(has.sum()), np.int8)
                R0 = np.full((len(st), 3, 3), np.nan)
                t0 = np.full((len(st), 3), np.nan)
                use0 = np.zeros((n, len(st)), bool)
                flip0 = np.zeros((n, len(st)), bool)
                for i, j in enumerate(np.flatnonzero(has).tolist()):
                    rec = self._pose_cache[base[j]]
                    sel = pres[:, j]
                    st[i], R0[i], t0[i] = rec[0], rec[1], rec[2]
                    use0[sel, i], flip0[sel, i] = rec[6], rec[7]
                init = FramePoses(st, R0, t0, np.zeros(len(st)), np.zeros(len(st)),
                                  np.zeros((n, len(st))), use0, flip0)
                groups = [(np.flatnonzero(has), init), (np.flatnonzero(~has), None)]
        params = self._params_for(refine)
        for idx, init in groups:
            if len(idx) == 0:
                continue
            fp = frame_poses(Xp[:, idx], xp[:, idx], xfp[:, idx], pres[:, idx], self.K, params,
                             init=init)
            for i, j in enumerate(idx.tolist()):
                f = int(frames[j])
                sel = pres[:, j]
                self._pose_cache[keys[f]] = (
                    int(fp.status[i]), fp.R_cw[i], fp.t_cw[i], float(fp.rms_px[i]),
                    float(fp.mean_err_m[i]), fp.pair_err_m[sel, i], fp.pair_used[sel, i],
                    fp.pair_flipped[sel, i])

    def pose_cache_mark(self) -> int:
        """A mark for :meth:`pose_cache_since` (the per-frame pose cache only grows while a
        decision runs, in insertion order)."""
        return len(self._pose_cache)

    def pose_cache_since(self, mark: int) -> list[tuple]:
        """The pose-cache records added since ``mark``, as (key, record) pairs."""
        return list(itertools.islice(self._pose_cache.items(), mark, None))

    def merge_pose_cache(self, records: list[tuple]) -> None:
        """Add records computed elsewhere (a forked re-check; memoised poses are a pure
        function of their key, so a record already here is the same). Records of frames
        forgotten meanwhile (:meth:`forget_before`) are dropped."""
        f0 = self.first_frame
        for key, rec in records:
            if not (f0 and key[0] < f0):
                self._pose_cache.setdefault(key, rec)

    def frame_pose(self, f: int, pairs: list[Pair]) -> tuple[tuple[Pair, ...], tuple] | None:
        """Pose of frame ``f`` from those ``pairs`` present in it (cached, like
        :meth:`evaluate`): ``(present_pairs, (status, R_cw, t_cw, rms_px, mean_err_m,
        pair_err_m))`` or None when no pair is present."""
        ls = set(self.lidar_presence.ids_at(f).tolist())
        cs = set(self.camera_presence.ids_at(f).tolist())
        sub = tuple(sorted((a, b) for a, b in pairs if a in ls and b in cs))
        if not sub:
            return None
        refine = self.params.pnp.refine_lm
        key = (f, sub, refine)
        if key not in self._pose_cache:
            self._compute(sub, np.array([f], np.int64), np.ones((len(sub), 1), bool),
                          {f: key}, refine)
        return sub, self._pose_cache[key][:6]

    def _dense_tracks(self, lids: np.ndarray, cids: np.ndarray, frames: np.ndarray):
        """(P, f, J, 3) LiDAR joints and (M, f, J, 2) keypoints (detected, mirrored) of the
        given tracks at ``frames`` (sorted indices; NaN where absent). Only the chunks
        holding those frames are read, so a windowed decision costs the same however long
        the stream has run."""
        frames = np.asarray(frames, np.int64)
        self._check_held(frames)
        n = len(frames)
        J = self._chunks[0].X.shape[2]
        X = np.full((len(lids), n, J, 3), np.nan)
        x = np.full((len(cids), n, J, 2), np.nan)
        xf = np.full((len(cids), n, J, 2), np.nan)
        if n == 0:
            return X, x, xf
        c0 = bisect.bisect_right(self._starts, int(frames[0])) - 1
        c1 = bisect.bisect_right(self._starts, int(frames[-1]))
        for cf, start in zip(self._chunks[c0:c1], self._starts[c0:c1]):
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

    def completion_costs(self, ev: _PairEval, lids: np.ndarray, cids: np.ndarray,
                         pl: np.ndarray, pc: np.ndarray) -> np.ndarray:
        """(P, M) median per-frame error (metres at depth) of every LiDAR track against every
        camera track under the poses of ``ev``, over the frames where the pose is valid and
        both are present; NaN with fewer than ``rejection.min_frames`` such frames."""
        P, M = len(lids), len(cids)
        out = np.full((P, M), np.nan)
        ok = ev.ok & (ev.mean_err_m <= self.params.pnp.max_pose_err_m)
        if P == 0 or M == 0 or not ok.any():
            return out
        fr = np.flatnonzero(ok)                                    # (columns of held frames)
        X, x, xf = self._dense_tracks(lids, cids, fr + self.first_frame)      # at fr
        uv, z = project_per_frame(ev.R_cw[fr], ev.t_cw[fr], self.K, X)         # (P, f, J, .)
        fX = np.isfinite(X).all(axis=-1)
        good = fX & (z > 0)
        nz = good.sum(axis=-1)
        depth = np.divide(np.where(good, z, 0.0).sum(axis=-1), nz, out=np.full(nz.shape, np.nan),
                          where=nz > 0)
        scale = depth / focal_px(self.K)                                       # (P, f)
        kmin = self.params.pnp.min_pair_points
        for m in range(M):
            sel = pc[m, fr]
            if sel.sum() < self.params.rejection.min_frames:
                continue
            e_best = None
            us = uv[:, sel]                                                    # (P, s, J, 2)
            for xx in (x[m][sel], xf[m][sel]):
                d = np.sqrt((us[..., 0] - xx[None, ..., 0]) ** 2
                            + (us[..., 1] - xx[None, ..., 1]) ** 2)            # (P, s, J)
                v = np.isfinite(d)
                n = v.sum(axis=-1)
                e = np.divide(np.where(v, d, 0.0).sum(axis=-1), n, out=np.full(n.shape, np.inf),
                              where=n >= kmin) * scale[:, sel]
                e_best = e if e_best is None else np.fmin(e_best, e)
                if not self.params.keypoints.try_flip:
                    break
            e_best = np.where(np.isfinite(e_best) & pl[:, fr][:, sel], e_best, np.nan)
            cnt = np.isfinite(e_best).sum(axis=1)
            med = np.full(P, np.nan)
            has = cnt >= self.params.rejection.min_frames
            if has.any():
                med[has] = np.nanmedian(e_best[has], axis=1)
            out[:, m] = med
        return out

    def pair_scores(self, ev: _PairEval, strict: bool = True
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Smoothed error (metres), confidence and rejection flag of each pair.

        A pair with fewer than ``rejection.min_frames`` posed frames is rejected when
        ``strict``, else left for a later, full evaluation to judge."""
        rp = self.params.rejection
        n = len(ev.pairs)
        score = np.full(n, np.nan)
        conf = np.zeros(n)
        reject = np.zeros(n, bool)
        for k in range(n):
            e = ev.err_m[k][np.isfinite(ev.err_m[k])]
            if len(e) < rp.min_frames:
                reject[k] = strict
                if len(e):
                    score[k] = float(np.mean(e))
                continue
            score[k] = float(np.mean(running_median(e, rp.smoothing_window_frames)))
            conf[k] = float(np.mean(e <= rp.max_reproj_m))
            reject[k] = not score[k] <= rp.max_reproj_m
        return score, conf, reject

    def jitter_cm2(self, ev: _PairEval) -> float:
        """Variance of the camera centre about its running median (cm^2); inf if < 3 poses."""
        ok = ev.ok
        if ok.sum() < 3:
            return float("inf")
        c = -np.einsum("fji,fj->fi", ev.R_cw[ok], ev.t_cw[ok])
        w = min(self.params.gate.window_frames, len(c) if len(c) % 2 else len(c) - 1)
        res = c - running_median(c, w)
        return float(np.mean(np.sum(res ** 2, axis=1)) * 1e4)

    # -- decision ------------------------------------------------------------------------
    def c_init(self, lids, cids, pl, pc) -> tuple[np.ndarray, list[Pair]]:
        """Mean similarity matrix and the initial matching C_init."""
        p = self.params
        S = mean_similarity(self.grid.get("sim_q", lids, cids),
                            self.grid.get("sim_n", lids, cids), p.similarity.min_common_frames)
        return S, self._assign(-S, -p.similarity.min_cosine, lids, cids, pl, pc)

    def mirrored_similarity(self, pairs: list[Pair]) -> np.ndarray:
        """Mean cosine similarity of each pair's body poses with one of them mirrored
        left/right (NaN with fewer than ``similarity.min_common_frames`` common frames).
        Computed on demand (and cached) for the few pairs that need it."""
        todo = [pr for pr in dict.fromkeys(pairs) if (pr, self.num_frames) not in self._mirror]
        if todo:
            la, ca = [a for a, _ in todo], [b for _, b in todo]
            mq = self.grid.get_pairs("mirror_q", la, ca)     # (frames forgotten)
            mn = self.grid.get_pairs("mirror_n", la, ca)
            for cf in self._chunks:
                q, n = _mirror_sums(cf, todo)
                mq += q
                mn += n
            sf = mean_similarity(mq, mn, self.params.similarity.min_common_frames)
            for pr, v in zip(todo, sf.tolist()):
                self._mirror[(pr, self.num_frames)] = v
        return np.array([self._mirror[(pr, self.num_frames)] for pr in pairs], np.float64)

    def pose_disagrees(self, lids, cids, S: np.ndarray, where: np.ndarray) -> np.ndarray:
        """(P, M) True where the body poses disagree, judged only ``where`` (False
        elsewhere): the mean similarity ``S`` and that with the pose mirrored left/right
        are both below ``similarity.min_cosine`` (unknown never disagrees). Body pose
        alone cannot tell a pose from its mirror image, which a camera front-end may
        confuse, so that counts against no pair."""
        out = where & (S < self.params.similarity.min_cosine)
        r, c = np.nonzero(out)
        if len(r):
            SF = self.mirrored_similarity([(int(lids[i]), int(cids[k]))
                                           for i, k in zip(r.tolist(), c.tolist())])
            out[r, c] = ~(SF >= self.params.similarity.min_cosine)
        return out

    def q_matching(self, lids, cids, pl, pc, S: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, list[Pair]]:
        """Votes Q, co-presence and the Hungarian on Q (OptMatch frames so far).

        With the similarity matrix ``S``, pairs whose body poses disagree
        (:meth:`pose_disagrees`) are not eligible, as in the completion step: a frame's
        winning proposal can pair two people whose poses differ when their reprojections
        happen to agree (one behind the other)."""
        om = self.params.optmatch
        votes = self.grid.get("votes", lids, cids)
        cop = self.grid.get("copresent", lids, cids)
        ok = (votes >= om.min_votes) & (votes >= om.min_vote_fraction * cop)
        if S is not None:
            ok &= ~self.pose_disagrees(lids, cids, S, ok)
        cand = self._assign(np.where(ok, -votes.astype(np.float64), np.inf), 0.0, lids, cids,
                            pl, pc)
        return votes, cop, cand

    def _candidates(self, rows: np.ndarray, k: int, votes: np.ndarray, S: np.ndarray,
                    lids, cids) -> np.ndarray:
        """The LiDAR rows among ``rows`` that may partner camera column ``k``: those with
        votes whose body poses do not disagree, and those without votes whose poses agree
        (``S`` at least ``similarity.min_cosine``); most votes first, then most similar."""
        voted = rows[votes[rows, k] > 0]
        if len(voted):
            where = np.zeros(S.shape, bool)
            where[voted, k] = True
            voted = voted[~self.pose_disagrees(lids, cids, S, where)[voted, k]]
        rows = np.concatenate([voted, rows[(votes[rows, k] == 0)
                                           & (S[rows, k] >= self.params.similarity.min_cosine)]])
        sim = np.nan_to_num(S[rows, k], nan=-2.0)
        return rows[np.lexsort((-sim, -votes[rows, k]))]

    def contested(self, pairs: list[Pair], votes: np.ndarray, S: np.ndarray, lids, cids,
                  pl, pc) -> dict[Pair, list[int]]:
        """The pairs of ``pairs`` whose OptMatch votes do not clearly beat a rival, each
        with the LiDAR tracks to try instead (at most ``optmatch.max_rivals``).

        The candidates for camera track b instead of a are the other LiDAR tracks present
        in frames where a and b are (both cannot be right) that may partner b
        (:meth:`_candidates`), most votes first, then most similar pose. With v votes for the
        pair and r for the strongest candidate (r > 0), the pair is contested when
        ``v - r <= optmatch.contested_z * sqrt(v + r)``: a sign test; which of the two wins
        a frame is then close to a coin flip, as it is when the camera sees few people
        with similar poses (any of them fits a single-pair PnP where it is alone)."""
        om, ap = self.params.optmatch, self.params.assignment
        li = {int(v): k for k, v in enumerate(lids)}
        ci = {int(v): k for k, v in enumerate(cids)}
        out: dict[Pair, list[int]] = {}
        for a, b in pairs:
            i, k = li[a], ci[b]
            both = (pl[i] & pc[k]).astype(np.int64)
            rows = np.flatnonzero(pl.astype(np.int64) @ both > ap.max_fragment_overlap_frames)
            rows = self._candidates(rows[rows != i], k, votes, S, lids, cids)
            if len(rows) == 0 or votes[rows[0], k] == 0:
                continue
            v, r = int(votes[i, k]), int(votes[rows[0], k])
            if v - r <= om.contested_z * np.sqrt(v + r):
                out[(a, b)] = [int(lids[q]) for q in rows[:om.max_rivals]]
        return out

    def split_tracks(self, pairs: list[Pair], votes: np.ndarray, cop: np.ndarray,
                     S: np.ndarray, lids, cids, pl, pc) -> dict[int, list[int]]:
        """Camera tracks left without a partner only because OptMatch's votes split, each
        with the LiDAR tracks to try (at most ``1 + optmatch.max_rivals``).

        A camera track b qualifies when none of ``pairs`` has it, its two best candidates
        (present with b, body poses not disagreeing; most votes first, then most similar
        pose) have v >= ``optmatch.min_votes`` and r > 0 votes that together would have
        passed ``optmatch.min_vote_fraction``, and v and r are contested (see
        :meth:`contested`)."""
        om, ap = self.params.optmatch, self.params.assignment
        taken = {b for _, b in pairs}
        ci = {int(v): k for k, v in enumerate(cids)}
        out: dict[int, list[int]] = {}
        for b, k in ci.items():
            if b in taken:
                continue
            rows = np.flatnonzero(votes[:, k] > 0)
            if len(rows) < 2 or votes[rows, k].max() < om.min_votes:
                continue
            rows = np.flatnonzero(pl.astype(np.int64) @ pc[k].astype(np.int64)
                                  > ap.max_fragment_overlap_frames)
            rows = self._candidates(rows, k, votes, S, lids, cids)
            if len(rows) < 2:
                continue
            v, r = int(votes[rows[0], k]), int(votes[rows[1], k])
            if (v >= om.min_votes and r > 0 and v + r >= om.min_vote_fraction * cop[rows[0], k]
                    and v - r <= om.contested_z * np.sqrt(v + r)):
                out[b] = [int(lids[q]) for q in rows[:1 + om.max_rivals]]
        return out

    def resolve_contested(self, pairs: list[Pair], votes: np.ndarray, cop: np.ndarray,
                          S: np.ndarray, lids, cids, pl, pc
                          ) -> tuple[list[Pair], list[Pair]]:
        """Decide the contested pairs (:meth:`contested`) and the split camera tracks
        (:meth:`split_tracks`) by agreement with the clear pairs.

        Each candidate (a', b) is posed together with the uncontested pairs on at most
        ``optmatch.contest_frames`` frames (evenly spread) in which b, every candidate and
        at least one uncontested pair are present; its score is the mean over frames of
        the mean error of the pairs present, each capped at ``pnp.frame_outlier_m``. A
        wrong partner either reprojects badly itself or drags the pose away from the
        others; frames where b is alone cannot tell and are not used. The best candidate
        replaces a contested pair; a split track takes it if its own mean error there is
        below ``rejection.max_reproj_m``. With fewer than ``rejection.min_frames`` such
        frames nothing changes. Candidates must be compatible (no temporal overlap) with
        the partners their tracks already have.

        Returns the new pairs and the contested pairs that were replaced."""
        p = self.params
        cont = self.contested(pairs, votes, S, lids, cids, pl, pc)
        split = self.split_tracks(pairs, votes, cop, S, lids, cids, pl, pc)
        clear = [pr for pr in pairs if pr not in cont]
        if not (cont or split) or not clear:
            return list(pairs), []
        li = {int(v): k for k, v in enumerate(lids)}
        ci = {int(v): k for k, v in enumerate(cids)}
        mo = p.assignment.max_fragment_overlap_frames
        ovl_l = overlap_frames(pl, pl) > mo
        ovl_c = overlap_frames(pc, pc) > mo
        cap = p.pnp.frame_outlier_m
        r_cl = np.array([li[a] for a, _ in clear])
        c_cl = np.array([ci[b] for _, b in clear])
        pres_cl = pl[r_cl] & pc[c_cl]                                        # (n, F)
        out = {(li[a], ci[b]) for a, b in pairs}
        changed = []
        todo = [((a, b), [a] + rivals, int(votes[li[a], ci[b]]))
                for (a, b), rivals in cont.items()]
        order = sorted(todo, key=lambda t: (-t[2], t[0]))
        order += sorted((((None, b), cands, int(votes[li[cands[0]], ci[b]]))
                         for b, cands in split.items()), key=lambda t: (-t[2], t[0][1]))
        for (a, b), cands, _ in order:
            k = ci[b]
            rest = out - {(li[a], k)} if a is not None else out
            alts = [q for q in cands if pair_compatible(li[q], k, rest, ovl_l, ovl_c)]
            if len(alts) < (2 if a is not None else 1) or (a is not None and alts[0] != a):
                continue
            ar = np.array([li[q] for q in alts])
            fr = np.flatnonzero(pc[k] & pl[ar].all(axis=0) & pres_cl.any(axis=0))
            if len(fr) < p.rejection.min_frames:
                continue
            if len(fr) > p.optmatch.contest_frames:
                fr = fr[np.linspace(0, len(fr) - 1, p.optmatch.contest_frames).astype(int)]
            used = [pr for pr, pres in zip(clear, pres_cl[:, fr].any(axis=1)) if pres]
            scores, own = [], []
            for q in alts:                          # (fr: columns; + first_frame: frames)
                ev = self.evaluate(used + [(q, b)], lids, cids, pl, pc, fr + self.first_frame,
                                   refine=False)
                e = np.minimum(ev.err_m[:, fr], cap)
                e[:, ev.status[fr] != 0] = cap
                n = np.isfinite(e).sum(axis=0)
                per_frame = np.where(n > 0, np.nansum(e, axis=0) / np.maximum(n, 1), cap)
                scores.append(float(per_frame.mean()))
                mine = e[ev.pairs.index((q, b))]
                own.append(float(np.nanmean(mine)) if np.isfinite(mine).any() else cap)
            j = int(np.argmin(scores))
            best = alts[j]
            if a is None:
                if own[j] < p.rejection.max_reproj_m:
                    out = out | {(li[best], k)}
            elif best != a:
                out = rest | {(li[best], k)}
                changed.append((a, b))
        return sorted((int(lids[r]), int(cids[c])) for r, c in out), changed

    def _assign(self, cost, max_cost, lids, cids, pl, pc, existing=None) -> list[Pair]:
        if cost.size == 0:
            return []
        ap = self.params.assignment
        rc = assign_tracks(cost, max_cost, pl, pc, ap.max_fragment_overlap_frames,
                           ap.allow_fragments, existing, ap.repair)
        return sorted((int(lids[r]), int(cids[c])) for r, c in rc)

    def _reject(self, pairs, lids, cids, pl, pc, frames: np.ndarray | None = None,
                refine: bool | None = None, strict: bool = True):
        """Evaluate ``pairs`` on ``frames`` (default all) and drop those that fail the
        rejection test; returns (kept pairs, their evaluation, rejected with scores)."""
        ev = self.evaluate(pairs, lids, cids, pl, pc, frames, refine=refine)
        score, _, rej = self.pair_scores(ev, strict)
        rejected = [(a, b, float(sc)) for (a, b), sc, r in zip(ev.pairs, score, rej) if r]
        if not rej.any():
            return list(ev.pairs), ev, rejected
        keep = [pr for pr, r in zip(ev.pairs, rej) if not r]
        return keep, self.evaluate(keep, lids, cids, pl, pc, frames, refine=refine), rejected

    def decide(self, window: range | None = None) -> _Decision:
        """Steps 1-6 on all frames so far, or only on the frames of ``window`` (the
        streaming matcher's cheap online re-check; body-pose similarity and OptMatch votes
        stay those of all frames).

        Raises:
            RuntimeError: all frames are asked for but some were forgotten.
            IndexError: ``window`` starts before the first frame held.
        """
        p = self.params
        f0 = self.first_frame
        if window is None and f0 > 0:
            raise RuntimeError(f"{self.camera_id}: a decision on all frames needs every "
                               f"frame, but frames 0..{f0 - 1} were forgotten")
        if window is not None and window.start < f0:
            raise IndexError(f"window {window} starts before frame {f0}, the first held")
        lids, cids, pl, pc = self.presence()
        if window is not None:
            inside = np.zeros(self.num_frames - f0, bool)
            inside[window.start - f0:max(0, window.stop - f0)] = True
            pl, pc = pl & inside, pc & inside
            keep_l, keep_c = pl.any(axis=1), pc.any(axis=1)
            lids, cids, pl, pc = lids[keep_l], cids[keep_c], pl[keep_l], pc[keep_c]
            frames = np.arange(window.start, window.stop)
        else:
            frames = np.arange(self.num_frames)
        S, c_init = self.c_init(lids, cids, pl, pc)
        jitter, gate_ok = float("nan"), False
        if c_init and p.gate.enabled:
            gate_frames = frames[frames % p.gate.stride_frames == 0]
            ev = self.evaluate(c_init, lids, cids, pl, pc, gate_frames, refine=False)
            _, _, rej = self.pair_scores(ev)
            jitter = self.jitter_cm2(ev)
            gate_ok = bool(jitter <= p.gate.translation_var_cm2 and not rej.any())
        votes = np.zeros((len(lids), len(cids)), np.int64)
        cop = votes.copy()
        rejected: list[tuple[int, int, float]] = []
        if gate_ok:
            path, cand = "c_init", c_init
        elif len(lids) == 0 or len(cids) == 0:
            path, cand = "none", []
        else:
            path = "optmatch"
            if window is None:
                self.ensure_optmatch()
            votes, cop, cand = self.q_matching(lids, cids, pl, pc, S)
        # contested OptMatch pairs are decided by how well each candidate agrees with the
        # clear pairs (a pair is otherwise only ever tested posed with itself, and so looks
        # consistent wherever it is alone or dominant)
        resolved: list[Pair] = []
        if path == "optmatch" and p.optmatch.resolve_contested:
            cand, resolved = self.resolve_contested(cand, votes, cop, S, lids, cids, pl, pc)
        # rejection and completion on every rejection.stride_frames-th frame, unrefined;
        # then the final pairs on every frame, refined, with a last (strict) rejection
        sub = frames[frames % p.rejection.stride_frames == 0]
        kept, ev_sub, rej1 = self._reject(cand, lids, cids, pl, pc, sub, refine=False,
                                          strict=False)
        rejected += rej1
        added: list[Pair] = []
        more = kept
        if p.assignment.complete and kept:
            C = self.completion_costs(ev_sub, lids, cids, pl, pc)
            # body poses must not disagree
            C[self.pose_disagrees(lids, cids, S, C < p.rejection.max_reproj_m)] = np.nan
            li = {int(v): k for k, v in enumerate(lids)}
            ci = {int(v): k for k, v in enumerate(cids)}
            for a, b, _ in rejected:           # a rejected pair is not proposed again
                C[li[a], ci[b]] = np.nan
            existing = [(li[a], ci[b]) for a, b in kept]
            more = self._assign(C, p.rejection.max_reproj_m, lids, cids, pl, pc, existing)
            added = sorted(set(more) - set(kept))
        final, ev_final, rej2 = self._reject(more, lids, cids, pl, pc,
                                             None if window is None else frames)
        rejected += rej2
        diag = PcmDiagnostics(
            path=path, lidar_ids=lids, camera_ids=cids, similarity=S,
            c_init=tuple(c_init), gate_translation_var_cm2=jitter, gate_passed=gate_ok,
            votes=votes, copresent=cop,
            optmatch_frames=len(self.matches) + self._optmatch_forgotten,
            rejected=tuple(rejected), completed=tuple(pr for pr in added if pr in set(final)),
            resolved=tuple(resolved))
        return _Decision(tuple(final), ev_final, diag)

    def result(self) -> PcmResult:
        """Decide on all frames so far and build the :class:`PcmResult`."""
        return self.build_result(self.decide())

    def associations(self, d: _Decision) -> tuple[Association, ...]:
        """The decision's pairs as :class:`Association` (cost = smoothed error in metres at
        depth, confidence = share of frames below ``rejection.max_reproj_m``)."""
        score, conf, _ = self.pair_scores(d.eval)
        return tuple(Association(int(a), int(b), float(s), float(c))
                     for (a, b), s, c in zip(d.eval.pairs, score, conf))

    def build_result(self, d: _Decision) -> PcmResult:
        p = self.params
        F = self.num_frames - self.first_frame
        ev = d.eval
        ok = ev.ok
        wTc = np.full((F, 4, 4), np.nan)
        Rt = np.transpose(ev.R_cw[ok], (0, 2, 1))
        wTc[ok, :3, :3] = Rt
        wTc[ok, :3, 3] = -np.einsum("fij,fj->fi", Rt, ev.t_cw[ok])
        wTc[ok, 3] = (0.0, 0.0, 0.0, 1.0)
        valid = ok & (ev.mean_err_m <= p.pnp.max_pose_err_m)
        rms = np.where(ok, ev.rms_px, np.nan)
        assoc = self.associations(d)
        lids, cids = d.diagnostics.lidar_ids, d.diagnostics.camera_ids
        if F == 0:
            status = PcmStatus.NO_FRAMES
        elif len(cids) == 0:
            status = PcmStatus.NO_CAMERA_PEOPLE
        elif len(lids) == 0:
            status = PcmStatus.NO_LIDAR_PEOPLE
        elif not assoc:
            status = PcmStatus.NO_MATCHES
        else:
            status = PcmStatus.OK
        return PcmResult(self.camera_id, assoc, CameraTrajectory(self.timestamps(), wTc, valid),
                         rms, status, d.diagnostics, self.offset.offset_s, self.offset)


@dataclass(frozen=True, eq=False)
class _Decision:
    pairs: tuple[Pair, ...]
    eval: _PairEval
    diagnostics: PcmDiagnostics


# --- batch entry points -------------------------------------------------------------------

def run_pcm(lidar: LidarPeople, camera: CameraStream, params: PcmParams | None = None,
            body_model=None) -> PcmResult:
    """PCM for one camera over a whole recording (batch).

    Args:
        lidar: LiDAR people (world frame).
        camera: the camera stream (intrinsics and 2D people).
        params: PCM parameters (default: ``PcmParams()`` = ``configs/matching/pcm.yaml``).
        body_model: for OptMatch's body-pose error (default: load ``optmatch.body_model``
            when needed).

    Returns:
        The camera's :class:`PcmResult`. Bad or missing data never raise: they show in
        ``status``, in empty associations and in invalid trajectory frames.
    """
    params = params or PcmParams()
    est = estimate_time_offset(lidar, camera.people, params)
    core = PcmCore(camera.camera_id, camera.intrinsics, params, body_model, est)
    people = shift_camera(camera.people, est.offset_s)
    core.ingest(align_camera_frames(lidar, people, camera.intrinsics, params),
                camera.people.timestamps_s)
    return core.result()


def run_pcm_session(session: Session, params: PcmParams | None = None, body_model=None,
                    map_fn=map) -> dict[str, PcmResult]:
    """:func:`run_pcm` for every camera of a session, keyed by camera id. The cameras are
    independent: ``map_fn(fn, cameras)`` may run them in parallel (``core.forked.fork_map``:
    forked children that see the session without copying it)."""
    params = params or PcmParams()
    results = map_fn(functools.partial(run_pcm, session.lidar_people, params=params,
                                       body_model=body_model), session.cameras)
    return {cam.camera_id: r for cam, r in zip(session.cameras, results)}
