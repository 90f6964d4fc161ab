"""Residual and Jacobian tests for every factor the graph builds (see factor_mixin)."""

from __future__ import annotations

import math

import cv2
import gtsam
import numpy as np
import pytest

from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams
from tests.factors.factor_mixin import FactorTestMixin

RNG_SEED = 7


def _pose(rng, scale_t=2.0):
    R = gtsam.Rot3.Expmap(rng.normal(scale=0.6, size=3))
    return gtsam.Pose3(R, rng.normal(scale=scale_t, size=3))


def _values(**kv):
    v = gtsam.Values()
    for k, x in kv.items():
        v.insert(int(k[1:]) if k.startswith("k") else k, x)
    return v


class TestProjectionFactor(FactorTestMixin):
    """GenericProjectionFactorCal3_S2 with the Gaussian model (the Huber variant is checked
    below: the mixin's Jacobian check applies to the unweighted whitening)."""

    def make(self):
        rng = np.random.default_rng(RNG_SEED)
        wTc = _pose(rng)
        # a point in front of the camera
        P = wTc.transformFrom(np.array([0.3, -0.2, 6.0]))
        cal = gtsam.Cal3_S2(1000.0, 1000.0, 0.0, 960.0, 540.0)
        uv = gtsam.PinholeCameraCal3_S2(wTc, cal).project(P)
        ck, lk = keys.camera_key(0, 3), keys.joint_key(1, 4, 3)
        f = gtsam.GenericProjectionFactorCal3_S2(uv, gtsam.noiseModel.Isotropic.Sigma(2, 3.0),
                                                 ck, lk, cal)
        gt = gtsam.Values()
        gt.insert(ck, wTc)
        gt.insert(lk, P)
        v = gtsam.Values()
        v.insert(ck, wTc.retract(rng.normal(scale=0.02, size=6)))
        v.insert(lk, P + rng.normal(scale=0.05, size=3))
        return f, gt, v

    def test_matches_opencv_projection(self):
        f, gt, v = self.make()
        ck, lk = f.keys()
        wTc, P = v.atPose3(ck), v.atPoint3(lk)
        R, t = wTc.rotation().matrix(), wTc.translation()
        K = np.array([[1000.0, 0, 960], [0, 1000, 540], [0, 0, 1]])
        uv_cv, _ = cv2.projectPoints(P[None], cv2.Rodrigues(R.T)[0], -R.T @ t, K, np.zeros(5))
        np.testing.assert_allclose(f.unwhitenedError(v) + f.measured(), uv_cv.ravel(), atol=1e-9)

    def test_huber_error_is_rho_of_whitened_norm(self):
        f, _, v = self.make()
        nm = F.NoiseCache(1.345).robust_px(3.0)
        fr = f.cloneWithNewNoiseModel(nm) if hasattr(f, "cloneWithNewNoiseModel") else None
        e = np.linalg.norm(f.unwhitenedError(v)) / F._qsigma(3.0)
        k = 1.345
        rho = 0.5 * e * e if e <= k else k * (e - k / 2)
        assert F._qsigma(3.0) == pytest.approx(3.0, rel=0.011)  # 2 % log-grid quantisation
        assert fr.error(v) == pytest.approx(rho, rel=1e-9)


class TestLidarPrior(FactorTestMixin):
    def make(self):
        rng = np.random.default_rng(RNG_SEED)
        z = rng.normal(size=3)
        k = keys.joint_key(0, 7, 11)
        f = gtsam.PriorFactorPoint3(k, z, F.NoiseCache(1.345).iso(3, 0.05))
        gt = gtsam.Values()
        gt.insert(k, z)
        v = gtsam.Values()
        v.insert(k, z + rng.normal(scale=0.1, size=3))
        return f, gt, v


