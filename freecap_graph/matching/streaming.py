"""Online PCM: associations and coarse camera poses updated as frames arrive.

:class:`StreamingPCM` takes LiDAR and camera front-end outputs in any chunks (one frame or
many; track sets may change from chunk to chunk) and processes each camera frame as soon as
a LiDAR frame at or after its time has arrived, because a camera frame's LiDAR joints are
interpolated from the two LiDAR frames around it (``alignment.py``). For every processed
frame it returns a :class:`FrameUpdate` with the pose from the associations current at that
moment.

The camera's clock offset (``clock.py``) is estimated from its first
``timing.offset_window_s`` seconds, so processing starts once that window (and LiDAR data
covering it) has arrived; the first updates then come in one batch. Frames of such a
backlog (all but the newest ``streaming.min_recheck_gap_frames``) are already late for a
live consumer: they feed OptMatch but get no decision and no pose (``valid`` False).

Associations are re-decided (the decision of ``pcm.py``, with per-frame poses cached) when

- a camera track in view without a partner has been seen for
  ``streaming.recheck_unmatched_frames`` frames (a new person, an id switch, a re-entry
  under a new id; once per track: a track a decision left unmatched then waits for the
  regular re-check),
- an associated camera track has been in view without its LiDAR track for
  ``streaming.degrade_frames`` frames (a LiDAR-side break; a camera track out of view
  triggers nothing),
- an associated pair's reprojection error has stayed above ``streaming.degrade_m`` for
  ``streaming.degrade_frames`` frames (its cost degraded; both once per episode: a pair
  that stays absent or bad does not trigger again until it has been back), or
- ``streaming.recheck_every_frames`` frames have passed since the last decision,

but at most once every ``streaming.min_recheck_gap_frames`` frames. An online re-check
decides on the last ``streaming.recheck_window_frames`` frames only (with the body-pose
similarities and OptMatch votes of all frames), so its cost does not grow with the session.
It runs in the background (``streaming.recheck_in``): in a thread, on a snapshot of the
matcher's state (``PcmCore.snapshot``; ``core/background.py``), or in a forked child (a
copy-on-write snapshot; ``core/forked.py``). The per-frame poses it computes come back
with its result and join the matcher's cache, as an inline decision's would. It takes
effect ``streaming.decision_delay_frames`` frames after it was due, so a ~0.1 s decision is
off the per-frame path; the delay is fixed, so the stream's output never depends on how
long a decision took, nor on where it ran (``streaming.wait_for_decisions``; a live
capture turns it off, and a decision not back in time then takes effect at the first
frame after it is). The clock offset is estimated the same way. Online poses are solved
only for the camera frames nearest to a LiDAR frame (``streaming.pose_lidar_frames_only``):
those are what a LiDAR-rate consumer uses.

OptMatch runs on its frames as they arrive, so its votes are always current. At
:meth:`StreamingPCM.finish` the decision is taken on all frames: the result equals
:func:`~freecap_graph.matching.pcm.run_pcm` on the same data (tested);
:meth:`StreamingPCM.summary` ends a stream without it.

Memory. For that final decision the matcher keeps every processed frame by default
(``streaming.retain_all_frames``), so memory grows with the session length. A live stream
turns it off: an online re-check only reads the last ``streaming.recheck_window_frames``
frames (a forked one reads them in its own snapshot), so after each batch of frames the
per-frame state of older ones is freed (``PcmCore.forget_before``, in steps of a tenth of
the window), and LiDAR frames older than the one before the next camera frame to process
(the pair it is interpolated between) are dropped once the clock offset is fixed. The
per-pair sums (body-pose similarity, OptMatch votes) keep every frame, so every
:class:`FrameUpdate` is the same as with everything kept (tested); ``finish`` then raises,
``summary`` ends the stream. What stays grows with the number of track ids seen, not with
the frames.
"""

from __future__ import annotations

import bisect
import contextlib
import logging
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.background import Background
from freecap_graph.core.forked import Forked, can_fork
from freecap_graph.core.skeleton import NUM_BODY_POSE_JOINTS, get_convention
from freecap_graph.core.types import (
    Association,
    CameraIntrinsics,
    CameraPeople,
    LidarPeople,
)
from freecap_graph.matching.alignment import align_camera_frames
from freecap_graph.matching.clock import (
    NO_OFFSET,
    OffsetEstimate,
    estimate_time_offset,
    shift_camera,
)
from freecap_graph.matching.lidar_buffer import LidarBuffer
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pcm import PcmCore, PcmResult
from freecap_graph.matching.pnp import cTw_to_wTc

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class StreamSummary:
    """Where a stream ended (:meth:`StreamingPCM.summary`): the associations in force and
    the online clock-offset estimate (0 if its window never filled), without the
    hindsight decision of :meth:`StreamingPCM.finish`."""

    camera_id: str
    associations: tuple[Association, ...]
    time_offset_s: float


