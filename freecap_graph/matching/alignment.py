"""Bring LiDAR and camera front-end outputs onto the camera's frames.

For every camera frame, PCM needs each LiDAR person's joints *at that frame's time*: the
LiDAR runs at 10 Hz, the camera at 30 fps, and the two clocks differ slightly. A camera
frame at time t takes the two LiDAR frames around it (``i1`` = the first at or after t,
``i0`` = the one before) and interpolates linearly per joint; where only one of the two has
the joint (or they are more than ``timing.max_interp_span_s`` apart), the nearer is used if
it is within ``timing.max_gap_s`` (see
:class:`~freecap_graph.matching.params.TimingParams`). The result depends on those two
LiDAR frames only, so a streaming caller can process a camera frame as soon as a LiDAR
frame at or after its time has arrived, and get exactly the batch numbers.

2D keypoints are undistorted once here (``cv2.undistortPoints`` with ``P = K``), so all
later projection is plain pinhole.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from freecap_graph.core.skeleton import get_convention, mapping_to_smpl
from freecap_graph.core.types import CameraIntrinsics, CameraPeople, LidarPeople
from freecap_graph.matching.params import PcmParams


@dataclass(frozen=True, eq=False)
class CameraFrames:
    """PCM inputs of one camera on its own frames (tracks sorted by id).

    Attributes:
        timestamps_s: (F,) camera frame times.
        frame_index: (F,) int64 index of each frame in the camera's whole stream.
        lidar_ids: (P,) sorted LiDAR track ids. camera_ids: (M,) sorted camera track ids.
        X: (P, F, J, 3) LiDAR joints mapped to the 2D convention's J keypoints, world frame,
            metres, at camera time; NaN where absent.
        X24: (P, F, 24, 3) all SMPL-24 LiDAR joints at camera time; NaN where absent.
        lidar_bp: (P, F, 23, 3) LiDAR body pose of the nearest LiDAR frame; NaN if none.
        x: (M, F, J, 2) undistorted 2D keypoints (the J with an SMPL joint), pixels; NaN
            where missed or below ``keypoints.min_conf_2d``.
        xf: (M, F, J, 2) the same with left and right swapped.
        camera_bp: (M, F, 23, 3) camera body pose; NaN if absent.
    """

    timestamps_s: np.ndarray
    frame_index: np.ndarray
    lidar_ids: np.ndarray
    camera_ids: np.ndarray
    X: np.ndarray
    X24: np.ndarray
    lidar_bp: np.ndarray
    x: np.ndarray
    xf: np.ndarray
    camera_bp: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.timestamps_s)


@dataclass(frozen=True)
class KeypointLayout:
    """Which 2D keypoints PCM uses, and their SMPL joints.

    Attributes:
        src_idx: (J,) indices in the 2D convention. smpl_idx: (J,) SMPL-24 indices.
        flip_src_idx: (J,) 2D index of the mirrored keypoint of each used keypoint.
    """

    src_idx: np.ndarray
    smpl_idx: np.ndarray
    flip_src_idx: np.ndarray

    @staticmethod
    def for_convention(convention: str) -> KeypointLayout:
        sk = get_convention(convention)
        src, smpl = mapping_to_smpl(sk)
        perm = sk.flip_permutation()
        return KeypointLayout(src, smpl, perm[src])


def interp_lidar(t_l: np.ndarray, values: np.ndarray, valid: np.ndarray, t_c: np.ndarray,
                  max_gap_s: float, max_span_s: float) -> np.ndarray:
    """Per-element linear interpolation of LiDAR values at camera times.

    Args:
        t_l: (F_l,) LiDAR times. t_c: (F_c,) camera times.
        values: (P, F_l, E, D) values; valid: (P, F_l, E) bool.

    Returns:
        (P, F_c, E, D), NaN where unknown.
    """
    F = len(t_l)
    if F == 0 or len(t_c) == 0:
        return np.full((values.shape[0], len(t_c)) + values.shape[2:], np.nan)
    i1 = np.searchsorted(t_l, t_c, side="left")
    i0 = i1 - 1
    j0, j1 = np.clip(i0, 0, F - 1), np.clip(i1, 0, F - 1)
    d0 = np.where(i0 >= 0, t_c - t_l[j0], np.inf)      # >= 0, inf if no frame before
    d1 = np.where(i1 < F, t_l[j1] - t_c, np.inf)       # >= 0, inf if no frame after
    span = d0 + d1
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(np.isfinite(span) & (span > 0), d0 / span, 0.0)
    tb = (None, slice(None), None)                     # (F_c,) -> (1, F_c, 1)
    v0 = valid[:, j0] & np.isfinite(d0)[tb]
    v1 = valid[:, j1] & np.isfinite(d1)[tb]
    a, b = values[:, j0], values[:, j1]
    lerp = a + w[tb + (None,)] * (b - a)
    near0 = v0 & (d0 <= max_gap_s)[tb]
    near1 = v1 & (d1 <= max_gap_s)[tb]
    take0 = near0 & ((d0 <= d1)[tb] | ~near1)
    both = v0 & v1 & (span <= max_span_s)[tb]
    return np.where(both[..., None], lerp,
                    np.where(take0[..., None], a, np.where(near1[..., None], b, np.nan)))


def _nearest_lidar(t_l: np.ndarray, values: np.ndarray, valid: np.ndarray, t_c: np.ndarray,
                   max_gap_s: float) -> np.ndarray:
    """(P, F_c, ...) value of the nearer of the two bracketing LiDAR frames that is valid
    and within ``max_gap_s``; NaN otherwise. ``valid`` is (P, F_l)."""
    F = len(t_l)
    shape = (values.shape[0], len(t_c)) + values.shape[2:]
    if F == 0 or len(t_c) == 0:
        return np.full(shape, np.nan)
    i1 = np.searchsorted(t_l, t_c, side="left")
    i0 = i1 - 1
    j0, j1 = np.clip(i0, 0, F - 1), np.clip(i1, 0, F - 1)
    d0 = np.where(i0 >= 0, t_c - t_l[j0], np.inf)
    d1 = np.where(i1 < F, t_l[j1] - t_c, np.inf)
    ok0 = valid[:, j0] & (d0 <= max_gap_s)[None]
    ok1 = valid[:, j1] & (d1 <= max_gap_s)[None]
    take0 = ok0 & ((d0 <= d1)[None] | ~ok1)
    ex = (slice(None), slice(None)) + (None,) * (values.ndim - 2)
    return np.where(take0[ex], values[:, j0], np.where(ok1[ex], values[:, j1], np.nan))


def undistort_px(xy: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Undistort (..., 2) pixel coordinates to the pinhole image of ``K`` (NaN kept)."""
    if not np.any(intrinsics.dist):
        return xy.astype(np.float64, copy=True)
    flat = xy.reshape(-1, 2).astype(np.float64)
    out = np.full_like(flat, np.nan)
    good = np.isfinite(flat).all(axis=1)
    if good.any():
        u = cv2.undistortPoints(flat[good].reshape(-1, 1, 2), intrinsics.K, intrinsics.dist,
                                P=intrinsics.K)
        out[good] = u.reshape(-1, 2)
    return out.reshape(xy.shape)


