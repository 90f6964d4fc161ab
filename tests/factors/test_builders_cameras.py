"""The camera factor builders of ``factors.builders`` (random-walk and constant-velocity
chains, weak priors, reprojections), each run on synthetic truth and checked factor by
factor by the builder mixin."""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import gtsam
import numpy as np

from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import CameraPrior, CameraSmoothness, GraphParams
from tests.factors.factor_mixin import BuilderTestMixin, Built, Expected
from tests.factors.synthetic import make_scene

C = 1                                  # the camera the builders run on
K_IDX = np.array([0, 1, 3, 4, 7])      # its states: uneven steps on purpose
T_S = np.arange(8) / 10.0
XI = np.array([0.1, -0.2, 0.4, 1.0, 0.2, -0.1])   # body twist [omega; v] of the truth
PARAMS = dataclasses.replace(
    GraphParams(), camera_smoothness=CameraSmoothness(45.0, 1.5, "constant_velocity", 90.0, 3.0),
    camera_prior=CameraPrior(20.0, 4.0))


def _poses(seed: int = 0) -> np.ndarray:
    """(8, 4, 4) wTc on a constant body twist XI from a random start."""
    rng = np.random.default_rng(seed)
    x0 = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(scale=0.6, size=3)), rng.normal(size=3))
    return np.stack([x0.compose(gtsam.Pose3.Expmap(XI * t)).matrix() for t in T_S])


def _camera_values(wTc: np.ndarray, k_idx=K_IDX) -> gtsam.Values:
    v = gtsam.Values()
    for k in k_idx:
        v.insert(keys.camera_key(C, int(k)), gtsam.Pose3(wTc[k]))
    return v


def _perturbed(v: gtsam.Values, seed: int, rot_rad=0.02, trans_m=0.05, vec=0.05) -> gtsam.Values:
    rng = np.random.default_rng(seed)
    out = gtsam.Values()
    for k in v.keys():
        try:
            x = v.atPose3(k)
            d = np.r_[rng.normal(scale=rot_rad, size=3), rng.normal(scale=trans_m, size=3)]
            out.insert(k, x.retract(d))
        except RuntimeError:
            x = np.asarray(v.atVector(k))
            out.insert(k, x + rng.normal(scale=vec, size=len(x)))
    return out


def _rate_sigmas(dt_s: float) -> np.ndarray:
    r, t = math.radians(45.0) * dt_s, 1.5 * dt_s
    return np.array([r, r, r, t, t, t])


class TestAddCameraChain(BuilderTestMixin):
    """Random walk: identity steps whose sigma grows with the step's duration; the truth
    is a camera that does not move."""

    sigma_rtol = 1e-12

    def build(self):
        still = np.repeat(_poses()[:1], len(T_S), axis=0)
        truth = _camera_values(still)
        g = gtsam.NonlinearFactorGraph()
        n = F.add_camera_chain(g, C, K_IDX, T_S, PARAMS)
        return Built(g, truth, _perturbed(truth, 1), n)

    def expected(self):
        return [Expected(gtsam.BetweenFactorPose3,
                         (keys.camera_key(C, int(a)), keys.camera_key(C, int(b))), gtsam.Pose3(),
                         _rate_sigmas(T_S[b] - T_S[a]))
                for a, b in zip(K_IDX[:-1], K_IDX[1:])]


def _wnoa_q(dt: float) -> np.ndarray:
    """(12, 12) covariance of a WNOA step [pose; twist] of duration dt."""
    qc = np.diag([math.radians(90.0) ** 2] * 3 + [3.0 ** 2] * 3)
    return np.block([[dt ** 3 / 3 * qc, dt ** 2 / 2 * qc], [dt ** 2 / 2 * qc, dt * qc]])


class TestAddCameraWnoa(BuilderTestMixin):
    """Constant velocity: the twist states (inserted, from finite differences of the
    poses), a weak prior on the first and a WNOA factor per step; the truth moves on a
    constant twist."""

    sigma_rtol = 1e-9

    def build(self):
        wTc = _poses()
        truth = _camera_values(wTc)
        twists = gtsam.Values()
        g = gtsam.NonlinearFactorGraph()
        n = F.add_camera_wnoa(g, twists, C, K_IDX, T_S, wTc, PARAMS)
        self.twists = twists
        truth.insert(twists)
        return Built(g, truth, _perturbed(truth, 2), n)

    def expected(self):
        w0 = keys.camera_velocity_key(C, int(K_IDX[0]))
        prior = Expected(gtsam.PriorFactorVector, (w0,), np.zeros(6), np.full(6, 10.0),
                         error_at_truth=0.5 * float(XI @ XI) / 100.0)
        x, w = keys.camera_key, keys.camera_velocity_key
        return [prior] + [Expected(gtsam.WnoaMotionFactorPose3,
                                   (x(C, int(a)), w(C, int(a)), x(C, int(b)), w(C, int(b))),
                                   covariance=_wnoa_q(T_S[b] - T_S[a]))
                          for a, b in zip(K_IDX[:-1], K_IDX[1:])]

    def expected_count(self):  # the steps, not the prior
        return len(K_IDX) - 1

    def test_twists_are_the_finite_differences(self):
        self._built()
        assert sorted(self.twists.keys()) == sorted(keys.camera_velocity_key(C, int(k))
                                                    for k in K_IDX)
        for k in K_IDX:
            np.testing.assert_allclose(self.twists.atVector(keys.camera_velocity_key(C, int(k))),
                                       XI, atol=1e-9)

    def test_the_factor_maker_is_the_builders_factor(self):
        built = self._built()
        a, b = int(K_IDX[1]), int(K_IDX[2])
        f = F.camera_wnoa_factor(C, a, T_S[a], b, T_S[b], F.camera_wnoa_qc(PARAMS))
        assert list(f.keys()) == list(built.graph.at(2).keys())
        np.testing.assert_allclose(f.noiseModel().covariance(), _wnoa_q(T_S[b] - T_S[a]),
                                   rtol=1e-9, atol=1e-15)
        assert f.error(built.perturbed) == built.graph.at(2).error(built.perturbed)

    def test_a_single_state_gets_only_the_twist_prior(self):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        assert F.add_camera_wnoa(g, v, C, K_IDX[:1], T_S, _poses(), PARAMS) == 0
        assert g.size() == 1 and isinstance(g.at(0), gtsam.PriorFactorVector)
        np.testing.assert_array_equal(v.atVector(keys.camera_velocity_key(C, int(K_IDX[0]))), 0)


