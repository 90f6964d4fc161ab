"""Body-pose similarity (Eq. 1) and the thresholded, fragment-aware Hungarian."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from freecap_graph.matching.similarity import (
    SIM_QUANTUM,
    assign_tracks,
    frame_cosine_similarity,
    hungarian,
    mean_similarity,
    mirror_unit_pose,
    normalise_body_pose,
    paired_cosine_similarity,
    quantise_sum,
)


def _brute_force(cost, max_cost):
    """Minimum total cost over all partial one-to-one assignments (pairs < max_cost)."""
    R, C = cost.shape
    best, best_pairs = 0.0, set()
    cells = [(r, c) for r in range(R) for c in range(C)
             if np.isfinite(cost[r, c]) and cost[r, c] < max_cost]
    for k in range(1, min(R, C) + 1):
        for combo in itertools.combinations(cells, k):
            rows = {r for r, _ in combo}
            cols = {c for _, c in combo}
            if len(rows) < k or len(cols) < k:
                continue
            # leaving a row and a column unmatched costs max_cost in total
            total = sum(cost[r, c] - max_cost for r, c in combo)
            if total < best - 1e-12:
                best, best_pairs = total, set(combo)
    return best_pairs


@pytest.mark.parametrize("shape", [(3, 5), (5, 3), (4, 4), (1, 6)])
def test_hungarian_rectangular_matches_brute_force(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(20):
        cost = rng.uniform(0, 10, shape)
        cost[rng.uniform(size=shape) < 0.2] = np.inf
        rows, cols = hungarian(cost, max_cost=6.0)
        got = set(zip(rows.tolist(), cols.tolist()))
        assert got == _brute_force(cost, 6.0)
        assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)
        assert np.all(cost[rows, cols] < 6.0)


def test_hungarian_empty_and_no_match():
    for shape in [(0, 0), (0, 4), (3, 0)]:
        rows, cols = hungarian(np.zeros(shape))
        assert rows.shape == (0,) and cols.shape == (0,)
    rows, cols = hungarian(np.full((3, 3), 5.0), max_cost=4.0)     # every pair too costly
    assert len(rows) == 0
    rows, cols = hungarian(np.full((2, 2), np.nan))                  # all forbidden
    assert len(rows) == 0
    with pytest.raises(ValueError):
        hungarian(np.zeros(3))


def test_hungarian_unbounded_is_maximum_cardinality():
    cost = np.array([[1.0, 2.0], [np.inf, 100.0]])
    rows, cols = hungarian(cost)
    assert set(zip(rows.tolist(), cols.tolist())) == {(0, 0), (1, 1)}


def test_threshold_prefers_leaving_unmatched():
    # (0,0)+(1,1) = 2 + 9 = 11 vs (0,1) alone = 1 (one row and column unmatched: 2 * 5/2)
    cost = np.array([[2.0, 1.0], [np.inf, 9.0]])
    rows, cols = hungarian(cost, max_cost=5.0)
    assert set(zip(rows.tolist(), cols.tolist())) == {(0, 1)}


def test_assign_tracks_allows_non_overlapping_fragments():
    F = 10
    pl = np.ones((2, F), bool)                     # two LiDAR tracks, whole sequence
    pc = np.zeros((3, F), bool)
    pc[0, :5] = True                               # camera track 0 then 2: one person
    pc[2, 5:] = True
    pc[1] = True
    cost = np.array([[1.0, 8.0, 1.0], [8.0, 1.0, 8.0]])
    pairs = assign_tracks(cost, 5.0, pl, pc)
    assert pairs == [(0, 0), (0, 2), (1, 1)]
    assert assign_tracks(cost, 5.0, pl, pc, allow_fragments=False) in (
        [(0, 0), (1, 1)], [(0, 2), (1, 1)])
    pc[2, 3:] = True                               # now overlapping by two frames
    assert (0, 2) not in assign_tracks(cost, 5.0, pl, pc, max_overlap_frames=1)
    assert (0, 2) in assign_tracks(cost, 5.0, pl, pc, max_overlap_frames=2)


def test_cosine_similarity_and_mean():
    rng = np.random.default_rng(0)
    bp_l = rng.normal(size=(2, 6, 23, 3))
    bp_c = np.stack([bp_l[1] * 2.0, -bp_l[0]])     # scaled copy and opposite
    bp_c[0, :2] = np.nan                           # missing frames
    bp_l[1, 5] = 0.0                               # zero pose: undefined direction
    sim, valid = frame_cosine_similarity(normalise_body_pose(bp_l), normalise_body_pose(bp_c))
    assert sim.shape == (6, 2, 2)
    assert np.allclose(sim[valid[:, 1, 0], 1, 0], 1.0)
    assert np.allclose(sim[:, 0, 1], -1.0)
    assert valid[:, 1, 0].sum() == 3 and not valid[5, 1].any()
    q, n = quantise_sum(sim, valid)
    S = mean_similarity(q, n, min_count=4)
    assert n[1, 0] == 3 and np.isnan(S[1, 0])      # too few common frames
    assert S[0, 1] == pytest.approx(-1.0, abs=10 * SIM_QUANTUM)
    # order independence of the quantised sums
    q2, _ = quantise_sum(sim[::-1], valid[::-1])
    assert np.array_equal(q, q2)


def test_paired_cosine_similarity_does_not_depend_on_how_frames_and_pairs_are_split():
    """The per-frame values are the same to the last bit for every pair at once, one pair,
    one frame or any run of frames, from any memory layout (the streaming matcher sums
    the frames it forgets ahead of time); they agree with frame_cosine_similarity."""
    rng = np.random.default_rng(3)
    lu = mirror_unit_pose(normalise_body_pose(rng.normal(size=(5, 40, 23, 3))))  # (strided)
    cu = normalise_body_pose(rng.normal(size=(4, 40, 23, 3)))
    lu[1, 7] = np.nan
    full, valid = paired_cosine_similarity(lu[:, None], cu[None])          # (5, 4, 40)
    ref, ref_valid = frame_cosine_similarity(lu, cu)
    assert np.array_equal(valid, ref_valid.transpose(1, 2, 0))
    assert np.allclose(full, ref.transpose(1, 2, 0), atol=1e-15, rtol=0)
    assert full[1, 0, 7] == 0.0 and not valid[1, :, 7].any()
    for p, m, (a, b) in itertools.product(range(5), range(4), [(0, 40), (0, 1), (7, 8),
                                                                (3, 5), (11, 40)]):
        one, _ = paired_cosine_similarity(lu[p:p + 1, a:b].copy(), cu[m:m + 1, a:b])
        assert np.array_equal(one[0], full[p, m, a:b])
    r, c = np.array([4, 0, 2, 2]), np.array([1, 3, 0, 2])
    some, _ = paired_cosine_similarity(lu[r], cu[c])
    assert np.array_equal(some, full[r, c])


def test_assign_tracks_repairs_a_fragment_forced_onto_the_wrong_track():
    """The one-to-one first round gives camera fragment 0 to LiDAR track 1 because its
    better partner, LiDAR track 0, took fragment 1; track 0 can hold both fragments (they do
    not overlap), so the repair moves fragment 0 to it."""
    F = 10
    pl = np.ones((2, F), bool)
    pc = np.zeros((2, F), bool)
    pc[0, :5] = True
    pc[1, 5:] = True
    cost = np.array([[1.0, 0.5], [3.0, np.inf]])
    assert assign_tracks(cost, 5.0, pl, pc) == [(0, 0), (0, 1)]
    # existing pairs are kept as they are
    assert assign_tracks(cost, 5.0, pl, pc, existing=[(1, 0)]) == [(0, 1), (1, 0)]
