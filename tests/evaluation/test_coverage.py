"""Coverage groups (``evaluation.coverage``) on a hand-made ground truth, and the person
mask of ``evaluate_joints`` that scores them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from freecap_graph.core.types import (
    Association,
    CameraIntrinsics,
    GroundTruth,
    JointEstimates,
    SmplParams,
)
from freecap_graph.evaluation.coverage import (
    association_groups,
    cameras_in_view,
    coverage_groups,
    joints_in_view,
    nearest_frames,
    truth_coverage,
)
from freecap_graph.evaluation.session_eval import evaluate_joints

F = 10                                   # LiDAR frames at 10 Hz
LIDAR_T = np.arange(F) / 10.0
INTR = CameraIntrinsics(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), np.zeros(5),
                        640, 480)


def _body(centre: np.ndarray) -> np.ndarray:
    """(24, 3) joints spread 0.5 m around ``centre`` (a person-sized cloud)."""
    rng = np.random.default_rng(0)
    return centre + rng.uniform(-0.25, 0.25, (24, 3))


def _cam(x_m: float, n: int = 2 * F) -> tuple[np.ndarray, np.ndarray]:
    """A camera at (x, 0, 0) looking along +z (OpenCV axes), 20 Hz: times, (n, 4, 4) wTc."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = x_m
    return np.arange(n) / 20.0, T


def _gt() -> GroundTruth:
    """Person 10: 4 m in front of both cameras (seen2). Person 11: 4 m behind both
    (unseen). Person 12: in front of cam0 only, and only for its last 6 of 10 frames (away
    to the side before; seen, not seen2). Person 13: in front of both for 4 of its 8
    present frames (seen2 at exactly one half), absent for 2."""
    J = np.zeros((4, F, 24, 3))
    J[0] = _body(np.array([1.0, 0.0, 4.0]))
    J[1] = _body(np.array([1.0, 0.0, -4.0]))
    J[2] = _body(np.array([-5.0, 0.0, 4.0]))      # left of both image borders at first
    J[2, 4:] = _body(np.array([-2.0, 0.0, 4.0]))  # inside cam0 only (cam1 is 2 m right)
    J[3] = _body(np.array([1.0, 0.0, 4.0]))
    J[3, :4] = _body(np.array([1.0, 0.0, -4.0]))
    J[3, 8:] = np.nan
    tc, wTc = _cam(0.0)
    tc1, wTc1 = _cam(2.0)
    smpl = SmplParams(np.zeros((F, 24, 3)), np.zeros(10), np.zeros((F, 3)))
    return GroundTruth(np.array([10, 11, 12, 13]), J, (smpl,) * 4,
                       camera_wTc={"cam0": wTc, "cam1": wTc1},
                       camera_times_s={"cam0": tc, "cam1": tc1})


def test_joints_in_view_counts_only_joints_in_front_and_inside_the_image():
    X = np.array([[[[0, 0, 4.0], [0, 0, -4.0], [10.0, 0, 4.0], [0, 0, 0.1]]]])  # (1,1,4,3)
    assert joints_in_view(X, np.eye(4)[None], INTR).tolist() == [[1]]


def test_a_person_behind_the_cameras_is_unseen_and_one_in_front_of_two_is_seen2():
    gt = _gt()
    views = cameras_in_view(gt, {"cam0": INTR, "cam1": INTR}, LIDAR_T)
    assert views[0].tolist() == [2] * F and views[1].tolist() == [0] * F
    assert views[2].tolist() == [0] * 4 + [1] * 6
    g = truth_coverage(gt, {"cam0": INTR, "cam1": INTR}, LIDAR_T)
    assert g.members() == {"seen": [10, 12, 13], "seen2": [10, 13], "unseen": [11]}
    np.testing.assert_allclose(g.frac_seen, [1.0, 0.0, 0.6, 0.5])
    # one camera: nobody is seen2, and the same people are seen
    g1 = truth_coverage(gt, {"cam0": INTR}, LIDAR_T)
    assert g1.members() == {"seen": [10, 12, 13], "seen2": [], "unseen": [11]}
    # no camera: everybody is unseen
    assert truth_coverage(gt, {}, LIDAR_T).members()["unseen"] == [10, 11, 12, 13]


