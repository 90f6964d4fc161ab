"""PCM's decision policy: which (LiDAR track, camera track) pairs to accept (Alg. 1, steps
1-5; see :mod:`freecap_graph.matching.pcm` for the steps, and ``contests.py`` for step 3's
contests).

Functions over the tracks present
(:class:`~freecap_graph.matching.frame_store.TrackPresence`), the per-pair sums
(similarity ``S``, OptMatch ``votes`` and co-presence ``cop``, all (P, M) over those
tracks) and the parameters. What they need from a core's state comes in as callables,
memoised there so that calling them changes no later answer: ``mirrored`` (mean
body-pose similarity of pairs with one pose mirrored left/right, (n,)) and ``evaluate``
(per-frame poses of a set of pairs,
:meth:`~freecap_graph.matching.pose_cache.PoseCache.evaluate` on the core's frames).
:func:`decide` runs the steps on a :class:`DecisionSource` and returns a
:class:`Decision`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from freecap_graph.matching.contests import (
    Evaluate,
    Mirrored,
    pose_disagrees,
    resolve_contested,
)
from freecap_graph.matching.frame_store import FrameStore, Pair, TrackPresence
from freecap_graph.matching.optmatch import focal_px
from freecap_graph.matching.pair_stats import PairStats
from freecap_graph.matching.params import AssignmentParams, PcmParams, RejectionParams
from freecap_graph.matching.pose_cache import PairEval
from freecap_graph.matching.posing import project_per_frame
from freecap_graph.matching.similarity import assign_tracks


@dataclass(frozen=True, eq=False)
class PcmDiagnostics:
    """How PCM reached its answer (for logs, tests and the benchmark).

    Attributes:
        path: ``c_init`` (gate passed), ``optmatch`` (gate failed) or ``none`` (nothing to
            match).
        lidar_ids, camera_ids: (P,), (M,) sorted ids of the tracks present in the camera's
            frames; index the matrices below.
        similarity: (P, M) mean cosine similarity of body poses (NaN where fewer than
            ``similarity.min_common_frames`` common frames).
        c_init: pairs of the initial matching.
        gate_translation_var_cm2: camera-centre jitter under C_init (NaN if not computed).
        gate_passed: C_init was accepted.
        votes: (P, M) int64 accumulator Q (OptMatch wins per pair); zeros if not run.
        copresent: (P, M) int64 OptMatch frames in which the pair was co-visible.
        optmatch_frames: number of frames OptMatch ran on.
        rejected: pairs dropped by the reprojection test, with their score (metres).
        completed: pairs added by the completion step (step 5).
        resolved: OptMatch pairs replaced by a better-agreeing partner of their camera
            track (contests, step 3).
    """

    path: Literal["c_init", "optmatch", "none"]
    lidar_ids: np.ndarray
    camera_ids: np.ndarray
    similarity: np.ndarray
    c_init: tuple[Pair, ...]
    gate_translation_var_cm2: float
    gate_passed: bool
    votes: np.ndarray
    copresent: np.ndarray
    optmatch_frames: int
    rejected: tuple[tuple[int, int, float], ...]
    completed: tuple[Pair, ...] = ()
    resolved: tuple[Pair, ...] = ()


@dataclass(frozen=True, eq=False)
class Decision:
    """A decision: the accepted pairs, their evaluation and how they were reached.

    Attributes:
        pairs: the accepted pairs, sorted.
        eval: their per-frame poses and errors over the frames held (refined).
        diagnostics: how the decision came about.
    """

    pairs: tuple[Pair, ...]
    eval: PairEval
    diagnostics: PcmDiagnostics


class DecisionSource(Protocol):
    """The state :func:`decide` reads (:class:`~freecap_graph.matching.pcm.PcmCore`)."""

    camera_id: str
    params: PcmParams
    K: np.ndarray
    frames: FrameStore
    stats: PairStats

    @property
    def optmatch_frames(self) -> int:
        """Frames OptMatch ran on so far (forgotten ones included)."""

    def ensure_optmatch(self) -> None:
        """OptMatch on every due frame held not done yet (adds to ``stats``' votes)."""

    def evaluate(self, pairs: list[Pair], lids: np.ndarray, cids: np.ndarray,
                 pl: np.ndarray, pc: np.ndarray, frames: np.ndarray | None = None,
                 refine: bool | None = None) -> PairEval:
        """See :meth:`~freecap_graph.matching.pose_cache.PoseCache.evaluate`."""

    def mirrored_similarity(self, pairs: list[Pair]) -> np.ndarray:
        """See :meth:`~freecap_graph.matching.pair_stats.PairStats.mirrored_similarity`."""


# --- scores -------------------------------------------------------------------------------

def running_median(x: np.ndarray, window: int) -> np.ndarray:
    """Running median along axis 0 with a centred odd window, edges padded by repetition."""
    if window <= 1 or len(x) == 0:
        return x.copy()
    h = window // 2
    pad = [(h, h)] + [(0, 0)] * (x.ndim - 1)
    xp = np.pad(x, pad, mode="edge")
    return np.median(sliding_window_view(xp, window, axis=0), axis=-1)


def pair_scores(ev: PairEval, rp: RejectionParams, strict: bool = True
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n,) smoothed error (metres), confidence and rejection flag of each pair.

    A pair with fewer than ``rejection.min_frames`` posed frames is rejected when
    ``strict``, else left for a later, full evaluation to judge."""
    n = len(ev.pairs)
    score = np.full(n, np.nan)
    conf = np.zeros(n)
    reject = np.zeros(n, bool)
    for k in range(n):
        e = ev.poses.pair_err_m[k][np.isfinite(ev.poses.pair_err_m[k])]
        if len(e) < rp.min_frames:
            reject[k] = strict
            if len(e):
                score[k] = float(np.mean(e))
            continue
        score[k] = float(np.mean(running_median(e, rp.smoothing_window_frames)))
        conf[k] = float(np.mean(e <= rp.max_reproj_m))
        reject[k] = not score[k] <= rp.max_reproj_m
    return score, conf, reject


@dataclass(frozen=True)
class ConfidenceParams:
    """How an accepted pair's ``Association.confidence`` weighs its evidence.

    The confidence is the product of three factors in [0, 1]: the share of the pair's
    posed frames with an error below ``rejection.max_reproj_m`` (how well it reprojects);
    its support, the number of frames it was posed on over ``full_support_frames``
    (capped at 1: a pair seen in the few camera frames around one LiDAR sweep reprojects
    well there whoever it pairs, and must not look certain); and its body-pose agreement,
    the mean cosine similarity of its body poses mapped linearly from
    ``similarity.min_cosine`` (0) to ``full_cosine`` (1). A similarity that was not
    measured (fewer than ``similarity.min_common_frames`` common frames, or no body poses
    in the session) does not lower the confidence: the support factor speaks for it.

    Support counts camera frames, not seconds: a decision's confidences then depend on its
    own evaluation only (not on which frames the core holds when they are read), so a
    decision taken on a snapshot, after forgetting or in batch gives the same ones.

    Attributes:
        full_support_frames: posed camera frames for full support (60: 2 s at 30 fps).
        full_cosine: mean body-pose cosine similarity for full agreement.
    """

    full_support_frames: int = 60
    full_cosine: float = 0.7

    def __post_init__(self) -> None:
        if not self.full_support_frames >= 1:
            raise ValueError(f"full_support_frames must be >= 1, got "
                             f"{self.full_support_frames!r}")
        if not -1.0 <= self.full_cosine <= 1.0:
            raise ValueError(f"full_cosine must be in [-1, 1], got {self.full_cosine!r}")


def pair_confidence(ev: PairEval, similarity: np.ndarray, params: PcmParams,
                    cp: ConfidenceParams = ConfidenceParams()) -> np.ndarray:
    """(n,) confidence in [0, 1] of each pair of ``ev`` (see :class:`ConfidenceParams`).

    Args:
        ev: the pairs' evaluation (their per-frame errors).
        similarity: (n,) each pair's mean body-pose cosine similarity (NaN: not measured).
        params: PCM parameters (``rejection.max_reproj_m``, ``similarity.min_cosine``).
        cp: the weighting.
    """
    _, inlier, _ = pair_scores(ev, params.rejection)
    n = len(ev.pairs)
    posed = (np.isfinite(ev.poses.pair_err_m).sum(axis=1) if n else np.zeros(0, np.int64))
    support = np.minimum(1.0, posed / cp.full_support_frames)
    lo = params.similarity.min_cosine
    S = np.asarray(similarity, np.float64)
    agree = np.clip((S - lo) / max(cp.full_cosine - lo, 1e-9), 0.0, 1.0)
    agree = np.where(np.isfinite(S), agree, 1.0)
    return inlier * support * agree


def jitter_cm2(ev: PairEval, window_frames: int) -> float:
    """Variance of the camera centre about its running median over ``window_frames``
    (cm^2); inf if < 3 poses."""
    ok = ev.poses.ok
    if ok.sum() < 3:
        return float("inf")
    c = -np.einsum("fji,fj->fi", ev.poses.R_cw[ok], ev.poses.t_cw[ok])
    w = min(window_frames, len(c) if len(c) % 2 else len(c) - 1)
    res = c - running_median(c, w)
    return float(np.mean(np.sum(res ** 2, axis=1)) * 1e4)


def completion_costs(ev: PairEval, tracks: TrackPresence, store: FrameStore, K: np.ndarray,
                     params: PcmParams) -> np.ndarray:
    """(P, M) median per-frame error (metres at depth) of every LiDAR track against every
    camera track under the poses of ``ev``, over the frames where the pose is valid and
    both are present; NaN with fewer than ``rejection.min_frames`` such frames. The
    tracks' joints and keypoints are read from ``store``."""
    lids, cids, pl, pc = tracks
    P, M = len(lids), len(cids)
    out = np.full((P, M), np.nan)
    ok = ev.poses.ok & (ev.poses.mean_err_m <= params.pnp.max_pose_err_m)
    if P == 0 or M == 0 or not ok.any():
        return out
    fr = np.flatnonzero(ok)                                    # (columns of held frames)
    X, x, xf = store.dense_tracks(lids, cids, fr + store.first_frame)     # at fr
    uv, z = project_per_frame(ev.poses.R_cw[fr], ev.poses.t_cw[fr], K, X)  # (P, f, J, .)
    fX = np.isfinite(X).all(axis=-1)
    good = fX & (z > 0)
    nz = good.sum(axis=-1)
    depth = np.divide(np.where(good, z, 0.0).sum(axis=-1), nz, out=np.full(nz.shape, np.nan),
                      where=nz > 0)
    scale = depth / focal_px(K)                                            # (P, f)
    kmin = params.pnp.min_pair_points
    for m in range(M):
        sel = pc[m, fr]
        if sel.sum() < params.rejection.min_frames:
            continue
        e_best = None
        us = uv[:, sel]                                                    # (P, s, J, 2)
        for xx in (x[m][sel], xf[m][sel]):
            d = np.sqrt((us[..., 0] - xx[None, ..., 0]) ** 2
                        + (us[..., 1] - xx[None, ..., 1]) ** 2)            # (P, s, J)
            v = np.isfinite(d)
            n = v.sum(axis=-1)
            e = np.divide(np.where(v, d, 0.0).sum(axis=-1), n, out=np.full(n.shape, np.inf),
                          where=n >= kmin) * scale[:, sel]
            e_best = e if e_best is None else np.fmin(e_best, e)
            if not params.keypoints.try_flip:
                break
        e_best = np.where(np.isfinite(e_best) & pl[:, fr][:, sel], e_best, np.nan)
        cnt = np.isfinite(e_best).sum(axis=1)
        med = np.full(P, np.nan)
        has = cnt >= params.rejection.min_frames
        if has.any():
            med[has] = np.nanmedian(e_best[has], axis=1)
        out[:, m] = med
    return out


# --- matchings ----------------------------------------------------------------------------

def assign(cost: np.ndarray, max_cost: float, tracks: TrackPresence, ap: AssignmentParams,
           existing: list[tuple[int, int]] | None = None) -> list[Pair]:
    """The track assignment on the (P, M) ``cost`` (rows and columns: ``tracks``), below
    ``max_cost``, keeping ``existing`` (row, column) pairs; as sorted id pairs."""
    lids, cids, pl, pc = tracks
    if cost.size == 0:
        return []
    rc = assign_tracks(cost, max_cost, pl, pc, ap.max_fragment_overlap_frames,
                       ap.allow_fragments, existing, ap.repair)
    return sorted((int(lids[r]), int(cids[c])) for r, c in rc)


def initial_matching(S: np.ndarray, tracks: TrackPresence, params: PcmParams) -> list[Pair]:
    """C_init: the assignment on the mean similarity ``S``."""
    return assign(-S, -params.similarity.min_cosine, tracks, params.assignment)


def q_matching(votes: np.ndarray, cop: np.ndarray, tracks: TrackPresence, params: PcmParams,
               mirrored: Mirrored, S: np.ndarray | None = None) -> list[Pair]:
    """The Hungarian on the votes Q (co-presence ``cop``).

    With the similarity matrix ``S``, pairs whose body poses disagree
    (:func:`pose_disagrees`) are not eligible, as in the completion step: a frame's
    winning proposal can pair two people whose poses differ when their reprojections
    happen to agree (one behind the other)."""
    om = params.optmatch
    ok = (votes >= om.min_votes) & (votes >= om.min_vote_fraction * cop)
    if S is not None:
        ok &= ~pose_disagrees(tracks.lids, tracks.cids, S, ok, params.similarity.min_cosine,
                              mirrored)
    return assign(np.where(ok, -votes.astype(np.float64), np.inf), 0.0, tracks,
                  params.assignment)


def reject(pairs: list[Pair], tracks: TrackPresence, params: PcmParams, evaluate: Evaluate,
           frames: np.ndarray | None = None, refine: bool | None = None, strict: bool = True
           ) -> tuple[list[Pair], PairEval, list[tuple[int, int, float]]]:
    """Evaluate ``pairs`` on ``frames`` (default all) and drop those that fail the
    rejection test; returns (kept pairs, their evaluation, rejected with scores)."""
    ev = evaluate(pairs, *tracks, frames, refine=refine)
    score, _, rej = pair_scores(ev, params.rejection, strict)
    rejected = [(a, b, float(sc)) for (a, b), sc, r in zip(ev.pairs, score, rej) if r]
    if not rej.any():
        return list(ev.pairs), ev, rejected
    keep = [pr for pr, r in zip(ev.pairs, rej) if not r]
    return keep, evaluate(keep, *tracks, frames, refine=refine), rejected


# --- the decision -------------------------------------------------------------------------

def decide(src: DecisionSource, window: range | None = None) -> Decision:
    """Steps 1-5 on all frames ``src`` holds, or only on the frames of ``window`` (the
    streaming matcher's cheap online re-check; body-pose similarity and OptMatch votes
    stay those of all frames).

    Raises:
        RuntimeError: all frames are asked for but some were forgotten.
        IndexError: ``window`` starts before the first frame held.
    """
    p = src.params
    f0 = src.frames.first_frame
    if window is None and f0 > 0:
        raise RuntimeError(f"{src.camera_id}: a decision on all frames needs every "
                           f"frame, but frames 0..{f0 - 1} were forgotten")
    if window is not None and window.start < f0:
        raise IndexError(f"window {window} starts before frame {f0}, the first held")
    lids, cids, pl, pc = src.frames.presence()
    if window is not None:
        inside = np.zeros(src.frames.num_frames - f0, bool)
        inside[window.start - f0:max(0, window.stop - f0)] = True
        pl, pc = pl & inside, pc & inside
        keep_l, keep_c = pl.any(axis=1), pc.any(axis=1)
        lids, cids, pl, pc = lids[keep_l], cids[keep_c], pl[keep_l], pc[keep_c]
        frames = np.arange(window.start, window.stop)
    else:
        frames = np.arange(src.frames.num_frames)
    tracks = TrackPresence(lids, cids, pl, pc)
    mirrored = src.mirrored_similarity
    S = src.stats.similarity(lids, cids, p.similarity.min_common_frames)
    c_init = initial_matching(S, tracks, p)
    jitter, gate_ok = float("nan"), False
    if c_init and p.gate.enabled:
        gate_frames = frames[frames % p.gate.stride_frames == 0]
        ev = src.evaluate(c_init, lids, cids, pl, pc, gate_frames, refine=False)
        _, _, rej = pair_scores(ev, p.rejection)
        jitter = jitter_cm2(ev, p.gate.window_frames)
        gate_ok = bool(jitter <= p.gate.translation_var_cm2 and not rej.any())
    votes = np.zeros((len(lids), len(cids)), np.int64)
    cop = votes.copy()
    rejected: list[tuple[int, int, float]] = []
    if gate_ok:
        path, cand = "c_init", c_init
    elif len(lids) == 0 or len(cids) == 0:
        path, cand = "none", []
    else:
        path = "optmatch"
        if window is None:
            src.ensure_optmatch()
        votes, cop = src.stats.votes(lids, cids)
        cand = q_matching(votes, cop, tracks, p, mirrored, S)
    # contested OptMatch pairs are decided by how well each candidate agrees with the
    # clear pairs (a pair is otherwise only ever tested posed with itself, and so looks
    # consistent wherever it is alone or dominant)
    resolved: list[Pair] = []
    if path == "optmatch" and p.optmatch.resolve_contested:
        cand, resolved = resolve_contested(cand, votes, cop, S, tracks, f0, p, mirrored,
                                           src.evaluate)
    # rejection and completion on every rejection.stride_frames-th frame, unrefined;
    # then the final pairs on every frame, refined, with a last (strict) rejection
    sub = frames[frames % p.rejection.stride_frames == 0]
    kept, ev_sub, rej1 = reject(cand, tracks, p, src.evaluate, sub, refine=False,
                                strict=False)
    rejected += rej1
    added: list[Pair] = []
    more = kept
    if p.assignment.complete and kept:
        C = completion_costs(ev_sub, tracks, src.frames, src.K, p)
        # body poses must not disagree
        C[pose_disagrees(lids, cids, S, C < p.rejection.max_reproj_m,
                         p.similarity.min_cosine, mirrored)] = np.nan
        li = {int(v): k for k, v in enumerate(lids)}
        ci = {int(v): k for k, v in enumerate(cids)}
        for a, b, _ in rejected:           # a rejected pair is not proposed again
            C[li[a], ci[b]] = np.nan
        existing = [(li[a], ci[b]) for a, b in kept]
        more = assign(C, p.rejection.max_reproj_m, tracks, p.assignment, existing)
        added = sorted(set(more) - set(kept))
    final, ev_final, rej2 = reject(more, tracks, p, src.evaluate,
                                   None if window is None else frames)
    rejected += rej2
    diag = PcmDiagnostics(
        path=path, lidar_ids=lids, camera_ids=cids, similarity=S,
        c_init=tuple(c_init), gate_translation_var_cm2=jitter, gate_passed=gate_ok,
        votes=votes, copresent=cop, optmatch_frames=src.optmatch_frames,
        rejected=tuple(rejected), completed=tuple(pr for pr in added if pr in set(final)),
        resolved=tuple(resolved))
    return Decision(tuple(final), ev_final, diag)
