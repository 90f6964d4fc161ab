"""Front-end stand-ins: error sizes in the published range, correlated in time, meaningful
confidence, trackers."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from freecap_graph.sim.frontends import keypoints_2d, segment_tracks
from freecap_graph.sim.params import Keypoint2dParams, load_scene_params
from freecap_graph.sim.report import lag_autocorr, measure_frontend_errors, moving_average
from freecap_graph.sim.scene import ar1
from freecap_graph.sim.simulate import run_simulation


def test_ar1_has_unit_variance_and_exponential_autocorrelation():
    x = ar1(np.random.default_rng(0), 40000, (2,), 0.1, 0.8)
    assert abs(x.var() - 1.0) < 0.1
    assert abs(lag_autocorr([x], 10) - np.exp(-1.0 / 0.8)) < 0.04


def test_moving_average_of_white_noise_leaves_about_one_over_sqrt_window():
    x = np.random.default_rng(1).standard_normal((20000, 1))
    assert abs(np.std(moving_average(x, 31)) - 1 / np.sqrt(31)) < 0.02


def test_segment_tracks_cuts_at_long_gaps():
    present = np.zeros((2, 40), bool)
    present[0, 0:10] = present[0, 12:20] = present[0, 30:35] = True  # gaps of 2 and 10 frames
    present[1, 5:8] = True
    tracks = segment_tracks(present, 0.1, 0.5, 0.0, np.random.default_rng(0))
    assert [(p, int(f[0]), int(f[-1])) for p, f in tracks] == [(0, 0, 19), (1, 5, 7),
                                                              (0, 30, 34)]
    many = segment_tracks(present, 0.1, 0.5, 600.0, np.random.default_rng(0))
    assert len(many) > len(tracks)  # id switches fragment tracks
    assert sum(len(f) for _, f in many) == int(present.sum())


def test_2d_confidence_is_meaningful():
    F = 3000
    rng = np.random.default_rng(2)
    uv = np.tile(np.linspace(100, 900, 17)[None, :, None], (F, 1, 2))
    self_occ = np.zeros((F, 17), bool)
    self_occ[:, 1::2] = True
    occ = np.zeros((F, 17), bool)
    occ[:, ::5] = True
    out = keypoints_2d(rng, Keypoint2dParams(), uv, np.ones((F, 17), bool), occ, self_occ,
                       np.full(F, 400.0), np.full(F, 0.3), 1 / 30)
    seen = out[..., 2] > 0
    err = np.linalg.norm(out[..., :2] - uv, axis=-1)[seen]
    conf = out[..., 2][seen]
    assert err[conf < 0.5].mean() > 2.0 * err[conf >= 0.8].mean()
    assert 0.1 < np.mean(~seen[occ]) < 0.9  # some occluded keypoints are missed
    assert np.mean(~seen[~occ]) < 0.05


@pytest.fixture(scope="module")
def report(stats_result, body_model):
    return measure_frontend_errors(stats_result, body_model)


def _entry(report, name):
    return next(e for e in report.entries if e.name == name)


@pytest.mark.parametrize("name, lo, hi", [
    ("lidar_keypoints", 40.0, 80.0),     # LiveHPS J Err(PS) 57.8 mm
    ("lidar_body_pose", 40.0, 85.0),
    ("camera_body_pose", 50.0, 100.0),   # WHAM 69.4 mm, novel view 85.5 mm
    ("keypoints_2d", 2.0, 12.0),         # a few px
])
def test_error_sizes_are_in_the_published_range(report, name, lo, hi):
    e = _entry(report, name)
    assert e.samples > 1000
    assert lo < e.mean < hi, e


@pytest.mark.parametrize("name", ["lidar_keypoints", "lidar_body_pose", "camera_body_pose",
                                  "keypoints_2d"])
def test_errors_are_correlated_in_time(report, name):
    e = _entry(report, name)
    assert e.autocorr_1s > 0.15, e
    # a 1 s moving average would leave ~0.3 of white noise (10 Hz) or ~0.18 (30 Hz)
    assert e.remaining_frac > 0.6, e


def test_lidar_pst_error_includes_translation(report):
    assert _entry(report, "lidar_keypoints").mean + 15 < report.lidar_pst_mm < 150


def test_lidar_error_grows_with_fewer_points_and_occlusion(stats_result):
    from freecap_graph.sim.frontends import _lidar_gain, lidar_keypoints
    from freecap_graph.sim.params import LidarKeypointParams

    kp = LidarKeypointParams()
    truth = stats_result.lidar_truth
    joints, theta = truth.joints_w[0], truth.theta_w[0]
    F = len(joints)

    def err(points, occluded, range_m):
        gain = _lidar_gain(kp, np.full(F, points), np.full(F, occluded), np.full(F, range_m),
                           0.1)
        est, conf = lidar_keypoints(np.random.default_rng(0), kp, joints, theta, gain, 0.1)
        rel = (est - est[:, :1]) - (joints - joints[:, :1])
        return np.linalg.norm(rel, axis=-1).mean(), conf.mean()

    clear, clear_conf = err(400, 0.0, 5.0)
    far, far_conf = err(25, 0.0, 25.0)
    hidden, hidden_conf = err(400, 0.6, 5.0)
    assert far > 1.5 * clear and hidden > 1.2 * clear
    assert far_conf < clear_conf and hidden_conf < clear_conf  # confidence follows


def test_perfect_frontends_return_the_truth(body_model):
    params = load_scene_params("tiny")
    params = replace(params, frontends=replace(params.frontends, perfect=True))
    r = run_simulation(params, 0, model=body_model)
    rep = measure_frontend_errors(r, body_model)
    for e in rep.entries:
        assert e.samples > 0 and e.mean < 1e-6, e
    assert np.all(r.session.ground_truth.lidar_track_person >= 0)


def test_camera_body_pose_is_worse_from_steep_views_and_when_truncated():
    from freecap_graph.sim.frontends import camera_body_pose_gain
    from freecap_graph.sim.params import BodyPoseErrorParams

    bp = BodyPoseErrorParams()
    level = camera_body_pose_gain(bp, np.full(30, 5.0), np.ones(30), 1 / 30)
    steep = camera_body_pose_gain(bp, np.full(30, 60.0), np.ones(30), 1 / 30)
    cut = camera_body_pose_gain(bp, np.full(30, 5.0), np.full(30, 0.5), 1 / 30)
    np.testing.assert_allclose(level, 1.0)
    assert np.all(steep > 1.5) and np.all(cut > 1.3)


def test_false_tracks_have_no_person_and_label_their_points(body_model):
    params = load_scene_params("tiny")
    fe = params.frontends
    params = replace(params, frontends=replace(
        fe, lidar_detection=replace(fe.lidar_detection, false_tracks_per_min=120.0),
        camera_detection=replace(fe.camera_detection, false_tracks_per_min=120.0)))
    s = run_simulation(params, 4, model=body_model).session
    gt = s.ground_truth
    false_l = np.flatnonzero(gt.lidar_track_person < 0)
    assert len(false_l) > 0
    for t in false_l:
        assert np.all(np.isfinite(s.lidar_people.keypoints_w[t, s.lidar_people.present[t]]))
        on = np.isin(s.scans.labels, [t])
        assert on.any() and np.all(gt.point_person_ids[on] == -1)
    assert any(np.any(gt.camera_track_person[c.camera_id] < 0) for c in s.cameras)
