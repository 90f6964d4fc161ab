"""Live mode: a session consumed frame by frame in timestamp order, through streaming PCM
and the fixed-lag online estimator.

Per LiDAR frame k, every camera's streaming matcher receives the camera frames up to t_k
and LiDAR frame k; then LiDAR frame k-1 (whose bracketing camera frames are now in) is
estimated. A camera contributes once its matcher has fixed its clock offset and produced
updates for the frames around t_{k-1}: until then the estimator runs on the LiDAR alone,
and the camera joins mid-stream. Camera frames whose matcher update arrives after their
LiDAR frame was estimated are dropped and counted (``late_camera_frames``).

The cameras' matchers (``_CameraFeed``) are independent of one another and of the
estimator until they hand it their observation of a frame, so with
``OnlineParams.matcher_processes`` > 0 they run in that many forked processes (cameras
dealt out in turn), each a frame or two ahead of the estimator in this process: the
matching of frame k overlaps the estimation of frame k-1, and the cameras' matching runs
on both cores. Each feed computes exactly what it would in this process (its re-checks
apply after a fixed delay, ``streaming.wait_for_decisions``), so the output does not
depend on the process layout (tested).
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import time
import traceback
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from freecap_graph.body.keypoints import keypoint_model
from freecap_graph.core.forked import can_fork
from freecap_graph.core.types import CameraPeople, CameraStream, LidarPeople, Session
from freecap_graph.factors.params import GraphParams
from freecap_graph.factors.timing import interpolate_keypoints
from freecap_graph.online.estimator import OnlineEstimator, OnlineResult, OutputCollector
from freecap_graph.online.inputs import CameraObs, FrameInput, LidarObs, OnlineParams

if TYPE_CHECKING:
    from freecap_graph.matching.streaming import StreamSummary


@dataclass
class StreamStats:
    """Counts gathered while streaming: camera frames that arrived late, the LiDAR frame
    at which each camera joined, and each camera's association changes."""

    late_camera_frames: int = 0
    camera_join_frame: dict = field(default_factory=dict)
    association_changes: dict = field(default_factory=dict)


@dataclass(frozen=True)
class StreamingRun:
    """``run_streaming``'s result.

    Attributes:
        result: the online estimates, as arrays on the LiDAR grid.
        matchers: camera id -> where its streaming matcher stands at the end of the stream
            (associations in force, online clock offset).
        stats: stream statistics.
    """

    result: OnlineResult
    matchers: dict[str, StreamSummary]
    stats: StreamStats


def _lidar_slice(lp: LidarPeople, k: int) -> LidarPeople:
    return LidarPeople(lp.timestamps_s[k:k + 1], lp.track_ids, lp.keypoints_w[:, k:k + 1],
                       lp.keypoint_conf[:, k:k + 1], lp.body_pose[:, k:k + 1], lp.num_points[:, k:k + 1])


def _camera_slice(cp: CameraPeople, a: int, b: int) -> CameraPeople:
    return CameraPeople(cp.timestamps_s[a:b], cp.track_ids, cp.keypoints_px[:, a:b], cp.convention,
                        cp.body_pose[:, a:b])


def _lidar_seen(lp: LidarPeople, k: int) -> np.ndarray:
    """(P,) the LiDAR tracks seen at frame ``k`` (a keypoint and some confidence)."""
    return np.isfinite(lp.keypoints_w[:, k, :, 0]).any(axis=1) & \
        (lp.keypoint_conf[:, k].max(axis=1) > 0)


def _lidar_frame(lp: LidarPeople, k: int) -> dict[int, LidarObs]:
    """The LiDAR people seen at frame ``k``: track id -> LidarObs."""
    return {int(lp.track_ids[p]): LidarObs(lp.keypoints_w[p, k], lp.keypoint_conf[p, k],
                                           int(lp.num_points[p, k]))
            for p in np.flatnonzero(_lidar_seen(lp, k))}


