"""Frame-level pieces of PCM: the per-frame camera pose and OptMatch (FreeCap Alg. 2).

- :func:`frame_pose`: camera pose at one frame from PnP on all given LiDAR-camera pairs,
  with the left/right flip of each camera person chosen by reprojection, and pairs that do
  not reproject (above ``pnp.frame_outlier_m``) left out, worst first.
- :func:`optmatch_frame`: the frame-level matching. Every co-visible pair (i, j) proposes
  a camera pose by PnP on that pair alone; every LiDAR person is projected with it and a
  Hungarian on the reprojection errors gives a proposal matching. Each distinct proposal is
  iterated ``optmatch.n_iter`` times (PnP on all its pairs, re-project, re-match), then
  scored: ``sum(reprojection + lambda0 x body-pose error) + max_reproj_m x (people left
  unmatched)``. The best proposal wins; its pairs are the frame's votes for the accumulator
  Q.

Errors are measured in the image and expressed in metres at the person's depth: the mean
pixel distance over the keypoints a pair has in common (undistorted pixels), times the
person's mean depth over the focal length. Pixels alone would make one threshold too
strict for people close to the camera and too loose for far ones; the paper works in
pixels with one camera distance. Each camera person is taken as detected or mirrored
(left and right swapped), whichever is closer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.optimize import linear_sum_assignment

from freecap_graph.matching.alignment import CameraFrames
from freecap_graph.matching.bodypose import BodyPoseJoints, body_pose_error_px, root_rotations
from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pnp import project, solve_pnp_fast
from freecap_graph.matching.similarity import normalise_body_pose


class FrameInputs(NamedTuple):
    """Inputs of one camera frame, restricted to the people present in it.

    Attributes:
        index: frame index in the camera stream. t: camera time, seconds.
        lidar_ids: (p,) sorted ids of LiDAR people with at least ``pnp.min_pair_points``
            joints at this time. X: (p, J, 3) their mapped joints (world, metres, NaN =
            missing). X24: (p, 24, 3) all their SMPL joints. lidar_bp: (p, 23, 3) body pose.
        camera_ids: (m,) sorted ids of camera people with at least ``pnp.min_pair_points``
            keypoints. x, xf: (m, J, 2) keypoints (undistorted px) as detected and mirrored.
            camera_bp: (m, 23, 3) body pose.
    """

    index: int
    t: float
    lidar_ids: np.ndarray
    X: np.ndarray
    X24: np.ndarray
    lidar_bp: np.ndarray
    camera_ids: np.ndarray
    x: np.ndarray
    xf: np.ndarray
    camera_bp: np.ndarray


def frame_inputs(cf: CameraFrames, f: int, params: PcmParams) -> FrameInputs:
    """The :class:`FrameInputs` of frame ``f`` (local index) of ``cf``."""
    k = params.pnp.min_pair_points
    li = np.isfinite(cf.X[:, f]).all(axis=-1).sum(axis=-1) >= k
    ci = np.isfinite(cf.x[:, f]).all(axis=-1).sum(axis=-1) >= k
    return FrameInputs(int(cf.frame_index[f]), float(cf.timestamps_s[f]), cf.lidar_ids[li],
                       cf.X[li, f], cf.X24[li, f], cf.lidar_bp[li, f], cf.camera_ids[ci],
                       cf.x[ci, f], cf.xf[ci, f], cf.camera_bp[ci, f])


# --- errors ------------------------------------------------------------------------------

def _mean_err(uv: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean distance over finite keypoints along the last-but-one axis, and the count."""
    d = np.sqrt((uv[..., 0] - x[..., 0]) ** 2 + (uv[..., 1] - x[..., 1]) ** 2)
    good = np.isfinite(d)
    n = good.sum(axis=-1)
    d[~good] = 0.0
    s = d.sum(axis=-1)
    return np.divide(s, n, out=np.full(s.shape, np.nan), where=n > 0), n


def _depth(z: np.ndarray) -> np.ndarray:
    """Mean depth over the finite joints along the last axis (NaN if none / behind)."""
    good = z > 0          # False for NaN
    n = good.sum(axis=-1)
    s = np.where(good, z, 0.0).sum(axis=-1)
    return np.divide(s, n, out=np.full(s.shape, np.nan), where=n > 0)


def focal_px(K: np.ndarray) -> float:
    """Mean focal length of ``K``, pixels."""
    return 0.5 * float(K[0, 0] + K[1, 1])


