"""Camera stage of the online estimator, ``pnp`` variant.

Per camera and LiDAR frame, the LiDAR keypoints of the people the camera sees are
marginalised analytically (to first order): their uncertainty is folded into the pixel
sigma, and a weighted, Huber-robust Gauss-Newton resection gives a pose *measurement*
with its 6x6 covariance. That measurement enters a per-camera fixed-lag smoother (through
the adapter) as a ``PriorFactorPose3`` with a full Gaussian model, next to the
constant-velocity ``WnoaMotionFactorPose3`` chain and the weak PCM prior. Two variables
per frame instead of one per seen joint: the smoother update stays sub-millisecond.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams
from freecap_graph.online.adapter import FixedLagSmoother
from freecap_graph.online.kalman import inv3


def pose_jacobian(Xc: np.ndarray, fx: float, fy: float) -> np.ndarray:
    """d(u, v) / d[w; v] of the pinhole projection of camera-frame points ``Xc`` (n, 3)
    under the pose update T <- T * Exp([w; v]) (GTSAM's Pose3 retract: rotation first):
    (n, 2, 6). In closed form (dXc/dw = [Xc]x, dXc/dv = -I), no 3x3 products."""
    z = Xc[:, 2]
    a, b, iz = Xc[:, 0] / z, Xc[:, 1] / z, 1.0 / z
    J = np.empty((len(Xc), 2, 6))
    J[:, 0, 0], J[:, 0, 1], J[:, 0, 2] = fx * a * b, -fx * (1.0 + a * a), fx * b
    J[:, 0, 3], J[:, 0, 4], J[:, 0, 5] = -fx * iz, 0.0, fx * a * iz
    J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = fy * (1.0 + b * b), -fy * a * b, -fy * a
    J[:, 1, 3], J[:, 1, 4], J[:, 1, 5] = 0.0, -fy * iz, fy * b * iz
    return J


@dataclass(frozen=True)
class PoseMeasurement:
    """A resected camera pose: wTc (4, 4), covariance (6, 6) in GTSAM's Pose3 tangent
    ([rotation; translation], right perturbation), inlier count and RMS (px)."""

    wTc: np.ndarray
    cov: np.ndarray
    num_points: int
    rms_px: float


def resect(wTc0: np.ndarray, K: np.ndarray, X: np.ndarray, uv: np.ndarray, sigma_px: np.ndarray,
           huber_k: float = 1.345, iterations: int = 4, min_points: int = 6,
           gate_sigmas: float = 5.0, group: np.ndarray | None = None,
           common_sigma_m: float = 0.0) -> PoseMeasurement | None:
    """Weighted robust Gauss-Newton on the pose, from ``wTc0``, then one pass that drops
    points beyond ``gate_sigmas`` and re-solves. None if under-determined.

    Args:
        X: (n, 3) world points; uv (n, 2) their keypoints; sigma_px (n,) (inf: unused).
        group: (n,) the person of each point, each person's points together. With ``common_sigma_m`` > 0, each person's
            points share an unknown world offset (per axis sigma ``common_sigma_m``: the
            LiDAR front-end's error common to a person), estimated with the pose, and the
            pose covariance is its marginal (the offsets eliminated). Without it, points of
            one person count as independent, and the covariance of a pose resected from a
            few people is several times too small.
    """
    use_c = group is not None and common_sigma_m > 0
    grp = np.asarray(group) if use_c else None
    if use_c and grp.shape != (len(X),):
        raise ValueError(f"resect: group has shape {grp.shape}, expected ({len(X)},)")
    m = _resect(wTc0, K, X, uv, sigma_px, huber_k, iterations, min_points, grp,
                common_sigma_m)
    if m is None:
        return None
    m, Xw = m
    R, t = m.wTc[:3, :3], m.wTc[:3, 3]
    Xc = (Xw - t) @ R
    z = np.maximum(Xc[:, 2], 1e-6)
    pred = np.stack([K[0, 0] * Xc[:, 0] / z + K[0, 2],
                     K[1, 1] * Xc[:, 1] / z + K[1, 2]], -1)
    e = np.linalg.norm(uv - pred, axis=-1) / sigma_px
    keep = np.isfinite(e) & (e <= gate_sigmas)
    if keep.sum() == np.isfinite(e).sum():
        return m
    m = _resect(m.wTc, K, X, uv, np.where(keep, sigma_px, np.inf), huber_k, iterations,
                min_points, grp, common_sigma_m)
    return None if m is None else m[0]


def _resect(wTc0, K, X, uv, sigma_px, huber_k, iterations, min_points, group, common_sigma_m):
    """The solve of ``resect``: its measurement and the (n, 3) points moved by their
    person's estimated offset (X itself without groups), or None."""
    ok = np.isfinite(sigma_px) & np.isfinite(uv[:, 0]) & np.isfinite(X[:, 0])
    if ok.sum() < min_points:
        return None
    X0 = X
    X, uv, s = X[ok], uv[ok], sigma_px[ok]
    T = gtsam.Pose3(wTc0)
    H = None
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    inv_s = 1.0 / s
    if group is not None:
        g = np.asarray(group)[ok]
        starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])      # runs (sums by reduceat)
        if len(np.unique(g[starts])) != len(starts):
            raise ValueError("resect: each group's points must be together (one run each)")
        g_of = np.cumsum(np.r_[True, g[1:] != g[:-1]]) - 1             # run of each point
        C = np.zeros((len(starts), 3))               # each person's world offset
        prior = 1.0 / common_sigma_m ** 2
    for _ in range(iterations):
        M = T.matrix()
        R, t = M[:3, :3], M[:3, 3]
        Xc = ((X + C[g_of]) if group is not None else X) @ R - t @ R
        z = Xc[:, 2]
        front = z >= 0.2
        if not front.all() and front.sum() < min_points:
            return None
        Xs = Xc.copy()
        Xs[:, 2] = np.maximum(z, 0.2)
        pred = np.stack([fx * Xs[:, 0] / Xs[:, 2] + cx, fy * Xs[:, 1] / Xs[:, 2] + cy], -1)
        r = uv - pred
        J = pose_jacobian(Xs, fx, fy)                                  # (n, 2, 6)
        e = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2) * inv_s
        w = np.where(e <= huber_k, 1.0, huber_k / np.maximum(e, 1e-9)) * inv_s ** 2 * front
        if group is None:
            Jw = J * w[:, None, None]
            H = Jw.reshape(-1, 6).T @ J.reshape(-1, 6)
            g = Jw.reshape(-1, 6).T @ r.reshape(-1)
        else:
            # [pose; each person's offset], the offsets eliminated per person (Schur
            # complement). d uv / d c = d uv / d Xc R^T, and d uv / d Xc is minus the
            # translation block of the pose Jacobian (dXc/dv = -I)
            B = np.concatenate([J, -(J[:, :, 3:] @ R.T)], axis=2)          # (n, 2, 9)
            BwT = np.swapaxes(B * w[:, None, None], 1, 2)                  # (n, 9, 2)
            Mg = np.add.reduceat(BwT @ B, starts)                          # (G, 9, 9)
            bg = np.add.reduceat((BwT @ r[:, :, None])[..., 0], starts)    # (G, 9)
            Htc = Mg[:, :6, 6:]
            Hi = inv3(Mg[:, 6:, 6:] + np.eye(3) * prior)
            gc = bg[:, 6:] - prior * C
            HtcHi = Htc @ Hi                                               # (G, 6, 3)
            H = Mg[:, :6, :6].sum(0) - np.einsum("gij,gkj->ik", HtcHi, Htc)
            g = bg[:, :6].sum(0) - np.einsum("gij,gj->i", HtcHi, gc)
        try:
            dx = np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            return None
        if group is not None:
            C = C + np.einsum("gij,gj->gi", Hi, gc - np.einsum("gji,j->gi", Htc, dx))
        T = T.retract(dx)
        if np.linalg.norm(dx) < 1e-7:
            break
    ev = np.linalg.eigvalsh(H)
    if ev[0] <= 1e-9 * max(ev[-1], 1e-12):
        return None
    cov = np.linalg.inv(H)
    rms = float(np.sqrt(np.mean(np.sum(r[front] ** 2, -1)))) if front.any() else float("inf")
    Xw = X0
    if group is not None:
        Xw = X0.copy()
        Xw[ok] = X + C[g_of]
    return PoseMeasurement(T.matrix(), 0.5 * (cov + cov.T), int(front.sum()), rms), Xw


