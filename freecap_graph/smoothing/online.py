"""Fixed-lag online estimation: a streaming estimator with bounded latency and memory.

Design (decoupled, measured against the joint smoother in BENCHMARKS.md):

1. **Camera stage**, one fixed-lag smoother per camera: pose + twist states with the
   constant-velocity prior, the PCM pose as a weak prior, and *joint copies* of the
   people it sees, anchored by their LiDAR keypoints and marginalised with the window.
   A camera couples only its own copies, so the marginal stays small.
2. **Person stage**, one fixed-lag smoother per person: LiDAR priors, constant-velocity
   and bone-length factors, and the camera keypoints as ``TriangulationFactorCal3_S2``
   against the camera stage's estimate taken ``camera_delay_frames`` later (so the
   camera has been smoothed by a few newer frames). People are independent given the
   cameras, so the person stage runs in worker processes (``workers``).

Outputs per LiDAR frame: the newest estimate (latency: ``camera_delay_frames``) and the
estimate at the end of the lag (latency: ``camera_delay_frames + lag``), which is the
one to use (the newest is much noisier).

All calls to the fixed-lag smoother API go through ``smoothing/adapter.py``.
"""

from __future__ import annotations

import logging
import math
import multiprocessing as mp
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import gtsam
import numpy as np

from freecap_graph.core.skeleton import SMPL24
from freecap_graph.graph import factors as F
from freecap_graph.graph import keys
from freecap_graph.graph.params import GraphParams
from freecap_graph.smoothing.adapter import FixedLagSmoother
from freecap_graph.smoothing.camera_stage import CameraSmootherPnP, resect
from freecap_graph.smoothing.kalman import KalmanBank, KalmanParams

log = logging.getLogger(__name__)

_BONES = SMPL24.bones


