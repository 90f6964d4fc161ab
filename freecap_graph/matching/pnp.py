"""Camera pose from 2D-3D keypoint correspondences (OpenCV PnP) and pinhole projection.

Every function here works on *undistorted* pixel coordinates with a pinhole ``K`` (PCM
undistorts the 2D keypoints once per camera, see ``alignment.py``), so projection is a
vectorised matrix product rather than a call to ``cv2.projectPoints``.

Poses are world-to-camera ``(R_cw, t_cw)`` (``x_c = R_cw @ x_w + t_cw``, OpenCV axes) inside
this module, the form PnP returns; ``PnpResult.wTc`` gives the camera-to-world 4x4 that the
rest of the project uses.

Degenerate input never raises: fewer than ``min_points`` finite correspondences, (nearly)
collinear 3D points, NaNs, an OpenCV failure or a pose that puts the points behind the
camera all come back as a :class:`PnpResult` with a non-``ok`` status.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from freecap_graph.matching.params import PnpParams

logger = logging.getLogger(__name__)

LM_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 10, 1e-9)
_FLAGS = {"sqpnp": cv2.SOLVEPNP_SQPNP, "epnp": cv2.SOLVEPNP_EPNP}


class PnpStatus(str, Enum):
    """Outcome of one PnP solve."""

    OK = "ok"
    TOO_FEW_POINTS = "too_few_points"
    DEGENERATE = "degenerate"
    FAILED = "failed"


@dataclass(frozen=True, eq=False)
class PnpResult:
    """One PnP solution.

    Attributes:
        status: ``ok`` or why there is no pose.
        R_cw: (3, 3) world-to-camera rotation; NaN unless ``ok``.
        t_cw: (3,) world-to-camera translation, metres; NaN unless ``ok``.
        rms_px: RMS reprojection error over the used points, pixels; NaN unless ``ok``.
        num_points: number of finite correspondences that were offered.
    """

    status: PnpStatus
    R_cw: np.ndarray
    t_cw: np.ndarray
    rms_px: float
    num_points: int

    @property
    def ok(self) -> bool:
        return self.status is PnpStatus.OK

    @property
    def wTc(self) -> np.ndarray:
        """(4, 4) camera-to-world pose (NaN unless ``ok``)."""
        return cTw_to_wTc(self.R_cw, self.t_cw)


def _fail(status: PnpStatus, n: int) -> PnpResult:
    return PnpResult(status, np.full((3, 3), np.nan), np.full(3, np.nan), float("nan"), n)


def cTw_to_wTc(R_cw: np.ndarray, t_cw: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world pose from a world-to-camera rotation and translation."""
    T = np.eye(4)
    T[:3, :3] = R_cw.T
    T[:3, 3] = -R_cw.T @ t_cw
    return T


