"""Trajectory metrics for camera poses (numpy only, in the spirit of evo's ``core``).

Poses are ``(N, 4, 4)`` homogeneous camera-to-world transforms ``wTc`` in metres. Frame i
of the estimate is compared with frame i of the ground truth (associate timestamps before
calling). Frames whose ground truth is not finite are excluded; a non-finite estimate on a
valid frame is *not* forgiven: its per-frame error is NaN and so are the aggregates (a
missing prediction must show up, not vanish).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Align = Literal["none", "rigid", "sim3"]


@dataclass(frozen=True, eq=False)
class SimTransform:
    """A similarity transform ``x -> scale * R @ x + t``.

    Attributes:
        R: (3, 3) rotation.
        t: (3,) translation, metres.
        scale: positive scale factor (1 for a rigid transform).
    """

    R: np.ndarray
    t: np.ndarray
    scale: float = 1.0

    @staticmethod
    def identity() -> SimTransform:
        return SimTransform(np.eye(3), np.zeros(3), 1.0)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform (..., 3) points."""
        return self.scale * np.asarray(points) @ self.R.T + self.t

    def apply_to_poses(self, wTc: np.ndarray) -> np.ndarray:
        """Transform (N, 4, 4) poses: rotation ``R @ Rc``, position ``scale R tc + t``."""
        out = np.array(wTc, dtype=np.float64, copy=True)
        out[:, :3, :3] = self.R @ out[:, :3, :3]
        out[:, :3, 3] = self.apply(out[:, :3, 3])
        return out

    def as_matrix(self) -> np.ndarray:
        """(4, 4) matrix ``[[scale R, t], [0, 1]]``."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.R
        m[:3, 3] = self.t
        return m


def umeyama_alignment(src: np.ndarray, dst: np.ndarray, with_scale: bool = False
                      ) -> SimTransform:
    """Least-squares similarity (or rigid) transform mapping ``src`` onto ``dst``.

    Umeyama (1991), "Least-squares estimation of transformation parameters between two
    point patterns": minimises ``sum_i |dst_i - (s R src_i + t)|^2``.

    Args:
        src: (N, 3) points, N >= 3, not all collinear.
        dst: (N, 3) corresponding points.
        with_scale: estimate the scale s; otherwise s = 1.

    Returns:
        The transform with ``dst ~= transform.apply(src)``.

    Raises:
        ValueError: mismatched shapes, fewer than 3 points, non-finite values, or
            degenerate (collinear or coincident) source points.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"src/dst: expected matching (N, 3) arrays, got {src.shape}, "
                         f"{dst.shape}")
    if src.shape[0] < 3:
        raise ValueError(f"need at least 3 point pairs, got {src.shape[0]}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise ValueError("src/dst: non-finite values")
    R, t, s, ok = umeyama_batch(src[None], dst[None], np.ones((1, src.shape[0])), with_scale)
    if not ok[0]:
        raise ValueError("degenerate point set: src points are collinear or coincident")
    return SimTransform(R[0], t[0], float(s[0]))


def umeyama_batch(src: np.ndarray, dst: np.ndarray, w: np.ndarray, with_scale: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted Umeyama for a batch.

    Args:
        src, dst: (B, N, 3); entries with zero weight may hold anything finite.
        w: (B, N) non-negative weights (0/1 masks in practice).
        with_scale: estimate scale.

    Returns:
        R (B, 3, 3), t (B, 3), s (B,), ok (B,) bool; ``ok`` is False where the weighted
        source set is degenerate (fewer than 3 points or rank < 2).
    """
    wsum = w.sum(axis=1)
    safe = np.where(wsum > 0, wsum, 1.0)
    mu_s = np.einsum("bn,bnk->bk", w, src) / safe[:, None]
    mu_d = np.einsum("bn,bnk->bk", w, dst) / safe[:, None]
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = np.einsum("bn,bni,bnj->bij", w, xd, xs) / safe[:, None, None]
    var_s = np.einsum("bn,bnk,bnk->b", w, xs, xs) / safe
    U, S, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.ones((src.shape[0], 3))
    D[:, 2] = d
    R = U @ (D[:, :, None] * Vt)
    if with_scale:
        s = np.einsum("bk,bk->b", S, D) / np.where(var_s > 0, var_s, 1.0)
    else:
        s = np.ones(src.shape[0])
    t = mu_d - s[:, None] * np.einsum("bij,bj->bi", R, mu_s)
    # Rank of the source spread: the second singular value of its scatter.
    scatter_sv = np.linalg.svd(np.einsum("bn,bni,bnj->bij", w, xs, xs), compute_uv=False)
    scale_ref = np.maximum(scatter_sv[:, 0], np.finfo(float).tiny)
    ok = (wsum >= 3) & (scatter_sv[:, 1] > 1e-12 * scale_ref) & (var_s > 0)
    return R, t, s, ok


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle in degrees, in [0, 180], of (..., 3, 3) rotation matrices.

    Uses ``atan2(|vee(R - R^T)| / 2, (tr R - 1) / 2)``, accurate near 0 and 180 degrees.
    """
    R = np.asarray(R, dtype=np.float64)
    sin = 0.5 * np.linalg.norm(
        np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1), axis=-1)
    cos = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.rad2deg(np.arctan2(sin, cos))


def _check_poses(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    est = np.asarray(est, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if est.shape != gt.shape or est.ndim != 3 or est.shape[1:] != (4, 4):
        raise ValueError(f"est/gt: expected matching (N, 4, 4) poses, got {est.shape}, "
                         f"{gt.shape}")
    return est, gt


def _finite_rows(poses: np.ndarray) -> np.ndarray:
    return np.all(np.isfinite(poses.reshape(poses.shape[0], -1)), axis=1)


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if x.size else float("nan")


@dataclass(frozen=True, eq=False)
class PoseErrors:
    """Position and rotation errors of compared poses (frames or frame pairs), with statistics.

    Attributes:
        trans_rmse_m, trans_mean_m, trans_median_m: statistics of the valid entries of
            ``trans_errors_m``, metres.
        rot_rmse_deg, rot_mean_deg, rot_median_deg: statistics of the valid entries of
            ``rot_errors_deg``, degrees.
        trans_errors_m: (M,) position error per entry; NaN on excluded entries (ground
            truth not finite) and where the estimate is not finite.
        rot_errors_deg: (M,) rotation error per entry, NaN likewise.
        valid: (M,) bool, entries with finite ground truth (the entries evaluated).
    """

    trans_rmse_m: float
    trans_mean_m: float
    trans_median_m: float
    rot_rmse_deg: float
    rot_mean_deg: float
    rot_median_deg: float
    trans_errors_m: np.ndarray
    rot_errors_deg: np.ndarray
    valid: np.ndarray


def _pose_errors(trans: np.ndarray, rot: np.ndarray, valid: np.ndarray) -> PoseErrors:
    tv, rv = trans[valid], rot[valid]
    return PoseErrors(
        trans_rmse_m=_rmse(tv), trans_mean_m=float(np.mean(tv)) if tv.size else float("nan"),
        trans_median_m=_median(tv), rot_rmse_deg=_rmse(rv),
        rot_mean_deg=float(np.mean(rv)) if rv.size else float("nan"),
        rot_median_deg=_median(rv), trans_errors_m=trans, rot_errors_deg=rot, valid=valid)


@dataclass(frozen=True, eq=False)
class AteResult:
    """Absolute trajectory error.

    Attributes:
        errors: per frame (N entries), the position error ``|t_est' - t_gt|`` after
            alignment and the rotation error ``angle(R_gt^T R_est')``; ``valid`` marks the
            frames with finite ground truth.
        trans_max_m: the largest valid position error, metres.
        alignment: the transform applied to the estimate (identity for ``"none"``).
    """

    errors: PoseErrors
    trans_max_m: float
    alignment: SimTransform


def ate(est_wTc: np.ndarray, gt_wTc: np.ndarray, align: Align = "none") -> AteResult:
    """Absolute trajectory error of estimated camera poses against ground truth.

    Args:
        est_wTc: (N, 4, 4) estimated camera-to-world poses, metres.
        gt_wTc: (N, 4, 4) ground-truth poses, frame-aligned with ``est_wTc``.
        align: ``"none"`` (compare as is, e.g. both in the LiDAR frame), ``"rigid"``
            (SE(3) Umeyama on positions) or ``"sim3"`` (with scale, for scale-free
            estimates). The alignment is fitted on frames where both are finite.

    Returns:
        ``AteResult``. Rotation errors do not depend on scale; with ``"rigid"``/``"sim3"``
        the estimate's rotations are rotated by the fitted R.
    """
    est, gt = _check_poses(est_wTc, gt_wTc)
    if align not in ("none", "rigid", "sim3"):
        raise ValueError(f"align: expected 'none', 'rigid' or 'sim3', got {align!r}")
    valid = _finite_rows(gt)
    both = valid & _finite_rows(est)
    if align == "none":
        T = SimTransform.identity()
    else:
        T = umeyama_alignment(est[both, :3, 3], gt[both, :3, 3], with_scale=(align == "sim3"))
    est_a = T.apply_to_poses(est)
    trans = np.full(est.shape[0], np.nan)
    rot = np.full(est.shape[0], np.nan)
    trans[valid] = np.linalg.norm(est_a[valid, :3, 3] - gt[valid, :3, 3], axis=-1)
    rot[valid] = rotation_angle_deg(
        np.swapaxes(gt[valid, :3, :3], -1, -2) @ est_a[valid, :3, :3])
    tv = trans[valid]
    return AteResult(errors=_pose_errors(trans, rot, valid),
                     trans_max_m=float(np.max(tv)) if tv.size else float("nan"), alignment=T)


@dataclass(frozen=True, eq=False)
class RpeResult:
    """Relative pose error over a fixed frame gap.

    Attributes:
        delta: the frame gap.
        errors: per pair (N - delta entries), ``|t(E_i)|`` and ``angle(R(E_i))`` with
            ``E_i = (gt_i^-1 gt_{i+delta})^-1 (est_i^-1 est_{i+delta})``; ``valid`` marks the
            pairs with finite ground truth at both ends.
    """

    delta: int
    errors: PoseErrors


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[:, :3, :3], -1, -2)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def rpe(est_wTc: np.ndarray, gt_wTc: np.ndarray, delta: int = 1) -> RpeResult:
    """Relative pose error (drift per ``delta`` frames), independent of the world frame.

    Args:
        est_wTc: (N, 4, 4) estimated camera-to-world poses, metres.
        gt_wTc: (N, 4, 4) ground-truth poses.
        delta: frame gap, 1 <= delta < N.

    Returns:
        ``RpeResult``. No alignment is applied: the relative motion is invariant to a
        rigid change of world frame (but not to scale).
    """
    est, gt = _check_poses(est_wTc, gt_wTc)
    n = est.shape[0]
    if not (isinstance(delta, (int, np.integer)) and 1 <= delta < n):
        raise ValueError(f"delta: expected an integer in [1, {n - 1}], got {delta!r}")
    g_ok = _finite_rows(gt)
    valid = g_ok[:-delta] & g_ok[delta:]
    with np.errstate(invalid="ignore"):
        rel_gt = _inv(gt[:-delta]) @ gt[delta:]
        rel_est = _inv(est[:-delta]) @ est[delta:]
        E = _inv(rel_gt) @ rel_est
    trans = np.full(n - delta, np.nan)
    rot = np.full(n - delta, np.nan)
    trans[valid] = np.linalg.norm(E[valid, :3, 3], axis=-1)
    rot[valid] = rotation_angle_deg(E[valid, :3, :3])
    return RpeResult(delta=int(delta), errors=_pose_errors(trans, rot, valid))
