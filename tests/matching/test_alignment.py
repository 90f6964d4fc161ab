"""Camera-time alignment of LiDAR joints: interpolation, nearest fallback, gaps."""

from __future__ import annotations

import numpy as np

from freecap_graph.core.types import CameraIntrinsics, CameraPeople, LidarPeople
from freecap_graph.matching.alignment import KeypointLayout, align_camera_frames, undistort_px
from freecap_graph.matching.params import PcmParams


def _lidar(times, values):
    P, F = values.shape[:2]
    kp = np.repeat(values[:, :, None, None], 24, axis=2).repeat(3, axis=3).astype(float)
    return LidarPeople(np.asarray(times, float), np.arange(P, dtype=np.int64) + 5, kp,
                       np.ones((P, F, 24)), np.zeros((P, F, 23, 3)) + values[..., None, None],
                       np.full((P, F), 100, np.int64))


def _camera(times, M=1):
    F = len(times)
    kp = np.full((M, F, 17, 3), 100.0)
    return CameraPeople(np.asarray(times, float), np.arange(M, dtype=np.int64), kp, "coco17",
                        np.zeros((M, F, 23, 3)))


def test_linear_interpolation_and_nearest_fallback():
    lp = _lidar([0.0, 0.1, 0.2, 0.3], np.array([[0.0, 1.0, np.nan, 3.0]]))
    cam = _camera([-0.1, -0.03, 0.05, 0.12, 0.15, 0.19, 0.33, 0.5])
    cf = align_camera_frames(lp, cam, CameraIntrinsics.from_fov(640, 480, 60), PcmParams())
    x = cf.X24[0, :, 0, 0]
    # before the first frame: nearest within 0.06 s; 0.05 s: interpolated; next to the
    # missing LiDAR frame: the nearer valid one within 0.06 s; after the last: nearest
    expected = [np.nan, 0.0, 0.5, 1.0, 1.0, np.nan, 3.0, np.nan]
    assert np.allclose(x, expected, equal_nan=True)
    bp = cf.lidar_bp[0, :, 0, 0]
    assert np.allclose(bp, [np.nan, 0.0, 0.0, 1.0, 1.0, np.nan, 3.0, np.nan], equal_nan=True)
    assert cf.X.shape == (1, 8, 12, 3)


def test_no_interpolation_across_dropped_sweeps():
    lp = _lidar([0.0, 1.0], np.array([[0.0, 1.0]]))
    cf = align_camera_frames(lp, _camera([0.03, 0.5, 0.97]),
                             CameraIntrinsics.from_fov(640, 480, 60), PcmParams())
    assert np.allclose(cf.X24[0, :, 0, 0], [0.0, np.nan, 1.0], equal_nan=True)


def test_low_confidence_and_ids_sorted():
    cam = _camera([0.0, 0.1], M=2)
    kp = cam.keypoints_px.copy()
    kp[1, 0, 5, 2] = 0.1                       # below min_conf_2d
    cam = CameraPeople(cam.timestamps_s, np.array([7, 3]), kp, "coco17", cam.body_pose)
    cf = align_camera_frames(_lidar([0.0, 0.1], np.zeros((1, 2))), cam,
                             CameraIntrinsics.from_fov(640, 480, 60), PcmParams())
    assert cf.camera_ids.tolist() == [3, 7]
    layout = KeypointLayout.for_convention("coco17")
    j = int(np.flatnonzero(layout.src_idx == 5)[0])
    assert np.isnan(cf.x[0, 0, j]).all() and np.isfinite(cf.x[1, 0, j]).all()
    # mirrored keypoints: left shoulder (5) takes the right shoulder (6)
    assert layout.flip_src_idx[j] == 6


def test_undistort_roundtrip():
    intr = CameraIntrinsics.from_fov(1280, 720, 70)
    intr = CameraIntrinsics(intr.K, np.array([-0.2, 0.05, 0.001, -0.001, 0.0]), 1280, 720)
    rng = np.random.default_rng(0)
    pts_n = rng.uniform(-0.4, 0.4, (50, 2))               # ideal normalised coordinates
    import cv2
    dist_px, _ = cv2.projectPoints(np.c_[pts_n, np.ones(50)], np.zeros(3), np.zeros(3),
                                   intr.K, intr.dist)
    und = undistort_px(dist_px.reshape(-1, 2), intr)
    ideal = pts_n * intr.K[0, 0] + intr.K[:2, 2]
    assert np.allclose(und, ideal, atol=1e-3)
    withnan = dist_px.reshape(-1, 2).copy()
    withnan[3] = np.nan
    assert np.isnan(undistort_px(withnan, intr)[3]).all()
