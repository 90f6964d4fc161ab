"""Trajectory metrics (Umeyama, ATE, RPE) on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.evaluation.trajectory import (
    SimTransform,
    ate,
    rotation_angle_deg,
    rpe,
    umeyama_alignment,
)
from tests.evaluation.rot import rx, rz


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _straight_line(n: int = 6, step_m: float = 1.0) -> np.ndarray:
    return np.stack([_pose(np.eye(3), (i * step_m, 0.0, 0.0)) for i in range(n)])


# --- Umeyama ----------------------------------------------------------------------------

def test_umeyama_hand_case():
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    dst = src @ rz(90).T + (1.0, 2.0, 3.0)      # (1,0,0) -> (1,3,3), (0,1,0) -> (0,2,3)
    np.testing.assert_allclose(dst[1], [1, 3, 3], atol=1e-15)
    T = umeyama_alignment(src, dst)
    np.testing.assert_allclose(T.R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(T.t, [1, 2, 3], atol=1e-12)
    assert T.scale == 1.0
    np.testing.assert_allclose(T.apply(src), dst, atol=1e-12)


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    R = rz(-130) @ rx(35)
    dst = 2.5 * src @ R.T + (-4.0, 0.5, 9.0)
    T = umeyama_alignment(src, dst, with_scale=True)
    np.testing.assert_allclose(T.R, R, atol=1e-12)
    np.testing.assert_allclose(T.t, [-4.0, 0.5, 9.0], atol=1e-12)
    assert T.scale == pytest.approx(2.5, rel=1e-12)
    np.testing.assert_allclose(T.as_matrix()[:3, :3], 2.5 * R, atol=1e-12)
    # without scale: R is still exact (scale does not change the rotation), t absorbs
    rigid = umeyama_alignment(src, dst, with_scale=False)
    np.testing.assert_allclose(rigid.R, R, atol=1e-12)
    assert rigid.scale == 1.0


def test_umeyama_planar_points_keep_a_proper_rotation():
    src = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 2, 0], [0, -2, 0]])
    dst = src @ rx(180).T
    T = umeyama_alignment(src, dst)
    assert np.linalg.det(T.R) == pytest.approx(1.0)
    np.testing.assert_allclose(T.apply(src), dst, atol=1e-12)


def test_umeyama_degenerate_inputs():
    line = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    with pytest.raises(ValueError, match="collinear"):
        umeyama_alignment(line, line)
    with pytest.raises(ValueError, match="at least 3"):
        umeyama_alignment(line[:2], line[:2])
    with pytest.raises(ValueError, match="matching"):
        umeyama_alignment(line, line[:3])
    bad = np.eye(3)
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        umeyama_alignment(bad, np.eye(3))


# --- ATE --------------------------------------------------------------------------------

def test_ate_none_translation_and_rotation_offsets():
    gt = _straight_line()
    est = gt.copy()
    est[:, :3, 3] += (3.0, 4.0, 0.0)
    r = ate(est, gt)
    np.testing.assert_allclose(r.errors.trans_errors_m, 5.0)
    e = r.errors
    assert (e.trans_rmse_m, e.trans_median_m, e.trans_mean_m, r.trans_max_m) == \
        pytest.approx((5.0, 5.0, 5.0, 5.0))
    assert r.errors.rot_rmse_deg == pytest.approx(0.0, abs=1e-12)
    est = gt.copy()
    est[2, :3, :3] = rz(90)       # one camera turned 90 deg in place
    r = ate(est, gt)
    np.testing.assert_allclose(r.errors.rot_errors_deg, [0, 0, 90, 0, 0, 0], atol=1e-12)
    assert r.errors.rot_median_deg == pytest.approx(0.0, abs=1e-12)
    assert r.errors.rot_rmse_deg == pytest.approx(np.sqrt(90.0**2 / 6))
    assert r.errors.trans_rmse_m == pytest.approx(0.0)


def _curvy(n: int = 8) -> np.ndarray:
    rng = np.random.default_rng(5)
    return np.stack([_pose(rz(20 * i) @ rx(7 * i), rng.normal(size=3) * 3) for i in range(n)])


def test_ate_rigid_and_sim3_alignment():
    gt = _curvy()
    S = SimTransform(rz(65) @ rx(-20), np.array([10.0, -3.0, 2.0]), 1.0)
    est = S.apply_to_poses(gt)
    assert ate(est, gt).errors.trans_rmse_m > 1.0
    r = ate(est, gt, align="rigid")
    assert r.errors.trans_rmse_m == pytest.approx(0.0, abs=1e-10)
    assert r.errors.rot_rmse_deg == pytest.approx(0.0, abs=1e-6)
    # est = S(gt) so the fitted alignment is S^-1
    np.testing.assert_allclose(r.alignment.R, S.R.T, atol=1e-10)

    est_scaled = SimTransform(S.R, S.t, 0.4).apply_to_poses(gt)
    assert ate(est_scaled, gt, align="rigid").errors.trans_rmse_m > 0.5
    r = ate(est_scaled, gt, align="sim3")
    assert r.errors.trans_rmse_m == pytest.approx(0.0, abs=1e-10)
    assert r.alignment.scale == pytest.approx(1 / 0.4)


def test_ate_missing_frames():
    gt = _straight_line()
    est = gt.copy()
    est[:, :3, 3] += (0.0, 1.0, 0.0)
    gt[4] = np.nan
    est[1] = 1e6                    # wild, but gt frame 1 is fine: it counts
    gt[1] = np.nan                  # ... now it does not
    r = ate(est, gt)
    np.testing.assert_array_equal(r.errors.valid, [True, False, True, True, False, True])
    assert r.errors.trans_rmse_m == pytest.approx(1.0)
    assert np.isnan(r.errors.trans_errors_m[1]) and np.isnan(r.errors.trans_errors_m[4])
    est[2] = np.nan                 # missing estimate at a valid gt frame: not forgiven
    r = ate(est, gt)
    assert np.isnan(r.errors.trans_rmse_m) and np.isnan(r.errors.rot_median_deg)
    with pytest.raises(ValueError, match="align"):
        ate(gt, gt, align="se3")
    with pytest.raises(ValueError, match="matching"):
        ate(gt[:3], gt)


# --- RPE --------------------------------------------------------------------------------

def test_rpe_scale_drift_and_yaw_drift():
    gt = _straight_line(5, 1.0)
    est = _straight_line(5, 1.1)
    r = rpe(est, gt)
    np.testing.assert_allclose(r.errors.trans_errors_m, 0.1, atol=1e-12)
    assert r.errors.trans_rmse_m == pytest.approx(0.1)
    r2 = rpe(est, gt, delta=2)
    np.testing.assert_allclose(r2.errors.trans_errors_m, 0.2, atol=1e-12)
    assert r2.errors.trans_errors_m.shape == (3,)
    # yaw: est turns 5 deg more per frame, in place
    est = np.stack([_pose(rz(5 * i), (0, 0, 0)) for i in range(5)])
    gt = np.stack([_pose(np.eye(3), (0, 0, 0))] * 5)
    r = rpe(est, gt)
    np.testing.assert_allclose(r.errors.rot_errors_deg, 5.0, atol=1e-12)
    assert rpe(est, gt, delta=3).errors.rot_median_deg == pytest.approx(15.0)


def test_rpe_is_invariant_to_world_frame_and_handles_nan():
    gt = _curvy()
    est = SimTransform(rz(33), np.array([1.0, 2.0, 3.0])).apply_to_poses(gt)
    r = rpe(est, gt)
    assert r.errors.trans_rmse_m == pytest.approx(0.0, abs=1e-10)
    assert r.errors.rot_rmse_deg == pytest.approx(0.0, abs=1e-6)
    gt[3] = np.nan
    r = rpe(est, gt)
    np.testing.assert_array_equal(r.errors.valid, [True, True, False, False, True, True, True])
    assert r.errors.trans_rmse_m == pytest.approx(0.0, abs=1e-10)
    with pytest.raises(ValueError, match="delta"):
        rpe(est, gt, delta=8)
    with pytest.raises(ValueError, match="delta"):
        rpe(est, gt, delta=0)


def test_rotation_angle_deg_range():
    np.testing.assert_allclose(rotation_angle_deg(np.stack([np.eye(3), rz(90), rx(-45)])),
                               [0, 90, 45], atol=1e-12)
    assert rotation_angle_deg(rx(180.0 - 1e-6)) == pytest.approx(180.0 - 1e-6, abs=1e-9)
    assert rotation_angle_deg(rx(1e-7)) == pytest.approx(1e-7, rel=1e-6)
