"""PCM's sequence-level safeguards on OptMatch's votes: contested pairs and split tracks are
decided by agreement with the clear pairs, and pairs whose body poses disagree (also
mirrored left/right) are not eligible."""

from __future__ import annotations

import dataclasses

import numpy as np

from freecap_graph.matching.alignment import align_camera_frames
from freecap_graph.matching.params import OptMatchParams, PcmParams
from freecap_graph.matching.pcm import PcmCore
from freecap_graph.matching.similarity import mirror_unit_pose
from tests.matching.synth import make_scene

PARAMS = PcmParams(optmatch=OptMatchParams(lambda0=0.0))


def _core(sc, params=PARAMS):
    core = PcmCore("cam0", sc.camera.intrinsics, params)
    core.ingest(align_camera_frames(sc.lidar, sc.camera.people, sc.camera.intrinsics, params))
    return core


def _votes(core, n):
    """Votes and co-presence matrices with ``n[pair]`` votes out of 6 frames per pair."""
    lids, cids, pl, pc = core.presence()
    votes = np.zeros((len(lids), len(cids)), np.int64)
    for (a, b), v in n.items():
        votes[np.searchsorted(lids, a), np.searchsorted(cids, b)] = v
    cop = np.full(votes.shape, 6, np.int64)
    return lids, cids, pl, pc, votes, cop


def _wrong_partner(sc):
    """A true pair (a, b) of the scene and the LiDAR-only person x."""
    a, b = min(sc.gt_pairs)
    x = int(max(set(sc.lidar.track_ids.tolist()) - {p for p, _ in sc.gt_pairs}))
    return a, b, x


def test_tied_votes_for_a_wrong_partner_are_resolved_by_the_clear_pairs():
    """Everyone has the same body pose (one motion group), so similarity cannot help; a
    LiDAR-only person x tied with the true partner a of camera track b in OptMatch's votes
    and won the Hungarian on Q. Posed with the clear pairs, only a fits."""
    sc = make_scene(4, 3.0, 11, sync_body_pose=True, lidar_only=1, noise_px=1.0,
                    lidar_noise_m=0.01)
    a, b, x = _wrong_partner(sc)
    core = _core(sc)
    clear = sorted(sc.gt_pairs - {(a, b)})
    cand = sorted(clear + [(x, b)])
    lids, cids, pl, pc, votes, cop = _votes(core, {**{pr: 6 for pr in clear},
                                                         (x, b): 3, (a, b): 3})
    S, _ = core.c_init(lids, cids, pl, pc)
    assert set(core.contested(cand, votes, S, lids, cids, pl, pc)) == {(x, b)}
    out, changed = core.resolve_contested(cand, votes, cop, S, lids, cids, pl, pc)
    assert set(out) == sc.gt_pairs and changed == [(x, b)]
    # a clear win in the votes is not re-decided
    votes[np.searchsorted(lids, x), np.searchsorted(cids, b)] = 6
    votes[np.searchsorted(lids, a), np.searchsorted(cids, b)] = 1
    assert core.contested(cand, votes, S, lids, cids, pl, pc) == {}


def test_split_votes_still_give_the_track_its_partner():
    """Votes for camera track b split between its true partner and the LiDAR-only person
    (2 of 6 each, below the vote fraction alone): the track still gets the partner that
    agrees with the clear pairs."""
    sc = make_scene(4, 3.0, 12, sync_body_pose=True, lidar_only=1, noise_px=1.0,
                    lidar_noise_m=0.01)
    a, b, x = _wrong_partner(sc)
    core = _core(sc)
    clear = sorted(sc.gt_pairs - {(a, b)})
    lids, cids, pl, pc, votes, cop = _votes(core, {**{pr: 6 for pr in clear},
                                                          (x, b): 2, (a, b): 2})
    S, _ = core.c_init(lids, cids, pl, pc)
    assert set(core.split_tracks(clear, votes, cop, S, lids, cids, pl, pc)) == {b}
    out, _ = core.resolve_contested(clear, votes, cop, S, lids, cids, pl, pc)
    assert set(out) == sc.gt_pairs


def test_body_pose_disagreement_is_mirror_invariant():
    sc = make_scene(3, 3.0, 13)
    core = _core(sc)
    lids, cids, pl, pc = core.presence()
    S, _ = core.c_init(lids, cids, pl, pc)
    everywhere = np.ones(S.shape, bool)
    dis = core.pose_disagrees(lids, cids, S, everywhere)
    truth = np.zeros(S.shape, bool)
    for a, b in sc.gt_pairs:
        truth[np.searchsorted(lids, a), np.searchsorted(cids, b)] = True
    assert not dis[truth].any() and dis[~truth].all()
    assert not core.pose_disagrees(lids, cids, S, ~everywhere).any()   # only where asked
    # the camera's front-end confuses left and right for one person: the similarity
    # drops, but the mirrored pose still agrees
    a, b = min(sc.gt_pairs)
    m = int(np.flatnonzero(sc.camera.people.track_ids == b)[0])
    bp = sc.camera.people.body_pose.copy()
    bp[m] = mirror_unit_pose(bp[m].reshape(len(bp[m]), -1)).reshape(bp[m].shape)
    cam = dataclasses.replace(sc.camera, people=dataclasses.replace(sc.camera.people,
                                                                    body_pose=bp))
    core2 = _core(dataclasses.replace(sc, camera=cam))
    S2, _ = core2.c_init(lids, cids, pl, pc)
    i, k = np.searchsorted(lids, a), np.searchsorted(cids, b)
    assert S2[i, k] < PARAMS.similarity.min_cosine
    assert not core2.pose_disagrees(lids, cids, S2, everywhere)[i, k]


def test_q_matching_skips_pairs_whose_body_poses_disagree():
    sc = make_scene(3, 3.0, 14)
    core = _core(sc)
    lids, cids, pl, pc = core.presence()
    S, _ = core.c_init(lids, cids, pl, pc)
    (a, b), (a2, b2) = sorted(sc.gt_pairs)[:2]
    i, k, i2, k2 = (np.searchsorted(lids, a), np.searchsorted(cids, b),
                    np.searchsorted(lids, a2), np.searchsorted(cids, b2))
    for f in range(0, core.num_frames, 15):          # OptMatch "voted" a swap every time
        core.stats.grid.add_pairs("votes", [a, a2], [b2, b])
        core.stats.grid.add_pairs("copresent", [a, a2, a, a2], [b2, b, b, b2])
    _, _, with_veto = core.q_matching(lids, cids, pl, pc, S)
    _, _, without = core.q_matching(lids, cids, pl, pc)
    assert S[i, k2] < PARAMS.similarity.min_cosine and S[i2, k] < PARAMS.similarity.min_cosine
    assert set(without) == {(a, b2), (a2, b)} and with_veto == []
    assert np.isfinite(S[i, k]) and S[i, k] > PARAMS.similarity.min_cosine
