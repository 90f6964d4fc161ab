"""Small builders, one per factor kind, all GTSAM built-ins (no Python callbacks).

| term | GTSAM factor |
|---|---|
| reprojection | ``GenericProjectionFactorCal3_S2`` + Huber, sigma_px / confidence |
| LiDAR keypoint | ``PriorFactorPoint3``, sigma_m from confidence, range, point count |
| LiDAR bone vector | ``BetweenFactorPoint3`` parent to child, the front-end's relative structure |
| joint smoothness | constant velocity: 3-frame ``JacobianFactor`` in ``LinearContainerFactor`` |
| camera smoothness | constant velocity: ``WnoaMotionFactorPose3`` with twist states, or random walk: ``BetweenFactorPose3(x_k, x_k+1, identity)`` |
| bone length | ``RangeFactor3`` with a per-person length |
| weak camera prior | ``PriorFactorPose3`` at the PCM pose (keeps every pose determinate) |
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams

# Noise models are shared between factors whose sigma rounds to the same value on a log
# grid (2 % steps): creating one model per factor costs more than the factor itself.
_LOG_STEP = math.log(1.02)


def _qsigma(s: float) -> float:
    return math.exp(round(math.log(s) / _LOG_STEP) * _LOG_STEP)


def _qsigmas(s: np.ndarray) -> np.ndarray:
    """``_qsigma`` of every finite entry (vectorised; others are returned as they are)."""
    s = np.asarray(s, float)
    out = s.copy()
    ok = np.isfinite(s) & (s > 0)
    out[ok] = np.exp(np.round(np.log(s[ok]) / _LOG_STEP) * _LOG_STEP)
    return out


class NoiseCache:
    """Memoised noise models, keyed by kind and quantised sigma."""

    def __init__(self, huber_k: float):
        self._huber = gtsam.noiseModel.mEstimator.Huber.Create(huber_k)
        self._cache: dict[tuple, gtsam.noiseModel.Base] = {}

    def iso(self, dim: int, sigma: float):
        k = ("iso", dim, _qsigma(sigma))
        m = self._cache.get(k)
        if m is None:
            m = self._cache[k] = gtsam.noiseModel.Isotropic.Sigma(dim, k[2])
        return m

    def robust_px(self, sigma_px: float):
        return self._robust_q(_qsigma(sigma_px))

    def _robust_q(self, q: float):
        k = ("huber", q)
        m = self._cache.get(k)
        if m is None:
            m = self._cache[k] = gtsam.noiseModel.Robust.Create(
                self._huber, gtsam.noiseModel.Isotropic.Sigma(2, q))
        return m

    def _iso_q(self, dim: int, q: float):
        k = ("iso", dim, q)
        m = self._cache.get(k)
        if m is None:
            m = self._cache[k] = gtsam.noiseModel.Isotropic.Sigma(dim, q)
        return m

    def iso_many(self, dim: int, sigmas: np.ndarray) -> np.ndarray:
        """Object array of ``iso(dim, s)`` for every entry (NaN/inf entries: None)."""
        return self._many(sigmas, lambda q: self._iso_q(dim, q))

    def robust_px_many(self, sigmas_px: np.ndarray) -> np.ndarray:
        """Object array of ``robust_px(s)`` for every entry (NaN/inf entries: None)."""
        return self._many(sigmas_px, self._robust_q)

    @staticmethod
    def _many(sigmas: np.ndarray, make) -> np.ndarray:
        q = _qsigmas(sigmas)
        out = np.full(q.shape, None, dtype=object)
        ok = np.isfinite(q) & (q > 0)
        uniq, inv = np.unique(q[ok], return_inverse=True)
        models = np.empty(len(uniq), dtype=object)
        models[:] = [make(float(u)) for u in uniq]
        out[ok] = models[inv]
        return out


def lidar_sigma_m(conf: np.ndarray, range_m: np.ndarray, num_points: np.ndarray,
                  params: GraphParams) -> np.ndarray:
    """Per-keypoint LiDAR sigma in metres (vectorised; inf where below min_conf)."""
    lp = params.lidar
    s = lp.sigma_m / np.maximum(conf, 1e-3)
    s = s * (1.0 + range_m / lp.range_ref_m)
    s = s * np.sqrt(np.maximum(1.0, lp.points_ref / np.maximum(num_points, 1)))
    s = np.minimum(s, lp.max_sigma_m)
    return np.where(conf >= lp.min_conf, s, np.inf)


def add_lidar_priors(graph: gtsam.NonlinearFactorGraph, p: int, k_idx: np.ndarray,
                     kp: np.ndarray, sigma_m: np.ndarray, noise: NoiseCache) -> int:
    """Priors on person p's joints at states ``k_idx``; kp (n, 24, 3), sigma_m (n, 24)."""
    n = 0
    table = keys.joint_key_table(p, k_idx, kp.shape[1])
    ok = np.isfinite(sigma_m) & np.isfinite(kp[..., 0])
    models = noise.iso_many(3, np.where(ok, sigma_m, np.nan))
    for i, j in zip(*np.nonzero(ok)):
        graph.add(gtsam.PriorFactorPoint3(table[i][j], kp[i, j], models[i, j]))
        n += 1
    return n


