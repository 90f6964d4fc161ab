"""Which people the cameras see: the coverage groups that joint errors are split by.

A person is *in view* of a camera at a LiDAR frame when at least ``min_joints`` of their
true joints project inside the camera's image and lie at least ``MIN_DEPTH_M`` in front
of it, with the camera at its true pose of the camera frame nearest in time (within half
the camera's frame interval; pinhole projection, distortion left out). Over the frames
where the person's truth is finite ("their frames"):

- ``seen``: in view of at least one camera for at least ``min_fraction`` of them;
- ``seen2``: in view of at least two cameras for at least ``min_fraction`` of them
  (a subset of ``seen``);
- ``unseen``: the others.

``association_groups`` gives the same three groups for a result's tracks from its own
associations (a track associated with at least one / two cameras), with no truth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M, project_per_frame
from freecap_graph.core.types import Association, CameraIntrinsics, GroundTruth

GROUPS = ("seen", "seen2", "unseen")
DEFAULT_MIN_JOINTS_IN_VIEW = 12
DEFAULT_MIN_FRACTION = 0.5


@dataclass(frozen=True)
class CoverageGroups:
    """The coverage groups of a set of people (or tracks).

    Attributes:
        ids: (P,) person (or track) ids.
        frac_seen: (P,) share of their frames in view of >= 1 camera (0 with no frame).
        frac_seen2: (P,) share of their frames in view of >= 2 cameras.
        seen, seen2, unseen: (P,) bool masks; ``seen2`` within ``seen``, ``unseen`` is
            ``~seen``.
    """

    ids: np.ndarray
    frac_seen: np.ndarray
    frac_seen2: np.ndarray
    seen: np.ndarray
    seen2: np.ndarray
    unseen: np.ndarray

    def mask(self, group: str) -> np.ndarray:
        """(P,) bool mask of ``group`` (one of ``GROUPS``)."""
        if group not in GROUPS:
            raise ValueError(f"unknown coverage group {group!r}; expected one of {GROUPS}")
        return getattr(self, group)

    def members(self) -> dict[str, list[int]]:
        """Group name -> the ids in it."""
        return {g: [int(i) for i in self.ids[self.mask(g)]] for g in GROUPS}


def joints_in_view(joints_w: np.ndarray, wTc: np.ndarray, intr: CameraIntrinsics,
                   min_depth_m: float = MIN_DEPTH_M) -> np.ndarray:
    """How many joints of each person-frame a camera sees.

    Args:
        joints_w: (P, F, J, 3) joints in the world frame, metres (NaN: absent).
        wTc: (F, 4, 4) the camera's pose at each of the F frames (NaN: unknown).
        intr: its intrinsics (image size and K; distortion left out).
        min_depth_m: a joint nearer than this in front of the camera is not seen.

    Returns:
        (P, F) int, joints in front of the camera and inside the image.
    """
    u, v, z = project_per_frame(joints_w, wTc, intr.K)
    with np.errstate(invalid="ignore"):
        ok = (z >= min_depth_m) & (u >= 0) & (u < intr.width_px) & (v >= 0) \
            & (v < intr.height_px)
    return ok.sum(-1)


def nearest_frames(times_s: np.ndarray, frame_times_s: np.ndarray) -> np.ndarray:
    """For each of ``times_s`` (K,), the index of the nearest of ``frame_times_s`` (Fc,)
    within half the median frame interval, else -1. (K,) int."""
    out = np.full(len(times_s), -1, np.int64)
    ft = np.asarray(frame_times_s, np.float64)
    ok_ft = np.flatnonzero(np.isfinite(ft))
    if len(ok_ft) == 0 or len(times_s) == 0:
        return out
    order = ok_ft[np.argsort(ft[ok_ft])]
    fs = ft[order]
    tol = 0.5 * float(np.median(np.diff(fs))) if len(fs) > 1 else 0.0
    k = np.clip(np.searchsorted(fs, times_s), 1, max(len(fs) - 1, 1))
    if len(fs) > 1:
        k = np.where(np.abs(fs[k - 1] - times_s) <= np.abs(fs[k] - times_s), k - 1, k)
    else:
        k = np.zeros(len(times_s), np.int64)
    hit = np.abs(fs[k] - times_s) <= tol + 1e-9
    out[hit] = order[k[hit]]
    return out


def cameras_in_view(gt: GroundTruth, intrinsics: Mapping[str, CameraIntrinsics],
                    lidar_times_s: np.ndarray,
                    min_joints: int = DEFAULT_MIN_JOINTS_IN_VIEW) -> np.ndarray:
    """How many of the cameras see each true person at each LiDAR frame.

    Args:
        gt: the truth: ``joints_w`` (P, K, J, 3) at ``lidar_times_s``, and each camera's
            ``camera_wTc`` at its ``camera_times_s`` (LiDAR clock).
        intrinsics: camera id -> intrinsics, the cameras to count (each must be in
            ``gt.camera_wTc``).
        lidar_times_s: (K,) the truth's frame times, seconds.
        min_joints: joints that must be in view for the person to be.

    Returns:
        (P, K) int, 0 where the person is absent.
    """
    P, K = gt.joints_w.shape[:2]
    count = np.zeros((P, K), np.int64)
    t = np.asarray(lidar_times_s, np.float64)[:K]
    for cid, intr in intrinsics.items():
        idx = nearest_frames(t, gt.camera_times_s[cid])
        hit = idx >= 0
        if not hit.any():
            continue
        wTc = np.asarray(gt.camera_wTc[cid], np.float64)[idx[hit]]
        n = joints_in_view(gt.joints_w[:, :len(t)][:, hit], wTc, intr)
        count[:, np.flatnonzero(hit)] += n >= min_joints
    return count


def coverage_groups(ids: np.ndarray, views: np.ndarray, present: np.ndarray,
                    min_fraction: float = DEFAULT_MIN_FRACTION) -> CoverageGroups:
    """The groups from per-frame camera counts.

    Args:
        ids: (P,) person ids.
        views: (P, K) int, cameras that see the person at each frame.
        present: (P, K) bool, the person's frames.
        min_fraction: share of their frames they must be in view for.
    """
    views = np.where(present, views, 0)
    n = present.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f1 = np.where(n > 0, (views >= 1).sum(-1) / np.maximum(n, 1), 0.0)
        f2 = np.where(n > 0, (views >= 2).sum(-1) / np.maximum(n, 1), 0.0)
    seen = (n > 0) & (f1 >= min_fraction)
    seen2 = seen & (f2 >= min_fraction)
    return CoverageGroups(np.asarray(ids, np.int64), f1, f2, seen, seen2, ~seen)


def truth_coverage(gt: GroundTruth, intrinsics: Mapping[str, CameraIntrinsics],
                   lidar_times_s: np.ndarray, min_joints: int = DEFAULT_MIN_JOINTS_IN_VIEW,
                   min_fraction: float = DEFAULT_MIN_FRACTION) -> CoverageGroups:
    """The true people's groups for the cameras in ``intrinsics`` (``cameras_in_view``)."""
    present = np.isfinite(gt.joints_w).all((-1, -2))[:, :len(lidar_times_s)]
    views = cameras_in_view(gt, intrinsics, lidar_times_s, min_joints)
    return coverage_groups(gt.person_ids, views, present, min_fraction)


def association_groups(track_ids: np.ndarray,
                       associations: Mapping[str, Sequence[Association]]) -> CoverageGroups:
    """A result's tracks grouped by how many cameras each is associated with (>= 1:
    ``seen``, >= 2: ``seen2``); ``frac_*`` are 1.0 or 0.0."""
    ids = np.asarray(track_ids, np.int64)
    cams: dict[int, set[str]] = {}
    for cid, rows in associations.items():
        for a in rows:
            cams.setdefault(int(a.lidar_track), set()).add(cid)
    n = np.array([len(cams.get(int(t), ())) for t in ids], np.int64)
    views, present = n[:, None], np.ones((len(ids), 1), bool)
    return coverage_groups(ids, views, present, 1.0)
