"""Pure numpy helpers for the viewers: interpolation, projection, skeleton edges, errors.

Frames follow ``freecap_graph.core.types``: world = LiDAR frame, z up, metres; ``wTc`` is
camera-to-world with OpenCV camera axes; times are on the LiDAR clock unless named
``camera_*``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from freecap_graph.core.skeleton import SMPL24, Skeleton
from freecap_graph.core.types import CameraIntrinsics, GroundTruth
from freecap_graph.evaluation.trajectory import rotation_angle_deg

# Limb connections by keypoint name; a convention gets every pair whose two names it has
# (COCO-17, BlazePose-33 and BODY_25 share the limb names).
_LIMB_NAME_PAIRS = (
    ("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"),
    ("left_shoulder", "left_hip"), ("right_shoulder", "right_hip"),
    ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"),
    ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
    ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
    ("nose", "left_eye"), ("nose", "right_eye"), ("left_eye", "left_ear"),
    ("right_eye", "right_ear"), ("mouth_left", "mouth_right"),
    ("left_wrist", "left_pinky"), ("left_wrist", "left_index"), ("left_wrist", "left_thumb"),
    ("right_wrist", "right_pinky"), ("right_wrist", "right_index"),
    ("right_wrist", "right_thumb"),
    ("left_ankle", "left_heel"), ("left_heel", "left_foot_index"),
    ("right_ankle", "right_heel"), ("right_heel", "right_foot_index"),
    ("neck", "nose"), ("neck", "mid_hip"),
    ("left_ankle", "left_big_toe"), ("right_ankle", "right_big_toe"),
)

_MIN_DEPTH_M = 1e-3


def skeleton_edges(skeleton: Skeleton) -> tuple[tuple[int, int], ...]:
    """Index pairs to draw for a convention: its kinematic tree if it has one (SMPL-24),
    else the limb pairs it has by name."""
    if skeleton.parents:
        return skeleton.bones
    names = skeleton.joint_names
    return tuple((names.index(a), names.index(b)) for a, b in _LIMB_NAME_PAIRS
                 if a in names and b in names)


SMPL_BONES = np.asarray(SMPL24.bones, dtype=np.int64)  # (23, 2) parent, child


def bone_segments(joints_w: np.ndarray) -> np.ndarray:
    """(..., 24, 3) joints -> (..., 23, 2, 3) parent-child segments."""
    return np.stack([joints_w[..., SMPL_BONES[:, 0], :], joints_w[..., SMPL_BONES[:, 1], :]],
                    axis=-2)


def interpolate_joints(t_s: np.ndarray, joints_w: np.ndarray, valid: np.ndarray,
                       at_s: np.ndarray) -> np.ndarray:
    """Joints at other times, linear between the two neighbouring frames.

    Args:
        t_s: (K,) increasing frame times.
        joints_w: (K, J, 3) joints.
        valid: (K,) bool.
        at_s: (N,) query times.
    Returns:
        (N, J, 3); NaN outside ``[t_s[0], t_s[-1]]`` or where a neighbour is invalid.
    """
    at_s = np.asarray(at_s, dtype=np.float64)
    out = np.full((len(at_s),) + joints_w.shape[1:], np.nan)
    if len(t_s) == 0:
        return out
    if len(t_s) == 1:
        hit = np.isclose(at_s, t_s[0]) & bool(valid[0])
        out[hit] = joints_w[0]
        return out
    i = np.clip(np.searchsorted(t_s, at_s, side="right") - 1, 0, len(t_s) - 2)
    w = (at_s - t_s[i]) / (t_s[i + 1] - t_s[i])
    inside = (at_s >= t_s[0]) & (at_s <= t_s[-1])
    ok = inside & valid[i] & valid[i + 1]
    # an exact hit on a frame needs only that frame
    ok |= inside & (w == 0) & valid[i]
    ok |= inside & (w == 1) & valid[i + 1]
    wj = w[:, None, None]
    a, b = joints_w[i], joints_w[i + 1]
    val = np.where(wj == 0, a, np.where(wj == 1, b, (1 - wj) * a + wj * b))
    out[ok] = val[ok]
    return out


def project_points(wTc: np.ndarray, intrinsics: CameraIntrinsics, pts_w: np.ndarray
                   ) -> np.ndarray:
    """Pixel coordinates of world points (OpenCV model with the camera's distortion).

    Args:
        wTc: (4, 4) camera-to-world pose.
        intrinsics: the camera.
        pts_w: (N, 3) world points (NaN allowed).
    Returns:
        (N, 2) pixels; NaN for NaN input and for points behind (or on) the camera plane.
    """
    pts_w = np.asarray(pts_w, dtype=np.float64).reshape(-1, 3)
    cTw = np.linalg.inv(wTc)
    pc = pts_w @ cTw[:3, :3].T + cTw[:3, 3]
    ok = np.isfinite(pc).all(-1) & (pc[:, 2] > _MIN_DEPTH_M)
    out = np.full((len(pts_w), 2), np.nan)
    if ok.any():
        uv, _ = cv2.projectPoints(pc[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                  intrinsics.K, intrinsics.dist)
        out[ok] = uv.reshape(-1, 2)
    return out


def frustum_corners_c(intrinsics: CameraIntrinsics, depth_m: float) -> np.ndarray:
    """(4, 3) image corners back-projected to ``depth_m`` in the camera frame (no
    distortion), in the order top-left, top-right, bottom-right, bottom-left."""
    w, h = intrinsics.width_px, intrinsics.height_px
    px = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
    x = (px[:, 0] - intrinsics.cx) / intrinsics.fx
    y = (px[:, 1] - intrinsics.cy) / intrinsics.fy
    return depth_m * np.stack([x, y, np.ones(4)], axis=1)


def nearest_index(t_ref_s: np.ndarray, t_s: np.ndarray, tol_s: float) -> np.ndarray:
    """(N,) index into ``t_ref_s`` of the nearest time to each ``t_s``, -1 beyond ``tol_s``."""
    if len(t_ref_s) == 0:
        return np.full(len(t_s), -1, dtype=np.int64)
    i = np.clip(np.searchsorted(t_ref_s, t_s), 1, max(len(t_ref_s) - 1, 1))
    i0 = np.clip(i - 1, 0, len(t_ref_s) - 1)
    i1 = np.clip(i, 0, len(t_ref_s) - 1)
    pick = np.where(np.abs(t_ref_s[i0] - t_s) <= np.abs(t_ref_s[i1] - t_s), i0, i1)
    return np.where(np.abs(t_ref_s[pick] - t_s) <= tol_s, pick, -1).astype(np.int64)


@dataclass(frozen=True)
class JointErrorSeries:
    """World-frame mean per-joint error of one track against its ground-truth person.

    Attributes:
        track_id: LiDAR track id.
        person_id: ground-truth person id.
        times_s: (K,) LiDAR times of the track's frames.
        mpjpe_m: (K,) mean joint distance, metres; NaN where either side is missing.
    """

    track_id: int
    person_id: int
    times_s: np.ndarray
    mpjpe_m: np.ndarray


@dataclass(frozen=True)
class CameraErrorSeries:
    """Pose error of one camera per frame, in the world frame with no alignment.

    Attributes:
        camera_id: camera name.
        times_s: (F,) true frame times, LiDAR clock.
        trans_err_m: (F,) camera centre distance, metres; NaN where not valid.
        rot_err_deg: (F,) relative rotation angle, degrees; NaN where not valid.
    """

    camera_id: str
    times_s: np.ndarray
    trans_err_m: np.ndarray
    rot_err_deg: np.ndarray


def joint_error_series(track_id: int, times_s: np.ndarray, joints_w: np.ndarray,
                       lidar_track_ids: np.ndarray, lidar_times_s: np.ndarray,
                       gt: GroundTruth, lidar_rate_hz: float) -> JointErrorSeries | None:
    """Error over time of one track; None for a track with no ground-truth person.

    Result frames are matched to ground-truth frames by time (nearest within a quarter of
    a LiDAR period). The track's person comes from ``gt.lidar_track_person``, index-aligned
    with the session's ``lidar_track_ids``.
    """
    hits = np.flatnonzero(np.asarray(lidar_track_ids) == track_id)
    if hits.size == 0 or len(gt.lidar_track_person) != len(lidar_track_ids):
        return None
    pid = int(gt.lidar_track_person[hits[0]])
    rows = np.flatnonzero(gt.person_ids == pid)
    if pid < 0 or rows.size == 0:
        return None
    g_all = gt.joints_w[rows[0]]
    k = nearest_index(np.asarray(lidar_times_s)[: len(g_all)], times_s, 0.25 / lidar_rate_hz)
    g = np.where((k >= 0)[:, None, None], g_all[np.maximum(k, 0)], np.nan)
    err = np.linalg.norm(joints_w - g, axis=-1).mean(-1)
    return JointErrorSeries(int(track_id), pid, np.asarray(times_s), err)


def camera_error_series(camera_id: str, wTc: np.ndarray, valid: np.ndarray,
                        gt: GroundTruth) -> CameraErrorSeries | None:
    """Error over time of one camera (frames index-aligned with the ground truth, as in
    ``freecap_graph.evaluation.session_eval.evaluate_camera``); None without ground truth."""
    if camera_id not in gt.camera_wTc:
        return None
    g = gt.camera_wTc[camera_id]
    n = min(len(g), len(wTc))
    v = valid[:n] & np.isfinite(wTc[:n]).all((-1, -2)) & np.isfinite(g[:n]).all((-1, -2))
    trans = np.full(n, np.nan)
    rot = np.full(n, np.nan)
    trans[v] = np.linalg.norm(wTc[:n][v, :3, 3] - g[:n][v, :3, 3], axis=-1)
    rot[v] = rotation_angle_deg(np.swapaxes(g[:n][v, :3, :3], -1, -2) @ wTc[:n][v, :3, :3])
    times = np.asarray(gt.camera_times_s.get(camera_id, np.arange(n)), dtype=np.float64)[:n]
    return CameraErrorSeries(camera_id, times, trans, rot)


@dataclass(frozen=True)
class ReprojectionFrame:
    """Detected keypoints and projected estimated joints in one camera frame.

    Attributes:
        camera_id: camera name.
        frame: camera frame index.
        time_s: frame time on the LiDAR clock (camera time + estimated offset).
        camera_track_ids: (M,) camera track ids.
        keypoints_px: (M, K, 3) detections (x, y, confidence) in the camera's convention.
        lidar_track_ids: (P,) LiDAR track ids.
        projected_px: (P, 24, 2) estimated SMPL joints projected with the estimated pose;
            NaN where the joint is unknown at that time or behind the camera.
        pairs: ((lidar_track, camera_track), ...) associations of this camera.
        residual_px: lidar track -> mean distance (px) between its associated tracks'
            confident keypoints and the projections of the SMPL joints they map to, over
            every camera track it is paired with (NaN if none is comparable: not detected
            in this frame).
    """

    camera_id: str
    frame: int
    time_s: float
    camera_track_ids: np.ndarray
    keypoints_px: np.ndarray
    lidar_track_ids: np.ndarray
    projected_px: np.ndarray
    pairs: tuple[tuple[int, int], ...]
    residual_px: dict[int, float]


def reprojection_frame(camera_id: str, frame: int, time_s: float, wTc: np.ndarray,
                       intrinsics: CameraIntrinsics, camera_track_ids: np.ndarray,
                       keypoints_px: np.ndarray, convention: Skeleton,
                       lidar_track_ids: np.ndarray, joints_w_at_t: np.ndarray,
                       pairs: tuple[tuple[int, int], ...]) -> ReprojectionFrame:
    """Project the estimated joints into a frame and measure the associated residuals.

    Args:
        wTc: (4, 4) estimated camera pose at the frame.
        keypoints_px: (M, K, 3) the frame's detections.
        convention: their keypoint convention.
        joints_w_at_t: (P, 24, 3) estimated joints at ``time_s`` (NaN where unknown).
        pairs: (lidar track, camera track) associations.
    """
    from freecap_graph.core.skeleton import mapping_to_smpl

    P = len(lidar_track_ids)
    proj = project_points(wTc, intrinsics, joints_w_at_t.reshape(-1, 3)).reshape(P, -1, 2)
    src, dst = mapping_to_smpl(convention)
    lidar_row = {int(t): p for p, t in enumerate(lidar_track_ids)}
    cam_row = {int(t): m for m, t in enumerate(camera_track_ids)}
    dists: dict[int, list[np.ndarray]] = {}
    for lt, ct in pairs:  # a LiDAR track may pair with several camera tracks over time
        if lt not in lidar_row or ct not in cam_row:
            continue
        kp = keypoints_px[cam_row[ct], src]
        pj = proj[lidar_row[lt], dst]
        ok = (kp[:, 2] > 0) & np.isfinite(kp[:, :2]).all(-1) & np.isfinite(pj).all(-1)
        dists.setdefault(int(lt), []).append(np.linalg.norm(kp[ok, :2] - pj[ok], axis=-1))
    residual = {lt: float(np.concatenate(d).mean()) if sum(map(len, d)) else float("nan")
                for lt, d in dists.items()}
    return ReprojectionFrame(camera_id, int(frame), float(time_s), np.asarray(camera_track_ids),
                             keypoints_px, np.asarray(lidar_track_ids), proj, tuple(pairs),
                             residual)
