"""Stand-ins for the learned front-ends, with temporally correlated, pose-dependent errors.

- LiDAR keypoints (LiveHPS-like): SMPL-24 joints in the world at LiDAR times.
- LiDAR and camera body pose (LiveHPS / WHAM-like): local rotations of joints 1..23.
- 2D keypoints (RTMPose-like): COCO-17 pixels with confidence.
- Detection and tracking: missed detections, track fragmentation (id switches) and false
  tracks (ground-truth person -1).

Every error is dominated by an AR(1) bias (correlation time ``corr_time_s``, 0.5-1 s), plus a
pose-dependent pull towards the person's mean pose (networks under-shoot extreme poses),
visibility-dependent gains (points, range, occlusion, view, self-occlusion) and rare gross
failures; white noise is a small part. Errors are drawn per person over the whole session
and then cut into tracks, so one person's error is continuous across a track switch.
``freecap_graph.sim.report`` measures them against the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from freecap_graph.core.skeleton import COCO17, SMPL24
from freecap_graph.core.types import CameraPeople, LidarPeople
from freecap_graph.sim.cameras import SimCamera, ViewGeometry, project_points
from freecap_graph.sim.params import (
    BodyPoseErrorParams,
    FrontendParams,
    Keypoint2dParams,
    LidarKeypointParams,
)
from freecap_graph.sim.scene import (
    ar1,
    event_windows,
    quat_conj,
    quat_mean,
    quat_mul,
    quat_to_rotvec,
    rng_stream,
    rotvec_to_quat,
    smooth_window,
)

_J = {n: i for i, n in enumerate(SMPL24.joint_names)}
# 3D keypoints: wrists, hands, ankles, feet and head are noisier than the trunk.
_EXTREMITY_3D = [_J[n] for n in ("left_wrist", "right_wrist", "left_hand", "right_hand",
                                 "left_ankle", "right_ankle", "left_foot", "right_foot",
                                 "head")]
# Body pose: distal joints (elbows down, knees down, head) turn more freely.
_DISTAL_ROT = [_J[n] for n in ("left_elbow", "right_elbow", "left_wrist", "right_wrist",
                               "left_hand", "right_hand", "left_knee", "right_knee",
                               "left_ankle", "right_ankle", "left_foot", "right_foot", "head")]
# Limbs that fail grossly: (joint whose rotation breaks, joints whose position moves).
_LIMBS = (
    (_J["left_shoulder"], [_J[n] for n in ("left_elbow", "left_wrist", "left_hand")]),
    (_J["right_shoulder"], [_J[n] for n in ("right_elbow", "right_wrist", "right_hand")]),
    (_J["left_hip"], [_J[n] for n in ("left_knee", "left_ankle", "left_foot")]),
    (_J["right_hip"], [_J[n] for n in ("right_knee", "right_ankle", "right_foot")]),
)
_COCO_FLIP = COCO17.flip_permutation()


# --- shared pieces ----------------------------------------------------------------------

def segment_tracks(present: np.ndarray, dt_s: float, max_gap_s: float,
                   switch_rate_per_min: float, rng: np.random.Generator
                   ) -> list[tuple[int, np.ndarray]]:
    """Cut each person's detections into tracks.

    A gap longer than ``max_gap_s`` or a random id switch (Poisson, per track-minute)
    starts a new track.

    Args:
        present: (P, F) bool detections.
    Returns:
        ``(person, frame_indices)`` per track, ordered by first frame, then person.
    """
    max_gap = round(max_gap_s / dt_s)
    out = []
    for p in range(present.shape[0]):
        idx = np.flatnonzero(present[p])
        if len(idx) == 0:
            continue
        cut = np.diff(idx) > max_gap + 1
        cut |= rng.random(len(idx) - 1) < switch_rate_per_min / 60.0 * dt_s
        for seg in np.split(idx, np.flatnonzero(cut) + 1):
            out.append((p, seg))
    out.sort(key=lambda s: (int(s[1][0]), s[0]))
    return out


def _limb_windows(rng: np.random.Generator, num: int, dt_s: float, rate_per_min: float,
                  dmin_s: float, dmax_s: float) -> list[tuple[int, int, int, np.ndarray]]:
    """Gross failures: (start, end, limb index, smooth weight window)."""
    out = []
    for s, e in event_windows(rng, num, dt_s, rate_per_min / 60.0, dmin_s, dmax_s):
        out.append((s, e, int(rng.integers(len(_LIMBS))), smooth_window(e - s, 3)))
    return out


def perturb_body_pose(rng: np.random.Generator, theta_local: np.ndarray, gain: np.ndarray,
                      bp: BodyPoseErrorParams, dt_s: float) -> np.ndarray:
    """Body-pose front-end output for one person.

    Args:
        theta_local: (F, 23, 3) true local rotations of joints 1..23.
        gain: (F,) error scale (visibility, view).
    Returns:
        (F, 23, 3) estimated local rotations.
    """
    F = len(theta_local)
    q = rotvec_to_quat(theta_local)
    # Pull towards the person's mean pose (per joint): networks under-shoot extremes.
    q_mean = np.broadcast_to(quat_mean(q), q.shape)
    rel = quat_to_rotvec(quat_mul(quat_conj(q_mean), q)) * (1.0 - bp.mean_pose_shrink_frac)
    shrunk = quat_mul(q_mean, rotvec_to_quat(rel))
    w = np.ones(23)
    w[[j - 1 for j in _DISTAL_ROT]] = bp.extremity_gain
    sig = np.deg2rad(bp.ar_sigma_deg) * w[None, :, None] * gain[:, None, None]
    delta = sig * ar1(rng, F, (23, 3), dt_s, bp.corr_time_s)
    delta += np.deg2rad(bp.white_sigma_deg) * rng.standard_normal((F, 23, 3))
    for s, e, limb, win in _limb_windows(rng, F, dt_s, bp.gross_rate_per_min,
                                         bp.gross_duration_min_s, bp.gross_duration_max_s):
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        delta[s:e, _LIMBS[limb][0] - 1] += np.deg2rad(bp.gross_deg) * win[:, None] * axis
    return quat_to_rotvec(quat_mul(shrunk, rotvec_to_quat(delta)))


# --- LiDAR ------------------------------------------------------------------------------

@dataclass(frozen=True)
class LidarTruth:
    """What the LiDAR front-end sees, dense over (person, LiDAR frame).

    Attributes:
        joints_w: (P, F, 24, 3) true SMPL-24 joints, metres.
        theta_w: (P, F, 24, 3) true SMPL pose (joint 0 global orientation in the world).
        trans_w: (P, F, 3) true SMPL translation in the world, metres.
        num_points: (P, F) returns on the person.
        occluded_frac: (P, F) share of the person's rays blocked by something closer.
        range_m: (P, F) horizontal distance of the pelvis from the LiDAR.
        clutter_points: (K, F) returns on each clutter object.
        clutter_xy_m: (K, 2) clutter positions.
    """

    joints_w: np.ndarray
    theta_w: np.ndarray
    trans_w: np.ndarray
    num_points: np.ndarray
    occluded_frac: np.ndarray
    range_m: np.ndarray
    clutter_points: np.ndarray
    clutter_xy_m: np.ndarray


@dataclass(frozen=True)
class LidarFrontendResult:
    """LiDAR front-end output.

    Attributes:
        people: the tracks.
        track_person: (P_l,) true person of each track, -1 for a false track.
        person_track: (P, F) track id of each person in each frame, -1 if untracked.
        clutter_track: (K, F) id of the false track on each clutter object, -1 if none.
    """

    people: LidarPeople
    track_person: np.ndarray
    person_track: np.ndarray
    clutter_track: np.ndarray


def smooth_gain(gain: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """Forward-backward first-order smoothing of an error gain along axis 0: a front-end's
    reliability follows its input over ``tau_s``, it does not flicker frame to frame."""
    if len(gain) < 2:
        return gain
    a = 1.0 - np.exp(-dt_s / tau_s)
    fwd = lfilter([a], [1.0, a - 1.0], gain, zi=[(1.0 - a) * gain[0]])[0]
    back = lfilter([a], [1.0, a - 1.0], fwd[::-1], zi=[(1.0 - a) * fwd[-1]])[0]
    return back[::-1]


def _lidar_gain(kp: LidarKeypointParams, n_points: np.ndarray, occ: np.ndarray,
                range_m: np.ndarray, dt_s: float) -> np.ndarray:
    pts = np.sqrt(kp.ref_points / np.maximum(n_points, 1.0))
    g = (np.clip(pts, 1.0, kp.max_points_gain) * (1.0 + kp.range_gain_per_m * range_m)
         * (1.0 + kp.occlusion_gain * occ))
    return smooth_gain(g, dt_s, kp.corr_time_s)


def lidar_keypoints(rng: np.random.Generator, kp: LidarKeypointParams, joints_w: np.ndarray,
                    theta_w: np.ndarray, gain: np.ndarray, dt_s: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """LiveHPS-like keypoints of one person.

    Args:
        joints_w: (F, 24, 3) true joints; theta_w: (F, 24, 3) true pose; gain: (F,).
    Returns:
        keypoints (F, 24, 3) metres, confidence (F, 24).
    """
    F = len(joints_w)
    R_root = Rotation.from_rotvec(theta_w[:, 0]).as_matrix()
    root = joints_w[:, 0]
    rel = np.einsum("fba,fjb->fja", R_root, joints_w - root[:, None])  # body frame
    w = np.ones(24)
    w[_EXTREMITY_3D] = kp.extremity_gain
    w[0] = 0.0
    err = -kp.mean_pose_shrink_frac * (rel - rel.mean(0))
    g = gain[:, None, None] * w[None, :, None]
    err += kp.ar_sigma_m * g * ar1(rng, F, (24, 3), dt_s, kp.corr_time_s)
    err += kp.white_sigma_m * g * rng.standard_normal((F, 24, 3))
    conf = np.clip(1.0 / np.maximum(gain[:, None] * np.maximum(w, 1.0)[None], 1e-6), 0.05, 1.0)
    for s, e, limb, win in _limb_windows(rng, F, dt_s, kp.gross_rate_per_min,
                                         kp.gross_duration_min_s, kp.gross_duration_max_s):
        d = rng.standard_normal(3)
        d *= kp.gross_offset_m * rng.uniform(0.7, 1.3) / np.linalg.norm(d)
        joints = _LIMBS[limb][1]
        for rank, j in enumerate(joints):  # distal joints move most
            err[s:e, j] += win[:, None] * d * (rank + 1) / len(joints)
        if rng.random() < 0.5:  # half of the failures show in the confidence
            conf[s:e, joints] *= 0.5
    root_err = kp.root_ar_sigma_m * gain[:, None] * ar1(rng, F, (3,), dt_s, kp.root_corr_time_s)
    est = root[:, None] + root_err[:, None] + np.einsum("fab,fjb->fja", R_root, rel + err)
    return est, conf


def lidar_frontend(fp: FrontendParams, truth: LidarTruth, times_s: np.ndarray, seed: int
                   ) -> LidarFrontendResult:
    """Tracks, keypoints and body poses of the LiDAR front-end stand-in."""
    return lidar_track_set(fp, truth, times_s, seed).assemble()


def lidar_track_set(fp: FrontendParams, truth: LidarTruth, times_s: np.ndarray, seed: int
                    ) -> LidarTrackSet:
    """The LiDAR stand-in's tracks, to be laid out over any frame window."""
    P, F = truth.num_points.shape
    dt = float(np.median(np.diff(times_s))) if F > 1 else 0.1
    det = fp.lidar_detection
    present = truth.num_points >= det.min_points
    kp_all = np.empty((P, F, 24, 3))
    conf_all = np.empty((P, F, 24))
    bp_all = np.empty((P, F, 23, 3))
    for p in range(P):
        gain = _lidar_gain(fp.lidar_keypoints, truth.num_points[p], truth.occluded_frac[p],
                           truth.range_m[p], dt)
        if fp.perfect:
            kp_all[p], conf_all[p] = truth.joints_w[p], 1.0
            bp_all[p] = truth.theta_w[p, :, 1:]
            continue
        kp_all[p], conf_all[p] = lidar_keypoints(rng_stream(seed, "lidar_kp", p),
                                                 fp.lidar_keypoints, truth.joints_w[p],
                                                 truth.theta_w[p], gain, dt)
        bp_all[p] = perturb_body_pose(rng_stream(seed, "lidar_bp", p), truth.theta_w[p, :, 1:],
                                      np.sqrt(gain), fp.lidar_body_pose, dt)
    rng = rng_stream(seed, "lidar_tracks")
    tracks = segment_tracks(present, dt, det.max_gap_s,
                            0.0 if fp.perfect else det.id_switch_rate_per_min, rng)
    entries = [(int(seg[0]), p, seg, False) for p, seg in tracks]
    K = truth.clutter_points.shape[0]
    if K and not fp.perfect:
        n_false = rng.poisson(det.false_tracks_per_min * F * dt / 60.0)
        claimed = np.zeros((K, F), bool)  # one false track per object at a time
        for _ in range(n_false):
            k = int(rng.integers(K))
            s = int(rng.integers(F))
            e = min(F, s + max(1, int(rng.uniform(det.false_track_duration_min_s,
                                                  det.false_track_duration_max_s) / dt)))
            frames = s + np.flatnonzero((truth.clutter_points[k, s:e] > 0) & ~claimed[k, s:e])
            if len(frames):
                claimed[k, frames] = True
                entries.append((int(frames[0]), k, frames, True))
    entries.sort(key=lambda x: (x[0], x[3], x[1]))
    return LidarTrackSet(fp, truth, np.asarray(times_s, float), seed, dt, kp_all, conf_all,
                         bp_all, tuple(entries))