class _CameraFeed:
    """One camera's streaming matcher, and what it gives the estimator per LiDAR frame.

    ``advance(k)`` delivers LiDAR frame k and the camera frames captured by then;
    ``observe(k)`` returns the camera's ``CameraObs`` for LiDAR frame k (None while its
    clock offset is unknown or its frames around t_k have no matcher update yet).
    """

    def __init__(self, cam: CameraStream, lp: LidarPeople, graph: GraphParams, pcm_params):
        from freecap_graph.matching.params import PcmParams
        from freecap_graph.matching.streaming import StreamingPCM

        pp = pcm_params or PcmParams()
        # a live stream ends with ``summary``, never with the hindsight ``finish``: the
        # matcher keeps only what its online re-checks can reach (bounded memory)
        pp = dataclasses.replace(pp, streaming=dataclasses.replace(pp.streaming,
                                                                   retain_all_frames=False))
        self.cam, self.lp, self.graph = cam, lp, graph
        self.cid = cam.camera_id
        t_cam = cam.people.timestamps_s
        # a recorded stream's end is known: a session shorter than the clock-offset window
        # gets a shorter window instead of no camera at all (matching.streaming)
        self.spcm = StreamingPCM(cam.camera_id, cam.intrinsics, cam.people.convention, pp,
                                 end_s=float(t_cam[-1]) if len(t_cam) else None)
        # OptMatch's body model now, not at the first OptMatch frame mid-stream (a 0.15 s
        # stall there; loaded once per process and inherited by the matcher processes)
        self.spcm.core.body_joints()
        self.km = keypoint_model(cam.people.convention)
        self.tindex = {int(x): m for m, x in enumerate(cam.people.track_ids)}
        # a camera frame arrives when it is captured: its own clock may run up to
        # timing.max_offset_s ahead of the LiDAR's
        self.lookahead_s = pp.timing.max_offset_s
        self.nxt = 0
        self.updates: dict[int, object] = {}
        self.last_pairs: tuple = ()
        self.late = 0
        self.changes = 0
        self.join_frame: int | None = None

    def advance(self, k: int) -> None:
        tc = self.cam.people.timestamps_s
        j = int(np.searchsorted(tc, self.lp.timestamps_s[k] + self.lookahead_s, side="right"))
        if j > self.nxt:
            for u in self.spcm.push_camera(_camera_slice(self.cam.people, self.nxt, j)):
                self.updates[u.frame_index] = u
            self.nxt = j
        for u in self.spcm.push_lidar(_lidar_slice(self.lp, k)):
            self.updates[u.frame_index] = u

    def observe(self, kk: int, lidar_ids) -> CameraObs | None:
        """``lidar_ids``: the LiDAR tracks seen at frame ``kk``."""
        off_est = self.spcm.offset
        if off_est is None:
            return None
        cam = self.cam
        off = float(off_est.offset_s)
        t_cam = cam.people.timestamps_s + off
        t = float(self.lp.timestamps_s[kk])
        i = int(np.searchsorted(t_cam, t))
        lo, hi = max(i - 1, 0), min(i + 1, len(t_cam))
        # updates of frames before this one's pair are never asked for again
        for j in [j for j in self.updates if j < lo - 1]:
            del self.updates[j]
        if hi <= lo or hi > self.nxt:
            return None
        ups = [self.updates.get(j) for j in range(lo, hi)]
        if any(u is None for u in ups):
            self.late += 1
            return None
        u = min(ups, key=lambda u: abs(u.timestamp_s - t))   # (updates: LiDAR clock)
        pairs = tuple(sorted((a.lidar_track, a.camera_track) for a in u.associations))
        if pairs != self.last_pairs:
            self.changes += 1
            self.last_pairs = pairs
        km = self.km
        people = {}
        pairs_in = [(int(a.lidar_track), self.tindex[int(a.camera_track)]) for a in u.associations
                    if int(a.camera_track) in self.tindex and int(a.lidar_track) in lidar_ids]
        if pairs_in:
            # every associated track at once: the person axis folded into the joint axis
            ms = [m for _, m in pairs_in]
            kp = cam.people.keypoints_px[ms, lo:hi][:, :, km.kp_idx]          # (n, Fs, J, 3)
            n, fs, nj = kp.shape[:3]
            kpi_all = interpolate_keypoints(
                t_cam[lo:hi], kp.transpose(1, 0, 2, 3).reshape(fs, n * nj, 3),
                np.array([t]), self.graph.reprojection.max_interp_gap_s)[0].reshape(n, nj, 3)
            for (lt, _), kpi in zip(pairs_in, kpi_all):
                if (kpi[:, 2] > 0).any():
                    prev = people.get(lt)
                    people[lt] = kpi if prev is None else np.where(
                        (kpi[:, 2] > prev[:, 2])[:, None], kpi, prev)
        coarse = u.wTc if (u.valid and np.isfinite(u.wTc).all()) else None
        if self.join_frame is None and (people or coarse is not None):
            self.join_frame = kk
        return CameraObs(self.cid, cam.intrinsics.K, km.main_joint, km.sigma_m, coarse, people,
                         km.weights)

    def end(self) -> tuple:
        """(camera id, StreamSummary, late frames, association changes, join frame)."""
        return self.cid, self.spcm.summary(), self.late, self.changes, self.join_frame