class TestBoneLength(FactorTestMixin):
    def make(self):
        rng = np.random.default_rng(RNG_SEED)
        a = rng.normal(size=3)
        b = a + np.array([0.1, -0.35, 0.05])
        ka, kb = keys.joint_key(0, 1, 2), keys.joint_key(0, 4, 2)
        f = gtsam.RangeFactor3(ka, kb, float(np.linalg.norm(b - a)),
                               gtsam.noiseModel.Isotropic.Sigma(1, 0.02))
        gt = gtsam.Values()
        gt.insert(ka, a)
        gt.insert(kb, b)
        v = gtsam.Values()
        v.insert(ka, a + rng.normal(scale=0.05, size=3))
        v.insert(kb, b + rng.normal(scale=0.05, size=3))
        return f, gt, v


class TestCameraBetween(FactorTestMixin):
    def make(self):
        rng = np.random.default_rng(RNG_SEED)
        x0 = _pose(rng)
        k0, k1 = keys.camera_key(1, 0), keys.camera_key(1, 1)
        f = gtsam.BetweenFactorPose3(k0, k1, gtsam.Pose3(), F.camera_between_noise(0.1, GraphParams()))
        gt = gtsam.Values()
        gt.insert(k0, x0)
        gt.insert(k1, x0)
        v = gtsam.Values()
        v.insert(k0, x0.retract(rng.normal(scale=0.05, size=6)))
        v.insert(k1, x0.retract(rng.normal(scale=0.05, size=6)))
        return f, gt, v


class TestCameraPrior(FactorTestMixin):
    def make(self):
        rng = np.random.default_rng(RNG_SEED)
        x0 = _pose(rng)
        k = keys.camera_key(0, 5)
        graph = gtsam.NonlinearFactorGraph()
        wTc = np.stack([np.eye(4)] * 5 + [x0.matrix()])
        F.add_camera_priors(graph, 0, np.array([5]), wTc, GraphParams())
        f = graph.at(0)
        gt = gtsam.Values()
        gt.insert(k, x0)
        v = gtsam.Values()
        v.insert(k, x0.retract(rng.normal(scale=0.1, size=6)))
        return f, gt, v


def cv_residual(x0, x1, x2, t, sigma):
    """Reference numpy residual of the constant-velocity factor (whitened)."""
    c0, c1, c2 = F.constant_velocity_coeffs(*t)
    return (c0 * x0 + c1 * x1 + c2 * x2) / sigma


