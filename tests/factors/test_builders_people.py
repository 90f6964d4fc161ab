"""The person factor builders of ``factors.builders`` (LiDAR priors, offsets and bone
vectors, joint smoothness, bone lengths, landmarks), each run on the synthetic scene's
truth and checked factor by factor by the builder mixin."""

from __future__ import annotations

import dataclasses
import functools

import gtsam
import numpy as np
import pytest

from freecap_graph.core.skeleton import SMPL24
from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import LIMB_JOINTS, GraphParams, LidarNoise
from tests.factors.factor_mixin import BuilderTestMixin, Built, Expected, check_linearization
from tests.factors.synthetic import make_scene

P = 1                                   # the person the builders run on
K_IDX = np.array([0, 1, 2, 4, 5, 7])    # its states: uneven steps on purpose
HUBER_K = 1.345
BONES = SMPL24.bones


@functools.cache
def _scene():
    return make_scene(seed=3, persons=2, frames=8, cameras=1)


@functools.cache
def _lidar_inputs():
    """LiDAR keypoints of person P at K_IDX (n, 24, 3) with a missed frame (state 3) and
    a missed joint, their confidences (one below ``min_conf``) and sigmas (n, 24)."""
    rng = np.random.default_rng(11)
    scene = _scene()
    kp = scene.gt_joints[P, K_IDX].copy()
    kp[3] = np.nan
    kp[1, 5] = np.nan
    conf = rng.uniform(0.3, 1.0, size=kp.shape[:2])
    conf[4, 9] = 0.01                                          # below min_conf: inf sigma
    range_m = np.linalg.norm(np.nan_to_num(kp[..., :2]), axis=-1)
    num_points = np.array([300, 120, 80, 300, 40, 500])[:, None]
    sigma = F.lidar_sigma_m(conf, range_m, num_points, GraphParams())
    return kp, sigma


def _joint_values(X: np.ndarray, k_idx=K_IDX, p=P) -> gtsam.Values:
    """Values of person p's joints X (n, 24, 3) at states k_idx."""
    v = gtsam.Values()
    for row, Xi in zip(keys.joint_key_table(p, k_idx), X):
        for j, k in enumerate(row):
            v.insert(k, Xi[j])
    return v


def _truth_and_perturbed(seed: int, extra: gtsam.Values | None = None):
    X = _scene().gt_joints[P, K_IDX]
    truth = _joint_values(X)
    perturbed = _joint_values(X + np.random.default_rng(seed).normal(scale=0.05, size=X.shape))
    if extra is not None:
        truth.insert(extra)
        perturbed.insert(extra)
    return truth, perturbed


def _observed(kp: np.ndarray, sigma: np.ndarray) -> list[tuple[int, int]]:
    return [(i, j) for i in range(kp.shape[0]) for j in range(kp.shape[1])
            if np.isfinite(kp[i, j, 0]) and np.isfinite(sigma[i, j])]


class TestAddLidarPriors(BuilderTestMixin):
    def build(self):
        kp, sigma = _lidar_inputs()
        g = gtsam.NonlinearFactorGraph()
        n = F.add_lidar_priors(g, P, K_IDX, kp, sigma, F.NoiseCache(HUBER_K))
        return Built(g, *_truth_and_perturbed(1), n)

    def expected(self):
        kp, sigma = _lidar_inputs()
        return [Expected(gtsam.PriorFactorPoint3, (keys.joint_key(P, j, int(K_IDX[i])),),
                         kp[i, j], np.full(3, sigma[i, j]))
                for i, j in _observed(kp, sigma)]

    def test_missed_frames_joints_and_low_confidence_get_no_prior(self):
        kp, sigma = _lidar_inputs()
        assert len(self.expected()) == 24 * len(K_IDX) - 24 - 2
        assert np.isinf(sigma[4, 9]) and not np.isfinite(kp[3]).any()


