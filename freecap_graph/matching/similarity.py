"""Body-pose similarity (FreeCap Eq. 1) and assignment with a no-match option.

- :func:`frame_cosine_similarity` gives the per-frame cosine similarity of the flattened
  local body poses (23 x 3 axis-angle) of every LiDAR and camera person. The sequence-level
  similarity is its mean over the frames in which both are present.
- :func:`hungarian` solves a (possibly rectangular or empty) assignment in which leaving a
  row or column unmatched is allowed: a pair is only ever chosen when its cost is below
  ``max_cost``.
- :func:`assign_tracks` repeats the Hungarian so that one track may take several partners
  that never overlap in time (a track that broke in two after an id switch).

Sums of per-frame similarities are kept as integers (:data:`SIM_QUANTUM`) so that they do
not depend on the order in which frames are added: the streaming matcher then reproduces
the batch matcher bit for bit.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from freecap_graph.core.skeleton import SMPL24

# Per-frame cosine similarities are accumulated as int64 multiples of 2**-40.
SIM_QUANTUM = 2.0 ** -40
_MIN_POSE_NORM_RAD = 1e-6
# left/right swap of the 23 body joints (SMPL joints 1..23; the pelvis maps to itself)
_BODY_FLIP = SMPL24.flip_permutation()[1:] - 1
_FLIP_69 = (3 * _BODY_FLIP[:, None] + np.arange(3)[None, :]).reshape(-1)
_SIGN_69 = np.tile(np.array([1.0, -1.0, -1.0]), 23)


def normalise_body_pose(body_pose: np.ndarray) -> np.ndarray:
    """Unit-length flattened body poses.

    Args:
        body_pose: (..., 23, 3) local axis-angle, radians; NaN where absent.

    Returns:
        (..., 69) unit vectors; NaN where absent or (numerically) the zero pose, whose
        direction, and hence cosine similarity, is undefined.
    """
    v = body_pose.reshape(body_pose.shape[:-2] + (body_pose.shape[-2] * body_pose.shape[-1],)
                          ).astype(np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = v / n
    out[~(n[..., 0] > _MIN_POSE_NORM_RAD)] = np.nan
    return out


def mirror_unit_pose(unit: np.ndarray) -> np.ndarray:
    """Left/right mirror image of flattened body poses (output of
    :func:`normalise_body_pose`): the reflection x -> -x of the SMPL canonical frame swaps
    left and right joints and negates y and z of each axis-angle.

    The map is a signed permutation and its own inverse, so it keeps unit length and
    ``cos(l, mirror(c)) == cos(mirror(l), c)``.

    Args:
        unit: (..., 69) flattened poses of SMPL joints 1..23.
    """
    return unit[..., _FLIP_69] * _SIGN_69


def frame_cosine_similarity(lidar_unit: np.ndarray, camera_unit: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame cosine similarity of body poses.

    Args:
        lidar_unit: (P, T, 69) output of :func:`normalise_body_pose` for LiDAR people.
        camera_unit: (M, T, 69) the same for camera people, on the same T frames.

    Returns:
        sim: (T, P, M) cosine similarity, 0 where ``valid`` is False.
        valid: (T, P, M) bool, both poses present.
    """
    lv = np.isfinite(lidar_unit[..., 0])  # (P, T)
    cv = np.isfinite(camera_unit[..., 0])  # (M, T)
    L = np.where(lv[..., None], lidar_unit, 0.0)
    C = np.where(cv[..., None], camera_unit, 0.0)
    sim = np.einsum("ptd,mtd->tpm", L, C)
    valid = lv.T[:, :, None] & cv.T[:, None, :]
    return sim, valid