def cost_matrices(uv: np.ndarray, z: np.ndarray, x: np.ndarray, xf: np.ndarray, f_px: float,
                  params: PcmParams) -> tuple[np.ndarray, np.ndarray]:
    """Reprojection cost of every LiDAR person against every camera person.

    The cost is the mean pixel distance over the common keypoints times the person's mean
    depth over the focal length: the error in metres at the person's depth, so that one
    threshold fits near and far people alike.

    Args:
        uv: (..., p, J, 2) projected LiDAR joints. z: (..., p, J) their depths, metres.
        x, xf: (m, J, 2) camera keypoints as detected and mirrored.
        f_px: focal length, pixels.

    Returns:
        cost: (..., p, m) metres (inf with fewer than ``min_pair_points`` common keypoints
            or a person behind the camera). flip: (..., p, m) bool, the mirrored keypoints
            were closer.
    """
    k = params.pnp.min_pair_points
    scale = (_depth(z) / f_px)[..., :, None]                                # (..., p, 1)
    e, n = _mean_err(uv[..., :, None, :, :], x)
    e = np.where((n >= k) & np.isfinite(scale), e * scale, np.inf)
    if not params.keypoints.try_flip:
        return e, np.zeros(e.shape, bool)
    ef, nf = _mean_err(uv[..., :, None, :, :], xf)
    ef = np.where((nf >= k) & np.isfinite(scale), ef * scale, np.inf)
    flip = ef < e
    return np.where(flip, ef, e), flip


# --- OptMatch ------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class FrameMatch:
    """OptMatch's matching at one frame.

    Attributes:
        index: camera frame index.
        lidar_ids, camera_ids: the people present (sorted ids).
        pairs: (k, 2) int64 (lidar_id, camera_id) of the winning proposal.
        pair_cost: (k,) reprojection + lambda0 x body-pose error of each pair, pixels.
        candidates: (c, 2) int64 every co-visible (lidar_id, camera_id) pair at this frame.
        score: the winning proposal's score (pixels); inf when no proposal succeeded.
        R_cw, t_cw: the winning pose (NaN if none).
        num_proposals: single-pair proposals that gave a pose.
    """

    index: int
    lidar_ids: np.ndarray
    camera_ids: np.ndarray
    pairs: np.ndarray
    pair_cost: np.ndarray
    candidates: np.ndarray
    score: float
    R_cw: np.ndarray
    t_cw: np.ndarray
    num_proposals: int


def _empty_match(fi: FrameInputs, candidates: np.ndarray) -> FrameMatch:
    return FrameMatch(fi.index, fi.lidar_ids, fi.camera_ids, np.zeros((0, 2), np.int64),
                      np.zeros(0), candidates, float("inf"), np.full((3, 3), np.nan),
                      np.full(3, np.nan), 0)


def _assign(C: np.ndarray, max_cost: float) -> tuple[tuple[int, int], ...]:
    """Fast one-to-one assignment for proposals, pairs at or above ``max_cost`` dropped."""
    finite = np.isfinite(C)
    if not finite.any():
        return ()
    big = 1e12
    r, c = linear_sum_assignment(np.where(finite, C, big))
    keep = finite[r, c] & (C[r, c] < max_cost)
    return tuple(zip(r[keep].tolist(), c[keep].tolist()))


class BodyPoseFrame(NamedTuple):
    """Mean-shape skeletons of one frame's people, for the body-pose error.

    Attributes:
        lidar_local: (p, 24, 3) root-relative joints posed by the LiDAR body poses.
        camera_local: (m, 24, 3) the same posed by the camera body poses.
        R_root: (p, 3, 3) LiDAR root orientations. pelvis: (p, 3) LiDAR pelvis, world.
    """

    lidar_local: np.ndarray
    camera_local: np.ndarray
    R_root: np.ndarray
    pelvis: np.ndarray


def body_pose_frames(frames: list[FrameInputs], joints: BodyPoseJoints) -> list[BodyPoseFrame]:
    """:class:`BodyPoseFrame` of each frame, with one body-model call for all of them (the
    body model gives each pose the same joints whatever the batch, so this equals calling
    frame by frame)."""
    if not frames:
        return []
    poses = np.concatenate([np.concatenate([fi.lidar_bp, fi.camera_bp], axis=0)
                            for fi in frames], axis=0)
    local = joints.local_joints(poses)
    out, k = [], 0
    for fi in frames:
        p, m = len(fi.lidar_ids), len(fi.camera_ids)
        ll, cl = local[k:k + p], local[k + p:k + p + m]
        k += p + m
        out.append(BodyPoseFrame(ll, cl, root_rotations(ll, fi.X24), fi.X24[:, 0]))
    return out


