"""SO(3) helpers of the SMPL fit: batched matrix-vector product, closed-form log, the
inverse right Jacobian. Batched over any leading shape ``(...)``; radians."""

from __future__ import annotations

import numpy as np

from freecap_graph.core.rotations import matrix_to_axis_angle, skew


def bmv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product (..., m, n) @ (..., n) -> (..., m)."""
    return np.matmul(A, x[..., None])[..., 0]


def so3_log(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) axis-angle; closed form, scipy near pi."""
    c = np.clip((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) * 0.5, -1.0, 1.0)
    ang = np.arccos(c)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    s = np.sin(ang)
    small = ang < 1e-4
    coef = np.where(small, 0.5 + ang ** 2 / 12.0, ang / (2.0 * np.where(small, 1.0, s)))
    out = v * coef[..., None]
    near_pi = ang > np.pi - 1e-3
    if np.any(near_pi):
        out[near_pi] = matrix_to_axis_angle(R[near_pi])
    return out


def right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """(..., 3, 3) inverse right Jacobian of SO(3): ``log(exp(phi) exp(d)) ~ phi + Jr^-1 d``."""
    t2 = np.sum(phi * phi, axis=-1)
    t = np.sqrt(t2)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    coef = np.where(small, 1.0 / 12.0,
                    1.0 / ts ** 2
                    - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(np.where(small, 1.0, ts))))
    K = skew(phi)
    return np.eye(3) + 0.5 * K + coef[..., None, None] * (K @ K)
