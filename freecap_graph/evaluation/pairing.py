"""Which ground-truth person each estimated track is (pure numpy + scipy).

A result's track ids name the same people as the session's ground truth only when the run
used the session's own LiDAR tracks (the stand-in front-end). A learned front-end numbers
its own tracks ``0 .. M-1``, so the same id is, in general, somebody else. Two pairings:

- ``ids``: each track is the person the session's ``lidar_track_person`` says it is.
- ``overlap``: spatio-temporal overlap. The cost of track i against person p is the mean,
  over the frames where both are finite, of the mean joint distance (metres). Hungarian
  assignment on that cost pairs tracks with people one to one; a pair above ``max_dist_m``
  or with no shared frame is refused. Further Hungarian rounds then give the tracks left
  over (the fragments of a track that was lost and restarted) to a person whose paired
  tracks they do not overlap in time (at most ``max_overlap_frac`` of their frames).

``pair_tracks`` chooses: ``ids`` when every track id is a session LiDAR track and every
id pair with shared frames lies within ``max_dist_m``; ``overlap`` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment

PairingMethod = Literal["auto", "ids", "overlap"]
PAIRING_METHODS = ("auto", "ids", "overlap")
DEFAULT_MAX_PAIR_DIST_M = 0.5
DEFAULT_MAX_OVERLAP_FRAC = 0.1


@dataclass(frozen=True)
class TrackPair:
    """One track paired with one ground-truth person.

    Attributes:
        track_id: the estimate's track id.
        person_id: the ground-truth person id.
        mean_dist_m: mean joint distance over the shared frames, metres (world frame).
        shared_frames: frames where both the track and the person are finite.
    """

    track_id: int
    person_id: int
    mean_dist_m: float
    shared_frames: int


@dataclass(frozen=True)
class TrackPairing:
    """Attributes:
        method: ``"ids"`` or ``"overlap"``.
        pairs: the paired tracks, in track order.
        unpaired_track_ids: tracks with no person (false tracks, or refused pairs).
        reason: why this method was used, in words.
    """

    method: str
    pairs: tuple[TrackPair, ...]
    unpaired_track_ids: tuple[int, ...]
    reason: str

    def track_person(self) -> dict[int, int]:
        """Track id -> person id, -1 for an unpaired track."""
        out = {int(t): -1 for t in self.unpaired_track_ids}
        out.update({p.track_id: p.person_id for p in self.pairs})
        return out

    def as_dict(self) -> dict:
        """JSON-ready form."""
        return {"method": self.method, "reason": self.reason,
                "pairs": [{"track_id": p.track_id, "person_id": p.person_id,
                           "mean_dist_m": p.mean_dist_m, "shared_frames": p.shared_frames}
                          for p in self.pairs],
                "unpaired_track_ids": list(self.unpaired_track_ids)}


def track_person_distances(est_wPj: np.ndarray, gt_wPj: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Mean joint distance of every track to every person over their shared frames.

    Args:
        est_wPj: (T, K, J, 3) track joints on the ground truth's frame grid, metres, NaN
            where not estimated.
        gt_wPj: (P, K, J, 3) ground-truth joints, NaN where absent.

    Returns:
        dist_m (T, P), NaN where no frame is shared; shared (T, P) int frame counts.
    """
    T, P = est_wPj.shape[0], gt_wPj.shape[0]
    dist = np.full((T, P), np.nan)
    shared = np.zeros((T, P), np.int64)
    g_ok = np.isfinite(gt_wPj).all((-1, -2))                       # (P, K)
    for i in range(T):                                               # (P, K, J, 3) at most
        e = est_wPj[i]
        ok = np.isfinite(e).all((-1, -2))[None] & g_ok               # (P, K)
        shared[i] = ok.sum(1)
        for p in np.flatnonzero(shared[i]):
            d = np.linalg.norm(e[ok[p]] - gt_wPj[p][ok[p]], axis=-1)  # (n, J)
            dist[i, p] = float(d.mean())
    return dist, shared