class TestConstantVelocity:
    """The LinearContainerFactor has no noise model of its own; it is checked against the
    numpy reference residual and against an equivalent Python CustomFactor."""

    t = (0.0, 0.1, 0.25)  # uneven steps on purpose
    sigma = 8.0

    def _make(self):
        rng = np.random.default_rng(RNG_SEED)
        ks = [keys.joint_key(2, 5, i) for i in range(3)]
        f = F.constant_velocity_factor(*ks, self.t, self.sigma)
        xs = [rng.normal(size=3) for _ in range(3)]
        v = gtsam.Values()
        for k, x in zip(ks, xs):
            v.insert(k, x)
        return f, ks, xs, v

    def test_zero_at_constant_velocity(self):
        f, ks, _, _ = self._make()
        v = gtsam.Values()
        vel = np.array([1.0, -0.5, 0.2])
        for k, ti in zip(ks, self.t):
            v.insert(k, np.array([3.0, 1.0, 0.0]) + vel * ti)
        assert f.error(v) < 1e-20

    def test_error_matches_reference(self):
        f, _, xs, v = self._make()
        r = cv_residual(*xs, self.t, self.sigma)
        assert f.error(v) == pytest.approx(0.5 * r @ r, rel=1e-12)

    def test_linearized_at_a_nonzero_point_is_the_same_factor(self):
        # bulk building linearizes at the initial values (no Values of zeros to keep)
        f, ks, xs, v = self._make()
        rng = np.random.default_rng(RNG_SEED + 1)
        point = gtsam.Values()
        for k in ks:
            point.insert(k, rng.normal(size=3))
        c = F.constant_velocity_coeffs(*self.t)
        acc = sum(ci * point.atPoint3(k) for ci, k in zip(c, ks))
        g = F.constant_velocity_factor(*ks, self.t, self.sigma, linearization_point=point,
                                       accel_at_point_mps2=acc)
        assert g.error(v) == pytest.approx(f.error(v), rel=1e-10)
        assert g.error(point) == pytest.approx(0.5 * (acc @ acc) / self.sigma ** 2, rel=1e-10)
        a, b = f.linearize(v).jacobian(), g.linearize(v).jacobian()
        np.testing.assert_allclose(b[0], a[0], rtol=1e-12)
        np.testing.assert_allclose(b[1], a[1], rtol=1e-9, atol=1e-12)

    def test_uniform_steps_reduce_to_second_difference(self):
        c0, c1, c2 = F.constant_velocity_coeffs(0.0, 0.1, 0.2)
        np.testing.assert_allclose(np.array([c0, c1, c2]) * 0.01, [1, -2, 1], rtol=1e-12)

    def test_linearisation_matches_custom_factor(self):
        f, ks, xs, v = self._make()
        c = F.constant_velocity_coeffs(*self.t)

        def err(this, values, H):
            x = [values.atPoint3(this.keys()[i]) for i in range(3)]
            if H is not None:
                for i in range(3):
                    H[i] = c[i] * np.eye(3)
            return c[0] * x[0] + c[1] * x[1] + c[2] * x[2]

        cf = gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, self.sigma), ks, err)
        A1, b1 = f.linearize(v).jacobian()
        A2, b2 = cf.linearize(v).jacobian()
        np.testing.assert_allclose(A1, A2, rtol=1e-12)
        np.testing.assert_allclose(b1, b2, rtol=1e-9, atol=1e-12)
        assert f.error(v) == pytest.approx(cf.error(v), rel=1e-12)


class TestLandmark:
    """``landmark - sum_i w_i J_i = 0``: a COCO keypoint as an affine combination of two
    SMPL joints (a LinearContainerFactor, checked against its reference residual and an
    equivalent CustomFactor)."""

    w = np.array([0.7, 0.3])
    sigma = 0.01

    def _make(self, **kw):
        rng = np.random.default_rng(RNG_SEED)
        lk = keys.landmark_key(1, 5, 3)
        jk = [keys.joint_key(1, 1, 3), keys.joint_key(1, 4, 3)]
        v = gtsam.Values()
        for k in (lk, *jk):
            v.insert(k, rng.normal(size=3))
        return F.landmark_factor(lk, jk, self.w, self.sigma, **kw), lk, jk, v

    def _residual(self, lk, jk, v):
        return v.atPoint3(lk) - self.w[0] * v.atPoint3(jk[0]) - self.w[1] * v.atPoint3(jk[1])

    def test_zero_where_the_relation_holds_and_reference_elsewhere(self):
        f, lk, jk, v = self._make()
        r = self._residual(lk, jk, v)
        assert f.error(v) == pytest.approx(0.5 * (r @ r) / self.sigma ** 2, rel=1e-12)
        v.update(lk, self.w[0] * v.atPoint3(jk[0]) + self.w[1] * v.atPoint3(jk[1]))
        assert f.error(v) < 1e-20

    def test_linearisation_matches_custom_factor(self):
        f, lk, jk, v = self._make()

        def err(this, values, H):
            if H is not None:
                H[0], H[1], H[2] = np.eye(3), -self.w[0] * np.eye(3), -self.w[1] * np.eye(3)
            return self._residual(lk, jk, values)

        cf = gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, self.sigma), [lk, *jk], err)
        A1, b1 = f.linearize(v).jacobian()
        A2, b2 = cf.linearize(v).jacobian()
        np.testing.assert_allclose(A1, A2, rtol=1e-12)
        np.testing.assert_allclose(b1, b2, rtol=1e-9, atol=1e-9)

    def test_linearized_at_initial_values_where_it_holds_is_the_same_factor(self):
        # bulk building passes the initial values, the landmark at its joints' combination
        f, lk, jk, v = self._make()
        point = gtsam.Values(v)
        point.update(lk, self.w[0] * v.atPoint3(jk[0]) + self.w[1] * v.atPoint3(jk[1]))
        g = F.landmark_factor(lk, jk, self.w, self.sigma,
                              noise_model=gtsam.noiseModel.Isotropic.Sigma(3, self.sigma),
                              linearization_point=point)
        assert g.error(point) < 1e-20
        assert g.error(v) == pytest.approx(f.error(v), rel=1e-10)

    def test_more_than_two_joints_is_an_error(self):
        with pytest.raises(ValueError, match="one or two"):
            F.landmark_factor(1, [2, 3, 4], np.ones(3) / 3, 0.01)


