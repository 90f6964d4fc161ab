"""Fixed-lag online estimation: a streaming estimator with bounded latency and memory.

Design (decoupled, measured against the joint smoother in BENCHMARKS.md): per LiDAR frame,

1. **camera stage**, one per camera: ``camera_stage.py`` (``pnp``, default: a resection
   from the LiDAR people, each person's common LiDAR offset solved with the pose, into a
   per-camera pose + twist fixed-lag smoother) or ``camera_copies.py`` (``copies``: joint
   copies anchored by their LiDAR keypoints inside the camera smoother);
2. **person stage**, ``camera_delay_frames`` later (so the cameras have been smoothed by a
   few newer frames): ``kalman_stage.py`` (``kalman``, default: every person in one
   vectorised fixed-lag Kalman smoother) or ``isam2_people.py`` (``isam2``: one iSAM2
   fixed-lag smoother per person, in worker processes). People are independent given the
   cameras.

Outputs per LiDAR frame: the newest estimate (latency: ``camera_delay_frames``) and the
estimate at the end of the lag (latency: ``camera_delay_frames + lag``), which is the
one to use (the newest is noisier). This module holds the estimator that runs the stages
and the collection of its outputs; the parameters and per-frame inputs are in ``inputs.py``.

All calls to the fixed-lag smoother API go through ``online/adapter.py``.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M
from freecap_graph.core.types import CameraTrajectory, JointEstimates
from freecap_graph.factors import builders as F
from freecap_graph.factors.params import GraphParams
from freecap_graph.online.camera_copies import CopiesCameraSmoother
from freecap_graph.online.camera_stage import CameraSmootherPnP, resect
from freecap_graph.online.inputs import CameraObs, FrameInput, LidarObs, OnlineParams, PersonView
from freecap_graph.online.isam2_people import Isam2PersonStage, person_worker
from freecap_graph.online.kalman import finite0
from freecap_graph.online.kalman_stage import KalmanPersonStage, lidar_split

log = logging.getLogger(__name__)


@dataclass
class StepOutput:
    """What one update produced: estimates (track id -> (24, 3)) at two delays."""

    k: int
    newest_k: int | None
    newest: dict[int, np.ndarray]
    lagged_k: int | None
    lagged: dict[int, np.ndarray]
    cameras_newest: dict[str, np.ndarray]
    cameras_lagged: dict[str, np.ndarray]
    camera_valid: dict[str, bool]
    latency_ms: float


# --- the estimator -------------------------------------------------------------------------

class OnlineEstimator:
    """Streaming estimator. Feed ``FrameInput``s in LiDAR-time order with ``step``; call
    ``close`` (or use as a context manager) to stop the worker processes."""

    def __init__(self, params: GraphParams = GraphParams(), online: OnlineParams = OnlineParams()):
        self.params, self.online = params, online
        self.resect_split = lidar_split(params, online.resect_lidar_common)
        self.cameras: dict[str, CopiesCameraSmoother] = {}
        self.pending: deque[FrameInput] = deque()
        self.lag_frames: int | None = None
        self._pipes = []
        self._procs = []
        self._local = None
        if online.person_backend == "kalman":
            self._local = KalmanPersonStage(params, online)
        elif online.workers > 0:
            ctx = mp.get_context("fork")
            for _ in range(online.workers):
                a, b = ctx.Pipe()
                pr = ctx.Process(target=person_worker, args=(b, params, online), daemon=True)
                pr.start()
                self._pipes.append(a)
                self._procs.append(pr)
        else:
            self._local = Isam2PersonStage(params, online)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        for a in self._pipes:
            try:
                a.send(None)
            except (BrokenPipeError, OSError):
                pass
        for pr in self._procs:
            pr.join(timeout=5)
        self._pipes, self._procs = [], []

    def _camera_index(self, cid: str) -> int:
        if cid not in self.cameras:
            cls = CameraSmootherPnP if self.online.camera_backend == "pnp" else CopiesCameraSmoother
            self.cameras[cid] = cls(len(self.cameras), self.params, self.online.lag_s,
                                    self.online.relinearize_threshold)
        return self.cameras[cid].c

    def _update_camera_pnp(self, frame: FrameInput, cam: CameraObs) -> None:
        p = self.params
        tr = self.cameras[cam.camera_id]
        init = tr.predict(frame.t_s)
        if init is None:
            init = cam.coarse_wTc
        meas = None
        tids = [tid for tid in cam.people if tid in frame.lidar]
        if init is not None and tids:
            # every person the camera sees at once: (n, M, .) stacks
            los = [frame.lidar[tid] for tid in tids]
            kp = np.stack([cam.people[tid] for tid in tids])                 # (n, M, 3)
            J = np.stack([lo.kp for lo in los])                               # (n, 24, 3)
            X = cam.landmarks_many(J)                                         # (n, M, 3)
            conf_l = np.stack([lo.conf for lo in los])[:, cam.smpl_idx]       # (n, M)
            depth = (finite0(X) - init[:3, 3]) @ init[:3, 2]
            ok = (kp[..., 2] >= p.reprojection.min_conf) & np.isfinite(kp[..., 0]) & \
                np.isfinite(X[..., 0]) & (conf_l >= p.lidar.min_conf) & (depth > MIN_DEPTH_M)
            rng = np.linalg.norm(finite0(J[:, 0, :2]), axis=-1)              # (n,)
            npts = np.array([lo.num_points for lo in los], float)
            M = X.shape[1]
            sl = F.lidar_sigma_m(conf_l, np.repeat(rng[:, None], M, 1),
                                 np.repeat(npts[:, None], M, 1), p)
            sp = F.reprojection_sigma_px(kp[..., 2], cam.offset_m, depth, cam.K[0, 0], p)
            # first-order marginalisation of the LiDAR point: sigma_px^2 + (f sigma_m / z)^2,
            # its own part only where each person's common part is estimated in the solve
            rel, common = self.resect_split
            seff = np.sqrt(sp ** 2 + (cam.K[0, 0] * sl * rel / np.maximum(depth, MIN_DEPTH_M)) ** 2)
            meas = resect(init, cam.K, X.reshape(-1, 3), kp[..., :2].reshape(-1, 2),
                          np.where(ok, seff, np.inf).reshape(-1), p.reprojection.huber_k,
                          min_points=p.observability.min_points,
                          group=np.repeat(np.arange(len(tids)), M), common_sigma_m=common)
        tr.update(frame.k, frame.t_s, cam.coarse_wTc, meas, self.online.camera_reset_s)

    def step(self, frame: FrameInput) -> StepOutput:
        """One LiDAR frame: its camera stage, then the person stage of the frame
        ``camera_delay_frames`` before it (= ``step_cameras`` then ``step_people``)."""
        t_start = time.perf_counter()
        self.step_cameras(frame)
        out = self.step_people()
        out.k = frame.k
        out.latency_ms = (time.perf_counter() - t_start) * 1e3
        return out

    def step_cameras(self, frame: FrameInput) -> None:
        """The camera stage of ``frame``; its person stage waits in ``pending``."""
        for cam in frame.cameras:
            self._camera_index(cam.camera_id)
            if self.online.camera_backend == "pnp":
                self._update_camera_pnp(frame, cam)
            else:
                self.cameras[cam.camera_id].update(frame.k, frame.t_s, cam, frame.lidar,
                                                   self.online.camera_reset_s)
        self.pending.append(frame)

    def step_people(self) -> StepOutput:
        """The person stage of the oldest pending frame once ``camera_delay_frames`` newer
        frames have had their camera stage (else an empty output). A live caller can run
        it before it has the next frame's camera inputs (``run_streaming`` does, while
        the matchers work on them): the same operations in the same order as ``step``."""
        t_start = time.perf_counter()
        k = self.pending[-1].k if self.pending else -1
        out = StepOutput(k, None, {}, None, {}, {}, {}, {}, 0.0)
        if len(self.pending) > self.online.camera_delay_frames:
            fd = self.pending.popleft()
            if self.lag_frames is None:
                self.lag_frames = 0
            self._person_step(fd, out)
        out.latency_ms = (time.perf_counter() - t_start) * 1e3
        return out

    def _cams_for(self, fd: FrameInput
                  ) -> tuple[dict[int, list[PersonView]], dict[str, np.ndarray], dict[str, bool]]:
        cams: dict[int, list[PersonView]] = {}
        poses, valid = {}, {}
        for cam in fd.cameras:
            tr = self.cameras[cam.camera_id]
            wTc = tr.pose(fd.k)
            ok = wTc is not None and tr.observable(fd.k, self.params.observability.min_points)
            valid[cam.camera_id] = bool(ok)
            if wTc is None:
                continue
            poses[cam.camera_id] = wTc
            if not ok:
                continue
            tids = [tid for tid in cam.people if tid in fd.lidar]
            if not tids:
                continue
            # landmark offsets from their main joints, from this frame's LiDAR keypoints
            J = np.stack([fd.lidar[tid].kp for tid in tids])
            D = cam.landmarks_many(J) - J[:, cam.smpl_idx]
            for tid, d in zip(tids, D):
                cams.setdefault(tid, []).append(PersonView(wTc, cam.K, cam.smpl_idx, cam.offset_m,
                                                           cam.people[tid], d))
        return cams, poses, valid

    def _person_step(self, fd: FrameInput, out: StepOutput) -> None:
        cams, poses, valid = self._cams_for(fd)
        lag_k = self._lag_k(fd)
        if self._local is not None:
            newest, lagged = self._local.step(fd.k, fd.t_s, lag_k, fd.lidar, cams)
        else:
            n = len(self._pipes)
            for w, pipe in enumerate(self._pipes):
                lid = {tid: lo for tid, lo in fd.lidar.items() if tid % n == w}
                pipe.send(("step", fd.k, fd.t_s, lag_k, lid,
                           {tid: c for tid, c in cams.items() if tid in lid}))
            newest, lagged = {}, {}
            for pipe in self._pipes:
                a, b = pipe.recv()
                newest.update(a)
                lagged.update(b)
        out.newest_k, out.newest = fd.k, newest
        out.lagged_k, out.lagged = lag_k, lagged
        out.cameras_newest = poses
        out.camera_valid = valid
        out.cameras_lagged = {cid: p for cid, tr in self.cameras.items()
                              if lag_k >= 0 and (p := tr.pose(lag_k)) is not None}

    def _lag_k(self, fd: FrameInput) -> int:
        # lag in frames from the LiDAR rate seen so far (states are LiDAR frames)
        if not hasattr(self, "_t0"):
            self._t0 = (fd.k, fd.t_s)
        k0, t0 = self._t0
        if fd.k > k0 and fd.t_s > t0:
            dt = (fd.t_s - t0) / (fd.k - k0)
            self._dt = dt
        dt = getattr(self, "_dt", 1.0 / self.online.rate_hz)
        return fd.k - int(round(self.online.lag_s / dt))

    def finish(self) -> tuple[list[StepOutput], dict[int, dict[int, np.ndarray]]]:
        """Process the frames still delayed, then return their outputs and the final
        estimates of every state left in a window (track id -> {k: (24, 3)})."""
        outs = []
        while self.pending:
            fd = self.pending.popleft()
            o = StepOutput(fd.k, None, {}, None, {}, {}, {}, {}, 0.0)
            t0 = time.perf_counter()
            self._person_step(fd, o)
            o.latency_ms = (time.perf_counter() - t0) * 1e3
            outs.append(o)
        if self._local is not None:
            return outs, self._local.flush()
        flushed: dict[int, dict[int, np.ndarray]] = {}
        for pipe in self._pipes:
            pipe.send(("flush",))
        for pipe in self._pipes:
            flushed.update(pipe.recv())
        return outs, flushed


def frames_from_problem(problem) -> list[FrameInput]:
    """Replay a ``GraphProblem`` (the offline inputs) as a stream of ``FrameInput``s, using
    each camera's initial (PCM) pose as its coarse pose. Used to compare online with
    offline on identical inputs."""
    out = []
    for k in range(problem.num_states):
        lidar = {}
        for p, tid in enumerate(problem.track_ids):
            kp = problem.lidar_kp[p, k]
            if np.isfinite(kp[:, 0]).any() and problem.lidar_conf[p, k].max() > 0:
                lidar[int(tid)] = LidarObs(kp, problem.lidar_conf[p, k], int(problem.num_points[p, k]))
        cams = []
        for cam in problem.cameras:
            if not cam.active[k]:
                continue
            people = {int(tid): cam.kp_px[p, k] for p, tid in enumerate(problem.track_ids)
                      if (cam.kp_px[p, k, :, 2] > 0).any()}
            cams.append(CameraObs(cam.camera_id, cam.K, cam.smpl_idx, cam.offset_m,
                                  cam.init_wTc[k] if cam.init_valid[k] else None, people,
                                  cam.weights))
        out.append(FrameInput(k, float(problem.timestamps_s[k]), lidar, tuple(cams)))
    return out


@dataclass(frozen=True)
class OnlineResult:
    """Streamed estimates gathered into offline-shaped arrays on the LiDAR grid.

    Attributes:
        joints: (P, K, 24, 3) estimates at the end of the lag (NaN where none).
        joints_newest: (P, K, 24, 3) newest-frame estimates (delay camera_delay_frames).
        camera_ids: camera names, aligned with ``cameras`` / ``cameras_newest``.
        cameras / cameras_newest: per camera, (K, 4, 4) lag-end / newest poses and (K,)
            valid (the same in both).
        latency_ms: (K,) update time per LiDAR frame.
    """

    joints: JointEstimates
    joints_newest: JointEstimates
    camera_ids: tuple[str, ...]
    cameras: tuple[CameraTrajectory, ...]
    cameras_newest: tuple[CameraTrajectory, ...]
    latency_ms: np.ndarray
    stats: dict = field(default_factory=dict)


class OutputCollector:
    """Gathers an ``OnlineEstimator``'s ``StepOutput``s into offline-shaped arrays (the
    ``OnlineResult`` fields), for ``run_online`` and ``pipeline.streaming.run_streaming``.

    Args:
        K: LiDAR frames; track_ids: (P,) LiDAR tracks; camera_ids: the cameras.
    """

    def __init__(self, K: int, track_ids: np.ndarray, camera_ids: tuple[str, ...]):
        P = len(track_ids)
        self.K = K
        self.pidx = {int(t): p for p, t in enumerate(track_ids)}
        self.cidx = {c: i for i, c in enumerate(camera_ids)}
        self.lag = np.full((P, K, 24, 3), np.nan)
        self.new = np.full((P, K, 24, 3), np.nan)
        self.cam_lag = [np.tile(np.eye(4), (K, 1, 1)) for _ in camera_ids]
        self.cam_new = [np.tile(np.eye(4), (K, 1, 1)) for _ in camera_ids]
        self.cam_valid = [np.zeros(K, bool) for _ in camera_ids]
        self.cam_has_lag = [np.zeros(K, bool) for _ in camera_ids]

    def collect(self, o: StepOutput) -> None:
        if o.newest_k is not None:
            for tid, e in o.newest.items():
                self.new[self.pidx[tid], o.newest_k] = e
            for cid, T in o.cameras_newest.items():
                self.cam_new[self.cidx[cid]][o.newest_k] = T
                self.cam_lag[self.cidx[cid]][o.newest_k] = T  # until a smoothed one arrives
            for cid, v in o.camera_valid.items():
                self.cam_valid[self.cidx[cid]][o.newest_k] = v
        if o.lagged_k is not None and o.lagged_k >= 0:
            for tid, e in o.lagged.items():
                self.lag[self.pidx[tid], o.lagged_k] = e
            for cid, T in o.cameras_lagged.items():
                self.cam_lag[self.cidx[cid]][o.lagged_k] = T
                self.cam_has_lag[self.cidx[cid]][o.lagged_k] = True

    def finish(self, est: OnlineEstimator, keep_lagged_cameras: bool) -> None:
        """Run ``est.finish`` and take what it gives: the delayed frames, the states still in
        a window (where no lag-end estimate arrived), and the camera poses still in the
        smoothers (``keep_lagged_cameras``: only where no lag-end pose arrived); then the
        newest estimate where a lag-end one is missing."""
        outs, flushed = est.finish()
        for o in outs:
            self.collect(o)
        for tid, byk in flushed.items():
            for k, e in byk.items():
                if np.isnan(self.lag[self.pidx[tid], k, 0, 0]):
                    self.lag[self.pidx[tid], k] = e
        for cid, tr in est.cameras.items():
            c = self.cidx[cid]
            for k in range(self.K):
                if not (keep_lagged_cameras and self.cam_has_lag[c][k]):
                    T = tr.pose(k)
                    if T is not None:
                        self.cam_lag[c][k] = T
        miss = np.isnan(self.lag[..., 0, 0]) & ~np.isnan(self.new[..., 0, 0])
        self.lag[miss] = self.new[miss]

    def result(self, timestamps_s: np.ndarray, track_ids: np.ndarray,
               camera_ids: tuple[str, ...], latency_ms: np.ndarray, stats: dict) -> OnlineResult:
        def trajs(poses: list[np.ndarray]) -> tuple[CameraTrajectory, ...]:
            return tuple(CameraTrajectory(timestamps_s, T, v)
                         for T, v in zip(poses, self.cam_valid))

        return OnlineResult(JointEstimates(timestamps_s, track_ids, self.lag),
                            JointEstimates(timestamps_s, track_ids, self.new), tuple(camera_ids),
                            trajs(self.cam_lag), trajs(self.cam_new), latency_ms, stats)


def run_online(frames: list[FrameInput], timestamps_s: np.ndarray, track_ids: np.ndarray,
               camera_ids: tuple[str, ...], params: GraphParams = GraphParams(),
               online: OnlineParams = OnlineParams(), progress=None) -> OnlineResult:
    """Stream ``frames`` through an ``OnlineEstimator`` and collect the outputs."""
    K = len(timestamps_s)
    out = OutputCollector(K, track_ids, camera_ids)
    lat = np.zeros(K)
    t0 = time.perf_counter()
    with OnlineEstimator(params, online) as est:
        for f in frames:
            o = est.step(f)
            lat[f.k] = o.latency_ms
            out.collect(o)
            if progress is not None:
                progress(1)
        out.finish(est, keep_lagged_cameras=True)
    return out.result(timestamps_s, track_ids, camera_ids, lat,
                      {"wall_s": time.perf_counter() - t0})
