"""An association's confidence reflects its evidence: a pair posed on the few camera frames
around one LiDAR sweep is not certain, however well it reprojects there."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from freecap_graph.matching.decision import ConfidenceParams, pair_confidence
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pcm import run_pcm_session
from freecap_graph.matching.pose_cache import PairEval
from freecap_graph.matching.posing import FramePoses


def one_frame_track(session, index: int):
    """``session`` with LiDAR track ``index`` kept in one frame only (its middle one)."""
    lp = session.lidar_people
    keep = np.flatnonzero(lp.present[index])
    gone = np.ones(len(lp.timestamps_s), bool)
    gone[keep[len(keep) // 2]] = False
    kp, conf = lp.keypoints_w.copy(), lp.keypoint_conf.copy()
    bp, n = lp.body_pose.copy(), lp.num_points.copy()
    kp[index, gone], conf[index, gone], bp[index, gone], n[index, gone] = np.nan, 0, np.nan, 0
    lp = dataclasses.replace(lp, keypoints_w=kp, keypoint_conf=conf, body_pose=bp,
                             num_points=n)
    return dataclasses.replace(session, lidar_people=lp)


@pytest.fixture(scope="module")
def cut_session():
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import simulate

    s = simulate(load_scene_params("tiny").with_overrides(frames=100), 3)
    return one_frame_track(s, 1)


def test_a_pair_on_a_one_frame_lidar_track_gets_a_low_confidence(cut_session):
    lp = cut_session.lidar_people
    assert lp.present[1].sum() == 1
    res = run_pcm_session(cut_session)
    conf = {(cid, a.lidar_track): a.confidence for cid, r in res.items() for a in r.associations}
    # cam1 pairs the one-frame track (the old confidence: 1.0, every posed frame an inlier)
    assert ("cam1", 1) in conf
    assert conf[("cam1", 1)] < 0.1
    # a pair seen for seconds keeps a full confidence
    assert conf[("cam1", 0)] == pytest.approx(1.0)
    assert all(0.0 <= v <= 1.0 for v in conf.values())


def _eval(err: np.ndarray) -> PairEval:
    n, F = err.shape
    poses = FramePoses(np.zeros(F, np.int64), np.tile(np.eye(3), (F, 1, 1)), np.zeros((F, 3)),
                       np.zeros(F), np.zeros(F), err)
    return PairEval(tuple((k, k) for k in range(n)), poses)


def test_confidence_is_inliers_times_support_times_pose_agreement():
    p = PcmParams()
    F = 90
    err = np.full((4, F), 0.05)
    err[1, 6:] = np.nan              # posed on 6 frames of 60
    err[2, :45] = 1.0                # half of the frames above rejection.max_reproj_m
    S = np.array([0.9, 0.9, 0.9, 0.6])  # body-pose cosine similarities
    c = pair_confidence(_eval(err), S, p, ConfidenceParams(60, 0.7))
    assert c[0] == pytest.approx(1.0)
    assert c[1] == pytest.approx(0.1)
    assert c[2] == pytest.approx(0.5)
    assert c[3] == pytest.approx(0.5)     # (0.6 - 0.5) / (0.7 - 0.5)


def test_an_unmeasured_body_pose_similarity_does_not_lower_the_confidence():
    p = PcmParams()
    err = np.full((2, 90), 0.05)
    c = pair_confidence(_eval(err), np.array([np.nan, 0.4]), p)
    assert c[0] == pytest.approx(1.0)      # no body poses: support and inliers only
    assert c[1] == 0.0                     # measured, below similarity.min_cosine


def test_no_pairs_and_bad_params():
    assert pair_confidence(_eval(np.zeros((0, 5))), np.zeros(0), PcmParams()).shape == (0,)
    with pytest.raises(ValueError, match="full_support_frames"):
        ConfidenceParams(full_support_frames=0)