class TestAddCameraPriors(BuilderTestMixin):
    """Weak priors at the initial (PCM) poses."""

    sigma_rtol = 1e-12

    def build(self):
        wTc = _poses(3)
        truth = _camera_values(wTc)
        g = gtsam.NonlinearFactorGraph()
        n = F.add_camera_priors(g, C, K_IDX, wTc, PARAMS)
        return Built(g, truth, _perturbed(truth, 4, rot_rad=0.1, trans_m=0.3), n)

    def expected(self):
        wTc = _poses(3)
        r = math.radians(20.0)
        return [Expected(gtsam.PriorFactorPose3, (keys.camera_key(C, int(k)),), gtsam.Pose3(wTc[k]),
                         np.array([r, r, r, 4.0, 4.0, 4.0])) for k in K_IDX]


P = 1
HUBER_K = 2.0
R_IDX = np.array([0, 2, 3, 5])       # reprojection states
MISSED_STATE = 2                     # a frame without detections (row of R_IDX)


@functools.cache
def _reprojection_case():
    """Camera C of the synthetic scene seeing person P: its truth, the exact pixels
    (n, M, 2) of its one-hot COCO keypoints and per-keypoint sigmas (n, M), inf where
    a keypoint (or a whole frame) was not detected."""
    scene = make_scene(seed=5, persons=2, frames=6, cameras=2)
    cam = scene.problem.cameras[C]
    uv = cam.kp_px[P, R_IDX, :, :2]
    rng = np.random.default_rng(8)
    sigma = rng.uniform(2.0, 20.0, size=uv.shape[:2])
    sigma[MISSED_STATE] = np.inf
    sigma[0, [3, 11]] = np.inf
    table = keys.joint_key_table(P, R_IDX)
    point_keys = np.array([[row[int(j)] for j in cam.smpl_idx] for row in table], np.int64)
    K = cam.K
    cal = gtsam.Cal3_S2(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2])
    return scene, uv, sigma, point_keys, cal


class TestAddReprojections(BuilderTestMixin):
    """Huber-robust projection factors; the perturbed point has residuals both inside and
    beyond the kernel's threshold."""

    def build(self):
        scene, uv, sigma, pk, cal = _reprojection_case()
        truth = _camera_values(scene.gt_wTc[C], R_IDX)
        for row, X in zip(keys.joint_key_table(P, R_IDX), scene.gt_joints[P, R_IDX]):
            for j, k in enumerate(row):
                truth.insert(k, X[j])
        g = gtsam.NonlinearFactorGraph()
        n = F.add_reprojections(g, C, pk, R_IDX, uv, sigma, cal, F.NoiseCache(HUBER_K))
        return Built(g, truth, _perturbed(truth, 6, rot_rad=0.005, trans_m=0.02), n)

    def expected(self):
        _, uv, sigma, pk, _ = _reprojection_case()
        return [Expected(gtsam.GenericProjectionFactorCal3_S2,
                         (keys.camera_key(C, int(R_IDX[i])), int(pk[i, m])), uv[i, m],
                         np.full(2, sigma[i, m]), huber_k=HUBER_K)
                for i in range(len(R_IDX)) for m in range(uv.shape[1]) if np.isfinite(sigma[i, m])]

    def test_scene_exercises_both_sides_of_the_kernel(self):
        built = self._built()
        w = [np.linalg.norm(f.unwhitenedError(built.perturbed)) / e.sigmas[0]
             for f, e in self._pairs()]
        assert min(w) < HUBER_K < max(w)
        assert len(self.expected()) == self._built().count
        assert self._built().count == _reprojection_case()[1].shape[1] * (len(R_IDX) - 1) - 2

    def test_projection_is_opencvs_pinhole_model(self):
        built = self._built()
        _, _, _, _, cal = _reprojection_case()
        for f, _ in self._pairs():
            np.testing.assert_allclose(f.calibration().K(), cal.K(), rtol=1e-15)
            ck, lk = f.keys()
            wTc, P_w = built.perturbed.atPose3(ck), built.perturbed.atPoint3(lk)
            R, t = wTc.rotation().matrix(), wTc.translation()
            uv_cv, _ = cv2.projectPoints(P_w[None], cv2.Rodrigues(R.T)[0], -R.T @ t, cal.K(),
                                         np.zeros(5))
            np.testing.assert_allclose(f.unwhitenedError(built.perturbed) + f.measured(),
                                       uv_cv.ravel(), atol=1e-8)