def _greedy_scores(C: np.ndarray, max_cost: float, n_possible: int) -> np.ndarray:
    """Greedy matching score of each of N cost matrices (vectorised over N).

    Picks the cheapest remaining pair below ``max_cost`` until none is left; score = sum of
    picked costs + ``max_cost`` x (``n_possible`` - picked). Used to rank proposals before
    the exact Hungarian.
    """
    N, p, m = C.shape
    Cw = np.where(C < max_cost, C, np.inf)
    total = np.zeros(N)
    cnt = np.zeros(N, np.int64)
    ar = np.arange(N)
    for _ in range(min(p, m)):
        flat = Cw.reshape(N, -1)
        k = np.argmin(flat, axis=1)
        v = flat[ar, k]
        ok = np.isfinite(v)
        if not ok.any():
            break
        total += np.where(ok, v, 0.0)
        cnt += ok
        r, c = np.divmod(k, m)
        Cw[ar[ok], r[ok], :] = np.inf
        Cw[ar[ok], :, c[ok]] = np.inf
    return total + max_cost * (n_possible - cnt)


def frame_similarity(fi: FrameInputs) -> np.ndarray:
    """(p, m) cosine similarity of body poses at this frame; -2 where unknown."""
    lu = normalise_body_pose(fi.lidar_bp)
    cu = normalise_body_pose(fi.camera_bp)
    s = np.where(np.isfinite(lu[:, None, 0]) & np.isfinite(cu[None, :, 0]),
                 np.nan_to_num(lu) @ np.nan_to_num(cu).T, -2.0)
    return s


def _single_pair_pose(X: np.ndarray, x: np.ndarray, K: np.ndarray, params: PcmParams):
    """Lean single-pair PnP for proposals: (R, t) or None."""
    v = np.isfinite(X).all(axis=-1) & np.isfinite(x).all(axis=-1)
    if v.sum() < params.pnp.min_pair_points:
        return None
    return solve_pnp_fast(X[v], x[v], K, params.pnp)