def add_lidar_offsets(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, p: int,
                      k_idx: np.ndarray, t_s: np.ndarray, kp: np.ndarray,
                      sigma_rel_m: np.ndarray, sigma_common_m: float, corr_time_s: float,
                      noise: NoiseCache) -> int:
    """Person p's LiDAR keypoints as joint - a per-state offset of the person (minus the
    error common to its joints) + the joint's own error: ``BetweenFactorPoint3(o_k, J_kj,
    z_kj)`` (residual J - o - z) with ``sigma_rel_m`` (n, 24), and the offsets (inserted
    at 0) a stationary AR(1) of
    per-axis sigma ``sigma_common_m``: with a = exp(-dt / corr_time_s) per step, a
    ``BetweenFactorPoint3(o_k, o_k+1, 0)`` of variance s^2 (1 - a^2) / a and a prior of
    precision (1 / (1 + a_in) - a_out / (1 + a_out)) / s^2 on each (a_in = 0 at the
    first state, a_out = 0 at the last): together exactly the AR(1)'s tridiagonal
    information. Returns the number of keypoint factors."""
    if len(k_idx) == 0:
        return 0
    okeys = keys.offset_keys(p, k_idx)
    t = np.asarray(t_s, float)[np.asarray(k_idx)]
    a = np.exp(-np.diff(t) / corr_time_s)                                     # (n-1,)
    a_in = np.r_[0.0, a]
    a_out = np.r_[a, 0.0]
    prec = 1.0 / (1.0 + a_in) - a_out / (1.0 + a_out)
    s2 = sigma_common_m ** 2
    for i, k in enumerate(okeys):
        values.insert(k, np.zeros(3))
        graph.add(gtsam.PriorFactorPoint3(k, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(
            3, math.sqrt(s2 / max(prec[i], 1e-12)))))
    for i in range(len(okeys) - 1):
        ai = max(a[i], 1e-12)
        graph.add(gtsam.BetweenFactorPoint3(okeys[i], okeys[i + 1], np.zeros(3),
                                            gtsam.noiseModel.Isotropic.Sigma(
                                                3, math.sqrt(s2 * (1.0 - ai * ai) / ai))))
    table = keys.joint_key_table(p, k_idx, kp.shape[1])
    ok = np.isfinite(sigma_rel_m) & np.isfinite(kp[..., 0])
    models = noise.iso_many(3, np.where(ok, sigma_rel_m, np.nan))
    n = 0
    for i, j in zip(*np.nonzero(ok)):
        graph.add(gtsam.BetweenFactorPoint3(okeys[i], table[i][j], kp[i, j], models[i, j]))
        n += 1
    return n