def pair_by_overlap(track_ids: np.ndarray, est_wPj: np.ndarray, person_ids: np.ndarray,
                    gt_wPj: np.ndarray, max_dist_m: float = DEFAULT_MAX_PAIR_DIST_M,
                    max_overlap_frac: float = DEFAULT_MAX_OVERLAP_FRAC,
                    reason: str = "requested") -> TrackPairing:
    """Pair tracks with people by spatio-temporal overlap (module docs).

    Args:
        track_ids: (T,) track ids, index-aligned with ``est_wPj``.
        est_wPj: (T, K, J, 3) track joints on the ground truth's frames, metres.
        person_ids: (P,) person ids, index-aligned with ``gt_wPj``.
        gt_wPj: (P, K, J, 3) ground-truth joints, metres.
        max_dist_m: a pair whose mean joint distance is above this is refused.
        max_overlap_frac: a leftover track joins a person already paired only when at
            most this fraction of its frames overlaps that person's paired tracks.
        reason: stored in the result.
    """
    if max_dist_m <= 0:
        raise ValueError(f"max_dist_m must be positive, got {max_dist_m}")
    dist, shared = track_person_distances(est_wPj, gt_wPj)
    T, P = dist.shape
    cost = np.where(shared > 0, dist, np.inf)
    e_frames = np.isfinite(est_wPj).all((-1, -2))                  # (T, K)
    claimed = np.zeros((P, est_wPj.shape[1]), bool)                 # frames already owned
    person_of = np.full(T, -1, np.int64)
    big = 1e6 * (max_dist_m + 1.0)
    while True:
        free = np.flatnonzero(person_of < 0)
        if free.size == 0 or P == 0:
            break
        overlap = (e_frames[free, None] & claimed[None]).sum(-1)   # (free, P)
        n_frames = np.maximum(e_frames[free].sum(-1), 1)[:, None]
        allowed = (cost[free] <= max_dist_m) & (overlap <= max_overlap_frac * n_frames)
        if not allowed.any():
            break
        rows, cols = linear_sum_assignment(np.where(allowed, cost[free], big))
        took = [(free[r], c) for r, c in zip(rows, cols) if allowed[r, c]]
        if not took:
            break
        for i, p in took:
            person_of[i] = p
            claimed[p] |= e_frames[i]
    pairs = tuple(TrackPair(int(track_ids[i]), int(person_ids[person_of[i]]),
                            float(dist[i, person_of[i]]), int(shared[i, person_of[i]]))
                  for i in range(T) if person_of[i] >= 0)
    unpaired = tuple(int(track_ids[i]) for i in range(T) if person_of[i] < 0)
    return TrackPairing("overlap", pairs, unpaired, reason)


def pair_by_ids(track_ids: np.ndarray, est_wPj: np.ndarray, person_ids: np.ndarray,
                gt_wPj: np.ndarray, track_person: dict[int, int],
                reason: str = "requested") -> TrackPairing:
    """Pair each track with the person ``track_person`` names (-1 or absent: unpaired).

    Shapes as in ``pair_by_overlap``; the distances are reported, never used to refuse.
    """
    dist, shared = track_person_distances(est_wPj, gt_wPj)
    index = {int(p): k for k, p in enumerate(person_ids)}
    pairs, unpaired = [], []
    for i, t in enumerate(track_ids):
        k = index.get(int(track_person.get(int(t), -1)))
        if k is None:
            unpaired.append(int(t))
        else:
            pairs.append(TrackPair(int(t), int(person_ids[k]), float(dist[i, k]),
                                   int(shared[i, k])))
    return TrackPairing("ids", tuple(pairs), tuple(unpaired), reason)


def pair_tracks(track_ids: np.ndarray, est_wPj: np.ndarray, person_ids: np.ndarray,
                gt_wPj: np.ndarray, track_person: dict[int, int] | None,
                method: PairingMethod = "auto", max_dist_m: float = DEFAULT_MAX_PAIR_DIST_M,
                max_overlap_frac: float = DEFAULT_MAX_OVERLAP_FRAC) -> TrackPairing:
    """Pair tracks with ground-truth people, by ids when they are the same people.

    Args:
        track_ids, est_wPj, person_ids, gt_wPj: as in ``pair_by_overlap``.
        track_person: the session's track id -> person id (-1 false), or None when the
            track ids are not the session's LiDAR tracks.
        method: ``"auto"`` (module docs), ``"ids"`` or ``"overlap"``.
        max_dist_m, max_overlap_frac: as in ``pair_by_overlap``; ``auto`` also refuses
            ids when an id pair lies farther apart than ``max_dist_m``.

    Raises:
        ValueError: an unknown method, or ``"ids"`` without ``track_person``.
    """
    if method not in PAIRING_METHODS:
        raise ValueError(f"unknown pairing {method!r}; known: {PAIRING_METHODS}")
    if method == "overlap":
        return pair_by_overlap(track_ids, est_wPj, person_ids, gt_wPj, max_dist_m,
                               max_overlap_frac, "requested")
    if track_person is None:
        if method == "ids":
            raise ValueError("pairing by ids needs the session's LiDAR track ids")
        return pair_by_overlap(track_ids, est_wPj, person_ids, gt_wPj, max_dist_m,
                               max_overlap_frac, "track ids are not the session's LiDAR tracks")
    by_ids = pair_by_ids(track_ids, est_wPj, person_ids, gt_wPj, track_person,
                         "requested" if method == "ids" else
                         f"track ids are the session's LiDAR tracks, every pair within "
                         f"{max_dist_m:g} m")
    if method == "ids":
        return by_ids
    far = [p for p in by_ids.pairs if p.shared_frames and not p.mean_dist_m <= max_dist_m]
    if not far:
        return by_ids
    worst = max(far, key=lambda p: p.mean_dist_m)
    return pair_by_overlap(track_ids, est_wPj, person_ids, gt_wPj, max_dist_m,
                           max_overlap_frac,
                           f"track ids are not the same people: track {worst.track_id} is "
                           f"{worst.mean_dist_m:.2f} m from person {worst.person_id}")