def _nanmedian0(D: np.ndarray) -> np.ndarray:
    """``np.nanmedian(D, axis=0)`` for a 2-D array (NaN for an all-NaN column), by sorting
    (NaNs sort last): numpy's goes through masked arrays, ~1 ms on a (50, 23) history."""
    S = np.sort(D, axis=0)
    n = np.isfinite(D).sum(0)
    lo = np.take_along_axis(S, np.maximum((n - 1) // 2, 0)[None], 0)[0]
    hi = np.take_along_axis(S, np.maximum(n // 2, 0)[None], 0)[0]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


def _finite0(x: np.ndarray) -> np.ndarray:
    """``x`` with NaN (and inf) as 0 (``np.nan_to_num`` without its large-value fill, and
    several times faster on the small arrays of one frame)."""
    return np.where(np.isfinite(x), x, 0.0)


@dataclass(frozen=True)
class OnlineParams:
    """Parameters of the online estimator.

    Attributes:
        lag_s: smoother window length.
        camera_delay_frames: the person stage uses camera poses smoothed over this many
            newer frames (adds this many frames of latency to every output).
        relinearize_threshold: iSAM2 relinearisation threshold.
        workers: processes for the person stage (0: in the calling process).
        bone_history: LiDAR frames per person used for the running median bone lengths.
        camera_reset_s: a camera unseen for longer than this restarts its chain.
        camera_backend: ``pnp`` (resection measurement + pose smoother, default) or
            ``copies`` (joint copies anchored by LiDAR priors inside the camera smoother).
        person_backend: ``kalman`` (vectorised fixed-lag Kalman smoother, default) or
            ``isam2`` (one iSAM2 fixed-lag smoother per person, with bone lengths, in
            ``workers`` processes).
        matcher_processes: ``pipeline.streaming.run_streaming`` runs the cameras' streaming
            matchers in this many forked processes beside the estimator (cameras dealt out
            in turn; at most one per camera), so matching overlaps estimation and uses the
            other core; 0: all in the calling process. Same output either way.
        lidar_common: the Kalman person stage models the LiDAR error as common to the
            person (a bias per person, AR(1) with ``lidar_common_corr_time_s``) plus a
            relative part per joint, split as the offline graph's absolute prior and bone
            vectors split it (``KalmanParams.lidar_common_sigma_m``); False: independent
            per joint.
        resect_lidar_common: the camera stage's resection (``pnp``) estimates each
            person's common LiDAR offset with the pose (same split) and gives the pose
            covariance with those offsets marginalised; False: every LiDAR keypoint's
            error independent (the covariance of a pose from a few people is then several
            times too small).
        rate_hz: LiDAR rate (sets the lag in frames).
        replay_speed: a recorded session streamed by ``pipeline.streaming.run_streaming``
            is fed at this multiple of real time (1.0: as a live capture, each LiDAR frame
            arrives at its timestamp, and latency counts from its arrival, waiting
            included); 0: as fast as possible (latency is then each frame's compute time).
    """

    lag_s: float = 1.0
    camera_delay_frames: int = 2
    relinearize_threshold: float = 0.01
    workers: int = 2
    bone_history: int = 50
    camera_reset_s: float = 0.5
    camera_backend: Literal["pnp", "copies"] = "pnp"
    person_backend: Literal["kalman", "isam2"] = "kalman"
    matcher_processes: int = 2
    lidar_common: bool = True
    lidar_common_corr_time_s: float = 1.0
    resect_lidar_common: bool = True
    rate_hz: float = 10.0
    replay_speed: float = 0.0

    def __post_init__(self) -> None:
        if self.matcher_processes < 0:
            raise ValueError(f"matcher_processes: must be >= 0, got {self.matcher_processes}")
        if not self.replay_speed >= 0:
            raise ValueError(f"replay_speed: must be >= 0, got {self.replay_speed}")


@dataclass(frozen=True)
class LidarObs:
    """One person's LiDAR keypoints at one frame: kp (24, 3) m, conf (24,), num_points."""

    kp: np.ndarray
    conf: np.ndarray
    num_points: int


@dataclass(frozen=True)
class CameraObs:
    """One camera at one LiDAR frame.

    Attributes:
        camera_id: name.
        K: (3, 3) intrinsics.
        smpl_idx: (M,) main SMPL joint of each keypoint; offset_m: (M,) residual sigma (m)
            of the keypoint-to-joints relation; weights: (M, 24) its affine weights
            (``body/keypoints.py``).
        coarse_wTc: (4, 4) PCM pose at this time, or None when PCM has none.
        people: LiDAR track id -> (M, 3) keypoints (x, y, conf) interpolated to the frame.
    """

    camera_id: str
    K: np.ndarray
    smpl_idx: np.ndarray
    offset_m: np.ndarray
    coarse_wTc: np.ndarray | None
    people: dict[int, np.ndarray]
    weights: np.ndarray | None = None

    def landmarks(self, joints: np.ndarray) -> np.ndarray:
        """(24, 3) joints -> (M, 3) keypoint positions."""
        if self.weights is None:
            return joints[self.smpl_idx]
        return self.weights @ joints

    def landmarks_many(self, joints: np.ndarray) -> np.ndarray:
        """(n, 24, 3) joints -> (n, M, 3) keypoint positions."""
        if self.weights is None:
            return joints[:, self.smpl_idx]
        return self.weights @ joints


@dataclass(frozen=True)
class FrameInput:
    """Everything known about LiDAR frame ``k`` (time ``t_s``)."""

    k: int
    t_s: float
    lidar: dict[int, LidarObs]
    cameras: tuple[CameraObs, ...]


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


# --- camera stage --------------------------------------------------------------------------

class _CameraTrack:
    def __init__(self, c: int, params: GraphParams, lag_s: float, relin: float):
        self.c = c
        self.params = params
        self.sm = FixedLagSmoother(lag_s, relin)
        self.last_k: int | None = None
        self.last_t: float | None = None
        self.obs_count: dict[int, int] = {}
        self.lag_s = lag_s
        self.relin = relin

    def _reset(self):
        self.sm = FixedLagSmoother(self.lag_s, self.relin)
        self.last_k = self.last_t = None

    def update(self, k: int, t: float, cam: CameraObs, lidar: dict[int, LidarObs],
               reset_s: float) -> None:
        p = self.params
        if self.last_t is not None and (t - self.last_t > reset_s
                                        or not self.sm.contains(keys.camera_key(self.c, self.last_k))):
            self._reset()
        xk, wk = keys.camera_key(self.c, k), keys.camera_velocity_key(self.c, k)
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        if self.last_k is None:
            if cam.coarse_wTc is None:
                return  # cannot start a chain without any pose
            init = cam.coarse_wTc
            values.insert(wk, np.zeros(6))
            graph.add(gtsam.PriorFactorVector(wk, np.zeros(6), gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
        else:
            prev = self.sm.pose(keys.camera_key(self.c, self.last_k))
            xi = np.asarray(self.sm._values().atVector(keys.camera_velocity_key(self.c, self.last_k)))
            init = (gtsam.Pose3(prev).retract(xi * (t - self.last_t))).matrix()
            values.insert(wk, xi)
            cs = p.camera_smoothness
            q = np.array([math.radians(cs.sigma_accel_rot_deg_per_s2) ** 2] * 3
                         + [cs.sigma_accel_trans_mps2 ** 2] * 3)
            graph.add(gtsam.WnoaMotionFactorPose3(
                gtsam.StateData(keys.camera_key(self.c, self.last_k),
                                keys.camera_velocity_key(self.c, self.last_k), self.last_t),
                gtsam.StateData(xk, wk, t), q))
        values.insert(xk, gtsam.Pose3(init))
        stamps[xk] = stamps[wk] = t
        if cam.coarse_wTc is not None:
            graph.add(gtsam.PriorFactorPose3(xk, gtsam.Pose3(cam.coarse_wTc), F.camera_prior_noise(p)))
        noise = F.NoiseCache(p.reprojection.huber_k)
        cal = gtsam.Cal3_S2(cam.K[0, 0], cam.K[1, 1], cam.K[0, 1], cam.K[0, 2], cam.K[1, 2])
        n = 0
        R, tt = init[:3, :3], init[:3, 3]
        for tid, kp in cam.people.items():
            lo = lidar.get(tid)
            if lo is None:
                continue
            X = cam.landmarks(lo.kp)
            conf_l = lo.conf[cam.smpl_idx]
            depth = (X - tt) @ R[:, 2]
            ok = (kp[:, 2] >= p.reprojection.min_conf) & np.isfinite(kp[:, 0]) & \
                np.isfinite(X[:, 0]) & (conf_l >= p.lidar.min_conf) & (depth > 0.3)
            if not ok.any():
                continue
            sig_l = F.lidar_sigma_m(conf_l, np.full(len(X), np.linalg.norm(X[0, :2])),
                                    np.full(len(X), lo.num_points), p)
            sig_px = F.reprojection_sigma_px(kp[:, 2], cam.offset_m, depth, cam.K[0, 0], p)
            for m in np.flatnonzero(ok):
                lk = keys.landmark_key(tid % 65536, int(m), k)
                values.insert(lk, X[m])
                stamps[lk] = t
                graph.add(gtsam.PriorFactorPoint3(lk, X[m], noise.iso(3, float(sig_l[m]))))
                graph.add(gtsam.GenericProjectionFactorCal3_S2(
                    kp[m, :2], noise.robust_px(float(sig_px[m])), xk, lk, cal))
                n += 1
        self.sm.update(graph, values, stamps)
        self.obs_count[k] = n
        for old in [kk for kk in self.obs_count if kk < k - 100]:
            del self.obs_count[old]
        self.last_k, self.last_t = k, t

    def pose(self, k: int) -> np.ndarray | None:
        return self.sm.pose(keys.camera_key(self.c, k)) if k >= 0 else None

    def observable(self, k: int, min_points: int) -> bool:
        return sum(self.obs_count.get(kk, 0) for kk in (k - 1, k, k + 1)) >= min_points


# --- person stage --------------------------------------------------------------------------

class _PersonTrack:
    def __init__(self, slot: int, params: GraphParams, online: OnlineParams):
        self.slot = slot
        self.params = params
        self.sm = FixedLagSmoother(online.lag_s, online.relinearize_threshold)
        self.states: deque[tuple[int, float]] = deque()
        self.bone_hist: deque[np.ndarray] = deque(maxlen=online.bone_history)
        self.noise = F.NoiseCache(params.reprojection.huber_k)
        self.lag_s = online.lag_s

    def update(self, k: int, t: float, lo: LidarObs,
               cams: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> None:
        p = self.params
        s = self.slot
        # drop states that the smoother marginalised
        while self.states and not self.sm.contains(keys.joint_key(s, 0, self.states[0][0])):
            self.states.popleft()
        if self.states and t - self.states[-1][1] > self.lag_s:
            self.sm = FixedLagSmoother(self.lag_s, self.sm._thresh)
            self.states.clear()
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        kp = np.where(np.isfinite(lo.kp), lo.kp, np.nan)
        if not np.isfinite(kp).all():
            fill = np.nanmean(kp, axis=0) if np.isfinite(kp).any() else np.zeros(3)
            if self.states:
                prev = self.sm.point(keys.joint_key(s, 0, self.states[-1][0]))
                fill = prev if prev is not None else fill
            kp0 = np.where(np.isfinite(kp), kp, fill)
        else:
            kp0 = kp
        jitter = 1e-3 * np.sin(np.arange(72, dtype=float) + k).reshape(24, 3)
        for j in range(24):
            lk = keys.joint_key(s, j, k)
            values.insert(lk, kp0[j] + jitter[j])
            stamps[lk] = t
        rng = float(np.linalg.norm(np.nan_to_num(kp0[0, :2])))
        sig = F.lidar_sigma_m(lo.conf, np.full(24, rng), np.full(24, lo.num_points), p)
        sig = np.where(np.isfinite(kp[:, 0]), sig, np.inf)
        F.add_lidar_priors(graph, s, np.array([k]), kp[None], sig[None], self.noise)
        d = np.linalg.norm(kp[[b for _, b in _BONES]] - kp[[a for a, _ in _BONES]], axis=-1)
        okb = (lo.conf[[a for a, _ in _BONES]] > 0.3) & (lo.conf[[b for _, b in _BONES]] > 0.3)
        self.bone_hist.append(np.where(okb, d, np.nan))
        if len(self.states) >= 2:
            (k0, t0), (k1, t1) = self.states[-2], self.states[-1]
            sig_acc = p.joint_smoothness.sigma_per_joint()
            for j in range(24):
                graph.add(F.constant_velocity_factor(keys.joint_key(s, j, k0), keys.joint_key(s, j, k1),
                                                     keys.joint_key(s, j, k), (t0, t1, t),
                                                     float(sig_acc[j])))
        if p.bones.enabled and len(self.bone_hist) >= 3:
            with np.errstate(all="ignore"):
                lengths = np.nanmedian(np.stack(self.bone_hist), axis=0)
            F.add_bone_lengths(graph, s, np.array([k]), lengths, _BONES, p.bones.sigma_m, self.noise)
        for wTc, K, smpl_idx, offset_m, kpc, d in cams:
            cam = gtsam.PinholeCameraCal3_S2(gtsam.Pose3(wTc), gtsam.Cal3_S2(
                K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]))
            depth = (kp0[smpl_idx] - wTc[:3, 3]) @ wTc[:3, 2]
            # a triangulation factor measures the joint itself: the landmark's offset from
            # it inflates the sigma, and face points (offset > 5 cm) are left out
            dn = np.linalg.norm(np.nan_to_num(d), axis=-1)
            ok = (kpc[:, 2] >= p.reprojection.min_conf) & np.isfinite(kpc[:, 0]) & (depth > 0.3) & (dn < 0.05)
            sp = F.reprojection_sigma_px(kpc[:, 2], np.hypot(offset_m, dn), depth, K[0, 0], p)
            for m in np.flatnonzero(ok):
                graph.add(gtsam.TriangulationFactorCal3_S2(
                    cam, kpc[m, :2], self.noise.robust_px(float(sp[m])),
                    keys.joint_key(s, int(smpl_idx[m]), k)))
        self.sm.update(graph, values, stamps)
        self.states.append((k, t))

    def estimate(self, k: int) -> np.ndarray | None:
        vals = [self.sm.point(keys.joint_key(self.slot, j, k)) for j in range(24)]
        if any(v is None for v in vals):
            return None
        return np.stack(vals)

    def window(self) -> list[int]:
        return [k for k, _ in self.states if self.sm.contains(keys.joint_key(self.slot, 0, k))]


class _PersonStage:
    """All person smoothers of one process."""

    def __init__(self, params: GraphParams, online: OnlineParams):
        self.params, self.online = params, online
        self.tracks: dict[int, _PersonTrack] = {}
        self.last_seen: dict[int, float] = {}

    def step(self, k: int, t: float, lag_k: int, lidar: dict[int, LidarObs],
             cams: dict[int, list]) -> tuple[dict, dict]:
        newest, lagged = {}, {}
        for tid, lo in lidar.items():
            tr = self.tracks.get(tid)
            if tr is None:
                tr = self.tracks[tid] = _PersonTrack(tid % 65536, self.params, self.online)
            lagged_est = tr.estimate(lag_k) if lag_k >= 0 else None
            tr.update(k, t, lo, cams.get(tid, []))
            self.last_seen[tid] = t
            e = tr.estimate(k)
            if e is not None:
                newest[tid] = e
            # the state at lag_k is final once it leaves the window
            e_lag = tr.estimate(lag_k) if lag_k >= 0 else None
            if e_lag is None and lagged_est is not None:
                e_lag = lagged_est
            if e_lag is not None:
                lagged[tid] = e_lag
        for tid in [x for x, ts in self.last_seen.items() if t - ts > 2 * self.online.lag_s]:
            self.tracks.pop(tid, None)
            self.last_seen.pop(tid, None)
        return newest, lagged

    def flush(self) -> dict[int, dict[int, np.ndarray]]:
        """Final estimates of every state still in a window: track id -> {k: (24, 3)}."""
        out: dict[int, dict[int, np.ndarray]] = {}
        for tid, tr in self.tracks.items():
            for k in tr.window():
                e = tr.estimate(k)
                if e is not None:
                    out.setdefault(tid, {})[k] = e
        return out


def lidar_split(params: GraphParams, common: bool) -> tuple[float, float]:
    """The LiDAR error split as the offline graph splits it (its absolute prior and bone
    vectors): the fraction of a joint's sigma that is its own (the bone vectors' sigma is
    that of a difference of two joints) and the per-axis sigma (m) of the part common to
    the person; (1, 0) when ``common`` is off or the graph has no bone vectors."""
    lid = params.lidar
    if not common or lid.bone_vector_sigma_m <= 0:
        return 1.0, 0.0
    rel = min(1.0, lid.bone_vector_sigma_m / math.sqrt(2.0) / lid.sigma_m)
    return rel, lid.sigma_m * math.sqrt(1.0 - rel ** 2)


class _KalmanStage:
    """All people in one vectorised ``KalmanBank``; same interface as ``_PersonStage``."""

    BONE_REFRESH_FRAMES = 5

    def __init__(self, params: GraphParams, online: OnlineParams):
        self.params, self.online = params, online
        # the graph's sigma is that of a 3-state second difference / dt^2; under white-noise
        # acceleration of density q its variance is (2 / 3) q / dt: convert to the density
        dt = 1.0 / online.rate_hz
        density = params.joint_smoothness.sigma_per_joint() * np.sqrt(1.5 * dt)
        # the LiDAR error split as the offline graph splits it: relative (the bone
        # vectors' sigma is that of a difference of two joints) and common to the person
        self.rel_frac, common = lidar_split(params, online.lidar_common)
        kp = KalmanParams(sigma_accel_mps2=tuple(density.tolist()),
                          huber_k=params.reprojection.huber_k, max_gap_s=online.lag_s,
                          bone_sigma_m=params.bones.sigma_m, lidar_common_sigma_m=common,
                          lidar_common_corr_time_s=online.lidar_common_corr_time_s)
        self.bank = KalmanBank(kp, max(1, int(round(online.lag_s * online.rate_hz))))
        self.bone_hist: dict[int, deque] = {}
        self.bone_cache: dict[int, np.ndarray] = {}
        self.bone_count: dict[int, int] = {}

    def step(self, k, t, lag_k, lidar, cams):
        p = self.params
        lid_in, cam_in = {}, {}
        for tid, lo in lidar.items():
            kp0 = _finite0(lo.kp)
            rng = float(np.linalg.norm(kp0[0, :2]))
            sig = F.lidar_sigma_m(lo.conf, np.full(24, rng), np.full(24, lo.num_points), p)
            lid_in[tid] = (lo.kp, np.where(np.isfinite(lo.kp[:, 0]), sig * self.rel_frac, np.inf))
            lst = []
            for wTc, K, smpl_idx, offset_m, kpc, d in cams.get(tid, []):
                d0 = _finite0(d)
                X = kp0[smpl_idx] + d0
                depth = (X - wTc[:3, 3]) @ wTc[:3, 2]
                ok = (kpc[:, 2] >= p.reprojection.min_conf) & np.isfinite(kpc[:, 0]) & \
                    (depth > 0.3) & np.isfinite(d[:, 0])
                sp = F.reprojection_sigma_px(kpc[:, 2], offset_m, depth, K[0, 0], p)
                lst.append((wTc, K, smpl_idx, kpc[:, :2], np.where(ok, sp, np.inf), d0))
            cam_in[tid] = lst
        lengths = self._bone_lengths(lidar) if p.bones.enabled else None
        self.bank.step(k, t, lid_in, cam_in, lengths, _BONES)
        newest = {tid: x for tid, x in self.bank.newest().items() if tid in lidar}
        lagged = {}
        if lag_k >= 0:
            for kk, d in self.bank.smoothed():
                if kk == lag_k:
                    lagged = d
                    break
        return newest, lagged

    def _bone_lengths(self, lidar: dict[int, LidarObs]) -> dict[int, np.ndarray]:
        """Running bias-corrected bone lengths (see graph.problem.bone_lengths_m)."""
        a = np.array([b[0] for b in _BONES])
        c = np.array([b[1] for b in _BONES])
        out = {}
        for tid, lo in lidar.items():
            h = self.bone_hist.setdefault(tid, deque(maxlen=self.online.bone_history))
            d = np.linalg.norm(lo.kp[c] - lo.kp[a], axis=-1)
            ok = (lo.conf[a] > 0.3) & (lo.conf[c] > 0.3) & np.isfinite(d)
            h.append(np.where(ok, d, np.nan))
            n_seen = self.bone_count[tid] = self.bone_count.get(tid, 0) + 1
            if len(h) < 10:
                continue
            # lengths move slowly: refresh the running estimate every few frames
            if tid in self.bone_cache and n_seen % self.BONE_REFRESH_FRAMES:
                out[tid] = self.bone_cache[tid]
                continue
            D = np.stack(h)
            with np.errstate(all="ignore"):
                import warnings
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    med = _nanmedian0(D)
                    n = np.isfinite(D).sum(0)
                    mean = np.where(n > 0, np.where(np.isfinite(D), D, 0.0).sum(0) / np.maximum(n, 1), np.nan)
                    mean2 = np.where(n > 0, np.where(np.isfinite(D), D * D, 0.0).sum(0) / np.maximum(n, 1), np.nan)
                    # nanmean(D^2) - 3 nanvar(D), nanvar = mean of squares minus squared mean
                    L2 = mean2 - 3 * (mean2 - mean * mean)
            out[tid] = self.bone_cache[tid] = np.sqrt(np.maximum(L2, (0.5 * med) ** 2))
        for tid in [t for t in self.bone_hist if t not in self.bank.slot_of and t not in lidar]:
            del self.bone_hist[tid]
            self.bone_cache.pop(tid, None)
            self.bone_count.pop(tid, None)
        return out

    def flush(self):
        out: dict[int, dict[int, np.ndarray]] = {}
        for kk, d in self.bank.smoothed():
            for tid, x in d.items():
                out.setdefault(tid, {})[kk] = x
        return out


def _worker(conn, params: GraphParams, online: OnlineParams) -> None:
    stage = _PersonStage(params, online)
    while True:
        msg = conn.recv()
        if msg is None:
            conn.close()
            return
        if msg[0] == "flush":
            conn.send(stage.flush())
            continue
        _, k, t, lag_k, lidar, cams = msg
        conn.send(stage.step(k, t, lag_k, lidar, cams))


# --- the estimator -------------------------------------------------------------------------

class OnlineEstimator:
    """Streaming estimator. Feed ``FrameInput``s in LiDAR-time order with ``step``; call
    ``close`` (or use as a context manager) to stop the worker processes."""

    def __init__(self, params: GraphParams = GraphParams(), online: OnlineParams = OnlineParams()):
        self.params, self.online = params, online
        self.resect_split = lidar_split(params, online.resect_lidar_common)
        self.cameras: dict[str, _CameraTrack] = {}
        self.pending: deque[FrameInput] = deque()
        self.lag_frames: int | None = None
        self._pipes = []
        self._procs = []
        self._local = None
        if online.person_backend == "kalman":
            self._local = _KalmanStage(params, online)
        elif online.workers > 0:
            ctx = mp.get_context("fork")
            for _ in range(online.workers):
                a, b = ctx.Pipe()
                pr = ctx.Process(target=_worker, args=(b, params, online), daemon=True)
                pr.start()
                self._pipes.append(a)
                self._procs.append(pr)
        else:
            self._local = _PersonStage(params, online)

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
            cls = CameraSmootherPnP if self.online.camera_backend == "pnp" else _CameraTrack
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
            depth = (_finite0(X) - init[:3, 3]) @ init[:3, 2]
            ok = (kp[..., 2] >= p.reprojection.min_conf) & np.isfinite(kp[..., 0]) & \
                np.isfinite(X[..., 0]) & (conf_l >= p.lidar.min_conf) & (depth > 0.3)
            rng = np.linalg.norm(_finite0(J[:, 0, :2]), axis=-1)              # (n,)
            npts = np.array([lo.num_points for lo in los], float)
            M = X.shape[1]
            sl = F.lidar_sigma_m(conf_l, np.repeat(rng[:, None], M, 1),
                                 np.repeat(npts[:, None], M, 1), p)
            sp = F.reprojection_sigma_px(kp[..., 2], cam.offset_m, depth, cam.K[0, 0], p)
            # first-order marginalisation of the LiDAR point: sigma_px^2 + (f sigma_m / z)^2,
            # its own part only where each person's common part is estimated in the solve
            rel, common = self.resect_split
            seff = np.sqrt(sp ** 2 + (cam.K[0, 0] * sl * rel / np.maximum(depth, 0.3)) ** 2)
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

    def _cams_for(self, fd: FrameInput) -> tuple[dict[int, list], dict[str, np.ndarray], dict[str, bool]]:
        cams: dict[int, list] = {}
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
                cams.setdefault(tid, []).append((wTc, cam.K, cam.smpl_idx, cam.offset_m,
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
    """Streamed estimates gathered into offline-shaped arrays.

    Attributes:
        joints_w: (P, K, 24, 3) estimates at the end of the lag (NaN where none).
        joints_newest_w: (P, K, 24, 3) newest-frame estimates (delay camera_delay_frames).
        camera_wTc / camera_newest_wTc: per camera (K, 4, 4); camera_valid: per camera (K,).
        latency_ms: (K,) update time per LiDAR frame.
    """

    timestamps_s: np.ndarray
    track_ids: np.ndarray
    joints_w: np.ndarray
    joints_newest_w: np.ndarray
    camera_ids: tuple[str, ...]
    camera_wTc: tuple[np.ndarray, ...]
    camera_newest_wTc: tuple[np.ndarray, ...]
    camera_valid: tuple[np.ndarray, ...]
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
        return OnlineResult(timestamps_s, track_ids, self.lag, self.new, tuple(camera_ids),
                            tuple(self.cam_lag), tuple(self.cam_new), tuple(self.cam_valid),
                            latency_ms, stats)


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