def optmatch_frame(fi: FrameInputs, K: np.ndarray, params: PcmParams,
                   body_joints: BodyPoseJoints | None = None,
                   lidar_subset: np.ndarray | None = None,
                   body_frame: BodyPoseFrame | None = None) -> FrameMatch:
    """OptMatch at one frame (see module docstring).

    Proposals come from the co-visible pairs, most similar body poses first, at most
    ``optmatch.max_proposals`` of them; all are scored by a greedy matching of their cost
    matrix, and the ``optmatch.max_refined`` best distinct Hungarian matchings are iterated
    and scored in full.

    Args:
        fi: the frame's inputs.
        K: (3, 3) intrinsics.
        params: PCM parameters.
        body_joints: mean-shape body for the body-pose error; ``None`` (or
            ``optmatch.lambda0 == 0``) scores by reprojection alone.
        lidar_subset: only pairs whose LiDAR person is in this (p,) bool mask propose a
            pose (the ``KP`` baseline uses one random person); default all.
        body_frame: precomputed skeletons (:func:`body_pose_frames`); default computed
            here from ``body_joints``.

    Returns:
        A :class:`FrameMatch`; never raises on degenerate data.
    """
    X, x, xf = fi.X, fi.x, fi.xf
    p, m = len(X), len(x)
    kmin = params.pnp.min_pair_points
    if p == 0 or m == 0:
        return _empty_match(fi, np.zeros((0, 2), np.int64))
    fX = np.isfinite(X).all(axis=-1)                                        # (p, J)
    fx = np.isfinite(x).all(axis=-1)                                        # (m, J)
    common = (fX[:, None, :] & fx[None, :, :]).sum(axis=-1)                # (p, m)
    cand = common >= kmin
    ci, cj = np.nonzero(cand)
    candidates = np.stack([fi.lidar_ids[ci], fi.camera_ids[cj]], axis=1).astype(np.int64)
    if len(ci) == 0:
        return _empty_match(fi, candidates)
    om, rej = params.optmatch, params.rejection.max_reproj_m
    f_px = focal_px(K)
    n_possible = min(int(cand.any(axis=1).sum()), int(cand.any(axis=0).sum()))

    # 1. single-pair proposals, most similar body poses first
    if lidar_subset is not None:
        keep = lidar_subset[ci]
        ci, cj = ci[keep], cj[keep]
    sim = frame_similarity(fi)[ci, cj]
    order = np.argsort(-sim, kind="stable")[:om.max_proposals]
    Rs, ts = [], []
    for k in order.tolist():
        r = _single_pair_pose(X[ci[k]], x[cj[k]], K, params)
        if r is not None:
            Rs.append(r[0])
            ts.append(r[1])
    if not Rs:
        return _empty_match(fi, candidates)
    R = np.stack(Rs)
    t = np.stack(ts)
    uv, z = project(R[:, None], t[:, None], K, X[None])                     # (N, p, J, 2)
    C, F = cost_matrices(uv, z, x, xf, f_px, params)                        # (N, p, m)

    # 2. rank proposals greedily; exact Hungarian on the best, deduplicated. Each matching
    # remembers the orientation (detected / mirrored) of its pairs in the matrix it came from.
    rank = np.argsort(_greedy_scores(C, rej, n_possible), kind="stable")
    flips: dict[tuple, np.ndarray] = {}
    proposals: list[tuple] = []
    own: dict[tuple, tuple] = {}          # proposal -> (R, t, C, F) of its own single-pair pose
    for n in rank.tolist():
        mt = _assign(C[n], rej)
        if mt and mt not in flips:
            flips[mt] = np.array([F[n, a, b] for a, b in mt], bool)
            own[mt] = (R[n], t[n], C[n], F[n])
            proposals.append(mt)
            if len(proposals) >= om.max_refined:
                break
    memo: dict[tuple, tuple | None] = {}

    def refine(matching):
        """PnP on all pairs of ``matching`` -> (R, t, cost, flip) under that pose."""
        if matching in memo:
            return memo[matching]
        rows = np.array([a for a, _ in matching])
        cols = np.array([b for _, b in matching])
        flip = flips[matching]
        Xs = X[rows].reshape(-1, 3)
        xs = np.where(flip[:, None, None], xf[cols], x[cols]).reshape(-1, 2)
        v = np.isfinite(Xs).all(axis=1) & np.isfinite(xs).all(axis=1)
        r = solve_pnp_fast(Xs[v], xs[v], K, params.pnp)
        out = None
        if r is not None:
            uv1, z1 = project(r[0], r[1], K, X.reshape(-1, 3))
            C1, F1 = cost_matrices(uv1.reshape(X.shape[:-1] + (2,)),
                                   z1.reshape(X.shape[:-1]), x, xf, f_px, params)
            out = (r[0], r[1], C1, F1)
        memo[matching] = out
        return out

    # Each iteration: PnP on all pairs of the current matching, re-project everyone, and
    # re-match. The final matching is always the Hungarian of the last cost matrix, scored
    # under that matrix (n_iter = 0: the proposal under its own single-pair pose).
    finals: dict[tuple, tuple] = {}
    for mt in proposals:
        cur, state, src = mt, own[mt], None
        for _ in range(om.n_iter):
            st = refine(cur)
            if st is None:
                state = None
                break
            nxt = _assign(st[2], rej)
            if not nxt:
                state = None
                break
            state, src = st, cur
            if nxt not in flips:
                flips[nxt] = np.array([st[3][a, b] for a, b in nxt], bool)
            if nxt == cur:
                break
            cur = nxt
        if state is not None:
            finals[(cur, src)] = state

    if not finals:
        return _empty_match(fi, candidates)

    # 3. score: reprojection + lambda0 x body-pose error + cost of unmatched people
    bpf = None
    if om.lambda0 > 0:
        bpf = body_frame
        if bpf is None and body_joints is not None:
            bpf = body_pose_frames([fi], body_joints)[0]
    best = None
    for (mt, _), (Rm, tm, Cm, _) in finals.items():
        rows = np.array([a for a, _ in mt])
        cols = np.array([b for _, b in mt])
        reproj = Cm[rows, cols]
        if bpf is not None:
            bp_px = body_pose_error_px(Rm, tm, K, bpf.lidar_local[rows],
                                       bpf.camera_local[cols], bpf.R_root[rows],
                                       bpf.pelvis[rows])
            _, zp = project(Rm, tm, K, X[rows].reshape(-1, 3))
            bp = bp_px * _depth(zp.reshape(len(rows), -1)) / f_px   # metres at depth
            bp = np.where(np.isfinite(bp), bp, 0.0)
        else:
            bp = np.zeros(len(rows))
        pair_cost = reproj + om.lambda0 * bp
        score = float(pair_cost.sum() + rej * (n_possible - len(mt)))
        key = (score, mt)
        if best is None or key < best[0]:
            best = (key, rows, cols, pair_cost, Rm, tm)
    (score, _), rows, cols, pair_cost, Rm, tm = best
    pairs = np.stack([fi.lidar_ids[rows], fi.camera_ids[cols]], axis=1).astype(np.int64)
    return FrameMatch(fi.index, fi.lidar_ids, fi.camera_ids, pairs, pair_cost, candidates,
                      score, Rm, tm, len(R))

