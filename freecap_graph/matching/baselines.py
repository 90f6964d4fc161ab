"""The matching variants of FreeCap's ablation (FREECAP.md, "Matching ablation"), as
matchers on the same aligned inputs as PCM.

=========  =====================================================================  =========
name       what                                                                   scope
=========  =====================================================================  =========
KPs        every one-to-one assignment of camera to LiDAR people; PnP on all its   per frame
           pairs; the assignment with the lowest mean reprojection error wins
           (at most ``kps_max_assignments`` assignments, drawn at random when
           there are more: then it is no longer exhaustive, and says so)
KP         one random LiDAR person x all camera people: single-pair PnP            per frame
           proposals, Hungarian on the reprojection errors, the best proposal
Pose       Hungarian on the body-pose cosine similarity of one frame               per frame
P&K        OptMatch on one frame (body pose + keypoints), no accumulation          per frame
P&T        Hungarian on the sequence-level body-pose similarity (C_init)           sequence
P&T&K      full PCM (:func:`~freecap_graph.matching.pcm.run_pcm`)                  sequence
=========  =====================================================================  =========

Per-frame matchers return, for each frame they were run on, the (lidar_id, camera_id)
pairs; sequence matchers return one set of pairs for the whole camera. Thresholds (no-match
costs) are PCM's own, so every variant may leave people unmatched.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np

from freecap_graph.matching.optmatch import (
    FrameInputs,
    cost_matrices,
    focal_px,
    frame_similarity,
    optmatch_frame,
)
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pcm import PcmCore
from freecap_graph.matching.pnp import project, solve_pnp_fast
from freecap_graph.matching.similarity import hungarian
from freecap_graph.matching.variants import PER_FRAME, VARIANTS  # noqa: F401 (re-export)

Pair = tuple[int, int]


@dataclass(frozen=True)
class KpsInfo:
    """How exhaustive a KPs frame was.

    Attributes:
        num_assignments: assignments that exist at this frame.
        num_tried: assignments evaluated (all of them when exhaustive).
    """

    num_assignments: int
    num_tried: int

    @property
    def exhaustive(self) -> bool:
        return self.num_tried >= self.num_assignments


def _pairs(fi: FrameInputs, rows, cols) -> set[Pair]:
    return {(int(fi.lidar_ids[r]), int(fi.camera_ids[c])) for r, c in zip(rows, cols)}


def pose_frame(fi: FrameInputs, params: PcmParams) -> set[Pair]:
    """``Pose``: Hungarian on this frame's body-pose cosine similarity."""
    if len(fi.lidar_ids) == 0 or len(fi.camera_ids) == 0:
        return set()
    S = frame_similarity(fi)
    S = np.where(S < -1.5, np.nan, S)
    rows, cols = hungarian(-S, -params.similarity.min_cosine)
    return _pairs(fi, rows, cols)


def kp_frame(fi: FrameInputs, K: np.ndarray, params: PcmParams, rng: np.random.Generator
             ) -> set[Pair]:
    """``KP``: proposals from one random LiDAR person, reprojection only, no iteration."""
    p = len(fi.lidar_ids)
    if p == 0 or len(fi.camera_ids) == 0:
        return set()
    subset = np.zeros(p, bool)
    subset[int(rng.integers(p))] = True
    kp_params = dataclasses.replace(params, optmatch=dataclasses.replace(
        params.optmatch, n_iter=0, lambda0=0.0, max_proposals=len(fi.camera_ids)))
    fm = optmatch_frame(fi, K, kp_params, None, lidar_subset=subset)
    return {(int(a), int(b)) for a, b in fm.pairs}


def pk_frame(fi: FrameInputs, K: np.ndarray, params: PcmParams, body_joints) -> set[Pair]:
    """``P&K``: OptMatch on this frame alone."""
    fm = optmatch_frame(fi, K, params, body_joints)
    return {(int(a), int(b)) for a, b in fm.pairs}


def kps_frame(fi: FrameInputs, K: np.ndarray, params: PcmParams, max_assignments: int,
              rng: np.random.Generator) -> tuple[set[Pair], KpsInfo]:
    """``KPs``: search over full one-to-one assignments (min(p, m) pairs each)."""
    X, x, xf = fi.X, fi.x, fi.xf
    p, m = len(X), len(x)
    if p == 0 or m == 0:
        return set(), KpsInfo(0, 0)
    k = min(p, m)
    total = math.perm(max(p, m), k)
    f_px = focal_px(K)
    rej = params.rejection.max_reproj_m

    def assignments():
        if total <= max_assignments:
            if p <= m:
                for cols in itertools.permutations(range(m), k):
                    yield tuple(range(p)), cols
            else:
                for rows in itertools.permutations(range(p), k):
                    yield rows, tuple(range(m))
        else:
            for _ in range(max_assignments):
                if p <= m:
                    yield tuple(range(p)), tuple(rng.permutation(m)[:k].tolist())
                else:
                    yield tuple(rng.permutation(p)[:k].tolist()), tuple(range(m))

    best, tried = (math.inf, None), 0
    for rows, cols in assignments():
        tried += 1
        r_ = np.asarray(rows)
        c_ = np.asarray(cols)
        Xs = X[r_].reshape(-1, 3)
        xs = x[c_].reshape(-1, 2)
        v = np.isfinite(Xs).all(axis=1) & np.isfinite(xs).all(axis=1)
        pose = solve_pnp_fast(np.ascontiguousarray(Xs[v]), np.ascontiguousarray(xs[v]), K,
                              params.pnp)
        if pose is None:
            continue
        uv, z = project(pose[0], pose[1], K, X.reshape(-1, 3))
        C, _ = cost_matrices(uv.reshape(X.shape[:-1] + (2,)), z.reshape(X.shape[:-1]), x, xf,
                             f_px, params)
        e = C[r_, c_]
        score = float(np.mean(np.where(np.isfinite(e), e, 10 * rej)))
        if score < best[0]:
            best = (score, (r_, c_, e))
    if best[1] is None:
        return set(), KpsInfo(total, tried)
    r_, c_, e = best[1]
    keep = np.isfinite(e) & (e < rej)
    return _pairs(fi, r_[keep], c_[keep]), KpsInfo(total, tried)


def pt_sequence(core: PcmCore) -> set[Pair]:
    """``P&T``: C_init, the Hungarian on the sequence-level body-pose similarity."""
    lids, cids, pl, pc = core.presence()
    _, c_init = core.c_init(lids, cids, pl, pc)
    return set(c_init)
