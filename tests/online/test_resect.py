"""Camera resection of the online camera stage: its closed-form pose Jacobian against
numerical derivatives through GTSAM's Pose3 retract, and the solve itself."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from freecap_graph.online.camera_stage import pose_jacobian, resect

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


def _people(seed: int, G: int = 4, per: int = 12, offset_m: float = 0.08):
    """Points of G people (per points each, 8-14 m away), each person's points shifted by
    one common world offset (a LiDAR front-end's common error)."""
    rng = np.random.default_rng(seed)
    T = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3)), rng.normal(0, 2, 3))
    centres = np.c_[rng.uniform(-3, 3, (G, 2)), rng.uniform(8, 14, G)]
    Xc = np.concatenate([c + rng.normal(0, [0.25, 0.5, 0.15], (per, 3)) for c in centres])
    X_true = np.array([T.transformFrom(p) for p in Xc])
    group = np.repeat(np.arange(G), per)
    c = rng.normal(0, offset_m, (G, 3))
    return T, X_true, X_true + c[group], group, rng


def test_grouped_resection_estimates_each_persons_offset():
    """Points of 4 people, each person's LiDAR points off by one 8 cm offset: estimating
    the offsets (with their prior) lands nearer the true pose than treating every point as
    independent, over 20 scenes, and the pose covariance with the offsets marginalised
    is larger (the ungrouped one is over-confident); and no point is gated out."""
    err_g, err_i = [], []
    for seed in range(20):
        T, X_true, X, group, rng = _people(seed)
        uv = _project(T, X_true) + rng.normal(0, 1.0, (len(X), 2))
        s = np.full(len(X), 1.0)
        mi = resect(T.matrix(), K, X, uv, s)
        mg = resect(T.matrix(), K, X, uv, s, group=group, common_sigma_m=0.08)
        err_i.append(np.linalg.norm(gtsam.Pose3(mi.wTc).localCoordinates(T)[3:]))
        err_g.append(np.linalg.norm(gtsam.Pose3(mg.wTc).localCoordinates(T)[3:]))
        # (on the same points: the independent solve's gate left out)
        mi_all = resect(T.matrix(), K, X, uv, s, gate_sigmas=np.inf)
        assert np.trace(mg.cov[3:, 3:]) > 2 * np.trace(mi_all.cov[3:, 3:])
        # (the independent solve can only explain the offsets by gating points out)
        assert mg.num_points == len(X) >= mi.num_points
    assert np.mean(err_g) < 0.8 * np.mean(err_i)


def test_grouped_resection_covariance_is_the_marginal_of_the_full_system():
    """The pose covariance equals the pose block of the inverse of the whole Gauss-Newton
    information over [pose; offsets] (prior on the offsets included), at the solution."""
    T, X_true, X, group, rng = _people(3, G=3, per=10)
    uv = _project(T, X_true) + rng.normal(0, 0.5, (len(X), 2))
    sc = 0.05
    m = resect(T.matrix(), K, X, uv, np.full(len(X), 1.0), huber_k=1e9, group=group,
               common_sigma_m=sc)
    # the full information, by numerical derivatives of the projection at the solution:
    # pose (retract) and each person's offset
    Ts = gtsam.Pose3(m.wTc)

    def proj(Tp, Xp):
        return _project(Tp, Xp)
    # the offsets at the solution are those minimising the objective given the pose: solve
    # them by Gauss-Newton here, independently of the implementation
    G = 3
    c = np.zeros((G, 3))
    eps = 1e-6
    for _ in range(10):
        r = (uv - proj(Ts, X + c[group])).reshape(-1)
        A = np.zeros((len(r), 3 * G))
        for k in range(3 * G):
            d = np.zeros((G, 3))
            d.flat[k] = eps
            A[:, k] = ((proj(Ts, X + (c + d)[group]) - proj(Ts, X + (c - d)[group]))
                       / (2 * eps)).reshape(-1)
        Hc = A.T @ A + np.eye(3 * G) / sc ** 2
        c = c + np.linalg.solve(Hc, A.T @ r - c.reshape(-1) / sc ** 2).reshape(G, 3)
    Jt = np.zeros((2 * len(X), 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        Jt[:, k] = ((proj(Ts.retract(d), X + c[group]) - proj(Ts.retract(-d), X + c[group]))
                    / (2 * eps)).reshape(-1)
    Jfull = np.c_[Jt, A]
    Hfull = Jfull.T @ Jfull
    Hfull[6:, 6:] += np.eye(3 * G) / sc ** 2
    cov_ref = np.linalg.inv(Hfull)[:6, :6]
    np.testing.assert_allclose(m.cov, cov_ref, rtol=2e-3, atol=1e-12)


def test_grouped_resection_without_offsets_is_close_to_independent():
    T, X_true, _, group, rng = _people(5)
    uv = _project(T, X_true) + rng.normal(0, 1.0, (len(X_true), 2))
    s = np.full(len(X_true), 1.0)
    mi = resect(T.matrix(), K, X_true, uv, s)
    mg = resect(T.matrix(), K, X_true, uv, s, group=group, common_sigma_m=1e-4)
    np.testing.assert_allclose(mg.wTc, mi.wTc, atol=1e-5)
    np.testing.assert_allclose(mg.cov, mi.cov, rtol=1e-3)


def test_grouped_resection_takes_groups_in_any_order_but_together():
    T, X_true, X, group, rng = _people(7, G=3, per=10)
    uv = _project(T, X_true) + rng.normal(0, 1.0, (len(X), 2))
    s = np.full(len(X), 1.0)
    m = resect(T.matrix(), K, X, uv, s, group=group, common_sigma_m=0.08)
    # the same points with the labels renamed (descending): the same solve
    m2 = resect(T.matrix(), K, X, uv, s, group=2 - group, common_sigma_m=0.08)
    np.testing.assert_allclose(m2.wTc, m.wTc, atol=1e-12)
    split = group.copy()
    split[:3] = 2                                        # person 2 in two runs
    with pytest.raises(ValueError, match="together"):
        resect(T.matrix(), K, X, uv, s, group=split, common_sigma_m=0.08)
    with pytest.raises(ValueError, match="shape"):
        resect(T.matrix(), K, X, uv, s, group=group[:-1], common_sigma_m=0.08)
    # a person whose points are all unusable is simply absent
    s_off = np.where(group == 1, np.inf, s)
    m3 = resect(T.matrix(), K, X, uv, s_off, group=group, common_sigma_m=0.08)
    assert m3 is not None and m3.num_points == int((group != 1).sum())
