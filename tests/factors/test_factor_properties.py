"""Property-based tests (hypothesis) of the factors the builders make for observations:
the reprojection factor of ``add_reprojections`` and the LiDAR keypoint prior of
``add_lidar_priors``, over random poses, points, intrinsics, sigmas and missing data.

Each holds at every drawn case: zero residual at the truth (pixels from a numpy pinhole
model, not from GTSAM), analytic Jacobians equal to numerical ones at a perturbed point,
the sigma asked for; behind the camera, the projection factor neither throws nor pulls
(constant error, zero Jacobians). Examples are derandomized, as every test here is
seeded."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from tests.factors.factor_mixin import (
    base_noise,
    check_error_at,
    check_linearization,
    huber_threshold,
)

SETTINGS = settings(max_examples=60, deadline=None, derandomize=True, database=None)

vec3 = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array)
rotvec = vec3.map(lambda v: 3.0 * v)                     # any rotation (|w| < pi sqrt 3)
translation = vec3.map(lambda v: 20.0 * v)
seed = st.integers(0, 2 ** 32 - 1)


@st.composite
def intrinsics(draw) -> gtsam.Cal3_S2:
    fx = draw(st.floats(200.0, 3000.0))
    fy = fx * draw(st.floats(0.9, 1.1))
    return gtsam.Cal3_S2(fx, fy, draw(st.floats(-2.0, 2.0)), draw(st.floats(100.0, 2000.0)),
                         draw(st.floats(100.0, 1500.0)))


@st.composite
def camera_points(draw, depth=st.floats(0.5, 50.0)) -> np.ndarray:
    """A point in the camera frame (OpenCV axes) at the drawn depth, within +-50 deg."""
    z = draw(depth)
    return np.array([draw(st.floats(-1.2, 1.2)) * abs(z), draw(st.floats(-1.2, 1.2)) * abs(z), z])


def pinhole_px(cal: gtsam.Cal3_S2, cP: np.ndarray) -> np.ndarray:
    return (cal.K() @ (cP / cP[2]))[:2]


def reprojection(wTc: gtsam.Pose3, uv: np.ndarray, sigma_px: float, cal: gtsam.Cal3_S2,
                 c: int = 2, k: int = 9):
    """The one factor ``add_reprojections`` makes for camera c at state k seeing joint 3
    of person 1."""
    g = gtsam.NonlinearFactorGraph()
    pk = np.array([[keys.joint_key(1, 3, k)]], np.int64)
    n = F.add_reprojections(g, c, pk, np.array([k]), uv[None, None], np.array([[sigma_px]]),
                            cal, F.NoiseCache(1.345))
    assert n == g.size() == 1
    f = g.at(0)
    assert list(f.keys()) == [keys.camera_key(c, k), int(pk[0, 0])]
    return f


def camera_and_point(wTc: gtsam.Pose3, P: np.ndarray, f) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(f.keys()[0], wTc)
    v.insert(f.keys()[1], P)
    return v


@SETTINGS
@given(rotvec, translation, camera_points(), intrinsics(), st.floats(0.5, 30.0), seed)
def test_reprojection_is_exact_at_the_truth_and_differentiable(w, t, cP, cal, sigma_px, s):
    wTc = gtsam.Pose3(gtsam.Rot3.Expmap(w), t)
    P = wTc.transformFrom(cP)
    f = reprojection(wTc, pinhole_px(cal, cP), sigma_px, cal)
    np.testing.assert_allclose(base_noise(f).sigmas(), sigma_px, rtol=0.0101)
    assert huber_threshold(f.noiseModel()) == pytest.approx(1.345, rel=1e-9)
    check_error_at(f, camera_and_point(wTc, P, f))
    rng = np.random.default_rng(s)
    moved = wTc.retract(np.r_[rng.normal(scale=0.01, size=3), rng.normal(scale=0.02, size=3)])
    Pm = P + rng.normal(scale=0.01 * cP[2], size=3)
    assume(moved.transformTo(Pm)[2] > 0.3)
    check_linearization(f, camera_and_point(moved, Pm, f))


@SETTINGS
@given(rotvec, translation, camera_points(depth=st.floats(-50.0, -1e-3)), intrinsics(),
       st.floats(0.5, 30.0))
def test_reprojection_behind_the_camera_neither_throws_nor_pulls(w, t, cP, cal, sigma_px):
    wTc = gtsam.Pose3(gtsam.Rot3.Expmap(w), t)
    P = wTc.transformFrom(cP)
    f = reprojection(wTc, np.array([cal.px(), cal.py()]), sigma_px, cal)
    assert not f.throwCheirality()
    v = camera_and_point(wTc, P, f)
    np.testing.assert_allclose(f.unwhitenedError(v), 2.0 * cal.fx())
    A, _ = f.linearize(v).jacobian()
    np.testing.assert_array_equal(A, 0.0)


@st.composite
def lidar_frames(draw):
    """(k_idx (n,), kp (n, J, 3) with NaN rows for missed joints, sigma (n, J) with inf
    for rejected ones)."""
    n, J = draw(st.integers(1, 3)), draw(st.integers(1, 5))
    k_idx = np.array(sorted(draw(st.sets(st.integers(0, 10 ** 6), min_size=n, max_size=n))))
    rng = np.random.default_rng(draw(seed))
    kp = rng.normal(scale=draw(st.floats(0.1, 30.0)), size=(n, J, 3))
    sigma = np.exp(rng.uniform(np.log(0.005), np.log(0.5), size=(n, J)))
    kp[rng.uniform(size=(n, J)) < draw(st.floats(0.0, 0.5))] = np.nan
    sigma[rng.uniform(size=(n, J)) < draw(st.floats(0.0, 0.5))] = np.inf
    return k_idx, kp, sigma


@SETTINGS
@given(lidar_frames(), st.integers(0, 3), seed)
def test_lidar_priors_on_every_kept_keypoint_exact_and_differentiable(frames, p, s):
    k_idx, kp, sigma = frames
    g = gtsam.NonlinearFactorGraph()
    n = F.add_lidar_priors(g, p, k_idx, kp, sigma, F.NoiseCache(1.345))
    kept = {(i, j) for i in range(kp.shape[0]) for j in range(kp.shape[1])
            if np.isfinite(kp[i, j, 0]) and np.isfinite(sigma[i, j])}
    assert n == g.size() == len(kept)
    at = {keys.joint_key(p, j, int(k_idx[i])): (i, j) for i, j in kept}
    truth, moved = gtsam.Values(), gtsam.Values()
    rng = np.random.default_rng(s)
    for key, (i, j) in at.items():
        truth.insert(key, kp[i, j])
        moved.insert(key, kp[i, j] + rng.normal(scale=sigma[i, j], size=3))
    for m in range(g.size()):
        f = g.at(m)
        assert isinstance(f, gtsam.PriorFactorPoint3)
        i, j = at[f.keys()[0]]
        np.testing.assert_array_equal(f.prior(), kp[i, j])
        np.testing.assert_allclose(f.noiseModel().sigmas(), sigma[i, j], rtol=0.0101)
        check_error_at(f, truth)
        check_linearization(f, moved)