def add_lidar_bone_vectors(graph: gtsam.NonlinearFactorGraph, p: int, k_idx: np.ndarray,
                           kp: np.ndarray, sigma_abs_m: np.ndarray, bones, params: GraphParams,
                           noise: NoiseCache, at: np.ndarray | None = None,
                           spans: dict[tuple[int, int], tuple[int, int]] | None = None) -> int:
    """LiDAR bone vectors: ``BetweenFactorPoint3(J_parent, J_child, z_child - z_parent)``.
    The sigma is ``bone_vector_sigma_m`` scaled like the absolute sigma of the child
    (confidence, range, point count): ``sigma_abs * bone_vector_sigma_m / sigma_m``.
    ``at``: optional (n,) bool, the states (rows of ``k_idx``) that get them. ``spans``:
    if given, receives (p, state) -> (first, stop) graph indices of each state's vectors."""
    lp = params.lidar
    if lp.bone_vector_sigma_m <= 0:
        return 0
    ratio = lp.bone_vector_sigma_m / lp.sigma_m
    ba = np.asarray([a for a, _ in bones])
    bc = np.asarray([c for _, c in bones])
    sb = np.maximum(sigma_abs_m[:, ba], sigma_abs_m[:, bc]) * ratio            # (n, B)
    ok = np.isfinite(kp[:, ba, 0]) & np.isfinite(kp[:, bc, 0]) & np.isfinite(sb)
    if at is not None:
        ok &= np.asarray(at, bool)[:, None]
    d = kp[:, bc] - kp[:, ba]                                                    # (n, B, 3)
    models = noise.iso_many(3, np.where(ok, sb, np.nan))
    table = keys.joint_key_table(p, k_idx, kp.shape[1])
    n = 0
    for i in np.flatnonzero(ok.any(-1) if at is None else np.asarray(at, bool)):
        first, row = graph.size(), table[i]
        for b in np.flatnonzero(ok[i]):
            graph.add(gtsam.BetweenFactorPoint3(row[ba[b]], row[bc[b]], d[i, b], models[i, b]))
            n += 1
        if spans is not None:
            spans[(p, int(k_idx[i]))] = (first, graph.size())
    return n


def constant_velocity_coeffs(t0: float, t1: float, t2: float) -> tuple[float, float, float]:
    """Weights (c0, c1, c2) with c0 x0 + c1 x1 + c2 x2 = acceleration for uneven steps."""
    d0, d1 = t1 - t0, t2 - t1
    return 2.0 / (d0 * (d0 + d1)), -2.0 / (d0 * d1), 2.0 / (d1 * (d0 + d1))


_EYE3 = np.eye(3)
_ZERO3 = np.zeros(3)


def constant_velocity_factor(k0: int, k1: int, k2: int, t: tuple[float, float, float],
                             sigma_accel_mps2: float, *, noise_model=None,
                             linearization_point: gtsam.Values | None = None,
                             accel_at_point_mps2: np.ndarray | None = None
                             ) -> gtsam.LinearContainerFactor:
    """Linear 3-frame constant-velocity factor on Point3 keys (exact: Point3 is a vector
    space). Residual: the finite-difference acceleration, sigma in m/s^2.

    ``noise_model`` (the isotropic sigma model, to share between factors) and
    ``linearization_point`` (any Values holding the three keys: the factor keeps only its
    own) are for bulk building; both default to fresh ones (zeros). A point that is not
    zero at the keys needs ``accel_at_point_mps2``, the residual (3,) there."""
    c0, c1, c2 = constant_velocity_coeffs(*t)
    nm = noise_model or gtsam.noiseModel.Isotropic.Sigma(3, sigma_accel_mps2)
    b = _ZERO3 if accel_at_point_mps2 is None else -np.asarray(accel_at_point_mps2, float)
    jf = gtsam.JacobianFactor(k0, c0 * _EYE3, k1, c1 * _EYE3, k2, c2 * _EYE3, b, nm)
    lin = linearization_point
    if lin is None:
        lin = gtsam.Values()
        for k in (k0, k1, k2):
            lin.insert(k, _ZERO3)
    return gtsam.LinearContainerFactor(jf, lin)