class TestAddLidarOffsets(BuilderTestMixin):
    """The keypoints as joint - offset, the offsets an AR(1) chain (inserted at zero)."""

    sigma_common_m = 0.08
    corr_time_s = 0.5
    rel = 0.4

    def build(self):
        kp, sigma = _lidar_inputs()
        g, offsets = gtsam.NonlinearFactorGraph(), gtsam.Values()
        n = F.add_lidar_offsets(g, offsets, P, K_IDX, _scene().problem.timestamps_s, kp,
                                sigma * self.rel, self.sigma_common_m, self.corr_time_s,
                                F.NoiseCache(HUBER_K))
        return Built(g, *_truth_and_perturbed(2, offsets), n)

    def expected(self):
        kp, sigma = _lidar_inputs()
        ok = keys.offset_keys(P, K_IDX)
        chain = [Expected(gtsam.PriorFactorPoint3, (k,), np.zeros(3)) for k in ok]
        chain += [Expected(gtsam.BetweenFactorPoint3, (a, b), np.zeros(3))
                  for a, b in zip(ok[:-1], ok[1:])]
        return chain + [Expected(gtsam.BetweenFactorPoint3,
                                 (ok[i], keys.joint_key(P, j, int(K_IDX[i]))), kp[i, j],
                                 np.full(3, self.rel * sigma[i, j]))
                        for i, j in _observed(kp, sigma)]

    def expected_count(self):  # the builder counts the keypoint factors only
        return len(self.expected()) - (2 * len(K_IDX) - 1)

    def test_offsets_are_inserted_at_zero(self):
        g, offsets = gtsam.NonlinearFactorGraph(), gtsam.Values()
        kp, sigma = _lidar_inputs()
        F.add_lidar_offsets(g, offsets, P, K_IDX, _scene().problem.timestamps_s, kp, sigma,
                            0.1, 1.0, F.NoiseCache(HUBER_K))
        assert list(offsets.keys()) == keys.offset_keys(P, K_IDX)
        for k in offsets.keys():
            np.testing.assert_array_equal(offsets.atPoint3(k), 0.0)

    def test_chain_is_the_ar1_information(self):
        # the chain's priors and steps together: exactly the inverse of the AR(1)'s
        # covariance s^2 exp(-|t_a - t_b| / corr_time) on each axis
        built = self._built()
        ok = keys.offset_keys(P, K_IDX)
        chain = gtsam.NonlinearFactorGraph()
        for i in range(built.graph.size()):
            f = built.graph.at(i)
            if set(f.keys()) <= set(ok):
                chain.add(f)
        assert chain.size() == 2 * len(ok) - 1
        order = gtsam.Ordering()
        for k in ok:
            order.push_back(k)
        info, _ = chain.linearize(built.truth).hessian(order)
        t = _scene().problem.timestamps_s[K_IDX]
        cov = self.sigma_common_m ** 2 * np.exp(-np.abs(t[:, None] - t[None]) / self.corr_time_s)
        for axis in range(3):
            np.testing.assert_allclose(np.linalg.inv(info[axis::3, axis::3]), cov, rtol=1e-9,
                                       atol=1e-15)

    def test_no_states_adds_nothing(self):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        assert F.add_lidar_offsets(g, v, P, np.zeros(0, np.int64), np.zeros(0),
                                   np.zeros((0, 24, 3)), np.zeros((0, 24)), 0.1, 1.0,
                                   F.NoiseCache(HUBER_K)) == 0
        assert g.size() == 0 and v.size() == 0


AT = np.array([True, False, True, True, True, False])   # state 3 (AT) has no keypoints


def _bone_params() -> GraphParams:
    return dataclasses.replace(GraphParams(), lidar=LidarNoise(sigma_m=0.08,
                                                               bone_vector_sigma_m=0.03))