class CameraSmootherPnP:
    """Per-camera fixed-lag smoother over pose + twist, fed by pose measurements."""

    def __init__(self, c: int, params: GraphParams, lag_s: float, relin: float):
        self.c, self.params, self.lag_s, self.relin = c, params, lag_s, relin
        self.sm = FixedLagSmoother(lag_s, relin)
        self.last_k: int | None = None
        self.last_t: float | None = None
        self.obs_count: dict[int, int] = {}

    def _reset(self):
        self.sm = FixedLagSmoother(self.lag_s, self.relin)
        self.last_k = self.last_t = None

    def predict(self, t: float) -> np.ndarray | None:
        if self.last_k is None:
            return None
        T = self.sm.pose(keys.camera_key(self.c, self.last_k))
        xi = self.sm.vector(keys.camera_velocity_key(self.c, self.last_k))
        if T is None or xi is None:
            return None
        return gtsam.Pose3(T).retract(xi * (t - self.last_t)).matrix()

    def update(self, k: int, t: float, coarse_wTc: np.ndarray | None,
               meas: PoseMeasurement | None, reset_s: float) -> None:
        p = self.params
        if self.last_t is not None and (t - self.last_t > reset_s or not self.sm.contains(
                keys.camera_key(self.c, self.last_k))):
            self._reset()
        xk, wk = keys.camera_key(self.c, k), keys.camera_velocity_key(self.c, k)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if self.last_k is None:
            init = meas.wTc if meas is not None else coarse_wTc
            if init is None:
                return
            values.insert(wk, np.zeros(6))
            graph.add(gtsam.PriorFactorVector(wk, np.zeros(6), gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
        else:
            init = self.predict(t)
            values.insert(wk, self.sm.vector(keys.camera_velocity_key(self.c, self.last_k)))
            graph.add(F.camera_wnoa_factor(self.c, self.last_k, self.last_t, k, t,
                                           F.camera_wnoa_qc(p)))
        values.insert(xk, gtsam.Pose3(init))
        if coarse_wTc is not None:
            graph.add(gtsam.PriorFactorPose3(xk, gtsam.Pose3(coarse_wTc), F.camera_prior_noise(p)))
        if meas is not None:
            graph.add(gtsam.PriorFactorPose3(xk, gtsam.Pose3(meas.wTc),
                                             gtsam.noiseModel.Gaussian.Covariance(meas.cov)))
        self.sm.update(graph, values, {xk: t, wk: t})
        self.obs_count[k] = 0 if meas is None else meas.num_points
        for old in [kk for kk in self.obs_count if kk < k - 200]:
            del self.obs_count[old]
        self.last_k, self.last_t = k, t

    def pose(self, k: int) -> np.ndarray | None:
        return self.sm.pose(keys.camera_key(self.c, k)) if k >= 0 else None

    def observable(self, k: int, min_points: int) -> bool:
        return self.obs_count.get(k, 0) >= min_points
