"""Evaluate estimates of a session against its ground truth (pure numpy).

Joint errors are computed per LiDAR track against the person it belongs to
(``GroundTruth.lidar_track_person``), over the frames where both are finite; false tracks
(person -1) are left out and counted. Camera poses are compared at the camera's frames in
the LiDAR world frame with no alignment (the LiDAR fixes the frame), over valid frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.types import CameraTrajectory, GroundTruth, JointEstimates
from freecap_graph.evaluation.trajectory import rotation_angle_deg


@dataclass(frozen=True)
class JointReport:
    """Attributes (all means over evaluated person-frames):
        mpjpe_ps_mm: root(pelvis)-centred joint error.
        mpjpe_pst_mm: world-frame joint error.
        accel_err_mps2: joint acceleration error from second differences / dt^2.
        frames_evaluated: person-frames with both estimate and ground truth.
        coverage: evaluated / ground-truth person-frames of tracked people.
        false_tracks: tracks with no ground-truth person.
        per_track_ps_mm: track id -> its PS error.
    """

    mpjpe_ps_mm: float
    mpjpe_pst_mm: float
    accel_err_mps2: float
    frames_evaluated: int
    coverage: float
    false_tracks: int
    per_track_ps_mm: dict


def evaluate_joints(est: JointEstimates, gt: GroundTruth, dt_s: float) -> JointReport:
    pid_index = {int(p): i for i, p in enumerate(gt.person_ids)}
    ps, pst, acc = [], [], []
    per_track = {}
    n_eval, n_gt, false_tracks = 0, 0, 0
    track_person = {int(t): int(gt.lidar_track_person[i]) for i, t in enumerate(est.track_ids)} \
        if len(gt.lidar_track_person) == len(est.track_ids) else {}
    K = min(est.joints_w.shape[1], gt.joints_w.shape[1])
    for p, tid in enumerate(est.track_ids):
        pid = track_person.get(int(tid), -1)
        if pid not in pid_index:
            false_tracks += 1
            continue
        e = est.joints_w[p, :K]
        g = gt.joints_w[pid_index[pid], :K]
        ok = np.isfinite(e).all((-1, -2)) & np.isfinite(g).all((-1, -2))
        n_gt += int(np.isfinite(g).all((-1, -2)).sum())
        if not ok.any():
            continue
        n_eval += int(ok.sum())
        d_pst = np.linalg.norm(e[ok] - g[ok], axis=-1)
        d_ps = np.linalg.norm((e[ok] - e[ok][:, :1]) - (g[ok] - g[ok][:, :1]), axis=-1)
        ps.append(d_ps.mean(-1))
        pst.append(d_pst.mean(-1))
        per_track[int(tid)] = float(d_ps.mean() * 1e3)
        # acceleration over runs of three consecutive evaluated frames
        trip = ok[:-2] & ok[1:-1] & ok[2:]
        if trip.any():
            ae = (e[2:] - 2 * e[1:-1] + e[:-2]) - (g[2:] - 2 * g[1:-1] + g[:-2])
            acc.append(np.linalg.norm(ae[trip], axis=-1).mean(-1) / dt_s ** 2)
    cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return JointReport(float(np.mean(cat(ps)) * 1e3) if ps else float("nan"),
                           float(np.mean(cat(pst)) * 1e3) if pst else float("nan"),
                           float(np.mean(cat(acc))) if acc else float("nan"),
                           n_eval, n_eval / max(n_gt, 1), false_tracks, per_track)


@dataclass(frozen=True)
class CameraReport:
    """Per camera: median/RMS translation error (cm), median rotation error (deg),
    fraction of frames with a valid estimate."""

    camera_id: str
    trans_median_cm: float
    trans_rmse_cm: float
    rot_median_deg: float
    valid_fraction: float


def evaluate_camera(traj: CameraTrajectory, gt_wTc: np.ndarray, camera_id: str) -> CameraReport:
    n = min(len(traj.wTc), len(gt_wTc))
    v = traj.valid[:n] & np.isfinite(traj.wTc[:n]).all((-1, -2)) & np.isfinite(gt_wTc[:n]).all((-1, -2))
    if not v.any():
        return CameraReport(camera_id, float("nan"), float("nan"), float("nan"), 0.0)
    dt = np.linalg.norm(traj.wTc[:n][v, :3, 3] - gt_wTc[:n][v, :3, 3], axis=-1)
    R = np.swapaxes(gt_wTc[:n][v, :3, :3], -1, -2) @ traj.wTc[:n][v, :3, :3]
    dr = rotation_angle_deg(R)
    return CameraReport(camera_id, float(np.median(dt) * 100), float(np.sqrt(np.mean(dt ** 2)) * 100),
                        float(np.median(dr)), float(v.mean()))


def evaluate_result(joints: JointEstimates, camera_trajectories: dict[str, CameraTrajectory],
                    gt: GroundTruth, lidar_rate_hz: float) -> dict:
    """Every session-level metric as a JSON-ready dict."""
    from dataclasses import asdict

    jr = evaluate_joints(joints, gt, 1.0 / lidar_rate_hz)
    cams = {}
    for cid, traj in camera_trajectories.items():
        if cid in gt.camera_wTc:
            cams[cid] = asdict(evaluate_camera(traj, gt.camera_wTc[cid], cid))
    out = {"joints": asdict(jr), "cameras": cams}
    if cams:
        vals = [c for c in cams.values() if np.isfinite(c["trans_median_cm"])]
        out["cam_ate_cm"] = float(np.median([c["trans_median_cm"] for c in vals])) if vals else float("nan")
        out["cam_rot_deg"] = float(np.median([c["rot_median_deg"] for c in vals])) if vals else float("nan")
    return out
