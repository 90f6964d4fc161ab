"""Body-pose agreement and contested OptMatch pairs (Alg. 1, step 3's contests).

Where a camera track sees few people with similar body poses, OptMatch's votes for its
partner split between them; :func:`contested` and :func:`split_tracks` find such pairs and
tracks and :func:`resolve_contested` re-decides them by how well each candidate agrees
with the uncontested pairs (see :mod:`freecap_graph.matching.pcm`, step 3). Functions over
the tracks present and the (P, M) per-pair sums; the core's memoised mirrored similarity
and pair evaluation come in as callables (see :mod:`freecap_graph.matching.decision`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from freecap_graph.matching.frame_store import Pair, TrackPresence
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pose_cache import PairEval
from freecap_graph.matching.similarity import overlap_frames, pair_compatible

#: (n,) mean body-pose similarity of the given pairs with one pose mirrored left/right
Mirrored = Callable[[list[Pair]], np.ndarray]
#: ``evaluate(pairs, lids, cids, pl, pc, frames=None, refine=None)``, see
#: :meth:`~freecap_graph.matching.pose_cache.PoseCache.evaluate`
Evaluate = Callable[..., PairEval]


def pose_disagrees(lids, cids, S: np.ndarray, where: np.ndarray, min_cosine: float,
                   mirrored: Mirrored) -> np.ndarray:
    """(P, M) True where the body poses disagree, judged only ``where`` (False
    elsewhere): the mean similarity ``S`` and that with the pose mirrored left/right
    are both below ``min_cosine`` (unknown never disagrees). Body pose alone cannot tell
    a pose from its mirror image, which a camera front-end may confuse, so that counts
    against no pair."""
    out = where & (S < min_cosine)
    r, c = np.nonzero(out)
    if len(r):
        SF = mirrored([(int(lids[i]), int(cids[k])) for i, k in zip(r.tolist(), c.tolist())])
        out[r, c] = ~(SF >= min_cosine)
    return out


def candidates(rows: np.ndarray, k: int, votes: np.ndarray, S: np.ndarray, lids, cids,
               min_cosine: float, mirrored: Mirrored) -> np.ndarray:
    """The LiDAR rows among ``rows`` that may partner camera column ``k``: those with
    votes whose body poses do not disagree, and those without votes whose poses agree
    (``S`` at least ``min_cosine``); most votes first, then most similar."""
    voted = rows[votes[rows, k] > 0]
    if len(voted):
        where = np.zeros(S.shape, bool)
        where[voted, k] = True
        voted = voted[~pose_disagrees(lids, cids, S, where, min_cosine, mirrored)[voted, k]]
    rows = np.concatenate([voted, rows[(votes[rows, k] == 0)
                                       & (S[rows, k] >= min_cosine)]])
    sim = np.nan_to_num(S[rows, k], nan=-2.0)
    return rows[np.lexsort((-sim, -votes[rows, k]))]


def contested(pairs: list[Pair], votes: np.ndarray, S: np.ndarray, tracks: TrackPresence,
              params: PcmParams, mirrored: Mirrored) -> dict[Pair, list[int]]:
    """The pairs of ``pairs`` whose OptMatch votes do not clearly beat a rival, each
    with the LiDAR tracks to try instead (at most ``optmatch.max_rivals``).

    The candidates for camera track b instead of a are the other LiDAR tracks present
    in frames where a and b are (both cannot be right) that may partner b
    (:func:`candidates`), most votes first, then most similar pose. With v votes for the
    pair and r for the strongest candidate (r > 0), the pair is contested when
    ``v - r <= optmatch.contested_z * sqrt(v + r)``: a sign test; which of the two wins
    a frame is then close to a coin flip, as it is when the camera sees few people
    with similar poses (any of them fits a single-pair PnP where it is alone)."""
    lids, cids, pl, pc = tracks
    om, ap = params.optmatch, params.assignment
    li = {int(v): k for k, v in enumerate(lids)}
    ci = {int(v): k for k, v in enumerate(cids)}
    out: dict[Pair, list[int]] = {}
    for a, b in pairs:
        i, k = li[a], ci[b]
        both = (pl[i] & pc[k]).astype(np.int64)
        rows = np.flatnonzero(pl.astype(np.int64) @ both > ap.max_fragment_overlap_frames)
        rows = candidates(rows[rows != i], k, votes, S, lids, cids,
                          params.similarity.min_cosine, mirrored)
        if len(rows) == 0 or votes[rows[0], k] == 0:
            continue
        v, r = int(votes[i, k]), int(votes[rows[0], k])
        if v - r <= om.contested_z * np.sqrt(v + r):
            out[(a, b)] = [int(lids[q]) for q in rows[:om.max_rivals]]
    return out


def split_tracks(pairs: list[Pair], votes: np.ndarray, cop: np.ndarray, S: np.ndarray,
                 tracks: TrackPresence, params: PcmParams, mirrored: Mirrored
                 ) -> dict[int, list[int]]:
    """Camera tracks left without a partner only because OptMatch's votes split, each
    with the LiDAR tracks to try (at most ``1 + optmatch.max_rivals``).

    A camera track b qualifies when none of ``pairs`` has it, its two best candidates
    (present with b, body poses not disagreeing; most votes first, then most similar
    pose) have v >= ``optmatch.min_votes`` and r > 0 votes that together would have
    passed ``optmatch.min_vote_fraction``, and v and r are contested (see
    :func:`contested`)."""
    lids, cids, pl, pc = tracks
    om, ap = params.optmatch, params.assignment
    taken = {b for _, b in pairs}
    ci = {int(v): k for k, v in enumerate(cids)}
    out: dict[int, list[int]] = {}
    for b, k in ci.items():
        if b in taken:
            continue
        rows = np.flatnonzero(votes[:, k] > 0)
        if len(rows) < 2 or votes[rows, k].max() < om.min_votes:
            continue
        rows = np.flatnonzero(pl.astype(np.int64) @ pc[k].astype(np.int64)
                              > ap.max_fragment_overlap_frames)
        rows = candidates(rows, k, votes, S, lids, cids, params.similarity.min_cosine,
                          mirrored)
        if len(rows) < 2:
            continue
        v, r = int(votes[rows[0], k]), int(votes[rows[1], k])
        if (v >= om.min_votes and r > 0 and v + r >= om.min_vote_fraction * cop[rows[0], k]
                and v - r <= om.contested_z * np.sqrt(v + r)):
            out[b] = [int(lids[q]) for q in rows[:1 + om.max_rivals]]
    return out


def resolve_contested(pairs: list[Pair], votes: np.ndarray, cop: np.ndarray, S: np.ndarray,
                      tracks: TrackPresence, first_frame: int, params: PcmParams,
                      mirrored: Mirrored, evaluate: Evaluate
                      ) -> tuple[list[Pair], list[Pair]]:
    """Decide the contested pairs (:func:`contested`) and the split camera tracks
    (:func:`split_tracks`) by agreement with the clear pairs.

    Each candidate (a', b) is posed together with the uncontested pairs on at most
    ``optmatch.contest_frames`` frames (evenly spread) in which b, every candidate and
    at least one uncontested pair are present; its score is the mean over frames of
    the mean error of the pairs present, each capped at ``pnp.frame_outlier_m``. A
    wrong partner either reprojects badly itself or drags the pose away from the
    others; frames where b is alone cannot tell and are not used. The best candidate
    replaces a contested pair; a split track takes it if its own mean error there is
    below ``rejection.max_reproj_m``. With fewer than ``rejection.min_frames`` such
    frames nothing changes. Candidates must be compatible (no temporal overlap) with
    the partners their tracks already have. Column j of ``tracks`` is frame
    ``first_frame + j``.

    Returns the new pairs and the contested pairs that were replaced."""
    p = params
    lids, cids, pl, pc = tracks
    cont = contested(pairs, votes, S, tracks, params, mirrored)
    split = split_tracks(pairs, votes, cop, S, tracks, params, mirrored)
    clear = [pr for pr in pairs if pr not in cont]
    if not (cont or split) or not clear:
        return list(pairs), []
    li = {int(v): k for k, v in enumerate(lids)}
    ci = {int(v): k for k, v in enumerate(cids)}
    mo = p.assignment.max_fragment_overlap_frames
    ovl_l = overlap_frames(pl, pl) > mo
    ovl_c = overlap_frames(pc, pc) > mo
    cap = p.pnp.frame_outlier_m
    r_cl = np.array([li[a] for a, _ in clear])
    c_cl = np.array([ci[b] for _, b in clear])
    pres_cl = pl[r_cl] & pc[c_cl]                                        # (n, F)
    out = {(li[a], ci[b]) for a, b in pairs}
    changed = []
    todo = [((a, b), [a] + rivals, int(votes[li[a], ci[b]]))
            for (a, b), rivals in cont.items()]
    order = sorted(todo, key=lambda t: (-t[2], t[0]))
    order += sorted((((None, b), cands, int(votes[li[cands[0]], ci[b]]))
                     for b, cands in split.items()), key=lambda t: (-t[2], t[0][1]))
    for (a, b), cands, _ in order:
        k = ci[b]
        rest = out - {(li[a], k)} if a is not None else out
        alts = [q for q in cands if pair_compatible(li[q], k, rest, ovl_l, ovl_c)]
        if len(alts) < (2 if a is not None else 1) or (a is not None and alts[0] != a):
            continue
        ar = np.array([li[q] for q in alts])
        fr = np.flatnonzero(pc[k] & pl[ar].all(axis=0) & pres_cl.any(axis=0))
        if len(fr) < p.rejection.min_frames:
            continue
        if len(fr) > p.optmatch.contest_frames:
            fr = fr[np.linspace(0, len(fr) - 1, p.optmatch.contest_frames).astype(int)]
        used = [pr for pr, pres in zip(clear, pres_cl[:, fr].any(axis=1)) if pres]
        scores, own = [], []
        for q in alts:                          # (fr: columns; + first_frame: frames)
            ev = evaluate(used + [(q, b)], lids, cids, pl, pc, fr + first_frame,
                          refine=False)
            e = np.minimum(ev.poses.pair_err_m[:, fr], cap)
            e[:, ev.poses.status[fr] != 0] = cap
            n = np.isfinite(e).sum(axis=0)
            per_frame = np.where(n > 0, np.nansum(e, axis=0) / np.maximum(n, 1), cap)
            scores.append(float(per_frame.mean()))
            mine = e[ev.pairs.index((q, b))]
            own.append(float(np.nanmean(mine)) if np.isfinite(mine).any() else cap)
        j = int(np.argmin(scores))
        best = alts[j]
        if a is None:
            if own[j] < p.rejection.max_reproj_m:
                out = out | {(li[best], k)}
        elif best != a:
            out = rest | {(li[best], k)}
            changed.append((a, b))
    return sorted((int(lids[r]), int(cids[c])) for r, c in out), changed