def test_the_half_of_their_frames_threshold_and_joint_count_are_honoured():
    gt = _gt()
    strict = truth_coverage(gt, {"cam0": INTR, "cam1": INTR}, LIDAR_T, min_fraction=0.7)
    assert strict.members()["seen"] == [10]
    assert truth_coverage(gt, {"cam0": INTR}, LIDAR_T, min_joints=25).members()["seen"] == []


def test_a_camera_with_no_frame_near_a_lidar_time_does_not_see_anyone_then():
    gt = _gt()
    t, T = gt.camera_times_s["cam0"][:6], gt.camera_wTc["cam0"][:6]   # 0 .. 0.25 s only
    short = GroundTruth(gt.person_ids, gt.joints_w, gt.smpl, camera_wTc={"cam0": T},
                        camera_times_s={"cam0": t})
    assert cameras_in_view(short, {"cam0": INTR}, LIDAR_T)[0].tolist() == [1] * 3 + [0] * 7
    assert nearest_frames(np.array([0.0, 0.26, 0.3]), t).tolist() == [0, 5, -1]


def test_absent_people_are_unseen():
    g = coverage_groups(np.array([1, 2]), np.array([[2, 2], [2, 2]]),
                        np.array([[True, True], [False, False]]))
    assert g.members() == {"seen": [1], "seen2": [1], "unseen": [2]}


def test_association_groups_count_distinct_cameras_per_track():
    a = lambda t: Association(t, 0, 0.0, 1.0)
    g = association_groups(np.array([5, 6, 7]), {"cam0": (a(5), a(6)), "cam1": (a(5),),
                                                  "cam2": ()})
    assert g.members() == {"seen": [5, 6], "seen2": [5], "unseen": [7]}


def test_person_mask_scores_only_those_people_and_none_keeps_the_old_numbers():
    gt = _gt()
    est_j = np.nan_to_num(gt.joints_w, nan=0.0).copy()
    est_j[0] += [0.01, 0, 0]                       # person 10: 10 mm off everywhere
    est_j[1] += [0.03, 0, 0]                       # person 11: 30 mm off
    est_j[2] += [0.05, 0, 0]
    est_j[3] = gt.joints_w[3] + [0.07, 0, 0]
    est = JointEstimates(LIDAR_T, np.array([0, 1, 2, 3]), est_j)
    tp = {0: 10, 1: 11, 2: 12, 3: 13}
    full = evaluate_joints(est, gt, 0.1, tp)
    assert evaluate_joints(est, gt, 0.1, tp, person_mask=None) == full
    g = truth_coverage(gt, {"cam0": INTR, "cam1": INTR}, LIDAR_T)
    unseen = evaluate_joints(est, gt, 0.1, tp, person_mask=g.unseen)
    assert unseen.mpjpe_pst_mm == pytest.approx(30.0)
    assert unseen.frames_evaluated == F and unseen.false_tracks == 0
    seen2 = evaluate_joints(est, gt, 0.1, tp, person_mask=g.seen2)
    assert seen2.mpjpe_pst_mm == pytest.approx((10 * F + 70 * 8) / (F + 8))
    assert seen2.frames_evaluated == F + 8
    none = evaluate_joints(est, gt, 0.1, tp, person_mask=np.zeros(4, bool))
    assert math.isnan(none.mpjpe_ps_mm) and none.frames_evaluated == 0
    assert full.mpjpe_pst_mm == pytest.approx((10 * F + 30 * F + 50 * F + 70 * 8) / (3 * F + 8))