@dataclass(frozen=True, eq=False)
class FrameUpdate:
    """What the streaming matcher knows after processing one camera frame.

    Attributes:
        frame_index: index of the frame in the camera stream.
        timestamp_s: its time on the LiDAR clock (camera stamp + clock offset).
        wTc: (4, 4) coarse camera pose from the current associations (NaN if none).
        valid: the pose is trusted (as ``CameraTrajectory.valid``).
        reproj_rms_px: RMS reprojection error of that pose (NaN if none).
        associations: the associations in force at this frame.
        rechecked: the associations were re-decided at this frame.
    """

    frame_index: int
    timestamp_s: float
    wTc: np.ndarray
    valid: bool
    reproj_rms_px: float
    associations: tuple[Association, ...]
    rechecked: bool


class StreamingPCM:
    """Incremental PCM for one camera (see module docstring).

    Args:
        camera_id: the camera's id.
        intrinsics: its intrinsics.
        convention: 2D keypoint convention of its people (e.g. ``coco17``).
        params: PCM parameters (default ``PcmParams()``).
        body_model: body model for OptMatch's body-pose error (default: loaded on use).
        end_s: the stream's last camera time (camera clock) when known in advance (a
            recorded session). A clock-offset window that could not close before it is
            cut to half of the camera frames, with a warning; None (a live stream): the
            window is ``timing.offset_window_s``, and a stream that ends before it closed
            says so at ``summary``.
    """

    def __init__(self, camera_id: str, intrinsics: CameraIntrinsics, convention: str,
                 params: PcmParams | None = None, body_model=None,
                 end_s: float | None = None) -> None:
        self.params = params or PcmParams()
        self.end_s = end_s
        self._window_s: float | None = None
        get_convention(convention)
        self.camera_id = camera_id
        self.convention = convention
        self.intrinsics = intrinsics
        self.core = PcmCore(camera_id, intrinsics, self.params, body_model)
        self._lidar = LidarBuffer()
        self._pending: list[tuple] = []   # (t, ids, kp (M,K,3), bp (M,23,3))
        self._last_cam_t: float | None = None
        self._assoc: tuple[Association, ...] = ()
        self._pairs: list[tuple[int, int]] = []
        self._seen_l: set[int] = set()
        self._seen_c: set[int] = set()
        self._tried_unmatched: set[int] = set()
        self._cam_frames: dict[int, int] = {}
        self._since_check = 0
        self._due = True
        self._due_reason = "start"
        #: decisions taken online, by what made them due (for stream statistics)
        self.decisions: dict[str, int] = {}
        self._absent: dict[tuple[int, int], int] = {}
        self._bad: dict[tuple[int, int], int] = {}
        self._finished = False
        self._offset: OffsetEstimate | None = None
        self._pending_decision: Forked | Background | None = None
        self._pending_offset: Forked | Background | None = None
        self._pushed = 0          # camera frames pushed since the last processing

    # -- input ---------------------------------------------------------------------------
    @property
    def associations(self) -> tuple[Association, ...]:
        """The associations currently in force."""
        return self._assoc

    @property
    def offset(self) -> OffsetEstimate | None:
        """The camera clock offset (add to camera stamps for LiDAR time), once estimated;
        None while its window is still filling."""
        return self._offset

    def push_lidar(self, lidar: LidarPeople) -> list[FrameUpdate]:
        """Add LiDAR frames (time order); returns updates for camera frames now ready."""
        self._check_open()
        self._lidar.push(lidar)
        return self._forget(self._process(final=False))

    def push_camera(self, people: CameraPeople) -> list[FrameUpdate]:
        """Add camera frames (time order); returns updates for frames already ready."""
        self._check_open()
        if people.convention != self.convention:
            raise ValueError(f"convention {people.convention!r} != {self.convention!r}")
        for f in range(len(people.timestamps_s)):
            t = float(people.timestamps_s[f])
            if self._last_cam_t is not None and not t > self._last_cam_t:
                raise ValueError(f"camera frames must arrive in time order ({t} after "
                                 f"{self._last_cam_t})")
            self._last_cam_t = t
            has = np.isfinite(people.keypoints_px[:, f, :, :2]).any(axis=(1, 2)) | \
                np.isfinite(people.body_pose[:, f]).any(axis=(1, 2))
            self._pending.append((t, people.track_ids[has], people.keypoints_px[has, f],
                                  people.body_pose[has, f]))
            self._pushed += 1
        return self._forget(self._process(final=False))

    def finish(self) -> PcmResult:
        """Process the remaining camera frames and decide on everything (= batch result).

        Raises:
            RuntimeError: ``streaming.retain_all_frames`` is off, so the frames are not all
                there to decide on (the stream stays open; :meth:`summary` ends it).
        """
        if not self.params.streaming.retain_all_frames:
            raise RuntimeError(f"{self.camera_id}: finish() decides on every frame, but "
                               "streaming.retain_all_frames is off (bounded memory); use "
                               "summary() to end the stream")
        if not self._finished:
            self._process(final=True)
            self._finished = True
            self.close()
        return self.core.result()

    def summary(self) -> StreamSummary:
        """The stream's state now: no further processing and no decision (a live capture's
        end; ``finish`` re-decides on every frame, which costs seconds per camera on a
        minute of stream). Background work still running is waited for and discarded."""
        self.close()
        if self._offset is None and self._pending:
            logger.warning("%s: the stream ended after %.1f s of camera frames, before the "
                           "clock-offset window (timing.offset_window_s = %g s) closed: no "
                           "clock offset and no online poses", self.camera_id,
                           self._pending[-1][0] - self._pending[0][0],
                           self.params.timing.offset_window_s)
        off = self._offset
        return StreamSummary(self.camera_id, self._assoc,
                             float(off.offset_s) if off is not None else 0.0)

    def close(self) -> None:
        """Wait for (and discard) background work still running (a thread or a child)."""
        if self._pending_decision is not None:
            self._pending_decision.result()
            self._pending_decision = None
        if self._pending_offset is not None:
            self._pending_offset.result()
            self._pending_offset = None

    def __del__(self):
        with contextlib.suppress(Exception):          # (at interpreter exit)
            self.close()

    def _check_open(self) -> None:
        if self._finished:
            raise RuntimeError("StreamingPCM.finish() was already called")

    # -- processing ----------------------------------------------------------------------
    def _fix_offset(self, final: bool) -> bool:
        """Estimate the clock offset once its window of frames is complete (see clock.py)."""
        if self._offset is not None:
            return True
        tp = self.params.timing
        if not tp.estimate_offset:
            self._offset = NO_OFFSET
            return True
        if not self._pending:
            return False
        end = self._pending[0][0] + self._offset_window_s()
        t_l = self._lidar.times
        if not final:
            if not self._pending[-1][0] > end:
                return False                       # the window may still grow
            if not t_l or t_l[-1] < end + tp.max_offset_s + tp.max_interp_span_s:
                return False                       # LiDAR does not cover it yet
        sp = self.params.streaming
        job = self._pending_offset
        if job is None:
            estimate, n = self._offset_estimator(end)
            if final or not self._can_defer():
                self._set_offset(estimate())
                return True
            # like a re-check: in the background, in force decision_delay_frames camera
            # periods later on the LiDAR clock (the camera frames wait in the queue meanwhile)
            period = (self._pending[n - 1][0] - self._pending[0][0]) / max(1, n - 1)
            self._pending_offset = self._background(
                estimate, t_l[-1] + sp.decision_delay_frames * period - 1e-9, nice=10)
            return False
        if not final and (t_l[-1] < job.apply_at or not (sp.wait_for_decisions or job.done())):
            return False
        self._pending_offset = None
        est = job.result()
        self._set_offset(est if est is not None else self._offset_estimator(end)[0]())
        return True

    def _offset_window_s(self) -> float:
        """``timing.offset_window_s``, or half the camera frames' span where ``end_s`` says
        the window would not close (a LiDAR frame covering it arrived) before the end."""
        if self._window_s is None:
            tp = self.params.timing
            t0, w = self._pending[0][0], tp.offset_window_s
            if self.end_s is not None and t0 + w + tp.max_offset_s + tp.max_interp_span_s \
                    >= self.end_s:
                w = max(0.0, (self.end_s - t0) / 2)
                logger.warning("%s: %.1f s of camera frames are too short for the clock-offset "
                               "window (timing.offset_window_s = %g s): the offset is "
                               "estimated on the first %.1f s", self.camera_id,
                               self.end_s - t0, tp.offset_window_s, w)
            self._window_s = w
        return self._window_s

    def _offset_estimator(self, end: float):
        """The clock-offset estimate on the camera frames up to ``end`` and every LiDAR
        frame so far, as a function of no arguments (to run here or in the background), and
        the number of those camera frames."""
        t_l = self._lidar.times
        n = sum(1 for r in self._pending if r[0] <= end)
        window = self._camera_people(self._pending[:n])
        lidar = self._lidar.people(0, len(t_l) - 1) if t_l else LidarPeople.empty(np.zeros(0))
        params = self.params
        return (lambda: estimate_time_offset(lidar, window, params)), n

    def _set_offset(self, est: OffsetEstimate) -> None:
        self._offset = est
        self.core.offset = est
        # the frames waiting now are the backlog: the catch-up counts arrivals from here
        # (else the first call took the whole window at once: a 0.3-0.45 s stall per
        # camera of a live stream)
        self._pushed = 0

    def _process(self, final: bool) -> list[FrameUpdate]:
        t_l = self._lidar.times
        if not self._pending or not self._fix_offset(final):
            return []
        off = self._offset.offset_s
        if final:
            n_ready = len(self._pending)
        else:
            if not t_l:
                return []
            last = t_l[-1]
            n_ready = 0
            while n_ready < len(self._pending) and self._pending[n_ready][0] + off <= last:
                n_ready += 1
        if n_ready == 0:
            return []
        gap = self.params.streaming.min_recheck_gap_frames
        pushed, self._pushed = self._pushed, 0
        n_back = 0
        if not final and n_ready > 2 * gap:
            # a backlog (the clock-offset window just closed, or a long run of camera
            # frames waited for LiDAR): its frames are already late for a live consumer, so
            # they get OptMatch votes but no decision and no pose. Each call takes as many
            # as arrived since the last one plus a few, so that no single frame pays for
            # all and the backlog still shrinks; once at most 2 gaps are left, they go
            # online.
            n_back = min(n_ready - gap, self.params.streaming.backlog_frames_per_call + pushed)
            if n_ready - n_back > 2 * gap:
                n_ready = n_back
        ready, self._pending = self._pending[:n_ready], self._pending[n_ready:]
        stamps = self._camera_people(ready)
        cam = shift_camera(stamps, off)
        times = cam.timestamps_s
        if t_l:
            tl = np.asarray(t_l)
            i1 = np.searchsorted(tl, times, side="left")
            lo = int(max(0, i1.min() - 1))
            hi = int(min(len(tl) - 1, i1.max()))
            lidar = self._lidar.people(lo, hi)
        else:
            lidar = LidarPeople.empty(np.zeros(0))
        cf = align_camera_frames(lidar, cam, self.intrinsics, self.params,
                                 frame_offset=self.core.num_frames)
        frames = self.core.ingest(cf, stamps.timestamps_s)
        if n_back == 0:
            out = [self._online(f) for f in frames]
        else:
            # the decision is taken once the backlog is through, on the newest frames
            out = [self._backlog(f) for f in frames[:n_back]]
            self._due = True
            self._due_reason = self._due_reason or "backlog"
            self._since_check = max(self._since_check, gap)
            out += [self._online(f) for f in frames[n_back:]]
        return out

    def _forget(self, updates: list[FrameUpdate]) -> list[FrameUpdate]:
        """Free what no frame still to come can need, if ``retain_all_frames`` is off
        (after :meth:`_process`: every frame ingested so far has been processed); returns
        ``updates``.

        The next frame, ``core.num_frames``, may take a re-check on the window of
        ``recheck_window_frames`` frames ending with it (inline, or in the background on a
        snapshot, a thread's or a forked child's, which later forgetting here cannot
        reach) and reads the time of the frame before it (:meth:`_is_lidar_frame`); frames before both are
        freed, in steps of a tenth of the window. A camera frame at LiDAR time t is
        interpolated between the last LiDAR frame before t and the first at or after it,
        and camera frames arrive in time order, so LiDAR frames before the one preceding
        the next camera frame are dropped, once the clock offset (which reads the LiDAR
        frames from the start) is fixed (also while no camera frame comes)."""
        core, sp = self.core, self.params.streaming
        if sp.retain_all_frames:
            return updates
        n = core.num_frames
        keep = max(0, min(n + 1 - sp.recheck_window_frames, n - 1))
        if keep - core.first_frame >= max(1, sp.recheck_window_frames // 10):
            core.forget_before(keep)
        if self._offset is None or self._last_cam_t is None:
            return updates
        t_next = (self._pending[0][0] if self._pending else self._last_cam_t) \
            + self._offset.offset_s
        i = bisect.bisect_left(self._lidar.times, t_next) - 1
        if i > 0:
            self._lidar.forget_before(i)
        return updates

    def _backlog(self, f: int) -> FrameUpdate:
        core = self.core
        if core.optmatch_due(f):
            core.run_optmatch(f)
        self._seen_l |= set(core.lidar_presence.ids_at(f).tolist())
        cset = set(core.camera_presence.ids_at(f).tolist())
        self._seen_c |= cset
        for c in cset:
            self._cam_frames[c] = self._cam_frames.get(c, 0) + 1
        self._since_check += 1
        return FrameUpdate(f, float(core.frame_time(f)), np.full((4, 4), np.nan), False,
                           float("nan"), self._assoc, False)

    def _camera_people(self, ready: list[tuple]) -> CameraPeople:
        ids = np.unique(np.concatenate([r[1] for r in ready]))
        K = get_convention(self.convention).num_joints
        M, F = len(ids), len(ready)
        kp = np.full((M, F, K, 3), np.nan)
        kp[..., 2] = 0.0
        bp = np.full((M, F, NUM_BODY_POSE_JOINTS, 3), np.nan)
        for f, (_, fid, k, b) in enumerate(ready):
            r = np.searchsorted(ids, fid)
            kp[r, f], bp[r, f] = k, b
        return CameraPeople(np.array([r[0] for r in ready], np.float64), ids.astype(np.int64),
                            kp, self.convention, bp)

    def _can_defer(self) -> bool:
        sp = self.params.streaming
        return sp.decision_delay_frames > 0 and (sp.recheck_in == "thread" or can_fork())

    def _background(self, fn, apply_at: float, cset: set[int] | None = None, nice: int = 0):
        """``fn`` (whose inputs must not change meanwhile) in a thread or a forked child
        (``streaming.recheck_in``; ``nice``: the child's)."""
        if self.params.streaming.recheck_in == "thread":
            return Background(fn, apply_at, cset)
        return Forked(fn, apply_at, cset, nice=nice)

    def _apply(self, assoc: tuple[Association, ...] | None, f: int, cset: set[int]) -> None:
        """Put a decision's associations in force (``cset``: camera tracks in view when it
        was taken; None ``assoc``: the decision failed and the old ones stay)."""
        sp = self.params.streaming
        if assoc is None:
            logger.warning("%s frame %d: an online re-check failed; associations kept",
                           self.core.camera_id, f)
            return
        self._assoc = assoc
        new_pairs = [(a.lidar_track, a.camera_track) for a in assoc]
        if new_pairs != self._pairs:
            logger.debug("%s frame %d: associations %s -> %s", self.core.camera_id, f,
                         self._pairs, new_pairs)
        kept = set(new_pairs) & set(self._pairs)
        self._absent = {pr: n for pr, n in self._absent.items() if pr in kept}
        self._bad = {pr: n for pr, n in self._bad.items() if pr in kept}
        self._pairs = new_pairs
        self._tried_unmatched |= {c for c in cset - {c for _, c in new_pairs}
                                  if self._cam_frames.get(c, 0) >= sp.recheck_unmatched_frames}

    def _recheck_job(self, window: range):
        """A background re-check on ``window``, as a function of no arguments returning its
        associations and the per-frame poses it computed, for the matcher's cache (poses
        are memoised by frame and pair set, and consecutive windows overlap: without them
        every forked re-check re-posed its whole window, 2.4x the CPU of re-checks taken in
        the process). It decides on a snapshot of the core taken now: a thread's own (the
        matcher goes on changing the core), a forked child's by the fork."""
        core = self.core.snapshot() if self.params.streaming.recheck_in == "thread" \
            else self.core

        def job():
            mark = core.pose_cache_mark()
            assoc = core.associations(core.decide(window))
            return assoc, core.pose_cache_since(mark)
        return job

    def _decided(self, reply) -> tuple[Association, ...] | None:
        """A background re-check's reply (None if it failed): merge its poses, return its
        associations."""
        if reply is None:
            return None
        assoc, cached = reply
        self.core.merge_pose_cache(cached)
        return assoc

    def _is_lidar_frame(self, f: int) -> bool:
        """Whether camera frame ``f`` is the one nearest to some LiDAR frame (within half a
        camera period of it, on the LiDAR clock)."""
        if not self.params.streaming.pose_lidar_frames_only or f == 0:
            return True
        core, tl = self.core, self._lidar.times
        t = core.frame_time(f)                        # (aligned frames: LiDAR clock)
        half = 0.5 * (t - core.frame_time(f - 1))
        i = bisect.bisect_left(tl, t)
        near = min((abs(tl[j] - t) for j in (i - 1, i) if 0 <= j < len(tl)), default=np.inf)
        return not near > half + 1e-9

    def _online(self, f: int) -> FrameUpdate:
        core, sp = self.core, self.params.streaming
        if core.optmatch_due(f):
            core.run_optmatch(f)
        lset = set(core.lidar_presence.ids_at(f).tolist())
        cset = set(core.camera_presence.ids_at(f).tolist())
        applied = False
        pend = self._pending_decision
        if pend is not None and f >= pend.apply_at and (sp.wait_for_decisions or pend.done()):
            self._pending_decision = None
            self._apply(self._decided(pend.result()), f, pend.cset)
            applied, pend = True, None
        self._seen_l |= lset
        self._seen_c |= cset
        for c in cset:
            self._cam_frames[c] = self._cam_frames.get(c, 0) + 1
        self._since_check += 1
        # A camera track in view without a partner is re-checked once it has been seen for
        # recheck_unmatched_frames frames (a new person, an id switch, a re-entry under a
        # new id) and only once: later it waits for the regular re-check. (Deciding on
        # every new id at once, and every second while any track was unmatched, took about
        # half of the stream's time in crowds.)
        # (tracks a pending re-check was taken with are covered by it)
        covered = self._tried_unmatched if pend is None else self._tried_unmatched | pend.cset
        ready = {c for c in cset - {c for _, c in self._pairs} - covered
                 if self._cam_frames[c] >= sp.recheck_unmatched_frames}
        if ready and self._since_check >= sp.min_recheck_gap_frames:
            self._due = True
            self._due_reason = self._due_reason or "unmatched"
        elif self._since_check >= sp.recheck_every_frames:
            self._due = True
            self._due_reason = self._due_reason or "periodic"
        posed = self._is_lidar_frame(f)
        rec = core.frame_pose(f, self._pairs) if posed else None
        errs = {}
        if rec is not None:
            for pr, e in zip(rec[0], rec[1][5]):
                errs[pr] = e
        for pr in self._pairs:
            cam_in = pr[1] in cset
            present = cam_in and pr[0] in lset
            # "absent" counts frames where the camera track is in view without its LiDAR
            # partner (a LiDAR-side break: the camera track needs a new partner); a camera
            # track out of view changes nothing (it comes back under its id, or as a new
            # track), and re-deciding then was most of the online decisions' cost
            if present:
                self._absent[pr] = 0
            elif cam_in:
                self._absent[pr] = self._absent.get(pr, 0) + 1
            if posed:                       # errors are known on posed frames only
                e = errs.get(pr, np.nan)
                self._bad[pr] = self._bad.get(pr, 0) + 1 \
                    if (present and not e <= sp.degrade_m) else 0
            # once per episode: a pair that stays absent or bad does not re-trigger
            went_bad = posed and self._bad.get(pr, 0) == sp.degrade_frames
            if self._absent.get(pr, 0) == sp.degrade_frames or went_bad:
                self._due = True
                self._due_reason = self._due_reason or (
                    "absent" if self._absent.get(pr, 0) == sp.degrade_frames else "degraded")
        trigger = self._due and self._since_check >= sp.min_recheck_gap_frames \
            and self._pending_decision is None
        if trigger:
            window = range(max(0, f + 1 - sp.recheck_window_frames), f + 1)
            why = self._due_reason or "?"
            self.decisions[why] = self.decisions.get(why, 0) + 1
            self._due, self._due_reason = False, ""
            self._since_check = 0
            if self._can_defer():
                self._pending_decision = self._background(
                    self._recheck_job(window), f + sp.decision_delay_frames, set(cset))
            else:
                self._apply(core.associations(core.decide(window)), f, cset)
                applied = True
                rec = core.frame_pose(f, self._pairs) if posed else None
        t = float(core.frame_time(f))
        if rec is None or rec[1][0] != 0:
            return FrameUpdate(f, t, np.full((4, 4), np.nan), False, float("nan"), self._assoc,
                               applied)
        _, R, tt, rms, mean_err, _ = rec[1]
        return FrameUpdate(f, t, cTw_to_wTc(R, tt),
                           bool(mean_err <= self.params.pnp.max_pose_err_m), rms, self._assoc,
                           applied)
