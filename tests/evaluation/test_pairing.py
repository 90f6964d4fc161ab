"""Pairing result tracks with ground-truth people (ids or spatio-temporal overlap), the joint
metrics under a pairing, per-camera ATE over valid frames, and frame alignment by time."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.core.types import CameraTrajectory, GroundTruth, SmplParams
from freecap_graph.evaluation.pairing import pair_by_overlap, pair_tracks
from freecap_graph.evaluation.session_eval import (
    camera_ate,
    evaluate_tracks,
    joints_on_frames,
)

K, J = 12, 24


def _people(n: int, seed: int = 0) -> np.ndarray:
    """(n, K, J, 3): people 3 m apart, each a walking random skeleton."""
    rng = np.random.default_rng(seed)
    body = rng.normal(scale=0.3, size=(n, 1, J, 3))
    walk = np.linspace(0, 1, K)[None, :, None, None] * np.array([1.0, 0, 0])
    base = (3.0 * np.arange(n))[:, None, None, None] * np.array([0, 1.0, 0])
    return body + walk + base


def _gt(joints: np.ndarray, person_ids, track_person=()) -> GroundTruth:
    P = len(person_ids)
    smpl = tuple(SmplParams(np.zeros((K, 24, 3)), np.zeros(10), np.zeros((K, 3)))
                 for _ in range(P))
    return GroundTruth(np.asarray(person_ids, np.int64), joints, smpl,
                       lidar_track_person=np.asarray(track_person, np.int64))


def test_overlap_recovers_a_permutation_of_ids():
    g = _people(3)
    noise = np.random.default_rng(1).normal(scale=0.02, size=g.shape)
    est = (g + noise)[[2, 0, 1]]                      # track 0 is person 12, ...
    pairing = pair_by_overlap(np.array([0, 1, 2]), est, np.array([10, 11, 12]), g)
    assert pairing.method == "overlap"
    assert pairing.track_person() == {0: 12, 1: 10, 2: 11}
    assert all(p.shared_frames == K and p.mean_dist_m < 0.05 for p in pairing.pairs)


def test_auto_uses_ids_when_they_are_the_same_people_and_overlap_otherwise():
    g = _people(2)
    ids = np.array([5, 6])
    same = pair_tracks(ids, g.copy(), np.array([0, 1]), g, {5: 0, 6: 1})
    assert same.method == "ids" and same.track_person() == {5: 0, 6: 1}
    swapped = pair_tracks(ids, g[::-1].copy(), np.array([0, 1]), g, {5: 0, 6: 1})
    assert swapped.method == "overlap" and swapped.track_person() == {5: 1, 6: 0}
    assert "not the same people" in swapped.reason
    unknown = pair_tracks(ids, g[::-1].copy(), np.array([0, 1]), g, None)
    assert unknown.method == "overlap" and "not the session's" in unknown.reason
    forced = pair_tracks(ids, g[::-1].copy(), np.array([0, 1]), g, {5: 0, 6: 1}, "ids")
    assert forced.method == "ids" and forced.track_person() == {5: 0, 6: 1}
    with pytest.raises(ValueError):
        pair_tracks(ids, g, np.array([0, 1]), g, None, "ids")


def test_a_track_far_from_everyone_is_refused():
    g = _people(1)
    est = np.concatenate([g, g + np.array([0, 0, 5.0])])   # track 1 floats 5 m up
    pairing = pair_by_overlap(np.array([0, 1]), est, np.array([7]), g, max_dist_m=0.5)
    assert pairing.track_person() == {0: 7, 1: -1}
    assert pairing.unpaired_track_ids == (1,)
    loose = pair_by_overlap(np.array([0, 1]), est[1:], np.array([7]), g, max_dist_m=6.0)
    assert loose.track_person() == {0: 7}


def test_fragments_of_one_person_both_pair_but_a_simultaneous_duplicate_does_not():
    g = _people(2)
    first, second = g[0].copy(), g[0].copy()
    first[K // 2:] = np.nan
    second[:K // 2] = np.nan
    dup = g[0] + 0.05                                      # same person, same frames
    est = np.stack([first, second, g[1], dup])
    pairing = pair_by_overlap(np.arange(4), est, np.array([0, 1]), g)
    tp = pairing.track_person()
    assert tp[0] == 0 and tp[1] == 0 and tp[2] == 1
    assert tp[3] == -1                                     # overlaps the fragments in time


def test_metrics_under_overlap_pairing_equal_the_true_mapping():
    g = _people(3)
    rng = np.random.default_rng(3)
    est = g + rng.normal(scale=0.03, size=g.shape)
    est[1, :4] = np.nan
    order = [1, 2, 0]
    tids = np.array([0, 1, 2])
    gt = _gt(g, [0, 1, 2], track_person=[0, 1, 2])
    # the result's tracks are shuffled people with ids that are not the session's tracks
    m, pairing = evaluate_tracks(tids, est[order], {}, gt, 10.0, np.array([100, 101, 102]))
    truth, _ = evaluate_tracks(tids, est, {}, gt, 10.0, tids, "ids")
    assert pairing.method == "overlap" and pairing.track_person() == {0: 1, 1: 2, 2: 0}
    assert m["joints"]["mpjpe_ps_mm"] == pytest.approx(truth["joints"]["mpjpe_ps_mm"])
    assert m["joints"]["mpjpe_pst_mm"] == pytest.approx(truth["joints"]["mpjpe_pst_mm"])
    assert m["joints"]["frames_evaluated"] == 3 * K - 4
    assert m["pairing"]["method"] == "overlap" and len(m["pairing"]["pairs"]) == 3
    wrong, _ = evaluate_tracks(tids, est[order], {}, gt, 10.0, tids, "ids")
    assert wrong["joints"]["mpjpe_pst_mm"] > 1000               # the bug this guards


def _poses(n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n, dtype=float)
    T[:, 2, 3] = np.sin(np.arange(n))
    return T


def test_camera_ate_ignores_an_invalid_frame():
    gt = _poses(6)
    est = gt.copy()
    est[:, 1, 3] += 0.1                                    # 10 cm off everywhere
    est[3, :3, 3] = np.nan                                 # one frame lost ...
    valid = np.ones(6, bool)
    valid[3] = False                                       # ... and marked invalid
    row = camera_ate(CameraTrajectory(np.arange(6) / 10, est, valid), gt)
    assert row["frames"] == 5 and row["frames_total"] == 6
    assert row["none"]["trans_rmse_cm"] == pytest.approx(10.0)
    assert row["rigid"]["trans_rmse_cm"] == pytest.approx(0.0, abs=1e-6)
    # valid but not finite, and a finite pose flagged invalid: both left out
    valid[3] = True
    est[1, 1, 3] += 5.0
    valid[1] = False
    row = camera_ate(CameraTrajectory(np.arange(6) / 10, est, valid), gt)
    assert row["frames"] == 4 and row["none"]["trans_rmse_cm"] == pytest.approx(10.0)


def test_camera_ate_without_enough_valid_frames_says_so():
    gt = _poses(4)
    row = camera_ate(CameraTrajectory(np.arange(4.0), gt, np.zeros(4, bool)), gt)
    assert row["frames"] == 0 and "error" in row["none"] and "error" in row["rigid"]
    two = np.array([True, True, False, False])
    row = camera_ate(CameraTrajectory(np.arange(4.0), gt, two), gt)
    assert row["none"]["trans_rmse_cm"] == pytest.approx(0.0)
    assert "error" in row["rigid"]                         # Umeyama needs 3 points


def test_joints_on_frames_aligns_by_time_and_drops_strays():
    grid = np.arange(5) / 10.0
    x = np.arange(4, dtype=float)[:, None, None] * np.ones((4, J, 3))
    t = np.array([0.1, 0.2, 0.41, 0.9])                     # 0.41 ~ frame 4, 0.9 stray
    out = joints_on_frames(t, x, grid, 5, 0.05)
    assert np.isnan(out[0]).all() and np.isnan(out[3]).all()
    assert out[1, 0, 0] == 0 and out[2, 0, 0] == 1 and out[4, 0, 0] == 2
    by_index = joints_on_frames(t, x, None, 3, 0.05)
    assert [by_index[k, 0, 0] for k in range(3)] == [0, 1, 2]
