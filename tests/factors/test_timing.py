import numpy as np

from freecap_graph.factors.timing import interpolate_keypoints, interpolate_poses
from tests.factors.synthetic import look_at


def test_keypoints_interpolated_between_bracketing_frames():
    t_cam = np.array([0.0, 1 / 30, 2 / 30, 3 / 30, 4 / 30])
    kp = np.zeros((5, 2, 3))
    kp[:, 0, 0] = np.arange(5) * 30.0  # x moves 30 px per frame
    kp[:, :, 2] = 1.0
    kp[3, 1, 2] = 0.0  # keypoint 1 missing in frame 3
    out = interpolate_keypoints(t_cam, kp, np.array([0.05, 0.1, 0.5]), max_gap_s=0.05)
    assert out[0, 0, 0] == 45.0  # halfway between frames 1 and 2
    assert out[0, 0, 2] == 1.0
    # t=0.1 is frame 3 exactly: keypoint 0 is taken from it; keypoint 1 is missing there,
    # and the nearest frame is frame 3 itself, so it stays missing (no extrapolation)
    assert out[1, 0, 0] == 90.0
    assert out[1, 1, 2] == 0.0 and np.isnan(out[1, 1, 0])
    # far outside the camera's span: missing
    assert out[2, 0, 2] == 0.0 and np.isnan(out[2, 0, 0])


def test_pose_interpolation_slerp_and_validity():
    T0 = look_at(np.array([0.0, 0, 1]), np.array([5.0, 0, 1]))
    T1 = look_at(np.array([1.0, 0, 1]), np.array([1.0, 5, 1]))
    wTc = np.stack([T0, T1, T1])
    valid = np.array([True, True, False])
    out, v = interpolate_poses(np.array([0.0, 1.0, 2.0]), wTc, valid, np.array([0.5, 2.0]), 0.6)
    np.testing.assert_allclose(out[0, :3, 3], [0.5, 0, 1])
    # halfway between a 0 and 90 degree yaw: 45 degrees
    c = out[0, :3, 2]
    np.testing.assert_allclose(c, [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-9)
    assert v.tolist() == [True, False]