def test_lidar_sigma_grows_with_range_and_fewer_points():
    p = GraphParams()
    s0 = p.lidar.sigma_m
    s = F.lidar_sigma_m(np.array([1.0, 1.0, 1.0, 0.5, 0.01]), np.array([0.0, 15.0, 0.0, 0.0, 0.0]),
                        np.array([300, 300, 75, 300, 300]), p)
    assert s[0] == pytest.approx(s0)
    assert s[1] == pytest.approx(2 * s0)   # range_ref_m = 15: doubles at 15 m
    assert s[2] == pytest.approx(2 * s0)   # a quarter of points_ref: sqrt(4)
    assert s[3] == pytest.approx(2 * s0)   # half confidence
    assert math.isinf(s[4])


def test_reprojection_sigma_inflated_by_offset():
    p = GraphParams()
    s = F.reprojection_sigma_px(np.array([1.0, 1.0]), np.array([0.0, 0.06]), np.array([6.0, 6.0]),
                                1000.0, p)
    s0 = p.reprojection.sigma_px
    assert s[0] == pytest.approx(s0)
    assert s[1] == pytest.approx(math.hypot(s0, 10.0))  # 6 cm at 6 m with f = 1000 px


class TestCameraConstantVelocity(FactorTestMixin):
    def make(self):
        rng = np.random.default_rng(RNG_SEED)
        x0 = _pose(rng)
        xi = np.array([0.1, -0.2, 0.4, 1.0, 0.2, -0.1])
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        wTc = np.stack([x0.matrix(), x0.retract(xi * 0.1).matrix()])
        F.add_camera_wnoa(graph, values, 0, np.array([0, 1]), np.array([0.0, 0.1]), wTc,
                          GraphParams())
        f = graph.at(1)  # graph.at(0) is the weak twist prior
        gt = gtsam.Values()
        for k in (keys.camera_key(0, 0), keys.camera_key(0, 1)):
            gt.insert(k, gtsam.Pose3(wTc[0 if k == keys.camera_key(0, 0) else 1]))
        for k in (keys.camera_velocity_key(0, 0), keys.camera_velocity_key(0, 1)):
            gt.insert(k, xi)
        v = gtsam.Values()
        for k in gt.keys():
            try:
                v.insert(k, gt.atPose3(k).retract(rng.normal(scale=0.05, size=6)))
            except RuntimeError:
                v.insert(k, gt.atVector(k) + rng.normal(scale=0.1, size=6))
        return f, gt, v

    def test_twists_initialised_from_finite_differences(self):
        f, gt, _ = self.make()
        rng = np.random.default_rng(RNG_SEED)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        x0 = _pose(rng)
        xi = np.array([0.1, -0.2, 0.4, 1.0, 0.2, -0.1])
        wTc = np.stack([x0.matrix(), x0.retract(xi * 0.1).matrix()])
        F.add_camera_wnoa(graph, values, 0, np.array([0, 1]), np.array([0.0, 0.1]), wTc, GraphParams())
        np.testing.assert_allclose(values.atVector(keys.camera_velocity_key(0, 0)), xi, atol=1e-9)