def _feed_step(feeds: list[_CameraFeed], lp: LidarPeople, k: int) -> list[CameraObs | None]:
    """Deliver LiDAR frame ``k`` to ``feeds`` (k = K: the stream's end, nothing to
    deliver) and return their observations of frame k-1 (none for k = 0)."""
    if k < len(lp.timestamps_s):
        for f in feeds:
            f.advance(k)
    if k < 1:
        return []
    ids = {int(t) for t in lp.track_ids[_lidar_seen(lp, k - 1)]}
    return [f.observe(k - 1, ids) for f in feeds]


def _arrival(t_wall: float, t_l: np.ndarray, k: int, speed: float) -> float:
    """Wall-clock arrival of LiDAR frame ``k`` in a live replay at ``speed``."""
    return t_wall + (t_l[k] - t_l[0]) / speed


def _wait_for(t: float) -> None:
    dt = t - time.perf_counter()
    if dt > 0:
        time.sleep(dt)


def _feed_process(conn, feeds: list[_CameraFeed], lp: LidarPeople, t_wall: float,
                  speed: float) -> None:
    """A forked matcher process: for k = 0..K, advance its feeds to LiDAR frame k (at its
    arrival in a live replay) and send their observations of frame k-1 with the compute
    time spent; then their end states. The pipe's buffer bounds how far it runs ahead."""
    try:
        t_l = lp.timestamps_s
        for k in range(len(t_l) + 1):
            if k < len(t_l) and speed > 0:
                _wait_for(_arrival(t_wall, t_l, k, speed))
            t0 = time.perf_counter()
            obs = _feed_step(feeds, lp, k)
            if k >= 1:
                conn.send(("obs", k - 1, obs, time.perf_counter() - t0))
        conn.send(("end", [f.end() for f in feeds]))
    except BaseException:                               # noqa: BLE001 - sent to the parent
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


class _FeedPool:
    """The camera feeds, in this process or dealt out to forked matcher processes."""

    def __init__(self, feeds: list[_CameraFeed], lp: LidarPeople, processes: int,
                 t_wall: float, speed: float):
        self.feeds, self.lp = feeds, lp
        self.order = [f.cid for f in feeds]
        self.pipes, self.procs = [], []
        # (a daemonic process, e.g. a batch worker, may not start processes: its cores are
        # the batch's; the matchers then run here)
        n = min(processes, len(feeds)) if can_fork() and not mp.current_process().daemon else 0
        self.groups = [feeds[i::n] for i in range(n)] if n else []
        if n:
            ctx = mp.get_context("fork")
            for g in self.groups:
                a, b = ctx.Pipe(duplex=False)
                pr = ctx.Process(target=_feed_process, args=(b, g, lp, t_wall, speed),
                                 daemon=True)
                pr.start()
                b.close()
                self.pipes.append(a)
                self.procs.append(pr)

    def _recv(self, pipe, kind: str):
        try:
            msg = pipe.recv()
        except EOFError:
            raise RuntimeError("a camera matcher process died without a reply") from None
        if msg[0] == "error":
            raise RuntimeError(f"a camera matcher process failed:\n{msg[1]}")
        if msg[0] != kind:
            raise RuntimeError(f"camera matcher process: expected {kind!r}, got {msg[0]!r}")
        return msg

    def step(self, k: int) -> tuple[list[CameraObs], float]:
        """Deliver LiDAR frame ``k`` (k = K: the stream's end) and return the cameras'
        observations of frame k-1 (in camera order, Nones dropped) and the matcher compute
        time on the critical path (s): the slowest process, or all feeds here."""
        if not self.pipes:
            t0 = time.perf_counter()
            obs = _feed_step(self.feeds, self.lp, k)
            return [o for o in obs if o is not None], time.perf_counter() - t0
        if k == 0:
            return [], 0.0
        by_cid, worst = {}, 0.0
        for pipe, g in zip(self.pipes, self.groups):
            _, kk, obs, dt = self._recv(pipe, "obs")
            if kk != k - 1:
                raise RuntimeError(f"camera matcher process out of step ({kk} != {k - 1})")
            worst = max(worst, dt)
            by_cid.update({f.cid: o for f, o in zip(g, obs)})
        return [o for c in self.order if (o := by_cid.get(c)) is not None], worst

    def end(self) -> list[tuple]:
        if not self.pipes:
            return [f.end() for f in self.feeds]
        out = []
        for pipe in self.pipes:
            out += self._recv(pipe, "end")[1]
        self.close()
        return out

    def close(self) -> None:
        for pr in self.procs:
            pr.join(timeout=10)
            if pr.is_alive():
                pr.kill()
        for a in self.pipes:
            a.close()
        self.pipes, self.procs = [], []


