"""The Kalman stage's projection Jacobians: one camera, a camera per point, and numerics."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.projection import projection_jacobian, projection_jacobians


def _camera(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    K = np.array([[900.0 + rng.normal(), 0, 640], [0, 905.0, 360], [0, 0, 1]])
    return T, K


def _points_in_front(rng, T, n):
    Xc = np.column_stack([rng.normal(size=(n, 2)), rng.uniform(2, 8, n)])
    return Xc @ T[:3, :3].T + T[:3, 3]


def test_a_camera_per_point_equals_one_camera_at_a_time():
    rng = np.random.default_rng(3)
    cams = [_camera(rng) for _ in range(3)]
    X = np.concatenate([_points_in_front(rng, T, 5) for T, _ in cams])
    Ts = np.repeat(np.stack([T for T, _ in cams]), 5, axis=0)
    Ks = np.repeat(np.stack([K for _, K in cams]), 5, axis=0)
    uv, H, z = projection_jacobians(Ts, Ks, X)
    for c, (T, K) in enumerate(cams):
        s = slice(5 * c, 5 * c + 5)
        uv1, H1, z1 = projection_jacobian(T, K, X[s])
        np.testing.assert_allclose(uv[s], uv1, rtol=1e-12)
        np.testing.assert_allclose(H[s], H1, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(z[s], z1, rtol=1e-12)
        assert (z1 > 0).all()
        # against a plain pinhole projection
        Xc = (X[s] - T[:3, 3]) @ T[:3, :3]
        ref = (Xc @ K.T)[:, :2] / Xc[:, 2:]
        np.testing.assert_allclose(uv1, ref, rtol=1e-12)


def test_jacobian_matches_central_differences():
    rng = np.random.default_rng(4)
    T, K = _camera(rng)
    X = _points_in_front(rng, T, 4)
    Ts, Ks = np.repeat(T[None], 4, 0), np.repeat(K[None], 4, 0)
    _, H, _ = projection_jacobians(Ts, Ks, X)
    h = 1e-6
    for i in range(3):
        dX = np.zeros(3)
        dX[i] = h
        num = (projection_jacobians(Ts, Ks, X + dX)[0] - projection_jacobians(Ts, Ks, X - dX)[0]) / (2 * h)
        np.testing.assert_allclose(H[:, :, i], num, rtol=1e-5, atol=1e-4)
