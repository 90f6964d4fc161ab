"""The factor makers and sigma rules of ``factors.builders`` on their own: the
constant-velocity and landmark factors against reference residuals and equivalent
CustomFactors, the LiDAR and pixel sigmas, and the noise cache. The ``add_*`` builders
are tested through the builder mixin (``test_builders_*.py``)."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams

RNG_SEED = 7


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


class TestNoiseCache:
    """Sigmas on a 2 % log grid (at most half a step, 1 %, from the one asked for), one
    model per grid value, a Huber kernel of the given threshold on pixel models."""

    def test_iso_is_within_half_a_step_and_shared(self):
        cache = F.NoiseCache(1.345)
        for s in (0.003, 0.05, 0.09, 1.0, 17.0):
            m = cache.iso(3, s)
            assert m.dim() == 3
            np.testing.assert_allclose(m.sigmas(), s, rtol=0.0101)
            q = float(m.sigmas()[0])  # a grid value: 0.1 % either side is the same model
            assert cache.iso(3, q * 1.001) is m and cache.iso(3, q / 1.001) is m
            assert cache.iso(3, q * 1.03) is not m
            assert cache.iso(2, s) is not m

    def test_robust_px_is_huber_on_the_sigma(self):
        cache = F.NoiseCache(2.5)
        m = cache.robust_px(3.0)
        assert isinstance(m, gtsam.noiseModel.Robust)
        assert isinstance(m.robust(), gtsam.noiseModel.mEstimator.Huber)
        assert m.robust().weight(10.0) == pytest.approx(0.25)   # k / e above k
        assert m.robust().weight(2.0) == 1.0
        np.testing.assert_allclose(m.noise().sigmas(), 3.0, rtol=0.0101)
        q = float(m.noise().sigmas()[0])
        assert cache.robust_px(q * 1.001) is m and cache.robust_px(q * 1.03) is not m

    def test_many_maps_each_entry_and_skips_non_finite(self):
        cache = F.NoiseCache(1.345)
        s = np.array([[0.05, np.inf], [np.nan, 0.2]])
        iso, rob = cache.iso_many(3, s), cache.robust_px_many(s)
        assert iso.shape == rob.shape == s.shape
        assert iso[0, 1] is None and iso[1, 0] is None and rob[0, 1] is None
        assert iso[0, 0] is cache.iso(3, 0.05) and iso[1, 1] is cache.iso(3, 0.2)
        assert rob[1, 1] is cache.robust_px(0.2)
