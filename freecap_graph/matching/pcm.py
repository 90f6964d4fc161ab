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

Code: this module has the results and :class:`PcmCore`, which composes the state held
for one camera: ``frame_store.py`` (aligned frames and track presence), ``pair_stats.py``
(per-pair sums over every frame seen), ``pose_cache.py`` (memoised per-frame poses); the
decision policy is in ``decision.py`` (steps 1-5) and ``contests.py`` (step 3's contests).
"""

from __future__ import annotations

import copy
import functools
import logging
from dataclasses import dataclass
from enum import Enum

import numpy as np

from freecap_graph.core.types import (
    Association,
    CameraIntrinsics,
    CameraStream,
    CameraTrajectory,
    LidarPeople,
    Session,
)
from freecap_graph.matching import contests, decision
from freecap_graph.matching.alignment import CameraFrames, align_camera_frames
from freecap_graph.matching.bodypose import BodyPoseJoints
from freecap_graph.matching.clock import (
    NO_OFFSET,
    OffsetEstimate,
    estimate_time_offset,
    shift_camera,
)
from freecap_graph.matching.decision import ConfidenceParams, Decision, PcmDiagnostics
from freecap_graph.matching.frame_store import FrameStore, Pair, Presence, TrackPresence
from freecap_graph.matching.optmatch import (
    BodyPoseFrame,
    FrameInputs,
    FrameMatch,
    body_pose_frames,
    optmatch_frame,
)
from freecap_graph.matching.pair_stats import PairStats
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pose_cache import FramePose, PairEval, PoseCache, PoseKey, PoseRecord

logger = logging.getLogger(__name__)


class PcmStatus(str, Enum):
    """Overall outcome of PCM for one camera."""

    OK = "ok"
    NO_FRAMES = "no_frames"
    NO_CAMERA_PEOPLE = "no_camera_people"
    NO_LIDAR_PEOPLE = "no_lidar_people"
    NO_MATCHES = "no_matches"


@dataclass(frozen=True, eq=False)
class PcmResult:
    """PCM output for one camera.

    Attributes:
        camera_id: the camera.
        associations: matched (LiDAR track, camera track) pairs, sorted. ``cost`` is the
            pair's smoothed reprojection error in metres at the person's depth;
            ``confidence`` in [0, 1] the fraction of its posed frames with an error below
            ``rejection.max_reproj_m``, weighed by its support (the frames it was posed on,
            full from ``ConfidenceParams.full_support_frames``) and its body-pose agreement
            (``decision.pair_confidence``): a pair posed on the few frames of one LiDAR
            sweep gets a low one.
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


class PcmCore:
    """Incremental state of PCM for one camera (shared by batch and streaming).

    Aligned frames are added with :meth:`ingest` (in stream order); :meth:`decide` runs
    steps 1-5 on everything so far (:func:`~freecap_graph.matching.decision.decide`) and
    :meth:`build_result` makes the :class:`PcmResult`. Per-frame poses are cached per
    (frame, pairs present), so deciding again after new frames only computes what changed.

    The state is in three parts: ``frames`` (the aligned frames and which tracks are
    present where, :class:`~freecap_graph.matching.frame_store.FrameStore`), ``stats``
    (the per-pair sums over every frame seen,
    :class:`~freecap_graph.matching.pair_stats.PairStats`) and ``poses`` (the per-frame
    pose cache, :class:`~freecap_graph.matching.pose_cache.PoseCache`), plus OptMatch's
    per-frame results (``matches``).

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
        offset: the camera's clock offset estimate (reported in the result).
        confidence: how an association's confidence weighs its evidence.
    """

    def __init__(self, camera_id: str, intrinsics: CameraIntrinsics, params: PcmParams,
                 body_model=None, offset: OffsetEstimate = NO_OFFSET,
                 confidence: ConfidenceParams = ConfidenceParams()) -> None:
        self.camera_id = camera_id
        self.offset = offset
        self.intrinsics = intrinsics
        self.K = intrinsics.K
        self.params = params
        self._body_model = body_model
        self._body_joints: BodyPoseJoints | None = None
        self.frames = FrameStore()
        self.stats = PairStats()
        self.poses = PoseCache(self.K, params)
        self.matches: dict[int, FrameMatch] = {}
        self.confidence = confidence
        self._optmatch_forgotten = 0            # OptMatch frames among the forgotten ones

    @property
    def num_frames(self) -> int:
        """Frames ingested so far (the next frame's index)."""
        return self.frames.num_frames

    @property
    def first_frame(self) -> int:
        """Frames before this one were forgotten (:meth:`forget_before`); 0: all held."""
        return self.frames.first_frame

    @property
    def lidar_presence(self) -> Presence:
        return self.frames.lidar_presence

    @property
    def camera_presence(self) -> Presence:
        return self.frames.camera_presence

    @property
    def optmatch_frames(self) -> int:
        """Frames OptMatch ran on so far (forgotten ones included)."""
        return len(self.matches) + self._optmatch_forgotten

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
        self.stats.add_similarity(cf)
        return self.frames.ingest(cf, camera_stamps_s, self.params.pnp.min_pair_points)

    def forget_before(self, f: int) -> None:
        """Free the per-frame state of frames < ``f`` (clamped to ``num_frames``): aligned
        frames, OptMatch results, cached poses and presence columns.

        Frame indices stay global (``first_frame`` becomes ``f``). What is kept per track
        pair is not touched: body-pose similarity, OptMatch votes and co-presence
        (``stats``) already sum over every frame, and the mirrored body-pose similarity
        (summed on demand over the frames held) of the frames freed here is added to
        per-pair sums first (exactly: see
        :func:`~freecap_graph.matching.pair_stats.mirror_sums`). So :meth:`frame_time`,
        :meth:`frame_inputs`, :meth:`frame_pose` and :meth:`decide` on a window inside the
        frames held give exactly what they give without forgetting; a frame or window
        before ``first_frame`` raises, and so does a decision on all frames (the streaming
        matcher with ``streaming.retain_all_frames`` off calls this as it goes).
        """
        f = min(int(f), self.num_frames)
        if f <= self.first_frame:
            return
        self.stats.fold_mirror(self.frames.forget_before(f))
        old = [g for g in self.matches if g < f]
        for g in old:
            del self.matches[g]
        self._optmatch_forgotten += len(old)
        self.poses.forget_before(f)
        self.stats.forget_memo(self.num_frames)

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
        s.frames = self.frames.copy()
        s.stats = self.stats.copy()
        s.matches = dict(self.matches)
        s.poses = self.poses.copy()
        return s

    def frame_inputs(self, f: int) -> FrameInputs:
        return self.frames.frame_inputs(f, self.params)

    def frame_time(self, f: int) -> float:
        return self.frames.frame_time(f)

    def timestamps(self) -> np.ndarray:
        """(F,) stamps on the camera's clock of the frames held (all, unless forgotten)."""
        return self.frames.timestamps()

    def presence(self) -> TrackPresence:
        """Sorted ids present in any frame held and their (P, F), (M, F) presence matrices
        (F = ``num_frames - first_frame``; column j is frame ``first_frame + j``)."""
        return self.frames.presence()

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
        self.stats.add_optmatch(fm)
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

    # -- per-frame poses -----------------------------------------------------------------
    def evaluate(self, pairs: list[Pair], lids: np.ndarray, cids: np.ndarray,
                 pl: np.ndarray, pc: np.ndarray, frames: np.ndarray | None = None,
                 refine: bool | None = None) -> PairEval:
        """Per-frame poses of ``pairs`` and each pair's per-frame error (metres), over the
        frames held (:meth:`~freecap_graph.matching.pose_cache.PoseCache.evaluate`)."""
        return self.poses.evaluate(self.frames, pairs, lids, cids, pl, pc, frames, refine)

    def pose_cache_mark(self) -> int:
        """A mark for :meth:`pose_cache_since` (the per-frame pose cache only grows while a
        decision runs, in insertion order)."""
        return self.poses.mark()

    def pose_cache_since(self, mark: int) -> list[tuple[PoseKey, PoseRecord]]:
        """The pose-cache records added since ``mark``, as (key, record) pairs."""
        return self.poses.since(mark)

    def merge_pose_cache(self, records: list[tuple[PoseKey, PoseRecord]]) -> None:
        """Add records computed elsewhere (a forked re-check; memoised poses are a pure
        function of their key, so a record already here is the same). Records of frames
        forgotten meanwhile (:meth:`forget_before`) are dropped."""
        self.poses.merge(records, self.first_frame)

    def frame_pose(self, f: int, pairs: list[Pair]
                   ) -> tuple[tuple[Pair, ...], FramePose] | None:
        """Pose of frame ``f`` from those ``pairs`` present in it (cached, like
        :meth:`evaluate`): ``(present_pairs, pose)`` or None when no pair is present."""
        return self.poses.frame_pose(self.frames, f, pairs)

    # -- decision (see decision.py and contests.py) ---------------------------------------
    def mirrored_similarity(self, pairs: list[Pair]) -> np.ndarray:
        """Mean cosine similarity of each pair's body poses with one of them mirrored
        left/right (NaN with fewer than ``similarity.min_common_frames`` common frames).
        Computed on demand (and cached) for the few pairs that need it."""
        return self.stats.mirrored_similarity(pairs, self.frames.chunks, self.num_frames,
                                              self.params.similarity.min_common_frames)

    def c_init(self, lids, cids, pl, pc) -> tuple[np.ndarray, list[Pair]]:
        """Mean similarity matrix and the initial matching C_init."""
        S = self.stats.similarity(lids, cids, self.params.similarity.min_common_frames)
        return S, decision.initial_matching(S, TrackPresence(lids, cids, pl, pc), self.params)

    def pose_disagrees(self, lids, cids, S: np.ndarray, where: np.ndarray) -> np.ndarray:
        """:func:`~freecap_graph.matching.contests.pose_disagrees` on this core."""
        return contests.pose_disagrees(lids, cids, S, where, self.params.similarity.min_cosine,
                                       self.mirrored_similarity)

    def q_matching(self, lids, cids, pl, pc, S: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, list[Pair]]:
        """Votes Q, co-presence and the Hungarian on Q (OptMatch frames so far; see
        :func:`~freecap_graph.matching.decision.q_matching`)."""
        votes, cop = self.stats.votes(lids, cids)
        cand = decision.q_matching(votes, cop, TrackPresence(lids, cids, pl, pc), self.params,
                                   self.mirrored_similarity, S)
        return votes, cop, cand

    def contested(self, pairs: list[Pair], votes: np.ndarray, S: np.ndarray, lids, cids,
                  pl, pc) -> dict[Pair, list[int]]:
        """:func:`~freecap_graph.matching.contests.contested` on this core."""
        return contests.contested(pairs, votes, S, TrackPresence(lids, cids, pl, pc),
                                  self.params, self.mirrored_similarity)

    def split_tracks(self, pairs: list[Pair], votes: np.ndarray, cop: np.ndarray,
                     S: np.ndarray, lids, cids, pl, pc) -> dict[int, list[int]]:
        """:func:`~freecap_graph.matching.contests.split_tracks` on this core."""
        return contests.split_tracks(pairs, votes, cop, S, TrackPresence(lids, cids, pl, pc),
                                     self.params, self.mirrored_similarity)

    def resolve_contested(self, pairs: list[Pair], votes: np.ndarray, cop: np.ndarray,
                          S: np.ndarray, lids, cids, pl, pc
                          ) -> tuple[list[Pair], list[Pair]]:
        """:func:`~freecap_graph.matching.contests.resolve_contested` on this core."""
        return contests.resolve_contested(pairs, votes, cop, S,
                                          TrackPresence(lids, cids, pl, pc), self.first_frame,
                                          self.params, self.mirrored_similarity,
                                          self.evaluate)

    def completion_costs(self, ev: PairEval, lids: np.ndarray, cids: np.ndarray,
                         pl: np.ndarray, pc: np.ndarray) -> np.ndarray:
        """:func:`~freecap_graph.matching.decision.completion_costs` on this core."""
        return decision.completion_costs(ev, TrackPresence(lids, cids, pl, pc), self.frames,
                                         self.K, self.params)

    def decide(self, window: range | None = None) -> Decision:
        """Steps 1-5 on all frames so far, or only on the frames of ``window``
        (:func:`~freecap_graph.matching.decision.decide`).

        Raises:
            RuntimeError: all frames are asked for but some were forgotten.
            IndexError: ``window`` starts before the first frame held.
        """
        return decision.decide(self, window)

    # -- result --------------------------------------------------------------------------
    def result(self) -> PcmResult:
        """Decide on all frames so far and build the :class:`PcmResult`."""
        return self.build_result(self.decide())

    def associations(self, d: Decision) -> tuple[Association, ...]:
        """The decision's pairs as :class:`Association` (cost = smoothed error in metres at
        depth; confidence = :func:`~freecap_graph.matching.decision.pair_confidence`: the
        share of frames below ``rejection.max_reproj_m`` weighed by how long the pair was
        posed and how well its body poses agree)."""
        score, _, _ = decision.pair_scores(d.eval, self.params.rejection)
        conf = decision.pair_confidence(d.eval, self._pair_similarity(d), self.params,
                                        self.confidence)
        return tuple(Association(int(a), int(b), float(s), float(c))
                     for (a, b), s, c in zip(d.eval.pairs, score, conf))

    def _pair_similarity(self, d: Decision) -> np.ndarray:
        """(n,) mean body-pose similarity of the decision's pairs (NaN: not measured)."""
        dg = d.diagnostics
        li = {int(v): k for k, v in enumerate(dg.lidar_ids)}
        ci = {int(v): k for k, v in enumerate(dg.camera_ids)}
        S = np.asarray(dg.similarity, np.float64)
        out = np.full(len(d.eval.pairs), np.nan)
        for k, (a, b) in enumerate(d.eval.pairs):
            if a in li and b in ci and S.shape == (len(li), len(ci)):
                out[k] = S[li[a], ci[b]]
        return out

    def build_result(self, d: Decision) -> PcmResult:
        p = self.params
        F = self.num_frames - self.first_frame
        poses = d.eval.poses
        ok = poses.ok
        wTc = np.full((F, 4, 4), np.nan)
        Rt = np.transpose(poses.R_cw[ok], (0, 2, 1))
        wTc[ok, :3, :3] = Rt
        wTc[ok, :3, 3] = -np.einsum("fij,fj->fi", Rt, poses.t_cw[ok])
        wTc[ok, 3] = (0.0, 0.0, 0.0, 1.0)
        valid = ok & (poses.mean_err_m <= p.pnp.max_pose_err_m)
        rms = np.where(ok, poses.rms_px, np.nan)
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
