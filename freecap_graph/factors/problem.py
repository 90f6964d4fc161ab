"""The factor-graph problem: typed inputs assembled from a session and PCM results.

``build_problem`` is a pure function from (LiDAR people, camera streams, per-camera
associations and coarse poses) to a ``GraphProblem`` whose arrays live on the LiDAR time
grid (see ``factors/timing.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freecap_graph.body.keypoints import keypoint_model
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.core.types import Association, CameraStream, CameraTrajectory, LidarPeople
from freecap_graph.factors.timing import interpolate_keypoints, interpolate_poses


@dataclass(frozen=True)
class CameraObservations:
    """One camera's observations of LiDAR people, on the state grid.

    Attributes:
        camera_id: camera name.
        K: (3, 3) intrinsics (distortion is assumed removed from keypoints).
        kp_px: (P, K, M, 3) interpolated (x, y, conf) of the M used keypoints of LiDAR
            person p at state k; conf 0 where unobserved.
        smpl_idx: (M,) main SMPL-24 joint of each keypoint (largest weight).
        offset_m: (M,) residual sigma (m) of the keypoint-to-joints relation.
        weights: (M, 24) affine weights: keypoint = weights @ joints
            (``body/keypoints.py``); one-hot rows are a joint itself.
        init_wTc: (K, 4, 4) initial camera poses (from PCM).
        init_valid: (K,) bool, where the initial pose came from a valid PCM frame.
        active: (K,) bool, states inside the camera's recording span.
        associations: the (lidar_track, camera_track) pairs used.
    """

    camera_id: str
    K: np.ndarray
    kp_px: np.ndarray
    smpl_idx: np.ndarray
    offset_m: np.ndarray
    weights: np.ndarray
    init_wTc: np.ndarray
    init_valid: np.ndarray
    active: np.ndarray
    associations: tuple[Association, ...]


@dataclass(frozen=True)
class GraphProblem:
    """Everything the graph needs, on the LiDAR state grid.

    Attributes:
        timestamps_s: (K,) state times (LiDAR frame times).
        track_ids: (P,) LiDAR track ids; person index p <-> track_ids[p].
        lidar_kp: (P, K, 24, 3) LiDAR keypoints (NaN where absent).
        lidar_conf: (P, K, 24) confidence (0 where absent).
        num_points: (P, K) segmented point counts.
        cameras: per-camera observations.
    """

    timestamps_s: np.ndarray
    track_ids: np.ndarray
    lidar_kp: np.ndarray
    lidar_conf: np.ndarray
    num_points: np.ndarray
    cameras: tuple[CameraObservations, ...]

    @property
    def num_people(self) -> int:
        return len(self.track_ids)

    @property
    def num_states(self) -> int:
        return len(self.timestamps_s)

    def person_span(self) -> np.ndarray:
        """(P, 2) first and last state index where the LiDAR sees the person (-1 if never)."""
        present = np.isfinite(self.lidar_kp[..., 0, 0]) & (self.lidar_conf.max(-1) > 0)
        out = np.full((self.num_people, 2), -1, dtype=np.int64)
        for p in range(self.num_people):
            idx = np.flatnonzero(present[p])
            if idx.size:
                out[p] = idx[0], idx[-1]
        return out


def build_problem(lidar: LidarPeople, cameras: tuple[CameraStream, ...],
                  associations: dict[str, tuple[Association, ...]],
                  coarse_poses: dict[str, CameraTrajectory],
                  max_interp_gap_s: float = 0.05,
                  time_offsets_s: dict[str, float] | None = None) -> GraphProblem:
    """Assemble the graph problem.

    Args:
        lidar: LiDAR people (defines the state grid and the person index).
        cameras: camera streams.
        associations: camera id -> LiDAR/camera track pairs (from PCM, or the oracle).
        coarse_poses: camera id -> coarse ``wTc`` at the camera's frame times.
        max_interp_gap_s: see ``interpolate_keypoints``.
        time_offsets_s: camera id -> offset added to camera timestamps to get LiDAR time.
    """
    t_grid = lidar.timestamps_s
    P = len(lidar.track_ids)
    pindex = {int(t): p for p, t in enumerate(lidar.track_ids)}
    cams = []
    for cam in cameras:
        cid = cam.camera_id
        assoc = tuple(associations.get(cid, ()))
        if cid not in coarse_poses:
            continue
        km = keypoint_model(cam.people.convention)
        src, dst, off = km.kp_idx, km.main_joint, km.sigma_m
        t_cam = cam.people.timestamps_s + (time_offsets_s or {}).get(cid, 0.0)
        kp = np.full((P, len(t_grid), len(src), 3), np.nan)
        kp[..., 2] = 0.0
        tindex = {int(t): m for m, t in enumerate(cam.people.track_ids)}
        used = []
        for a in assoc:
            if a.lidar_track not in pindex or a.camera_track not in tindex:
                continue
            p, m = pindex[a.lidar_track], tindex[a.camera_track]
            obs = interpolate_keypoints(t_cam, cam.people.keypoints_px[m][:, src], t_grid,
                                        max_interp_gap_s)
            better = obs[..., 2] > kp[p, ..., 2]
            kp[p] = np.where(better[..., None], obs, kp[p])
            used.append(a)
        traj = coarse_poses[cid]
        wTc, _ = interpolate_poses(traj.timestamps_s + (time_offsets_s or {}).get(cid, 0.0),
                                   traj.wTc, traj.valid, t_grid)
        _, near_valid = interpolate_poses(traj.timestamps_s, traj.wTc, traj.valid, t_grid,
                                          max_gap_s=max(max_interp_gap_s, 0.2))
        active = np.zeros(len(t_grid), bool)
        if len(t_cam):
            active = (t_grid >= t_cam[0] - max_interp_gap_s) & (t_grid <= t_cam[-1] + max_interp_gap_s)
        cams.append(CameraObservations(cid, cam.intrinsics.K.copy(), kp, dst, off, km.weights, wTc,
                                       near_valid & traj.valid.any(), active, tuple(used)))
    return GraphProblem(t_grid, lidar.track_ids, lidar.keypoints_w, lidar.keypoint_conf,
                        lidar.num_points, tuple(cams))


def bone_lengths_m(problem: GraphProblem) -> np.ndarray:
    """(P, 23) per-person bone lengths from the LiDAR keypoints, bias-corrected.

    Noise on both end points inflates a measured length: E|d + n|^2 = L^2 + 3 s^2 for
    isotropic per-axis noise s on the difference. For a rigid bone the spread of |d| over
    time estimates s (the radial component), so L^2 = mean(|d|^2) - 3 var(|d|), computed
    on the frames within 3 MADs of the median. Bone b joins SMPL24.bones[b]. NaN where
    never observed.
    """
    bones = np.asarray(SMPL24.bones)
    kp = problem.lidar_kp
    d = np.linalg.norm(kp[:, :, bones[:, 1]] - kp[:, :, bones[:, 0]], axis=-1)  # (P,K,23)
    ok = (problem.lidar_conf[:, :, bones[:, 0]] > 0.3) & (problem.lidar_conf[:, :, bones[:, 1]] > 0.3)
    d = np.where(ok & np.isfinite(d), d, np.nan)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(d, axis=1, keepdims=True)
        mad = np.nanmedian(np.abs(d - med), axis=1, keepdims=True)
        d = np.where(np.abs(d - med) <= 3 * 1.4826 * mad + 1e-9, d, np.nan)
        mean_sq = np.nanmean(d ** 2, axis=1)
        var = np.nanvar(d, axis=1)
        med = med[:, 0]
    L2 = mean_sq - 3.0 * var
    return np.sqrt(np.maximum(L2, (0.5 * med) ** 2))