@dataclass(frozen=True, eq=False)
class LidarTrackSet:
    """Every LiDAR stand-in track of a session, before it is laid out as dense (track,
    frame) arrays: per-person outputs over all frames plus the track list (entries of
    (first frame, person or clutter object, frames, is_false), in track id order)."""

    fp: FrontendParams
    truth: LidarTruth
    times_s: np.ndarray
    seed: int
    dt: float
    kp_all: np.ndarray
    conf_all: np.ndarray
    bp_all: np.ndarray
    entries: tuple

    def assemble(self, f0: int = 0, f1: int | None = None) -> LidarFrontendResult:
        """Dense output over frames f0..f1-1 holding only the tracks seen there (with
        their global ids). The whole range gives track ids 0..M-1."""
        truth, seed, fp, dt = self.truth, self.seed, self.fp, self.dt
        P, F_all = truth.num_points.shape
        f1 = F_all if f1 is None else f1
        F = f1 - f0
        K = truth.clutter_points.shape[0]
        rows = [(tid, e) for tid, e in enumerate(self.entries)
                if np.any((e[2] >= f0) & (e[2] < f1))]
        M = len(rows)
        kp = np.full((M, F, 24, 3), np.nan)
        conf = np.zeros((M, F, 24))
        bp = np.full((M, F, 23, 3), np.nan)
        npts = np.zeros((M, F), np.int64)
        track_person = np.full(M, -1, np.int64)
        person_track = np.full((P, F), -1, np.int64)
        clutter_track = np.full((K, F), -1, np.int64)
        for r, (tid, (_, who, frames, false)) in enumerate(rows):
            inside = (frames >= f0) & (frames < f1)
            fw, loc = frames[inside], frames[inside] - f0
            if false:
                k_pts, k_conf, k_bp = _false_lidar_track(rng_stream(seed, "lidar_false", tid),
                                                         fp, truth, who, frames, dt)
                kp[r, loc], conf[r, loc], bp[r, loc] = (k_pts[inside], k_conf[inside],
                                                        k_bp[inside])
                npts[r, loc] = truth.clutter_points[who, fw]
                clutter_track[who, loc] = tid
            else:
                kp[r, loc], conf[r, loc] = self.kp_all[who, fw], self.conf_all[who, fw]
                bp[r, loc] = self.bp_all[who, fw]
                npts[r, loc] = truth.num_points[who, fw]
                track_person[r] = who
                person_track[who, loc] = tid
        people = LidarPeople(self.times_s[f0:f1].copy(),
                             np.array([tid for tid, _ in rows], dtype=np.int64), kp, conf,
                             bp, npts)
        return LidarFrontendResult(people, track_person, person_track, clutter_track)