def paired_cosine_similarity(lidar_unit: np.ndarray, camera_unit: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame cosine similarity of given pairs of body poses.

    Each value is the sum of a contiguous row of 69 products (``np.add.reduce`` along the
    last axis of a C-contiguous array), so it is the same to the last bit however many
    pairs and frames are passed at once (``einsum``, as in
    :func:`frame_cosine_similarity`, can differ in the last bits with the shapes): sums
    over frames split into parts in any way are reproducible.

    Args:
        lidar_unit, camera_unit: (..., T, 69) outputs of :func:`normalise_body_pose` (or
            their mirror images), broadcast against each other: e.g. (n, T, 69) each for n
            pairs, or (P, 1, T, 69) and (1, M, T, 69) for every pair.

    Returns:
        sim: (..., T) cosine similarity, 0 where ``valid`` is False.
        valid: (..., T) bool, both poses present.
    """
    valid = np.isfinite(lidar_unit[..., 0]) & np.isfinite(camera_unit[..., 0])
    dots = np.add.reduce(np.ascontiguousarray(lidar_unit * camera_unit), axis=-1)
    return np.where(valid, dots, 0.0), valid


def quantise_sum(sim: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Order-independent sums over frames of (T, P, M) similarities.

    Returns:
        sum_q: (P, M) int64 sum of similarities in units of :data:`SIM_QUANTUM`.
        count: (P, M) int64 number of valid frames.
    """
    q = np.rint(np.where(valid, sim, 0.0) / SIM_QUANTUM).astype(np.int64)
    return q.sum(axis=0), valid.sum(axis=0).astype(np.int64)


def mean_similarity(sum_q: np.ndarray, count: np.ndarray, min_count: int = 1) -> np.ndarray:
    """(P, M) mean similarity (Eq. 1); NaN where fewer than ``min_count`` frames."""
    with np.errstate(invalid="ignore", divide="ignore"):
        s = sum_q.astype(np.float64) * SIM_QUANTUM / count
    s[count < max(1, min_count)] = np.nan
    return s


def hungarian(cost: np.ndarray, max_cost: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost partial assignment in which any row or column may stay unmatched.

    Solves the rectangular assignment with a dummy partner per row and per column, each
    costing ``max_cost / 2``, so a pair is chosen only if it is cheaper than leaving both
    unmatched (``cost < max_cost``). Non-finite costs mark forbidden pairs. With
    ``max_cost = inf`` this is the usual maximum-cardinality Hungarian restricted to
    finite pairs.

    Args:
        cost: (R, C) costs; NaN/inf = forbidden.
        max_cost: no pair at or above this cost is returned.

    Returns:
        rows, cols: (K,) int64 indices of the chosen pairs, sorted by row.
    """
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost: expected a 2-D matrix, got shape {cost.shape}")
    R, C = cost.shape
    finite = np.isfinite(cost)
    if not np.isfinite(max_cost):
        keep = finite & (cost < max_cost)
    else:
        keep = finite & (cost < max_cost)
    if R == 0 or C == 0 or not keep.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if np.isfinite(max_cost):
        vals = np.concatenate([cost[keep], [max_cost]])
        big = 2.0 * (np.abs(vals).sum() + 1.0) * (R + C)
        half = 0.5 * max_cost
        A = np.full((R + C, C + R), big)
        A[:R, :C] = np.where(keep, cost, big)
        A[np.arange(R), C + np.arange(R)] = half        # row r left unmatched
        A[R + np.arange(C), np.arange(C)] = half        # column c left unmatched
        A[R:, C:] = 0.0
        rows, cols = linear_sum_assignment(A)
        sel = (rows < R) & (cols < C)
        rows, cols = rows[sel], cols[sel]
    else:
        big = 2.0 * (np.abs(cost[keep]).sum() + 1.0) * (R + C)
        rows, cols = linear_sum_assignment(np.where(keep, cost, big))
    ok = keep[rows, cols]
    return rows[ok].astype(np.int64), cols[ok].astype(np.int64)


def overlap_frames(presence_a: np.ndarray, presence_b: np.ndarray) -> np.ndarray:
    """(A, B) number of frames in which track a and track b are both present.

    Args:
        presence_a: (A, F) bool. presence_b: (B, F) bool.
    """
    return presence_a.astype(np.int64) @ presence_b.astype(np.int64).T


def pair_compatible(p: int, m: int, pairs: set, ovl_l: np.ndarray, ovl_c: np.ndarray) -> bool:
    """(p, m) may join ``pairs``: no partner of p overlaps m, no partner of m overlaps p."""
    for q, n in pairs:
        if q == p and (n == m or ovl_c[m, n]):
            return False
        if n == m and ovl_l[p, q]:
            return False
    return True


def assign_tracks(cost: np.ndarray, max_cost: float, lidar_presence: np.ndarray,
                  camera_presence: np.ndarray, max_overlap_frames: int = 0,
                  allow_fragments: bool = True,
                  existing: list[tuple[int, int]] | None = None,
                  repair: bool = True) -> list[tuple[int, int]]:
    """Assignment of LiDAR tracks to camera tracks, allowing temporal fragments.

    A first Hungarian gives a one-to-one matching. Further rounds may give a track another
    partner that does not overlap in time (more than ``max_overlap_frames``) with the
    partners it already has, on either side: after an id switch, one person's LiDAR track
    can match two consecutive camera tracks. Rounds stop when nothing is added.

    The one-to-one first round can force a fragment onto a worse partner (its best partner
    was taken by a longer track that it does not even overlap), so a local repair follows:
    a pair moves to a cheaper partner that is compatible with everything else, the rounds
    refill what it freed, until no move lowers the total cost.

    Args:
        cost: (P, M) pair costs (NaN/inf = forbidden).
        max_cost: pairs at or above this cost are never chosen.
        lidar_presence: (P, F) bool presence of each LiDAR track on the camera frames.
        camera_presence: (M, F) bool presence of each camera track.
        max_overlap_frames: tolerated overlap between two partners of one track.
        allow_fragments: False gives the one-to-one Hungarian only.
        existing: pairs that are already decided (kept as they are); only pairs compatible
            with them (in the sense above, or disjoint rows and columns without fragments)
            are added.
        repair: run the local repair (fragments only).

    Returns:
        Sorted list of (lidar_row, camera_col) pairs, ``existing`` included.
    """
    cost = np.asarray(cost, dtype=np.float64)
    P, M = cost.shape
    ovl_c = overlap_frames(camera_presence, camera_presence) > max_overlap_frames  # (M, M)
    ovl_l = overlap_frames(lidar_presence, lidar_presence) > max_overlap_frames    # (P, P)
    fixed = set(existing or ())
    if fixed:
        pairs = set(fixed)
        blocked = np.zeros((P, M), bool)
        for p, m in pairs:
            if allow_fragments:
                blocked[p, :] |= ovl_c[m]
                blocked[:, m] |= ovl_l[p]
            else:
                blocked[p, :] = True
                blocked[:, m] = True
        rows, cols = hungarian(np.where(blocked, np.inf, cost), max_cost)
        pairs |= set(zip(rows.tolist(), cols.tolist()))
    else:
        rows, cols = hungarian(cost, max_cost)
        pairs = set(zip(rows.tolist(), cols.tolist()))
    if not allow_fragments or not pairs:
        return sorted(pairs)

    def rounds(pairs: set) -> set:
        for _ in range(max(P, M)):
            blocked = np.zeros((P, M), bool)
            for p, m in pairs:
                blocked[p, :] |= ovl_c[m]   # p already has m: no camera track overlapping m
                blocked[:, m] |= ovl_l[p]   # m already has p: no LiDAR track overlapping p
            rows, cols = hungarian(np.where(blocked, np.inf, cost), max_cost)
            new = set(zip(rows.tolist(), cols.tolist())) - pairs
            if not new:
                break
            pairs = pairs | new
        return pairs

    def move(pairs: set) -> set | None:
        for p, m in sorted(pairs - fixed, key=lambda pm: (-cost[pm], pm)):
            rest = pairs - {(p, m)}
            for q in np.argsort(cost[:, m], kind="stable").tolist():
                if not cost[q, m] < min(cost[p, m], max_cost):
                    break
                if pair_compatible(q, m, rest, ovl_l, ovl_c):
                    return rest | {(q, m)}
            for n in np.argsort(cost[p, :], kind="stable").tolist():
                if not cost[p, n] < min(cost[p, m], max_cost):
                    break
                if pair_compatible(p, n, rest, ovl_l, ovl_c):
                    return rest | {(p, n)}
        return None

    pairs = rounds(pairs)
    for _ in range(4 * (P + M) if repair else 0):
        moved = move(pairs)
        if moved is None:
            break
        pairs = rounds(moved)
    return sorted(pairs)