def add_joint_smoothness(graph, p: int, k_idx: np.ndarray, t_s: np.ndarray,
                         params: GraphParams, values: gtsam.Values | None = None,
                         X: np.ndarray | None = None) -> int:
    """Constant velocity along each joint's chain over consecutive states ``k_idx``.
    ``values`` (holding the person's joints, X (n, 24, 3) at ``k_idx``) is used as the
    factors' linearization point; default: zeros, made here."""
    n = 0
    sig = params.joint_smoothness.sigma_per_joint()
    models = {float(x): gtsam.noiseModel.Isotropic.Sigma(3, float(x)) for x in set(sig.tolist())}
    table = keys.joint_key_table(p, k_idx)
    if values is None:
        values = gtsam.Values()  # one shared linearization point (zeros) for the person's keys
        for row in table:
            for k in row:
                values.insert(k, _ZERO3)
        X = np.zeros((len(k_idx), 24, 3))
    for i in range(len(k_idx) - 2):
        ts = (float(t_s[k_idx[i]]), float(t_s[k_idx[i + 1]]), float(t_s[k_idx[i + 2]]))
        c0, c1, c2 = constant_velocity_coeffs(*ts)
        acc = c0 * X[i] + c1 * X[i + 1] + c2 * X[i + 2]         # (24, 3) at the point
        r0, r1, r2 = table[i], table[i + 1], table[i + 2]
        for j in range(24):
            s = float(sig[j])
            graph.add(constant_velocity_factor(r0[j], r1[j], r2[j], ts, s,
                                               noise_model=models[s], linearization_point=values,
                                               accel_at_point_mps2=acc[j]))
            n += 1
    return n


def add_bone_lengths(graph, p: int, k_idx: np.ndarray, lengths_m: np.ndarray,
                     bones: tuple[tuple[int, int], ...], sigma_m: float, noise: NoiseCache) -> int:
    n = 0
    m = noise.iso(1, sigma_m)
    use = [(a, c, float(lengths_m[b])) for b, (a, c) in enumerate(bones)
           if np.isfinite(lengths_m[b])]
    for row in keys.joint_key_table(p, k_idx):
        for a, c, length in use:
            graph.add(gtsam.RangeFactor3(row[a], row[c], length, m))
            n += 1
    return n


def camera_between_noise(dt_s: float, params: GraphParams):
    cs = params.camera_smoothness
    r = math.radians(cs.sigma_rot_deg_per_s) * dt_s
    t = cs.sigma_trans_m_per_s * dt_s
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([r, r, r, t, t, t]))


def add_camera_chain(graph, c: int, k_idx: np.ndarray, t_s: np.ndarray,
                     params: GraphParams) -> int:
    n = 0
    for a, b in zip(k_idx[:-1], k_idx[1:]):
        graph.add(gtsam.BetweenFactorPose3(keys.camera_key(c, int(a)), keys.camera_key(c, int(b)),
                                           gtsam.Pose3(),
                                           camera_between_noise(float(t_s[b] - t_s[a]), params)))
        n += 1
    return n


def camera_wnoa_qc(params: GraphParams) -> np.ndarray:
    """(6,) acceleration power spectral density of the camera motion model ([rot; trans])."""
    cs = params.camera_smoothness
    return np.array([math.radians(cs.sigma_accel_rot_deg_per_s2) ** 2] * 3
                    + [cs.sigma_accel_trans_mps2 ** 2] * 3)


def camera_wnoa_factor(c: int, k0: int, t0: float, k1: int, t1: float,
                       qc: np.ndarray) -> gtsam.WnoaMotionFactorPose3:
    """Camera c's constant-velocity factor between states k0 and k1 (pose and twist keys)."""
    return gtsam.WnoaMotionFactorPose3(
        gtsam.StateData(keys.camera_key(c, int(k0)), keys.camera_velocity_key(c, int(k0)),
                        float(t0)),
        gtsam.StateData(keys.camera_key(c, int(k1)), keys.camera_velocity_key(c, int(k1)),
                        float(t1)), qc)


def add_camera_wnoa(graph, values: gtsam.Values, c: int, k_idx: np.ndarray, t_s: np.ndarray,
                    wTc: np.ndarray, params: GraphParams) -> int:
    """Constant-velocity (white-noise-on-acceleration) chain over camera c's states; inserts
    the twist states, initialised from finite differences of ``wTc``."""
    q = camera_wnoa_qc(params)
    poses = [gtsam.Pose3(wTc[k]) for k in k_idx]
    for i, k in enumerate(k_idx):
        a, b = (i, i + 1) if i + 1 < len(k_idx) else (i - 1, i)
        dt = float(t_s[k_idx[b]] - t_s[k_idx[a]]) if len(k_idx) > 1 else 1.0
        xi = gtsam.Pose3.Logmap(poses[a].between(poses[b])) / dt if len(k_idx) > 1 else np.zeros(6)
        values.insert(keys.camera_velocity_key(c, int(k)), xi)
    # a weak prior on the first twist keeps a one-state chain determinate
    if len(k_idx):
        graph.add(gtsam.PriorFactorVector(keys.camera_velocity_key(c, int(k_idx[0])), np.zeros(6),
                                          gtsam.noiseModel.Isotropic.Sigma(6, 10.0)))
    for a, b in zip(k_idx[:-1], k_idx[1:]):
        graph.add(camera_wnoa_factor(c, a, t_s[a], b, t_s[b], q))
    return max(len(k_idx) - 1, 0)


