"""Body-pose metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.core.skeleton import SMPL24
from freecap_graph.evaluation.metrics import (
    accel_err_m_s2,
    accel_err_mm_per_frame2,
    ang_err_deg,
    ang_geodesic_err_deg,
    axis_angle_to_matrix,
    global_rotations,
    j_err_ps_m,
    j_err_pst_m,
    matching_accuracy,
    mpjpe_m,
    pa_mpjpe_m,
    point_to_mesh_distances_m,
    procrustes_align,
    sucd_m,
    v_err_ps_m,
    v_err_pst_m,
)
from tests.evaluation.rot import rx, rz

# --- position errors --------------------------------------------------------------------

def test_mpjpe_345():
    gt = np.zeros((1, 2, 3))
    pred = np.array([[[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]])
    assert mpjpe_m(pred, gt) == pytest.approx(2.5)      # (5 + 0) / 2
    assert j_err_pst_m(pred, gt) == pytest.approx(2.5)
    assert v_err_pst_m(pred[0], gt[0]) == pytest.approx(2.5)


def test_mpjpe_nan_gt_excluded_and_nan_pred_counts():
    gt = np.zeros((2, 2, 3))
    pred = np.zeros((2, 2, 3))
    pred[0, 0] = (3, 4, 0)
    pred[1, 1] = (100, 0, 0)
    gt[1, 1] = np.nan                                   # excluded with its wild prediction
    assert mpjpe_m(pred, gt) == pytest.approx(5 / 3)
    pred[0, 1] = np.nan                                 # missing prediction, valid gt
    assert np.isnan(mpjpe_m(pred, gt))
    gt[:] = np.nan
    assert np.isnan(mpjpe_m(np.zeros_like(gt), gt))     # nothing to evaluate


def test_j_err_ps_ignores_translation():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(4, 24, 3))
    pred = gt + rng.normal(size=(4, 1, 3)) * 10          # per-frame translation only
    assert j_err_ps_m(pred, gt) == pytest.approx(0.0, abs=1e-12)
    assert j_err_pst_m(pred, gt) > 1.0
    pred[:, 5] += (0.0, 0.3, 0.4)                        # one joint off by 0.5 m
    assert j_err_ps_m(pred, gt) == pytest.approx(0.5 / 24)


def test_j_err_ps_root_shift_hand_value():
    gt = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
    pred = gt.copy()
    pred[0, 0] = (0.0, 0.0, 1.0)   # only the root is wrong: after centring, the others are
    # off by (0, 0, -1) each, the root by 0 -> mean 2/3
    assert j_err_ps_m(pred, gt) == pytest.approx(2 / 3)
    assert j_err_ps_m(pred, gt, root=1) == pytest.approx(1 / 3)


def test_v_err_ps_uses_given_roots():
    gt_v = np.array([[[1.0, 0, 0], [0, 1, 0]]])
    pred_v = gt_v + (5.0, 5.0, 5.0)
    assert v_err_ps_m(pred_v, gt_v, np.array([[5.0, 5, 5]]), np.zeros((1, 3))) == \
        pytest.approx(0.0)
    assert v_err_ps_m(pred_v, gt_v, np.array([[5.0, 5, 1]]), np.zeros((1, 3))) == \
        pytest.approx(4.0)
    with pytest.raises(ValueError, match="pred_root"):
        v_err_ps_m(pred_v, gt_v, np.zeros(3), np.zeros(3))


def test_pa_mpjpe_hand_case():
    # gt: a unit cross in the xy-plane; pred: lifted +1/-1 in z. Best similarity is R = I,
    # t = 0, s = trace(cov) / var(pred) = 1 / 2; each point is then off by
    # |(0.5, 0, 0.5) - (1, 0, 0)| = sqrt(0.5).
    gt = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])
    pred = np.array([[1.0, 0, 1], [-1, 0, 1], [0, 1, -1], [0, -1, -1]])
    assert pa_mpjpe_m(pred[None], gt[None]) == pytest.approx(np.sqrt(0.5))
    # invariant to a similarity transform of the prediction
    moved = 3.0 * pred @ (rz(40) @ rx(-70)).T + (1.0, -2.0, 5.0)
    assert pa_mpjpe_m(moved[None], gt[None]) == pytest.approx(np.sqrt(0.5))
    assert mpjpe_m(pred[None], gt[None]) == pytest.approx(1.0)


def test_pa_mpjpe_exact_similarity_is_zero_per_frame():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(3, 24, 3))
    pred = np.stack([s * g @ rz(a).T + t for g, s, a, t in
                     zip(gt, (0.5, 1.0, 2.0), (10, 100, -150), rng.normal(size=(3, 3)))])
    assert pa_mpjpe_m(pred, gt) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(procrustes_align(pred, gt), gt, atol=1e-12)


def test_pa_mpjpe_missing_data():
    rng = np.random.default_rng(2)
    gt = rng.normal(size=(2, 5, 3))
    pred = gt.copy()
    pred[0, 4] += 10.0
    gt[0, 4] = np.nan                  # excluded point (fit and mean)
    assert pa_mpjpe_m(pred, gt) == pytest.approx(0.0, abs=1e-12)
    gt[1, 2:] = np.nan                 # frame 1 keeps 2 points: cannot fix a similarity
    assert pa_mpjpe_m(pred, gt) == pytest.approx(0.0, abs=1e-12)
    pred[0, 1] = np.nan                # missing prediction at a valid gt point
    assert np.isnan(pa_mpjpe_m(pred, gt))


# --- angles -----------------------------------------------------------------------------

def test_axis_angle_to_matrix():
    np.testing.assert_allclose(axis_angle_to_matrix(np.array([0, 0, np.pi / 2])), rz(90),
                               atol=1e-15)
    np.testing.assert_allclose(axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    np.testing.assert_allclose(axis_angle_to_matrix(np.array([1e-10, 0, 0])),
                               rx(np.rad2deg(1e-10)), atol=1e-18)


def test_global_rotations_compose_down_the_chain():
    theta = np.zeros((3, 3))
    theta[:, 2] = np.deg2rad(30)
    G = global_rotations(theta, [-1, 0, 1])
    for j, deg in enumerate((30, 60, 90)):
        np.testing.assert_allclose(G[j], rz(deg), atol=1e-12)


def test_ang_err_chain():
    gt = np.zeros((1, 3, 3))
    pred = np.zeros((1, 3, 3))
    pred[0, :, 2] = np.deg2rad(30)                       # each joint +30 deg about z
    # globals 30, 60, 90 against 0: mean 60 (it would be 30 without composing)
    assert ang_err_deg(pred, gt, [-1, 0, 1]) == pytest.approx(60.0)
    assert ang_geodesic_err_deg(pred, gt, [-1, 0, 1]) == pytest.approx(60.0)
    assert ang_err_deg(pred, gt, [-1, 0, 1], joints=[0, 2]) == pytest.approx(60.0)
    assert ang_err_deg(pred, gt, [-1, 0, 0]) == pytest.approx(50.0)  # 30, 60, 60


def test_ang_err_compares_angles_only():
    gt = np.zeros((1, 2, 3))
    pred = np.zeros((1, 2, 3))
    pred[0, 0] = (0, 0, np.pi / 2)                       # root +90 about z
    pred[0, 1] = (0, 0, -np.pi / 2)                      # child cancels it: global 0
    assert ang_err_deg(pred, gt, [-1, 0]) == pytest.approx(45.0)
    # same angle, different axis: Ang Err 0, geodesic angle(Ry(30)^T Rx(30))
    gt[0, 0] = (0, np.deg2rad(30), 0)
    pred[0, 0] = (np.deg2rad(30), 0, 0)
    pred[0, 1] = gt[0, 1] = 0
    assert ang_err_deg(pred, gt, [-1, 0]) == pytest.approx(0.0, abs=1e-12)
    c = np.cos(np.deg2rad(30))
    geodesic = np.rad2deg(np.arccos((2 * c + c * c - 1) / 2))  # trace = 2c + c^2
    assert ang_geodesic_err_deg(pred, gt, [-1, 0]) == pytest.approx(geodesic)


def test_ang_err_near_180_and_nan():
    gt = np.zeros((1, 1, 3))
    pred = np.array([[[np.pi - 1e-7, 0, 0]]])
    assert ang_err_deg(pred, gt, [-1]) == pytest.approx(180.0 - np.rad2deg(1e-7), abs=1e-9)
    theta = np.zeros((2, 24, 3))
    pred = theta.copy()
    pred[:, 1] = (0, 0, np.deg2rad(24))                  # left hip; left knee/ankle/foot follow
    theta[0, 0] = np.nan                                 # frame 0: root missing, all excluded
    # frame 1: 4 joints (hip, knee, ankle, foot) at 24 deg over 24 joints = 4 deg
    assert ang_err_deg(pred, theta, SMPL24.parents) == pytest.approx(4.0)


# --- acceleration -----------------------------------------------------------------------

def test_accel_constant_acceleration():
    dt = 0.1
    t = np.arange(10) * dt
    a_gt = np.array([0.0, 0.0, -9.81])
    gt = (0.5 * t[:, None] * t[:, None] * a_gt)[:, None, :]          # (F, 1, 3)
    drift = gt + (t[:, None] * np.array([1.0, 2.0, 0.0]) + 7.0)[:, None, :]
    assert accel_err_m_s2(drift, gt, dt) == pytest.approx(0.0, abs=1e-9)  # velocity error
    pred = (0.5 * t[:, None] * t[:, None] * (a_gt + (3.0, 4.0, 0.0)))[:, None, :]
    assert accel_err_m_s2(pred, gt, dt) == pytest.approx(5.0)
    # mm/frame^2 = 5 m/s^2 * dt^2 * 1000
    assert accel_err_mm_per_frame2(pred, gt) == pytest.approx(50.0)


def test_accel_missing_frame_excludes_its_differences():
    dt = 0.5
    gt = np.zeros((6, 1, 3))
    pred = np.zeros((6, 1, 3))
    pred[2, 0, 0] = 1.0             # second differences centred at t = 1..4: 1, -2, 1, 0
    assert accel_err_m_s2(pred, gt, dt) == pytest.approx((1 + 2 + 1 + 0) / 4 / dt**2)
    gt[1] = np.nan                  # removes the differences centred at t = 1 and 2
    assert accel_err_m_s2(pred, gt, dt) == pytest.approx((1 + 0) / 2 / dt**2)
    with pytest.raises(ValueError, match="F>=3"):
        accel_err_m_s2(pred[:2], gt[:2], dt)


# --- SUCD -------------------------------------------------------------------------------

_TRI_V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
_TRI_F = np.array([[0, 1, 2]])


@pytest.mark.parametrize("point, dist", [
    ((0.25, 0.25, 2.0), 2.0),                # above the face
    ((2.0, 0.0, 0.0), 1.0),                  # beyond vertex b
    ((-1.0, -1.0, 0.0), np.sqrt(2.0)),       # beyond vertex a
    ((0.0, 2.0, 1.0), np.sqrt(2.0)),         # beyond vertex c
    ((0.5, -1.0, 0.0), 1.0),                 # beside edge ab
    ((-3.0, 0.5, 4.0), 5.0),                 # beside edge ac: 3-4-5
    ((1.0, 1.0, 0.0), np.sqrt(0.5)),         # beside edge bc
    ((0.2, 0.3, 0.0), 0.0),                  # on the face
])
def test_point_to_triangle(point, dist):
    d = point_to_mesh_distances_m(np.array([point]), _TRI_V, _TRI_F)
    assert d[0] == pytest.approx(dist, abs=1e-12)


def test_sucd_mean_and_vertex_fallback():
    pts = np.array([[0.25, 0.25, 2.0], [2.0, 0.0, 0.0], [np.nan, 0, 0]])
    assert sucd_m(pts, _TRI_V, _TRI_F) == pytest.approx(1.5)   # NaN point ignored
    # without faces: nearest vertex, (0.25, 0.25, 2) -> a at sqrt(4.125)
    assert sucd_m(pts, _TRI_V) == pytest.approx((np.sqrt(4.125) + 1.0) / 2)
    assert np.isnan(sucd_m(np.full((2, 3), np.nan), _TRI_V))


def _reference_point_triangle(p, a, b, c):
    """Independent formulation: plane distance if the projection is inside, else edges."""
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n)
    q = p - np.dot(p - a, n) * n
    inside = all(np.dot(np.cross(v1 - v0, q - v0), n) >= 0
                 for v0, v1 in ((a, b), (b, c), (c, a)))
    if inside:
        return abs(np.dot(p - a, n))

    def seg(p, u, v):
        t = np.clip(np.dot(p - u, v - u) / np.dot(v - u, v - u), 0, 1)
        return np.linalg.norm(p - (u + t * (v - u)))

    return min(seg(p, a, b), seg(p, b, c), seg(p, c, a))


def test_point_to_mesh_matches_brute_force():
    rng = np.random.default_rng(3)
    # a closed blob: the convex hull of random unit vectors, radii then perturbed
    verts = rng.normal(size=(30, 3))
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    from scipy.spatial import ConvexHull

    faces = ConvexHull(verts).simplices
    verts = verts * rng.uniform(0.9, 1.1, size=(30, 1))
    pts = rng.normal(size=(40, 3)) * 1.3
    got = point_to_mesh_distances_m(pts, verts, faces)
    want = [min(_reference_point_triangle(p, *verts[f]) for f in faces) for p in pts]
    np.testing.assert_allclose(got, want, atol=1e-12)
    # the exact distance never exceeds the nearest-vertex one
    assert np.all(got <= point_to_mesh_distances_m(pts, verts) + 1e-15)


# --- matching ---------------------------------------------------------------------------

_L, _C = (1, 2, 3), (10, 20, 30)
_GT = [(1, 10), (2, 20)]            # 3 is LiDAR-only, 30 camera-only: 4 units


@pytest.mark.parametrize("pred, correct", [
    ([(1, 10), (2, 20)], 4),
    ([(1, 10), (2, 20), (3, 30)], 2),   # two solo people wrongly paired
    ([(1, 20), (2, 10)], 2),            # pairs swapped, solos right
    ([], 2),                            # nothing matched: only the solos right
    ([(1, 10), (3, 20)], 2),            # 2-20 lost, 3 wrongly matched; 30 right
    ([(1, 30)], 1),                     # 1-10 and 2-20 lost, 3 right, 30 wrongly matched
])
def test_matching_accuracy(pred, correct):
    r = matching_accuracy(pred, _GT, _L, _C)
    assert (r.num_correct, r.num_total) == (correct, 4)
    assert r.accuracy == pytest.approx(correct / 4)
    assert r.num_pairs == 2


def test_matching_accuracy_all_present_is_pairs_ratio_and_errors():
    r = matching_accuracy([(1, 10), (2, 30), (3, 20)], [(1, 10), (2, 20), (3, 30)], _L, _C)
    assert (r.num_correct, r.num_total, r.num_pairs_correct) == (1, 3, 1)
    assert np.isnan(matching_accuracy([], [], [], []).accuracy)
    with pytest.raises(ValueError, match="not in lidar_ids"):
        matching_accuracy([(9, 10)], _GT, _L, _C)
    with pytest.raises(ValueError, match="at most once"):
        matching_accuracy([(1, 10), (2, 10)], _GT, _L, _C)
