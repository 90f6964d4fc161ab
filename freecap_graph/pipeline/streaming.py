"""Live mode: a session consumed frame by frame in timestamp order, through streaming PCM
and the fixed-lag online estimator.

Per LiDAR frame k, every camera's streaming matcher receives the camera frames up to t_k
and LiDAR frame k; then LiDAR frame k-1 (whose bracketing camera frames are now in) is
estimated. A camera contributes once its matcher has fixed its clock offset and produced
updates for the frames around t_{k-1}: until then the estimator runs on the LiDAR alone,
and the camera joins mid-stream. Camera frames whose matcher update arrives after their
LiDAR frame was estimated are dropped and counted (``late_camera_frames``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from freecap_graph.body.keypoints import keypoint_model
from freecap_graph.core.types import LidarPeople, Session
from freecap_graph.graph.params import GraphParams
from freecap_graph.graph.timing import interpolate_keypoints
from freecap_graph.smoothing.online import (
    CameraObs,
    FrameInput,
    LidarObs,
    OnlineEstimator,
    OnlineParams,
    OnlineResult,
    StepOutput,
)


@dataclass
class StreamStats:
    late_camera_frames: int = 0
    camera_join_frame: dict = field(default_factory=dict)
    association_changes: dict = field(default_factory=dict)


def _lidar_slice(lp: LidarPeople, k: int) -> LidarPeople:
    return LidarPeople(lp.timestamps_s[k:k + 1], lp.track_ids, lp.keypoints_w[:, k:k + 1],
                       lp.keypoint_conf[:, k:k + 1], lp.body_pose[:, k:k + 1], lp.num_points[:, k:k + 1])


def _camera_slice(cp, a: int, b: int):
    from freecap_graph.core.types import CameraPeople
    return CameraPeople(cp.timestamps_s[a:b], cp.track_ids, cp.keypoints_px[:, a:b], cp.convention,
                        cp.body_pose[:, a:b])


def run_streaming(session: Session, graph: GraphParams = GraphParams(),
                  online: OnlineParams = OnlineParams(), pcm_params=None, progress=None
                  ) -> tuple[OnlineResult, dict, StreamStats]:
    """Stream ``session``. Returns the online result (arrays on the LiDAR grid), each
    camera's matcher state at the end (``StreamSummary``: associations in force, online
    clock offset), and stream statistics. Latency per LiDAR frame includes the
    streaming matcher's work for that frame."""
    from freecap_graph.matching.params import PcmParams
    from freecap_graph.matching.streaming import StreamingPCM

    lp = session.lidar_people
    t_l = lp.timestamps_s
    K, P = len(t_l), len(lp.track_ids)
    cams = session.cameras
    cids = tuple(c.camera_id for c in cams)
    spcm = {c.camera_id: StreamingPCM(c.camera_id, c.intrinsics, c.people.convention, pcm_params)
            for c in cams}
    maps = {c.camera_id: keypoint_model(c.people.convention) for c in cams}
    track_index = {c.camera_id: {int(x): m for m, x in enumerate(c.people.track_ids)}
                   for c in cams}
    nxt = {cid: 0 for cid in cids}
    updates: dict[str, dict[int, object]] = {cid: {} for cid in cids}
    stats = StreamStats()
    pidx = {int(t): p for p, t in enumerate(lp.track_ids)}
    lag = np.full((P, K, 24, 3), np.nan)
    new = np.full((P, K, 24, 3), np.nan)
    cam_lag = [np.tile(np.eye(4), (K, 1, 1)) for _ in cids]
    cam_new = [np.tile(np.eye(4), (K, 1, 1)) for _ in cids]
    cam_valid = [np.zeros(K, bool) for _ in cids]
    lat = np.zeros(K)
    last_pairs: dict[str, tuple] = {cid: () for cid in cids}
    ci = {cid: i for i, cid in enumerate(cids)}
    online = dataclasses.replace(online, rate_hz=session.lidar_rate_hz)

    def collect(o: StepOutput):
        if o.newest_k is not None:
            for tid, e in o.newest.items():
                new[pidx[tid], o.newest_k] = e
            for cid, T in o.cameras_newest.items():
                cam_new[ci[cid]][o.newest_k] = T
                cam_lag[ci[cid]][o.newest_k] = T
            for cid, v in o.camera_valid.items():
                cam_valid[ci[cid]][o.newest_k] = v
        if o.lagged_k is not None and o.lagged_k >= 0:
            for tid, e in o.lagged.items():
                lag[pidx[tid], o.lagged_k] = e
            for cid, T in o.cameras_lagged.items():
                cam_lag[ci[cid]][o.lagged_k] = T

    def frame_input(kk: int) -> FrameInput:
        lidar = {}
        for p, tid in enumerate(lp.track_ids):
            kp = lp.keypoints_w[p, kk]
            if np.isfinite(kp[:, 0]).any() and lp.keypoint_conf[p, kk].max() > 0:
                lidar[int(tid)] = LidarObs(kp, lp.keypoint_conf[p, kk], int(lp.num_points[p, kk]))
        obs = []
        for cam in cams:
            cid = cam.camera_id
            s = spcm[cid]
            off_est = getattr(s, "_offset", None)
            if off_est is None:
                continue
            off = float(off_est.offset_s)
            t_cam = cam.people.timestamps_s + off
            t = float(t_l[kk])
            i = int(np.searchsorted(t_cam, t))
            lo, hi = max(i - 1, 0), min(i + 1, len(t_cam))
            if hi <= lo or hi > nxt[cid]:
                continue
            ups = [updates[cid].get(j) for j in range(lo, hi)]
            if any(u is None for u in ups):
                stats.late_camera_frames += 1
                continue
            u = min(ups, key=lambda u: abs(u.timestamp_s - t))   # (updates: LiDAR clock)
            pairs = tuple(sorted((a.lidar_track, a.camera_track) for a in u.associations))
            if pairs != last_pairs[cid]:
                stats.association_changes[cid] = stats.association_changes.get(cid, 0) + 1
                last_pairs[cid] = pairs
            km = maps[cid]
            src = km.kp_idx
            people = {}
            tindex = track_index[cid]
            pairs_in = [(int(a.lidar_track), tindex[int(a.camera_track)]) for a in u.associations
                        if int(a.camera_track) in tindex and int(a.lidar_track) in lidar]
            if pairs_in:
                # every associated track at once: the person axis folded into the joint axis
                ms = [m for _, m in pairs_in]
                kp = cam.people.keypoints_px[ms, lo:hi][:, :, src]          # (n, Fs, J, 3)
                n, fs, nj = kp.shape[:3]
                kpi_all = interpolate_keypoints(
                    t_cam[lo:hi], kp.transpose(1, 0, 2, 3).reshape(fs, n * nj, 3),
                    np.array([t]), graph.reprojection.max_interp_gap_s)[0].reshape(n, nj, 3)
            for (lt, _), kpi in zip(pairs_in, kpi_all if pairs_in else ()):
                if (kpi[:, 2] > 0).any():
                    prev = people.get(lt)
                    people[lt] = kpi if prev is None else np.where(
                        (kpi[:, 2] > prev[:, 2])[:, None], kpi, prev)
            coarse = u.wTc if (u.valid and np.isfinite(u.wTc).all()) else None
            if cid not in stats.camera_join_frame and (people or coarse is not None):
                stats.camera_join_frame[cid] = kk
            obs.append(CameraObs(cid, cam.intrinsics.K, km.main_joint, km.sigma_m, coarse, people,
                                 km.weights))
        return FrameInput(kk, float(t_l[kk]), lidar, tuple(obs))

    lookahead_s = (pcm_params or PcmParams()).timing.max_offset_s
    t_wall = time.perf_counter()
    speed = online.replay_speed
    with OnlineEstimator(graph, online) as est:
        for k in range(K + 1):
            t0 = time.perf_counter()
            if k < K:
                if speed > 0:
                    # live replay: LiDAR frame k arrives at its timestamp (camera frames up
                    # to then with it); latency counts from the arrival, so lagging shows
                    arrive = t_wall + (t_l[k] - t_l[0]) / speed
                    if arrive > t0:
                        time.sleep(arrive - t0)
                    t0 = arrive
                for cam in cams:
                    cid = cam.camera_id
                    tc = cam.people.timestamps_s
                    # a camera frame arrives when it is captured: its own clock may run up
                    # to timing.max_offset_s ahead of the LiDAR's
                    j = int(np.searchsorted(tc, t_l[k] + lookahead_s, side="right"))
                    if j > nxt[cid]:
                        for u in spcm[cid].push_camera(_camera_slice(cam.people, nxt[cid], j)):
                            updates[cid][u.frame_index] = u
                        nxt[cid] = j
                    for u in spcm[cid].push_lidar(_lidar_slice(lp, k)):
                        updates[cid][u.frame_index] = u
            kk = k - 1
            if kk >= 0:
                o = est.step(frame_input(kk))
                collect(o)
                lat[kk] = (time.perf_counter() - t0) * 1e3
                if progress:
                    progress(1)
        outs, flushed = est.finish()
        for o in outs:
            collect(o)
        for tid, byk in flushed.items():
            for kk, e in byk.items():
                if np.isnan(lag[pidx[tid], kk, 0, 0]):
                    lag[pidx[tid], kk] = e
        for cid, tr in est.cameras.items():
            for kk in range(K):
                T = tr.pose(kk)
                if T is not None:
                    cam_lag[ci[cid]][kk] = T
    miss = np.isnan(lag[..., 0, 0]) & ~np.isnan(new[..., 0, 0])
    lag[miss] = new[miss]
    # where each camera's matcher stands at the end of the stream: no hindsight decision
    # over all frames (StreamingPCM.finish: 11.6 s for 4 cameras on a 60 s stream)
    finals = {cid: s.summary() for cid, s in spcm.items()}
    wall = time.perf_counter() - t_wall
    res = OnlineResult(t_l, lp.track_ids, lag, new, cids, tuple(cam_lag), tuple(cam_new),
                       tuple(cam_valid), lat, {"wall_s": wall, "late_camera_frames": stats.late_camera_frames})
    return res, finals, stats