def _false_lidar_track(rng, fp: FrontendParams, truth: LidarTruth, k: int, frames: np.ndarray,
                       dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A person-like track on clutter object ``k``: someone's pose, shifted in time."""
    P, F = truth.num_points.shape
    q = int(rng.integers(P))
    src = (frames + int(rng.integers(F))) % F
    J = truth.joints_w[q, src]
    yaw = rng.uniform(-np.pi, np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    rel = (J - J[:, :1]) @ Rz.T
    root = np.concatenate([np.broadcast_to(truth.clutter_xy_m[k], (len(frames), 2)),
                           J[:, :1, 2]], axis=1)
    kp = root[:, None] + rel
    kp += fp.lidar_keypoints.ar_sigma_m * 2.0 * ar1(rng, len(frames), (24, 3), dt,
                                                    fp.lidar_keypoints.corr_time_s)
    bp = perturb_body_pose(rng, truth.theta_w[q, src, 1:], np.full(len(frames), 2.0),
                           fp.lidar_body_pose, dt)
    return kp, np.full((len(frames), 24), 0.3), bp


# --- cameras ----------------------------------------------------------------------------

@dataclass(frozen=True)
class CameraTruth:
    """What a camera front-end sees, dense over (person, camera frame).

    Attributes:
        view: projections and visibility.
        theta_local: (P, F, 23, 3) true local rotations of joints 1..23.
        coco_rel_c: (P, F, 17, 3) keypoints relative to the pelvis, in camera axes (used to
            draw false tracks that look like people).
    """

    view: ViewGeometry
    theta_local: np.ndarray
    coco_rel_c: np.ndarray


def keypoints_2d(rng: np.random.Generator, kp: Keypoint2dParams, uv: np.ndarray,
                 in_image: np.ndarray, occluded: np.ndarray, self_occluded: np.ndarray,
                 height_px: np.ndarray, side_view: np.ndarray, dt_s: float,
                 perfect: bool = False) -> np.ndarray:
    """RTMPose-like keypoints of one person in one camera.

    Args:
        uv: (F, 17, 2) true pixels; in_image, occluded, self_occluded: (F, 17) bool;
        height_px, side_view: (F,).
    Returns:
        (F, 17, 3) (x, y, confidence); x, y NaN and confidence 0 where missed.
    """
    F = len(uv)
    out = np.full((F, 17, 3), np.nan)
    out[..., 2] = 0.0
    if perfect:
        vis = in_image & ~occluded
        out[vis, :2], out[vis, 2] = uv[vis], 1.0
        return out
    sref = kp.ar_sigma_px * np.sqrt(np.maximum(height_px, 1.0) / kp.ref_height_px)  # (F,)
    g = 1.0 + (kp.self_occlusion_gain - 1.0) * self_occluded + (kp.occluded_gain - 1.0) * occluded
    err = sref[:, None, None] * g[..., None] * ar1(rng, F, (17, 2), dt_s, kp.corr_time_s)
    err += kp.white_sigma_px * rng.standard_normal((F, 17, 2))
    r = np.linalg.norm(err, axis=-1) / (3.0 * sref[:, None])
    outlier = rng.random((F, 17)) < kp.outlier_prob
    ang = rng.uniform(0, 2 * np.pi, (F, 17))
    mag = kp.outlier_offset_frac * np.maximum(height_px, 20.0)[:, None] * rng.uniform(0.5, 1.5,
                                                                                      (F, 17))
    err[outlier] += (mag[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1))[outlier]
    confident = outlier & (rng.random((F, 17)) < kp.outlier_confident_prob)
    r = np.where(outlier & ~confident, np.linalg.norm(err, axis=-1) / (3.0 * sref[:, None]), r)
    conf = (1.0 - 0.6 * np.tanh(r) - 0.25 * self_occluded - 0.3 * occluded
            + kp.confidence_noise_sigma * rng.standard_normal((F, 17)))
    est = uv + err
    # Left/right flips, more likely when the camera sees the person's side. Confidence stays
    # that of the unflipped detection: flips are confident mistakes.
    rate = kp.flip_rate_per_min / 60.0 * (1.0 + 2.0 * side_view)
    for s, e in event_windows(rng, F, dt_s, rate, kp.flip_duration_min_s,
                              kp.flip_duration_max_s):
        est[s:e] = est[s:e][:, _COCO_FLIP]
        conf[s:e] = conf[s:e][:, _COCO_FLIP]
    miss = ~in_image | (occluded & (rng.random((F, 17)) < kp.occluded_miss_prob))
    miss |= rng.random((F, 17)) < kp.random_miss_prob
    keep = ~miss
    out[keep, :2] = est[keep]
    out[keep, 2] = np.clip(conf[keep], 0.02, 1.0)
    return out


def camera_body_pose_gain(bp: BodyPoseErrorParams, elevation_deg: np.ndarray,
                          visible_frac: np.ndarray, dt_s: float) -> np.ndarray:
    """(F,) error scale of a video body-pose estimate: larger from unusual (steep) views
    and when part of the body is hidden or out of the image."""
    g = (1.0 + bp.view_gain_per_deg * np.maximum(elevation_deg - bp.unusual_elevation_deg, 0.0)
         ) * (1.0 + bp.truncation_gain * (1.0 - visible_frac))
    return smooth_gain(g, dt_s, bp.corr_time_s)


def camera_frontend(fp: FrontendParams, cam: SimCamera, truth: CameraTruth, seed: int
                    ) -> tuple[CameraPeople, np.ndarray]:
    """Tracks, 2D keypoints and body poses of one camera's front-end stand-in.

    Returns:
        people, track_person (M,) true person per track (-1 false).
    """
    return camera_track_set(fp, cam, truth, seed).assemble()


def camera_track_set(fp: FrontendParams, cam: SimCamera, truth: CameraTruth, seed: int
                     ) -> CameraTrackSet:
    """One camera stand-in's tracks, to be laid out over any frame window."""
    v = truth.view
    P, F = v.height_px.shape
    dt = 1.0 / cam.rate_hz
    cd = fp.camera_detection
    vis = v.visible
    n_vis = vis.sum(-1)
    front = v.depth_m > 0
    depth = np.where(front.any(-1), np.where(front, v.depth_m, 0.0).sum(-1)
                     / np.maximum(front.sum(-1), 1), np.inf)  # mean depth of the keypoints
    detectable = (v.height_px >= cd.min_height_px) & (n_vis >= cd.min_visible_keypoints) & (
        depth <= cd.max_depth_m)
    present = detectable.copy()
    rng = rng_stream(seed, "cam_tracks", cam.camera_id)
    if not fp.perfect:
        present &= ~_miss_runs(rng, detectable, 1.0 - n_vis / 17.0, cd.miss_prob,
                               cd.miss_mean_duration_s, dt)
    kp_all = np.full((P, F, 17, 3), np.nan)
    bp_all = np.full((P, F, 23, 3), np.nan)
    for p in range(P):
        if not detectable[p].any():
            continue
        r2 = rng_stream(seed, "cam_kp", cam.camera_id, p)
        kp_all[p] = keypoints_2d(r2, fp.keypoints_2d, v.uv_px[p], v.in_image[p],
                                 v.occluded[p], v.self_occluded[p], v.height_px[p],
                                 v.side_view[p], dt, fp.perfect)
        if fp.perfect:
            bp_all[p] = truth.theta_local[p]
            continue
        gain = camera_body_pose_gain(fp.camera_body_pose, v.elevation_deg[p], n_vis[p] / 17.0,
                                     dt)
        bp_all[p] = perturb_body_pose(rng_stream(seed, "cam_bp", cam.camera_id, p),
                                      truth.theta_local[p], gain, fp.camera_body_pose, dt)
    tracks = segment_tracks(present, dt, cd.max_gap_s,
                            0.0 if fp.perfect else cd.id_switch_rate_per_min, rng)
    entries = [(int(seg[0]), p, seg, None) for p, seg in tracks]
    if not fp.perfect and P:
        for i in range(rng.poisson(cd.false_tracks_per_min * F * dt / 60.0)):
            ghost = _ghost(rng_stream(seed, "cam_false", cam.camera_id, i), fp, cam, truth, dt)
            if ghost is not None:
                entries.append((int(ghost[0][0]), -1, ghost[0], ghost))
    entries.sort(key=lambda x: (x[0], x[1] < 0, x[1]))
    return CameraTrackSet(cam.timestamps_s.copy(), kp_all, bp_all, tuple(entries))


@dataclass(frozen=True, eq=False)
class CameraTrackSet:
    """Every camera stand-in track of one camera before the dense (track, frame) layout:
    per-person outputs over all frames plus the track list (entries of (first frame,
    person or -1, frames, ghost data or None), in track id order)."""

    timestamps_s: np.ndarray
    kp_all: np.ndarray
    bp_all: np.ndarray
    entries: tuple

    def assemble(self, f0: int = 0, f1: int | None = None) -> tuple[CameraPeople, np.ndarray]:
        """(people over frames f0..f1-1 with the tracks seen there and their global ids,
        track_person of those tracks). The whole range gives track ids 0..M-1."""
        f1 = len(self.timestamps_s) if f1 is None else f1
        F = f1 - f0
        rows = [(tid, e) for tid, e in enumerate(self.entries)
                if np.any((e[2] >= f0) & (e[2] < f1))]
        M = len(rows)
        kp = np.full((M, F, 17, 3), np.nan)
        kp[..., 2] = 0.0
        bp = np.full((M, F, 23, 3), np.nan)
        track_person = np.full(M, -1, np.int64)
        for r, (_, (_, p, frames, ghost)) in enumerate(rows):
            inside = (frames >= f0) & (frames < f1)
            fw, loc = frames[inside], frames[inside] - f0
            if ghost is None:
                kp[r, loc], bp[r, loc] = self.kp_all[p, fw], self.bp_all[p, fw]
                track_person[r] = p
            else:
                kp[r, loc], bp[r, loc] = ghost[1][inside], ghost[2][inside]
        # A track must show at least one keypoint in each of its frames; drop empty frames.
        empty = ~np.any(kp[..., 2] > 0, axis=-1)
        bp[empty] = np.nan
        people = CameraPeople(self.timestamps_s[f0:f1].copy(),
                              np.array([tid for tid, _ in rows], dtype=np.int64), kp, "coco17",
                              bp)
        return people, track_person


def _miss_runs(rng: np.random.Generator, detectable: np.ndarray, hidden_frac: np.ndarray,
               start_prob: float, mean_s: float, dt_s: float) -> np.ndarray:
    """(P, F) bool runs of missed detections (a two-state Markov chain per person)."""
    P, F = detectable.shape
    stay = np.exp(-dt_s / max(mean_s, 1e-6))
    u = rng.random((P, F))
    miss = np.zeros((P, F), bool)
    state = np.zeros(P, bool)
    for f in range(F):
        start = u[:, f] < start_prob * (1.0 + 2.0 * hidden_frac[:, f])
        state = np.where(state, u[:, f] < stay, start) & detectable[:, f]
        miss[:, f] = state
    return miss


def _ghost(rng, fp: FrontendParams, cam: SimCamera, truth: CameraTruth, dt: float):
    """A false track (reflection, poster): a person-like figure glued to the image."""
    cd = fp.camera_detection
    P, F = truth.view.height_px.shape
    n = max(1, int(rng.uniform(cd.false_track_duration_min_s, cd.false_track_duration_max_s) / dt))
    s = int(rng.integers(max(F - n, 1)))
    frames = np.arange(s, min(F, s + n))
    q = int(rng.integers(P))
    src = (frames + int(rng.integers(F))) % F
    rel = truth.coco_rel_c[q, src]  # (n, 17, 3)
    if not np.all(np.isfinite(rel)):
        return None
    intr = cam.intrinsics
    depth = rng.uniform(4.0, 12.0)
    u0, v0 = rng.uniform(0.15, 0.85) * intr.width_px, rng.uniform(0.4, 0.7) * intr.height_px
    centre = np.array([(u0 - intr.cx) / intr.fx * depth, (v0 - intr.cy) / intr.fy * depth, depth])
    uv = project_points(rel + centre, intr)
    inimg = (uv[..., 0] >= 0) & (uv[..., 0] < intr.width_px) & (uv[..., 1] >= 0) & (
        uv[..., 1] < intr.height_px)
    h = np.nanmax(uv[..., 1], -1) - np.nanmin(uv[..., 1], -1)
    none = np.zeros_like(inimg)
    kp = keypoints_2d(rng, fp.keypoints_2d, uv, inimg, none, none, h, np.full(len(frames), 0.5),
                      dt)
    kp[..., 2] *= 0.7
    ok = np.any(kp[..., 2] > 0, axis=-1)
    if not ok.any():
        return None
    bp = perturb_body_pose(rng, truth.theta_local[q, src], np.full(len(frames), 1.5),
                           fp.camera_body_pose, dt)
    return frames[ok], kp[ok], bp[ok]
