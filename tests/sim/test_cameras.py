"""Camera geometry: projection agrees with cv2.projectPoints, look-at, clocks."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.types import CameraIntrinsics
from freecap_graph.sim.cameras import look_at, project_points, world_to_camera


def test_projection_agrees_with_cv2():
    rng = np.random.default_rng(0)
    K = np.array([[1400.0, 0, 950.0], [0, 1380.0, 545.0], [0, 0, 1]])
    dist = np.array([-0.12, 0.05, 0.001, -0.002, -0.01])
    intr = CameraIntrinsics(K, dist, 1920, 1080)
    wTc = np.eye(4)
    wTc[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.5).as_matrix()
    wTc[:3, 3] = rng.normal(size=3)
    cam_pts = rng.uniform([-2, -1.5, 2], [2, 1.5, 9], size=(200, 3))
    world = cam_pts @ wTc[:3, :3].T + wTc[:3, 3]
    uv = project_points(world_to_camera(wTc, world), intr)
    R = wTc[:3, :3].T
    t = -R @ wTc[:3, 3]
    ref, _ = cv2.projectPoints(world, cv2.Rodrigues(R)[0], t, K, dist)
    np.testing.assert_allclose(uv, ref[:, 0], atol=1e-6)


def test_points_behind_the_camera_are_nan():
    intr = CameraIntrinsics.from_fov(640, 480, 60.0)
    uv = project_points(np.array([[0.0, 0.0, -1.0], [0.1, 0.0, 2.0]]), intr)
    assert np.all(np.isnan(uv[0])) and np.all(np.isfinite(uv[1]))


def test_look_at_points_the_optical_axis_at_the_target_with_a_level_x_axis():
    eye = np.array([[0.0, 0.0, 1.6], [3.0, -2.0, 2.5]])
    target = np.array([[5.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    T = look_at(eye, target)
    for i in range(2):
        z = T[i, :3, 2]
        np.testing.assert_allclose(z, (target[i] - eye[i]) / np.linalg.norm(target[i] - eye[i]))
        assert abs(T[i, 2, 0]) < 1e-12  # image x is horizontal
        assert T[i, 2, 1] < 0  # image y points down in the world
        np.testing.assert_allclose(T[i, :3, :3] @ T[i, :3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(T[i, :3, :3]) > 0
    # the target projects to the principal point
    intr = CameraIntrinsics.from_fov(640, 480, 60.0)
    uv = project_points(world_to_camera(T[1], target[1:]), intr)
    np.testing.assert_allclose(uv[0], [intr.cx, intr.cy], atol=1e-9)