def run_streaming(session: Session, graph: GraphParams = GraphParams(),
                  online: OnlineParams = OnlineParams(), pcm_params=None, progress=None
                  ) -> StreamingRun:
    """Stream ``session``: the online estimates, each camera's matcher at the end, and
    stream statistics.

    Latency per LiDAR frame k-1 (estimated once frame k is in): in a live replay
    (``replay_speed`` > 0), from the arrival of frame k to its estimate, waiting included;
    as fast as possible, the compute on its critical path: the slowest matcher's work for
    frame k plus the estimator's for frame k-1."""
    lp = session.lidar_people
    t_l = lp.timestamps_s
    K = len(t_l)
    cids = tuple(c.camera_id for c in session.cameras)
    stats = StreamStats()
    out = OutputCollector(K, lp.track_ids, cids)
    lat = np.zeros(K)
    online = dataclasses.replace(online, rate_hz=session.lidar_rate_hz)

    speed = online.replay_speed
    feeds = [_CameraFeed(c, lp, graph, pcm_params) for c in session.cameras]
    t_wall = time.perf_counter()
    pool = _FeedPool(feeds, lp, online.matcher_processes, t_wall, speed)
    try:
        with OnlineEstimator(graph, online) as est:
            for k in range(K + 1):
                if k < K and speed > 0:
                    # live replay: LiDAR frame k arrives at its timestamp (camera frames up
                    # to then with it); latency counts from the arrival, so lagging shows
                    arrive = _arrival(t_wall, t_l, k, speed)
                    _wait_for(arrive)
                t0 = time.perf_counter()
                # the person stage whose camera inputs are complete runs while the matchers
                # work on frame k (same operations, same order as OnlineEstimator.step)
                out.collect(est.step_people())
                t_people = time.perf_counter() - t0
                obs, match_s = pool.step(k)
                kk = k - 1
                if kk >= 0:
                    t1 = time.perf_counter()
                    est.step_cameras(FrameInput(kk, float(t_l[kk]), _lidar_frame(lp, kk),
                                                tuple(obs)))
                    now = time.perf_counter()
                    if speed > 0 and k < K:
                        lat[kk] = (now - arrive) * 1e3
                    elif speed > 0:
                        lat[kk] = (now - t0) * 1e3
                    else:
                        # compute on the critical path, nothing overlapped
                        lat[kk] = (t_people + match_s + now - t1) * 1e3
                    if progress:
                        progress(1)
            ends = pool.end()
            out.finish(est, keep_lagged_cameras=False)
    finally:
        pool.close()
    # where each camera's matcher stands at the end of the stream: no hindsight decision
    # over all frames (StreamingPCM.finish: 11.6 s for 4 cameras on a 60 s stream)
    finals = {}
    for cid, summ, late, changes, join in ends:
        finals[cid] = summ
        stats.late_camera_frames += late
        if changes:
            stats.association_changes[cid] = changes
        if join is not None:
            stats.camera_join_frame[cid] = join
    res = out.result(t_l, lp.track_ids, cids, lat,
                     {"wall_s": time.perf_counter() - t_wall,
                      "late_camera_frames": stats.late_camera_frames,
                      "matcher_processes": len(pool.groups)})
    return StreamingRun(res, {c: finals[c] for c in cids if c in finals}, stats)
