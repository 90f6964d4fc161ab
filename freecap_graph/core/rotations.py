"""Rotation helpers (numpy): axis-angle <-> matrix, and the continuous 6D representation.

All functions take arrays with any leading batch shape ``(...)``. Axis-angle vectors are in
radians (direction = axis, norm = angle). Matrices act on column vectors (``x' = R @ x``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Below this squared angle (rad^2) the Rodrigues coefficients use their Taylor series; the
# truncation error there is below 1e-16.
_SMALL_ANGLE_SQ = 1e-8


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) vectors -> (..., 3, 3) cross-product matrices, ``skew(a) @ b = a x b``."""
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def axis_angle_to_matrix(axis_angle: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, batched: (..., 3) axis-angle -> (..., 3, 3) rotation matrices.

    ``R = I + a K + b K^2`` with ``K = skew(r)``, ``a = sin(t)/t``, ``b = (1 - cos t)/t^2``
    and ``t = |r|``; exact at ``r = 0`` (series for small t).
    """
    r = np.asarray(axis_angle, dtype=np.float64)
    if r.shape[-1] != 3:
        raise ValueError(f"axis-angle needs a last dimension of 3, got shape {r.shape}")
    t2 = np.sum(r * r, axis=-1)
    small = t2 < _SMALL_ANGLE_SQ
    t = np.sqrt(np.where(small, 1.0, t2))
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / np.where(small, 1.0, t2))
    K = skew(r)
    return np.eye(3) + a[..., None, None] * K + b[..., None, None] * (K @ K)


rodrigues = axis_angle_to_matrix


def matrix_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle, angle in [0, pi].

    Robust near 0 and pi (scipy's quaternion route). The input should be a rotation; a
    slightly non-orthonormal one is projected to the nearest rotation first.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices need trailing shape (3, 3), got {R.shape}")
    lead = R.shape[:-2]
    rv = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    return rv.reshape(lead + (3,))


def matrix_to_rot6d(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 6): the first two columns, ``[R[:, 0], R[:, 1]]`` (Zhou et al. 2019)."""
    R = np.asarray(R, dtype=np.float64)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rot6d_to_matrix(x: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two 3-vectors (any non-degenerate input)."""
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] != 6:
        raise ValueError(f"6D rotations need a last dimension of 6, got shape {x.shape}")
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def axis_angle_to_rot6d(axis_angle: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 6)."""
    return matrix_to_rot6d(axis_angle_to_matrix(axis_angle))


def rot6d_to_axis_angle(x: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3)."""
    return matrix_to_axis_angle(rot6d_to_matrix(x))


def geodesic_angle(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """(...,) angle in radians of ``R1^T R2`` for (..., 3, 3) rotations."""
    Rrel = np.swapaxes(np.asarray(R1, dtype=np.float64), -1, -2) @ np.asarray(R2, dtype=np.float64)
    c = (np.trace(Rrel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) smallest rotations taking unit vectors ``a`` onto unit vectors ``b``."""
    a, b = np.broadcast_arrays(a, b)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    k = skew(v)
    denom = np.where(c > -1 + 1e-9, 1.0 + c, 1.0)
    out = np.eye(3) + k + (k @ k) / denom[..., None, None]
    flip = c <= -1 + 1e-9
    if np.any(flip):  # antiparallel: half turn about any axis perpendicular to a
        af = a[flip]
        e = np.eye(3)[np.argmin(np.abs(af), axis=-1)]
        ax = np.cross(af, e)
        ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
        out[flip] = 2 * ax[..., :, None] * ax[..., None, :] - np.eye(3)
    return out