def project(R_cw: np.ndarray, t_cw: np.ndarray, K: np.ndarray, X_w: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection.

    Args:
        R_cw: (..., 3, 3) rotations (batched poses broadcast against ``X_w``).
        t_cw: (..., 3) translations.
        K: (3, 3) intrinsics.
        X_w: (..., N, 3) world points.

    Returns:
        uv: (..., N, 2) pixels (NaN where the point is not in front of the camera).
        z: (..., N) depth in the camera, metres.
    """
    if R_cw.ndim == 2:
        Xc = X_w @ R_cw.T + t_cw
    else:
        Xc = np.einsum("...ij,...nj->...ni", R_cw, X_w) + t_cw[..., None, :]
    z = Xc[..., 2]
    inv = np.divide(1.0, z, out=np.full(z.shape, np.nan), where=z > 1e-6)
    uv = Xc[..., :2] * inv[..., None]
    uv[..., 0] *= K[0, 0]
    uv[..., 1] *= K[1, 1]
    uv += K[:2, 2]
    return uv, z


def _sym3_eigvals(A: np.ndarray) -> tuple[float, float, float]:
    """Eigenvalues (ascending) of a symmetric 3x3 matrix, closed form (Smith 1961)."""
    a = A.tolist()
    p1 = a[0][1] ** 2 + a[0][2] ** 2 + a[1][2] ** 2
    q = (a[0][0] + a[1][1] + a[2][2]) / 3.0
    if p1 <= 1e-30 * max(1.0, q * q):
        return tuple(sorted((a[0][0], a[1][1], a[2][2])))
    p2 = (a[0][0] - q) ** 2 + (a[1][1] - q) ** 2 + (a[2][2] - q) ** 2 + 2.0 * p1
    p = math.sqrt(p2 / 6.0)
    b = [[(a[i][j] - (q if i == j else 0.0)) / p for j in range(3)] for i in range(3)]
    det_b = (b[0][0] * (b[1][1] * b[2][2] - b[1][2] * b[2][1])
             - b[0][1] * (b[1][0] * b[2][2] - b[1][2] * b[2][0])
             + b[0][2] * (b[1][0] * b[2][1] - b[1][1] * b[2][0]))
    r = min(1.0, max(-1.0, det_b / 2.0))
    phi = math.acos(r) / 3.0
    e1 = q + 2.0 * p * math.cos(phi)
    e3 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    e2 = 3.0 * q - e1 - e3
    return e3, e2, e1


def spread_ratio(X: np.ndarray) -> float:
    """Second over first singular value of the centred points (0 = collinear)."""
    Xc = X - X.mean(axis=0)
    _, e2, e1 = _sym3_eigvals(Xc.T @ Xc)
    return math.sqrt(max(e2, 0.0) / e1) if e1 > 0 else 0.0


def solve_pnp(X_w: np.ndarray, x_px: np.ndarray, K: np.ndarray, params: PnpParams,
              refine: bool | None = None, check_spread: bool = True,
              compute_rms: bool = True) -> PnpResult:
    """Camera pose from correspondences with OpenCV (SQPnP or EPnP, optionally LM-refined).

    Args:
        X_w: (N, 3) world points, metres; rows with a NaN are ignored.
        x_px: (N, 2) undistorted pixels; rows with a NaN are ignored.
        K: (3, 3) intrinsics.
        params: thresholds and solver choice.
        refine: run ``cv2.solvePnPRefineLM`` after the initial solve; default
            ``params.refine_lm``.
        check_spread: reject (nearly) collinear point sets as ``degenerate``.
        compute_rms: fill ``rms_px`` (else NaN; saves a projection in hot loops).

    Returns:
        A :class:`PnpResult`; never raises on bad data.
    """
    X_w = np.asarray(X_w, dtype=np.float64).reshape(-1, 3)
    x_px = np.asarray(x_px, dtype=np.float64).reshape(-1, 2)
    if len(X_w) != len(x_px):
        raise ValueError(f"X_w and x_px must have the same length ({len(X_w)} != {len(x_px)})")
    good = np.isfinite(X_w).all(axis=1) & np.isfinite(x_px).all(axis=1)
    n = int(good.sum())
    if n < params.min_points:
        return _fail(PnpStatus.TOO_FEW_POINTS, n)
    X = np.ascontiguousarray(X_w[good]) if n < len(X_w) else np.ascontiguousarray(X_w)
    x = np.ascontiguousarray(x_px[good]) if n < len(x_px) else np.ascontiguousarray(x_px)
    if check_spread and spread_ratio(X) < params.min_spread_ratio:
        return _fail(PnpStatus.DEGENERATE, n)
    try:
        ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=_FLAGS[params.method])
        if not ok:
            return _fail(PnpStatus.FAILED, n)
        if params.refine_lm if refine is None else refine:
            rvec, tvec = cv2.solvePnPRefineLM(X, x, K, None, rvec, tvec, LM_CRITERIA)
    except cv2.error as e:  # OpenCV asserts on some degenerate configurations
        logger.debug("PnP failed: %s", e)
        return _fail(PnpStatus.FAILED, n)
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    if not (np.isfinite(R).all() and np.isfinite(t).all()):
        return _fail(PnpStatus.FAILED, n)
    z = X @ R[2] + t[2]
    if 2 * np.count_nonzero(z >= params.min_depth_m) < n:   # median depth below the limit
        return _fail(PnpStatus.FAILED, n)
    rms = float("nan")
    if compute_rms:
        uv, _ = project(R, t, K, X)
        r2 = np.sum((uv - x) ** 2, axis=1)
        rms = float(np.sqrt(np.mean(r2))) if np.all(np.isfinite(r2)) else float("inf")
    return PnpResult(PnpStatus.OK, R, t, rms, n)


def solve_pnp_fast(X: np.ndarray, x: np.ndarray, K: np.ndarray, params: PnpParams
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """Lean PnP for inner loops: finite, contiguous float64 input assumed, no spread check,
    no refinement. Returns (R_cw, t_cw) or None (too few points, OpenCV failure, points
    behind the camera)."""
    n = len(X)
    if n < params.min_points:
        return None
    try:
        ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=_FLAGS[params.method])
    except cv2.error:
        return None
    if not ok:
        return None
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    z = X @ R[2] + t[2]
    if not (2 * np.count_nonzero(z >= params.min_depth_m) >= n and np.isfinite(t).all()):
        return None
    return R, t


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle of ``R_a^T R_b`` in degrees, for (..., 3, 3) rotations."""
    M = np.einsum("...ji,...jk->...ik", R_a, R_b)
    c = (np.trace(M, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
