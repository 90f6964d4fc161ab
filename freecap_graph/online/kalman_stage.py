"""Person stage of the online estimator, ``kalman`` variant (the default): every person in
one vectorised fixed-lag Kalman smoother (``kalman.KalmanBank``), with the LiDAR error
split into a part common to the person and each joint's own, and bone lengths from a
running median of the LiDAR's.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.factors import builders as F
from freecap_graph.factors.params import GraphParams
from freecap_graph.online.kalman import CameraRows, KalmanBank, KalmanParams, finite0

if TYPE_CHECKING:
    from freecap_graph.online.inputs import LidarObs, OnlineParams, PersonView

_BONES = SMPL24.bones


def nanmedian0(D: np.ndarray) -> np.ndarray:
    """``np.nanmedian(D, axis=0)`` for a 2-D array (NaN for an all-NaN column), by sorting
    (NaNs sort last): numpy's goes through masked arrays, ~1 ms on a (50, 23) history."""
    S = np.sort(D, axis=0)
    n = np.isfinite(D).sum(0)
    lo = np.take_along_axis(S, np.maximum((n - 1) // 2, 0)[None], 0)[0]
    hi = np.take_along_axis(S, np.maximum(n // 2, 0)[None], 0)[0]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


def lidar_split(params: GraphParams, common: bool) -> tuple[float, float]:
    """The LiDAR error split as the offline graph splits it (``LidarNoise.split``): the
    fraction of a joint's sigma that is its own and the per-axis sigma (m) of the part
    common to the person; (1, 0) when ``common`` is off or the graph has no bone vectors."""
    return params.lidar.split() if common else (1.0, 0.0)


class KalmanPersonStage:
    """All people in one vectorised ``KalmanBank``; same interface as ``isam2_people.Isam2PersonStage``."""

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

    def step(self, k: int, t: float, lag_k: int, lidar: dict[int, LidarObs],
             cams: dict[int, list[PersonView]]) -> tuple[dict, dict]:
        p = self.params
        lid_in, cam_in = {}, {}
        for tid, lo in lidar.items():
            kp0 = finite0(lo.kp)
            rng = float(np.linalg.norm(kp0[0, :2]))
            sig = F.lidar_sigma_m(lo.conf, np.full(24, rng), np.full(24, lo.num_points), p)
            lid_in[tid] = (lo.kp, np.where(np.isfinite(lo.kp[:, 0]), sig * self.rel_frac, np.inf))
            lst = []
            for v in cams.get(tid, []):
                wTc, K, smpl_idx = v.wTc, v.K, v.smpl_idx
                kpc, d = v.keypoints_px, v.landmark_offset_m
                d0 = finite0(d)
                X = kp0[smpl_idx] + d0
                depth = (X - wTc[:3, 3]) @ wTc[:3, 2]
                ok = (kpc[:, 2] >= p.reprojection.min_conf) & np.isfinite(kpc[:, 0]) & \
                    (depth > MIN_DEPTH_M) & np.isfinite(d[:, 0])
                sp = F.reprojection_sigma_px(kpc[:, 2], v.offset_m, depth, K[0, 0], p)
                lst.append(CameraRows(wTc, K, smpl_idx, kpc[:, :2], np.where(ok, sp, np.inf), d0))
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
        """Running bias-corrected bone lengths (see factors.problem.bone_lengths_m)."""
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
                    med = nanmedian0(D)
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