def camera_prior_noise(params: GraphParams):
    cp = params.camera_prior
    r, t = math.radians(cp.sigma_rot_deg), cp.sigma_trans_m
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([r, r, r, t, t, t]))


def add_camera_priors(graph, c: int, k_idx: np.ndarray, wTc: np.ndarray,
                      params: GraphParams) -> int:
    m = camera_prior_noise(params)
    for k in k_idx:
        graph.add(gtsam.PriorFactorPose3(keys.camera_key(c, int(k)), gtsam.Pose3(wTc[k]), m))
    return len(k_idx)


def reprojection_sigma_px(conf: np.ndarray, offset_m: np.ndarray, depth_m: np.ndarray,
                          focal_px: float, params: GraphParams) -> np.ndarray:
    """Per-keypoint pixel sigma: detector noise / confidence, inflated by the documented
    keypoint-to-SMPL-joint offset projected at the point's depth."""
    rp = params.reprojection
    det = rp.sigma_px / np.maximum(conf, 1e-3)
    off = focal_px * rp.keypoint_offset_inflation * offset_m / np.maximum(depth_m, 0.5)
    return np.sqrt(det ** 2 + off ** 2)


def landmark_factor(landmark: int, joint_keys: list[int], weights: np.ndarray,
                    sigma_m: float, *, noise_model=None,
                    linearization_point: gtsam.Values | None = None) -> gtsam.LinearContainerFactor:
    """Linear factor ``landmark - sum_i w_i J_i = 0`` over one or two joints (sigma in
    metres): a detector keypoint as an affine combination of SMPL joints. Exact, as Point3
    is a vector space.

    ``noise_model`` (an isotropic model of ``sigma_m``, shared) and ``linearization_point``
    (any Values at which the relation holds exactly, e.g. zeros, or initial values with
    the landmark at its joints' combination: the factor keeps only its own keys) are for
    bulk building, as in ``constant_velocity_factor``; both default to fresh ones."""
    nm = noise_model or gtsam.noiseModel.Isotropic.Sigma(3, sigma_m)
    if len(joint_keys) == 1:
        jf = gtsam.JacobianFactor(landmark, _EYE3, joint_keys[0], -float(weights[0]) * _EYE3,
                                  _ZERO3, nm)
    elif len(joint_keys) == 2:
        jf = gtsam.JacobianFactor(landmark, _EYE3, joint_keys[0], -float(weights[0]) * _EYE3,
                                  joint_keys[1], -float(weights[1]) * _EYE3, _ZERO3, nm)
    else:
        raise ValueError("a landmark combines one or two joints")
    lin = linearization_point
    if lin is None:
        lin = gtsam.Values()
        for k in (landmark, *joint_keys):
            lin.insert(k, _ZERO3)
    return gtsam.LinearContainerFactor(jf, lin)


def add_reprojections(graph, c: int, point_keys: np.ndarray, k_idx: np.ndarray, uv: np.ndarray,
                      sigma_px: np.ndarray, cal: gtsam.Cal3_S2, noise: NoiseCache) -> int:
    """Projection factors of camera c: point_keys (n, M) (joint or landmark keys),
    uv (n, M, 2), sigma_px (n, M) (inf = skip)."""
    n = 0
    models = noise.robust_px_many(sigma_px)
    pk = point_keys.tolist()
    for i, m in zip(*np.nonzero(np.isfinite(sigma_px))):
        graph.add(gtsam.GenericProjectionFactorCal3_S2(
            uv[i, m], models[i, m], keys.camera_key(c, int(k_idx[i])), pk[i][m], cal))
        n += 1
    return n
