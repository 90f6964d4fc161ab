"""Evaluate estimates of a session against its ground truth (pure numpy).

Joint errors are computed per LiDAR track against the person it belongs to
(``GroundTruth.lidar_track_person``, or a pairing from ``evaluation.pairing`` when the
track ids are not the session's), over the frames where both are finite; false tracks
(person -1) are left out and counted. Camera poses are compared at the camera's frames in
the LiDAR world frame with no alignment (the LiDAR fixes the frame), over valid frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.types import CameraTrajectory, GroundTruth, JointEstimates
from freecap_graph.evaluation.pairing import (
    DEFAULT_MAX_PAIR_DIST_M,
    PairingMethod,
    TrackPairing,
    pair_tracks,
)
from freecap_graph.evaluation.trajectory import ate, rotation_angle_deg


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


def evaluate_joints(est: JointEstimates, gt: GroundTruth, dt_s: float,
                    track_person: dict[int, int] | None = None,
                    person_mask: np.ndarray | None = None) -> JointReport:
    """Joint errors of ``est`` (frames index-aligned with ``gt.joints_w``).

    ``track_person`` (track id -> person id, -1 false) replaces the index-aligned
    ``gt.lidar_track_person``, e.g. with ``TrackPairing.track_person()``.
    ``person_mask`` ((P,) bool over ``gt.person_ids``, e.g. a coverage group of
    ``evaluation.coverage``) scores only the tracks of those people: the others' tracks are
    skipped (neither evaluated nor counted as false, nor in ``coverage``).
    """
    pid_index = {int(p): i for i, p in enumerate(gt.person_ids)}
    ps, pst, acc = [], [], []
    per_track = {}
    n_eval, n_gt, false_tracks = 0, 0, 0
    if track_person is None:
        track_person = {int(t): int(gt.lidar_track_person[i])
                        for i, t in enumerate(est.track_ids)} \
            if len(gt.lidar_track_person) == len(est.track_ids) else {}
    K = min(est.joints_w.shape[1], gt.joints_w.shape[1])
    for p, tid in enumerate(est.track_ids):
        pid = track_person.get(int(tid), -1)
        if pid not in pid_index:
            false_tracks += 1
            continue
        if person_mask is not None and not person_mask[pid_index[pid]]:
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
    v = traj.valid[:n] & np.isfinite(traj.wTc[:n]).all((-1, -2)) \
        & np.isfinite(gt_wTc[:n]).all((-1, -2))
    if not v.any():
        return CameraReport(camera_id, float("nan"), float("nan"), float("nan"), 0.0)
    dt = np.linalg.norm(traj.wTc[:n][v, :3, 3] - gt_wTc[:n][v, :3, 3], axis=-1)
    R = np.swapaxes(gt_wTc[:n][v, :3, :3], -1, -2) @ traj.wTc[:n][v, :3, :3]
    dr = rotation_angle_deg(R)
    return CameraReport(camera_id, float(np.median(dt) * 100),
                        float(np.sqrt(np.mean(dt ** 2)) * 100),
                        float(np.median(dr)), float(v.mean()))


def evaluate_result(joints: JointEstimates, camera_trajectories: dict[str, CameraTrajectory],
                    gt: GroundTruth, lidar_rate_hz: float,
                    track_person: dict[int, int] | None = None) -> dict:
    """Every session-level metric as a JSON-ready dict (``track_person`` as in
    ``evaluate_joints``)."""
    from dataclasses import asdict

    jr = evaluate_joints(joints, gt, 1.0 / lidar_rate_hz, track_person)
    cams = {}
    for cid, traj in camera_trajectories.items():
        if cid in gt.camera_wTc:
            cams[cid] = asdict(evaluate_camera(traj, gt.camera_wTc[cid], cid))
    out = {"joints": asdict(jr), "cameras": cams}
    if cams:
        vals = [c for c in cams.values() if np.isfinite(c["trans_median_cm"])]
        nan = float("nan")
        out["cam_ate_cm"] = float(np.median([c["trans_median_cm"] for c in vals])) if vals else nan
        out["cam_rot_deg"] = float(np.median([c["rot_median_deg"] for c in vals])) if vals else nan
    return out


def camera_ate(traj: CameraTrajectory, gt_wTc: np.ndarray) -> dict:
    """evo-style ATE of one camera over its valid frames, with no alignment and rigid.

    A frame counts when the estimate is valid and finite and the ground truth is finite;
    the others are left out (and counted), so one invalid frame never makes it NaN.

    Args:
        traj: the estimate, frames index-aligned with ``gt_wTc``.
        gt_wTc: (Fc, 4, 4) true camera poses, metres.

    Returns:
        ``{"frames": n used, "frames_total": n compared, "none": row, "rigid": row}``; a row
        holds ``trans_rmse_cm``, ``trans_median_cm``, ``rot_median_deg``, or ``error``.
    """
    n = min(len(traj.wTc), len(gt_wTc))
    est, gt_n = traj.wTc[:n], np.asarray(gt_wTc[:n], np.float64)
    ok = traj.valid[:n] & np.isfinite(est).all((-1, -2)) & np.isfinite(gt_n).all((-1, -2))
    out: dict = {"frames": int(ok.sum()), "frames_total": int(n)}
    for align in ("none", "rigid"):
        if not ok.any():
            out[align] = {"error": "no valid frame"}
            continue
        try:
            errs = ate(est[ok], gt_n[ok], align=align).errors
        except ValueError as e:
            out[align] = {"error": str(e)}
            continue
        out[align] = {"trans_rmse_cm": errs.trans_rmse_m * 100,
                      "trans_median_cm": errs.trans_median_m * 100,
                      "rot_median_deg": errs.rot_median_deg}
    return out


def joints_on_frames(times_s: np.ndarray, joints_w: np.ndarray, frame_times_s: np.ndarray | None,
                     num_frames: int, tol_s: float) -> np.ndarray:
    """One track's joints placed on the ground truth's frames.

    Args:
        times_s: (K_r,) the track's frame times, seconds.
        joints_w: (K_r, J, 3) its joints.
        frame_times_s: (K,) the ground truth's frame times on the same clock, or None to
            align by index.
        num_frames: K, the ground truth's frame count.
        tol_s: a track frame further than this from every ground-truth frame is dropped.

    Returns:
        (K, J, 3), NaN where the track has no frame.
    """
    out = np.full((num_frames,) + joints_w.shape[1:], np.nan)
    if frame_times_s is None:
        n = min(num_frames, len(joints_w))
        out[:n] = joints_w[:n]
        return out
    if len(frame_times_s) == 0 or len(times_s) == 0:
        return out
    order = np.argsort(frame_times_s)
    ft = np.asarray(frame_times_s, np.float64)[order]
    k = np.clip(np.searchsorted(ft, times_s), 1, max(len(ft) - 1, 1))
    if len(ft) > 1:
        k = np.where(np.abs(ft[k - 1] - times_s) <= np.abs(ft[k] - times_s), k - 1, k)
    else:
        k = np.zeros(len(times_s), np.int64)
    hit = np.abs(ft[k] - times_s) <= tol_s
    out[order[k[hit]]] = joints_w[hit]
    return out


def evaluate_tracks(track_ids: np.ndarray, joints_w: np.ndarray,
                    camera_trajectories: dict[str, CameraTrajectory], gt: GroundTruth,
                    lidar_rate_hz: float, session_track_ids: np.ndarray | None,
                    pairing: PairingMethod = "auto",
                    max_pair_dist_m: float = DEFAULT_MAX_PAIR_DIST_M
                    ) -> tuple[dict, TrackPairing]:
    """Every metric of a result's tracks, paired with the truth by ``evaluation.pairing``.

    Args:
        track_ids: (T,) the result's track ids.
        joints_w: (T, K, 24, 3) their joints on the ground truth's K frames, metres.
        camera_trajectories: camera id -> estimate, frames aligned with the truth's.
        gt: the session's ground truth.
        lidar_rate_hz: for the acceleration error.
        session_track_ids: (P_l,) the session's LiDAR track ids (index-aligned with
            ``gt.lidar_track_person``), or None when it has none.
        pairing, max_pair_dist_m: as ``pair_tracks``'s ``method`` and ``max_dist_m``.

    Returns:
        The ``evaluate_result`` dict plus ``pairing`` and ``camera_ate`` (``camera_ate``
        per camera), and the pairing used.
    """
    track_ids = np.asarray(track_ids, np.int64)
    known = None
    if session_track_ids is not None and len(session_track_ids) == len(gt.lidar_track_person) \
            and set(track_ids.tolist()) <= set(np.asarray(session_track_ids).tolist()):
        known = {int(t): int(p) for t, p in zip(session_track_ids, gt.lidar_track_person)}
    pair = pair_tracks(track_ids, joints_w, gt.person_ids, gt.joints_w, known, pairing,
                       max_pair_dist_m)
    times = np.arange(joints_w.shape[1]) / lidar_rate_hz
    est = JointEstimates(times, track_ids, joints_w)
    out = evaluate_result(est, camera_trajectories, gt, lidar_rate_hz, pair.track_person())
    out["pairing"] = pair.as_dict()
    out["camera_ate"] = {cid: camera_ate(traj, gt.camera_wTc[cid])
                         for cid, traj in camera_trajectories.items() if cid in gt.camera_wTc}
    return out, pair
