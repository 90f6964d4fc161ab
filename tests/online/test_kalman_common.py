"""The Kalman person stage's per-person LiDAR bias (``lidar_common_sigma_m``): a camera
that sees some joints corrects the others too."""

from __future__ import annotations

import numpy as np

from freecap_graph.core.projection import projection_jacobian
from freecap_graph.online.kalman import CameraRows, KalmanBank, KalmanParams

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])


def _run(common_sigma_m: float, seed: int = 0, frames: int = 30):
    """A still person 8 m in front of a camera looking along +x; the LiDAR keypoints carry
    a common 12 cm offset (sideways and up) and 1 cm of their own noise; the camera sees
    every joint but the pelvis (0), with 1 px noise. Returns the pelvis error (m)
    perpendicular to the camera ray, and that of a seen joint."""
    rng = np.random.default_rng(seed)
    X = np.column_stack([8.0 + rng.normal(0, 0.1, 24), rng.normal(0, 0.25, 24),
                         1.0 + rng.normal(0, 0.4, 24)])
    wTc = np.eye(4)
    wTc[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    offset = np.array([0.0, 0.12, 0.08])
    p = KalmanParams(lidar_common_sigma_m=common_sigma_m, sigma_accel_mps2=0.5)
    bank = KalmanBank(p, lag_frames=5)
    seen = np.arange(1, 24)
    for k in range(frames):
        z = X + offset + rng.normal(0, 0.01, (24, 3))
        uv = projection_jacobian(wTc, K, X[seen])[0] + rng.normal(0, 1.0, (23, 2))
        cams = {7: [CameraRows(wTc, K, seen, uv, np.full(23, 2.0), np.zeros((23, 3)))]}
        bank.step(k, 0.1 * k, {7: (z, np.full(24, 0.02))}, cams)
    est = bank.newest()[7]
    lateral = lambda e: np.linalg.norm((e - X)[:, 1:], axis=-1)   # perpendicular to +x
    return float(lateral(est)[0]), float(lateral(est)[5])


def test_a_common_bias_carries_the_camera_correction_to_unseen_joints():
    pelvis_ind, seen_ind = _run(0.0)
    pelvis_com, seen_com = _run(0.1)
    # independent joints: the 2 cm LiDAR sigma holds every joint near the LiDAR, and the
    # unseen pelvis keeps all of the common offset (14 cm)
    assert pelvis_ind > 0.1 and seen_ind > 0.05
    # with the bias, the seen joints reveal the common offset, and the pelvis loses it too
    assert seen_com < 0.03 and pelvis_com < 0.03


def test_no_bias_when_off():
    bank = KalmanBank(KalmanParams(lidar_common_sigma_m=0.0), lag_frames=3)
    z = np.ones((24, 3))
    bank.step(0, 0.0, {1: (z, np.full(24, 0.05))}, {})
    assert np.all(bank.c == 0)


def test_inv3_is_the_inverse():
    from freecap_graph.online.kalman import inv3
    rng = np.random.default_rng(1)
    A = rng.normal(size=(7, 4, 3, 3))
    A = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(3)
    np.testing.assert_allclose(inv3(A) @ A, np.broadcast_to(np.eye(3), A.shape), atol=1e-9)
    np.testing.assert_allclose(inv3(A), np.linalg.inv(A), rtol=1e-9, atol=1e-12)


def test_nanmedian_by_sorting_equals_numpy():
    import warnings

    from freecap_graph.online.kalman_stage import nanmedian0 as _nanmedian0
    rng = np.random.default_rng(4)
    for n in (1, 2, 7, 50):
        D = rng.normal(size=(n, 23))
        D[rng.random(D.shape) < 0.3] = np.nan
        D[:, 3] = np.nan                                  # an all-NaN column
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = np.nanmedian(D, axis=0)
        np.testing.assert_array_equal(_nanmedian0(D), ref)
