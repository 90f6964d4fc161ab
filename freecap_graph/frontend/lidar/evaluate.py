"""CLEAR-MOT style scores of person tracks against simulator ground truth.

Per frame, every hypothesis (a track present in the frame) is given one ground-truth
person: for LiDAR tracks the majority true person id of its points (``-1`` when most of its
points are background or clutter). Then:

- a hypothesis whose person is -1 is a false positive;
- a hypothesis on a person who is present but not required (fewer than ``min_gt_points``
  returns: too sparse for any tracker, and the simulator's stand-in does not track them
  either) is ignored: neither matched nor false;
- of several hypotheses on one person, the one with the most support (points) matches and
  the others are false positives (duplicates);
- a required person without a matched hypothesis is a miss;
- a match whose track differs from the person's previous match (any earlier frame) is an
  id switch.

``MOTA = 1 - (misses + false positives + id switches) / required person-frames``.
``mot_counts`` is the generic counter (also used for camera tracks, one detection per
hypothesis); ``evaluate_labels`` applies it to per-point LiDAR labels.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameHypotheses:
    """The hypotheses of one frame and the persons to be found.

    Attributes:
        track_ids: (T,) int64 hypotheses (track ids) present in the frame, unique.
        person_ids: (T,) int64 true person of each hypothesis, -1 for a false one.
        support: (T,) float64 evidence of that person (points, detections); breaks ties
            between duplicates.
        required: (G,) int64 persons that must be found in the frame.
    """

    track_ids: np.ndarray
    person_ids: np.ndarray
    support: np.ndarray
    required: np.ndarray


@dataclass(frozen=True)
class MotCounts:
    """Counts over a sequence.

    Attributes:
        num_gt: required person-frames.
        num_matches: matched hypotheses.
        misses: required person-frames without a match.
        false_positives: hypothesis-frames on no person, or duplicates.
        id_switches: matches whose track differs from the person's previous match.
        num_ignored: hypothesis-frames on persons present but not required.
        num_tracks: distinct hypotheses (tracks) seen.
        num_false_tracks: tracks never matched to a person in any frame.
    """

    num_gt: int
    num_matches: int
    misses: int
    false_positives: int
    id_switches: int
    num_ignored: int
    num_tracks: int
    num_false_tracks: int

    @property
    def mota(self) -> float:
        """``1 - (misses + false positives + id switches) / num_gt`` (1.0 when num_gt = 0
        and nothing went wrong)."""
        err = self.misses + self.false_positives + self.id_switches
        if self.num_gt == 0:
            return 1.0 if err == 0 else -float(err)
        return 1.0 - err / self.num_gt

    def as_dict(self) -> dict[str, float]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["mota"] = self.mota
        return d


def mot_counts(frames: Iterable[FrameHypotheses]) -> MotCounts:
    """CLEAR-MOT counts over frames in time order (see the module docstring)."""
    last_match: dict[int, int] = {}
    tracks: set[int] = set()
    matched_tracks: set[int] = set()
    n_gt = n_match = n_miss = n_fp = n_sw = n_ign = 0
    for fr in frames:
        req = {int(p) for p in fr.required}
        n_gt += len(req)
        best: dict[int, tuple[float, int]] = {}  # person -> (support, track)
        for tid, pid, sup in zip(fr.track_ids, fr.person_ids, fr.support):
            tid, pid = int(tid), int(pid)
            tracks.add(tid)
            if pid < 0:
                n_fp += 1
            elif pid not in req:
                n_ign += 1
            elif pid in best:
                n_fp += 1  # a duplicate: the weaker of the two is false
                if (sup, -tid) > (best[pid][0], -best[pid][1]):
                    best[pid] = (float(sup), tid)
            else:
                best[pid] = (float(sup), tid)
        for pid, (_, tid) in best.items():
            n_match += 1
            matched_tracks.add(tid)
            if pid in last_match and last_match[pid] != tid:
                n_sw += 1
            last_match[pid] = tid
        n_miss += len(req) - len(best)
    return MotCounts(n_gt, n_match, n_miss, n_fp, n_sw, n_ign, len(tracks),
                     len(tracks - matched_tracks))


def lidar_frame_hypotheses(labels: np.ndarray, point_person_ids: np.ndarray,
                           min_gt_points: int) -> FrameHypotheses:
    """Hypotheses of one sweep from per-point labels.

    Args:
        labels: (N,) track id per point (-1 none).
        point_person_ids: (N,) true person id per point (-1 background, ground, clutter).
        min_gt_points: a person with at least this many returns is required.
    """
    lab = np.asarray(labels, np.int64)
    pid = np.asarray(point_person_ids, np.int64)
    people, counts = np.unique(pid[pid >= 0], return_counts=True)
    required = people[counts >= min_gt_points]
    sel = lab >= 0
    if not np.any(sel):
        z = np.zeros(0, np.int64)
        return FrameHypotheses(z, z, np.zeros(0), required)
    pairs, n = np.unique(np.stack([lab[sel], pid[sel]], axis=1), axis=0, return_counts=True)
    # Majority per track: sort by (track, -count), take the first row of every track.
    order = np.lexsort((-n, pairs[:, 0]))
    pairs, n = pairs[order], n[order]
    first = np.ones(len(pairs), bool)
    first[1:] = pairs[1:, 0] != pairs[:-1, 0]
    return FrameHypotheses(pairs[first, 0], pairs[first, 1], n[first].astype(np.float64),
                           required)


def evaluate_labels(labels: np.ndarray, offsets: np.ndarray, point_person_ids: np.ndarray,
                    min_gt_points: int = 15) -> MotCounts:
    """CLEAR-MOT counts of per-point LiDAR track labels against true person ids.

    Args:
        labels: (N,) track id per point over all sweeps (``LidarScans.labels``).
        offsets: (F + 1,) sweep boundaries (``LidarScans.offsets``).
        point_person_ids: (N,) true person per point (``GroundTruth.point_person_ids``).
        min_gt_points: persons with fewer returns in a sweep are not required there
            (15 = the simulator stand-in's ``lidar_detection.min_points``).
    """
    if len(labels) != len(point_person_ids):
        raise ValueError(f"labels ({len(labels)}) and point_person_ids "
                         f"({len(point_person_ids)}) differ in length")
    frames = (lidar_frame_hypotheses(labels[s:e], point_person_ids[s:e], min_gt_points)
              for s, e in itertools.pairwise(offsets))
    return mot_counts(frames)
