"""Camera resection of the online camera stage: its closed-form pose Jacobian against
numerical derivatives through GTSAM's Pose3 retract, and the solve itself."""

from __future__ import annotations

import gtsam
import numpy as np

from freecap_graph.smoothing.camera_stage import pose_jacobian, resect

K = np.array([[900.0, 0.0, 640.0], [0.0, 880.0, 360.0], [0.0, 0.0, 1.0]])


def _scene(seed: int, n: int = 60):
    rng = np.random.default_rng(seed)
    T = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.4, 3)), rng.normal(0, 2, 3))
    Xc = np.c_[rng.uniform(-3, 3, (n, 2)), rng.uniform(2, 15, n)]
    X = np.array([T.transformFrom(p) for p in Xc])
    return T, X, rng


def _project(T: gtsam.Pose3, X: np.ndarray) -> np.ndarray:
    cam = gtsam.PinholeCameraCal3_S2(T, gtsam.Cal3_S2(K[0, 0], K[1, 1], 0.0, K[0, 2], K[1, 2]))
    return np.array([cam.project(p) for p in X])


def test_pose_jacobian_matches_numerical_derivative_of_the_retract():
    T, X, _ = _scene(0, 12)
    Xc = np.array([T.transformTo(p) for p in X])
    J = pose_jacobian(Xc, K[0, 0], K[1, 1])
    eps = 1e-6
    num = np.zeros((len(X), 2, 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        num[:, :, i] = (_project(T.retract(d), X) - _project(T.retract(-d), X)) / (2 * eps)
    np.testing.assert_allclose(J, num, rtol=1e-5, atol=1e-4)


def test_resect_recovers_the_pose_and_rejects_outliers():
    T, X, rng = _scene(1)
    uv = _project(T, X) + rng.normal(0, 1.0, (len(X), 2))
    uv[:4] += 150.0                                    # gross outliers: gated out
    start = T.retract(np.r_[0.05, -0.04, 0.03, 0.2, -0.1, 0.15]).matrix()
    m = resect(start, K, X, uv, np.full(len(X), 1.0))
    assert m is not None
    err = gtsam.Pose3(m.wTc).localCoordinates(T)
    assert np.linalg.norm(err[:3]) < 2e-3 and np.linalg.norm(err[3:]) < 2e-2
    assert m.num_points == len(X) - 4 and m.rms_px < 2.0
    # the covariance is the inverse information, symmetric positive definite
    np.testing.assert_allclose(m.cov, m.cov.T)
    assert np.all(np.linalg.eigvalsh(m.cov) > 0)


def test_resect_needs_enough_points():
    T, X, _ = _scene(2, 5)
    assert resect(T.matrix(), K, X, _project(T, X), np.ones(5), min_points=6) is None
