"""The online estimator's parameters and per-frame inputs (what the stages share)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from freecap_graph.io.config import check_non_negative, check_positive


@dataclass(frozen=True)
class OnlineParams:
    """Parameters of the online estimator.

    Attributes:
        lag_s: smoother window length.
        camera_delay_frames: the person stage uses camera poses smoothed over this many
            newer frames (adds this many frames of latency to every output).
        relinearize_threshold: iSAM2 relinearisation threshold.
        workers: processes for the person stage (0: in the calling process).
        bone_history: LiDAR frames per person used for the running median bone lengths.
        camera_reset_s: a camera unseen for longer than this restarts its chain.
        camera_backend: ``pnp`` (resection measurement + pose smoother, default) or
            ``copies`` (joint copies anchored by LiDAR priors inside the camera smoother).
        person_backend: ``kalman`` (vectorised fixed-lag Kalman smoother, default) or
            ``isam2`` (one iSAM2 fixed-lag smoother per person, with bone lengths, in
            ``workers`` processes).
        matcher_processes: ``pipeline.streaming.run_streaming`` runs the cameras' streaming
            matchers in this many forked processes beside the estimator (cameras dealt out
            in turn; at most one per camera), so matching overlaps estimation and uses the
            other core; 0: all in the calling process. Same output either way.
        lidar_common: the Kalman person stage models the LiDAR error as common to the
            person (a bias per person, AR(1) with ``lidar_common_corr_time_s``) plus a
            relative part per joint, split as the offline graph's absolute prior and bone
            vectors split it (``KalmanParams.lidar_common_sigma_m``); False: independent
            per joint.
        resect_lidar_common: the camera stage's resection (``pnp``) estimates each
            person's common LiDAR offset with the pose (same split) and gives the pose
            covariance with those offsets marginalised; False: every LiDAR keypoint's
            error independent (the covariance of a pose from a few people is then several
            times too small).
        rate_hz: LiDAR rate (sets the lag in frames).
        replay_speed: a recorded session streamed by ``pipeline.streaming.run_streaming``
            is fed at this multiple of real time (1.0: as a live capture, each LiDAR frame
            arrives at its timestamp, and latency counts from its arrival, waiting
            included); 0: as fast as possible (latency is then each frame's compute time).
    """

    lag_s: float = 1.0
    camera_delay_frames: int = 2
    relinearize_threshold: float = 0.01
    workers: int = 2
    bone_history: int = 50
    camera_reset_s: float = 0.5
    camera_backend: Literal["pnp", "copies"] = "pnp"
    person_backend: Literal["kalman", "isam2"] = "kalman"
    matcher_processes: int = 2
    lidar_common: bool = True
    lidar_common_corr_time_s: float = 1.0
    resect_lidar_common: bool = True
    rate_hz: float = 10.0
    replay_speed: float = 0.0

    def __post_init__(self) -> None:
        check_positive(self, "lag_s", "bone_history", "camera_reset_s",
                       "lidar_common_corr_time_s", "rate_hz")
        check_non_negative(self, "camera_delay_frames", "relinearize_threshold", "workers",
                           "matcher_processes", "replay_speed")


@dataclass(frozen=True)
class LidarObs:
    """One person's LiDAR keypoints at one frame: kp (24, 3) m, conf (24,), num_points."""

    kp: np.ndarray
    conf: np.ndarray
    num_points: int


@dataclass(frozen=True)
class CameraObs:
    """One camera at one LiDAR frame.

    Attributes:
        camera_id: name.
        K: (3, 3) intrinsics.
        smpl_idx: (M,) main SMPL joint of each keypoint; offset_m: (M,) residual sigma (m)
            of the keypoint-to-joints relation; weights: (M, 24) its affine weights
            (``body/keypoints.py``).
        coarse_wTc: (4, 4) PCM pose at this time, or None when PCM has none.
        people: LiDAR track id -> (M, 3) keypoints (x, y, conf) interpolated to the frame.
    """

    camera_id: str
    K: np.ndarray
    smpl_idx: np.ndarray
    offset_m: np.ndarray
    coarse_wTc: np.ndarray | None
    people: dict[int, np.ndarray]
    weights: np.ndarray | None = None

    def landmarks(self, joints: np.ndarray) -> np.ndarray:
        """(24, 3) joints -> (M, 3) keypoint positions."""
        if self.weights is None:
            return joints[self.smpl_idx]
        return self.weights @ joints

    def landmarks_many(self, joints: np.ndarray) -> np.ndarray:
        """(n, 24, 3) joints -> (n, M, 3) keypoint positions."""
        if self.weights is None:
            return joints[:, self.smpl_idx]
        return self.weights @ joints


@dataclass(frozen=True)
class FrameInput:
    """Everything known about LiDAR frame ``k`` (time ``t_s``)."""

    k: int
    t_s: float
    lidar: dict[int, LidarObs]
    cameras: tuple[CameraObs, ...]


@dataclass(frozen=True)
class PersonView:
    """One camera's view of one person at one frame, from a camera pose already estimated
    (what the camera stage hands the person stage).

    Attributes:
        wTc: (4, 4) camera-to-world pose; K: (3, 3) intrinsics.
        smpl_idx: (M,) main SMPL joint of each keypoint; offset_m: (M,) residual sigma (m)
            of the keypoint-to-joints relation.
        keypoints_px: (M, 3) detected keypoints (x, y, conf), NaN where missing.
        landmark_offset_m: (M, 3) offset of each keypoint from its main joint (the
            keypoint is at joint + offset), from this frame's LiDAR keypoints.
    """

    wTc: np.ndarray
    K: np.ndarray
    smpl_idx: np.ndarray
    offset_m: np.ndarray
    keypoints_px: np.ndarray
    landmark_offset_m: np.ndarray