def sort_lidar_people(lp: LidarPeople) -> LidarPeople:
    """The same tracks with rows in increasing track-id order."""
    order = np.argsort(lp.track_ids, kind="stable")
    if np.all(order == np.arange(len(order))):
        return lp
    return LidarPeople(lp.timestamps_s, lp.track_ids[order], lp.keypoints_w[order],
                       lp.keypoint_conf[order], lp.body_pose[order], lp.num_points[order])


def align_camera_frames(lidar: LidarPeople, people: CameraPeople,
                        intrinsics: CameraIntrinsics, params: PcmParams,
                        frame_offset: int = 0) -> CameraFrames:
    """Build :class:`CameraFrames` for the camera frames in ``people``.

    Args:
        lidar: LiDAR people. Only the two LiDAR frames around each camera frame matter.
        people: camera front-end outputs (any subset of the camera's frames).
        intrinsics: the camera's intrinsics (distortion removed here).
        params: PCM parameters (``timing``, ``keypoints``).
        frame_offset: stream index of the first frame in ``people``.
    """
    lidar = sort_lidar_people(lidar)
    layout = KeypointLayout.for_convention(people.convention)
    corder = np.argsort(people.track_ids, kind="stable")
    t_l, t_c = lidar.timestamps_s, people.timestamps_s
    gap = params.timing.max_gap_s

    kp = lidar.keypoints_w
    kvalid = np.isfinite(kp).all(axis=-1) & (lidar.keypoint_conf >= params.keypoints.min_conf_3d)
    X24 = interp_lidar(t_l, kp, kvalid, t_c, gap, params.timing.max_interp_span_s)
    X = X24[:, :, layout.smpl_idx]
    bp_valid = np.isfinite(lidar.body_pose).all(axis=(-1, -2))
    lidar_bp = _nearest_lidar(t_l, lidar.body_pose, bp_valid, t_c, gap)

    kp2 = people.keypoints_px[corder]
    xy = undistort_px(kp2[..., :2], intrinsics)
    bad = ~(kp2[..., 2] >= params.keypoints.min_conf_2d) | ~np.isfinite(xy).all(axis=-1)
    xy[bad] = np.nan
    x = xy[:, :, layout.src_idx]
    xf = xy[:, :, layout.flip_src_idx]
    return CameraFrames(
        timestamps_s=t_c, frame_index=frame_offset + np.arange(len(t_c), dtype=np.int64),
        lidar_ids=lidar.track_ids.astype(np.int64), camera_ids=people.track_ids[corder].astype(
            np.int64),
        X=X, X24=X24, lidar_bp=lidar_bp, x=x, xf=xf,
        camera_bp=people.body_pose[corder].astype(np.float64))
