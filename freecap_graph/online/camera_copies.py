"""Camera stage of the online estimator, ``copies`` variant (``online.camera_backend:
copies``): each camera's fixed-lag smoother holds copies of the joints it sees, anchored by
their LiDAR keypoints. The default is the ``pnp`` variant (``camera_stage.py``).

All calls to the fixed-lag smoother API go through ``online/adapter.py``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import gtsam
import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M
from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams
from freecap_graph.online.adapter import FixedLagSmoother

if TYPE_CHECKING:
    from freecap_graph.online.inputs import CameraObs, LidarObs


class CopiesCameraSmoother:
    """The ``copies`` camera backend: one fixed-lag smoother per camera over pose + twist,
    the PCM pose as a weak prior and copies of the joints it sees (landmarks anchored by
    their LiDAR keypoints), marginalised with the window."""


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
            graph.add(F.camera_wnoa_factor(self.c, self.last_k, self.last_t, k, t,
                                           F.camera_wnoa_qc(p)))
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
                np.isfinite(X[:, 0]) & (conf_l >= p.lidar.min_conf) & (depth > MIN_DEPTH_M)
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