class TestAddLidarBoneVectors(BuilderTestMixin):
    """Parent-to-child vectors at the states in ``at``, sigma scaled from the larger of
    the two joints' absolute sigmas."""

    def build(self):
        kp, sigma = _lidar_inputs()
        g, self.spans = gtsam.NonlinearFactorGraph(), {}
        n = F.add_lidar_bone_vectors(g, P, K_IDX, kp, sigma, BONES, _bone_params(),
                                     F.NoiseCache(HUBER_K), at=AT, spans=self.spans)
        return Built(g, *_truth_and_perturbed(3), n)

    def expected(self):
        kp, sigma = _lidar_inputs()
        ratio = 0.03 / 0.08
        out = []
        for i in np.flatnonzero(AT):
            for a, c in BONES:
                s = max(sigma[i, a], sigma[i, c]) * ratio
                if np.isfinite(kp[i, a, 0]) and np.isfinite(kp[i, c, 0]) and np.isfinite(s):
                    k = int(K_IDX[i])
                    out.append(Expected(gtsam.BetweenFactorPoint3,
                                        (keys.joint_key(P, a, k), keys.joint_key(P, c, k)),
                                        kp[i, c] - kp[i, a], np.full(3, s)))
        return out

    def test_spans_cover_each_states_vectors(self):
        built = self._built()
        assert sorted(self.spans) == [(P, int(k)) for k in K_IDX[AT]]
        for (_, k), (first, stop) in self.spans.items():
            got = {keys.decode(built.graph.at(i).keys()[0]).t for i in range(first, stop)}
            assert got == ({k} if stop > first else set())
        assert self.spans[(P, int(K_IDX[3]))][0] == self.spans[(P, int(K_IDX[3]))][1]

    def test_every_state_without_at(self):
        kp, sigma = _lidar_inputs()
        g = gtsam.NonlinearFactorGraph()
        n = F.add_lidar_bone_vectors(g, P, K_IDX, kp, sigma, BONES, _bone_params(),
                                     F.NoiseCache(HUBER_K))
        states = {keys.decode(g.at(i).keys()[0]).t for i in range(g.size())}
        assert n == g.size() and states == set(K_IDX.tolist()) - {int(K_IDX[3])}

    def test_zero_sigma_disables_them(self):
        kp, sigma = _lidar_inputs()
        g = gtsam.NonlinearFactorGraph()
        params = dataclasses.replace(GraphParams(), lidar=LidarNoise(bone_vector_sigma_m=0.0))
        assert F.add_lidar_bone_vectors(g, P, K_IDX, kp, sigma, BONES, params,
                                        F.NoiseCache(HUBER_K)) == 0
        assert g.size() == 0


def _smooth_params() -> GraphParams:
    return dataclasses.replace(GraphParams(), joint_smoothness=dataclasses.replace(
        GraphParams().joint_smoothness, sigma_accel_mps2=7.0, sigma_accel_limb_mps2=21.0))


class TestAddJointSmoothness(BuilderTestMixin):
    """Linearised, as the offline graph builds it, at a point that is not the truth."""

    def build(self):
        truth, perturbed = _truth_and_perturbed(4)
        lin_X = _scene().gt_joints[P, K_IDX] + 0.3
        g = gtsam.NonlinearFactorGraph()
        n = F.add_joint_smoothness(g, P, K_IDX, _scene().problem.timestamps_s, _smooth_params(),
                                   _joint_values(lin_X), lin_X)
        return Built(g, truth, perturbed, n)

    def expected(self):
        table = keys.joint_key_table(P, K_IDX)
        return [Expected(gtsam.LinearContainerFactor, (table[i][j], table[i + 1][j],
                                                         table[i + 2][j]))
                for i in range(len(K_IDX) - 2) for j in range(24)]

    def test_whitened_coefficients_are_the_acceleration_over_the_joints_sigma(self):
        built = self._built()
        t_s = _scene().problem.timestamps_s
        for f, e in self._pairs():
            j = keys.decode(e.keys[0]).j
            c = F.constant_velocity_coeffs(*(float(t_s[keys.decode(k).t]) for k in e.keys))
            sigma = 21.0 if j in LIMB_JOINTS else 7.0
            A, _ = f.linearize(built.truth).jacobian()
            np.testing.assert_allclose(A, np.hstack([ci / sigma * np.eye(3) for ci in c]),
                                       rtol=1e-12)

    def test_default_linearisation_point_is_the_same_factor(self):
        built = self._built()
        g = gtsam.NonlinearFactorGraph()
        F.add_joint_smoothness(g, P, K_IDX, _scene().problem.timestamps_s, _smooth_params())
        assert g.size() == built.graph.size()
        for i in range(g.size()):
            assert g.at(i).error(built.perturbed) == pytest.approx(
                built.graph.at(i).error(built.perturbed), rel=1e-9)


LENGTH_SKIPPED = 6


