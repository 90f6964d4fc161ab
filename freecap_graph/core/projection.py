"""Pinhole projection of world points with its Jacobian (numpy; shared by the online
Kalman bank and the per-frame fusion baseline)."""

from __future__ import annotations

import numpy as np

# Cheirality: a point less than this in front of a camera (along its optical axis) gets no
# projection factor or update; the projection and its Jacobian blow up as depth -> 0.
MIN_DEPTH_M = 0.3


def projection_jacobians(wTc: np.ndarray, K: np.ndarray, X: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``projection_jacobian`` with a camera per point: wTc (n, 4, 4), K (n, 3, 3),
    X (n, 3) -> uv (n, 2), d uv / d X (n, 2, 3), depth (n,)."""
    R, t = wTc[:, :3, :3], wTc[:, :3, 3]
    Xc = np.einsum("ni,nij->nj", X - t, R)
    z = Xc[:, 2]
    zs = np.where(np.abs(z) > 1e-6, z, 1e-6)
    fx, fy = K[:, 0, 0], K[:, 1, 1]
    uv = np.stack([fx * Xc[:, 0] / zs + K[:, 0, 2], fy * Xc[:, 1] / zs + K[:, 1, 2]], -1)
    Jc = np.zeros((len(X), 2, 3))
    Jc[:, 0, 0] = fx / zs
    Jc[:, 0, 2] = -fx * Xc[:, 0] / zs ** 2
    Jc[:, 1, 1] = fy / zs
    Jc[:, 1, 2] = -fy * Xc[:, 1] / zs ** 2
    return uv, Jc @ np.swapaxes(R, 1, 2), z


def projection_jacobian(wTc: np.ndarray, K: np.ndarray, X: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project world points X (n, 3): returns uv (n, 2), d uv / d X (n, 2, 3), depth (n,)."""
    n = len(X)
    return projection_jacobians(np.broadcast_to(wTc, (n, 4, 4)), np.broadcast_to(K, (n, 3, 3)), X)


def project_per_frame(points_w: np.ndarray, wTc: np.ndarray, K: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinhole projection of points through one camera pose per frame.

    Args:
        points_w: (P, F, J, 3) world points (NaN: absent); wTc: (F, 4, 4); K: (3, 3).

    Returns:
        u, v: (P, F, J) pixels (NaN or inf where depth is 0 or the point absent);
        z: (P, F, J) depth along the optical axis.
    """
    R, c = wTc[:, :3, :3], wTc[:, :3, 3]
    Xc = np.einsum("fji,pfnj->pfni", R, points_w - c[None, :, None])   # R^T (X - c)
    z = Xc[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = K[0, 0] * Xc[..., 0] / z + K[0, 1] * Xc[..., 1] / z + K[0, 2]
        v = K[1, 1] * Xc[..., 1] / z + K[1, 2]
    return u, v, z