def _lengths() -> np.ndarray:
    X = _scene().gt_joints[P, 0]
    lengths = np.array([np.linalg.norm(X[c] - X[a]) for a, c in BONES])
    lengths[LENGTH_SKIPPED] = np.nan
    return lengths


class TestAddBoneLengths(BuilderTestMixin):
    sigma_m = 0.013

    def build(self):
        g = gtsam.NonlinearFactorGraph()
        n = F.add_bone_lengths(g, P, K_IDX, _lengths(), BONES, self.sigma_m,
                               F.NoiseCache(HUBER_K))
        return Built(g, *_truth_and_perturbed(5), n)

    def expected(self):
        lengths = _lengths()
        return [Expected(gtsam.RangeFactor3, (keys.joint_key(P, a, int(k)),
                                              keys.joint_key(P, c, int(k))),
                         float(lengths[b]), np.array([self.sigma_m]))
                for k in K_IDX for b, (a, c) in enumerate(BONES) if b != LENGTH_SKIPPED]


class TestLandmarkFactors(BuilderTestMixin):
    """``landmark_factor`` for one- and two-joint keypoints, linearised at initial values
    where each relation holds, as the offline graph builds them."""

    joints = ((16,), (1, 4), (12, 15))
    weights = (np.array([1.0]), np.array([0.7, 0.3]), np.array([0.25, 0.75]))
    sigma_m = (0.02, 0.05, 0.011)

    def _landmarks(self, X: np.ndarray) -> gtsam.Values:
        v = gtsam.Values()
        for i, k in enumerate(K_IDX):
            for m, (js, w) in enumerate(zip(self.joints, self.weights)):
                v.insert(keys.landmark_key(P, m, int(k)), w @ X[i, list(js)])
        return v

    def build(self):
        X = _scene().gt_joints[P, K_IDX]
        truth = _joint_values(X)
        truth.insert(self._landmarks(X))
        Xp = X + np.random.default_rng(6).normal(scale=0.05, size=X.shape)
        init = _joint_values(Xp)
        init.insert(self._landmarks(Xp))
        g = gtsam.NonlinearFactorGraph()
        table = keys.joint_key_table(P, K_IDX)
        for i, k in enumerate(K_IDX):
            for m, (js, w, s) in enumerate(zip(self.joints, self.weights, self.sigma_m)):
                g.add(F.landmark_factor(keys.landmark_key(P, m, int(k)),
                                        [table[i][j] for j in js], w, s,
                                        noise_model=gtsam.noiseModel.Isotropic.Sigma(3, s),
                                        linearization_point=init))
        perturbed = gtsam.Values(init)
        rng = np.random.default_rng(7)
        for key in perturbed.keys():
            perturbed.update(key, perturbed.atPoint3(key) + rng.normal(scale=0.02, size=3))
        return Built(g, truth, perturbed, g.size())

    def expected(self):
        table = keys.joint_key_table(P, K_IDX)
        return [Expected(gtsam.LinearContainerFactor,
                         (keys.landmark_key(P, m, int(k)), *(table[i][j] for j in js)))
                for i, k in enumerate(K_IDX) for m, js in enumerate(self.joints)]

    def test_whitened_coefficients(self):
        built = self._built()
        for f, e in self._pairs():
            m = keys.decode(e.keys[0]).j
            A, _ = f.linearize(built.truth).jacobian()
            want = np.hstack([np.eye(3)] + [-w * np.eye(3) for w in self.weights[m]])
            np.testing.assert_allclose(A, want / self.sigma_m[m], rtol=1e-12)


def test_smoothness_of_a_short_track_adds_nothing():
    g = gtsam.NonlinearFactorGraph()
    assert F.add_joint_smoothness(g, P, K_IDX[:2], _scene().problem.timestamps_s,
                                  GraphParams()) == 0
    assert g.size() == 0


def test_constant_velocity_factor_passes_the_mixin_at_a_random_point():
    f = F.constant_velocity_factor(1, 2, 3, (0.0, 0.1, 0.25), 8.0)
    v = gtsam.Values()
    for k, x in zip((1, 2, 3), np.random.default_rng(0).normal(size=(3, 3))):
        v.insert(k, x)
    check_linearization(f, v)
