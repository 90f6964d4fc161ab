"""Identity quality of a camera's 2D tracks against the truth.

Each track's frame is given to the true person whose projected joints' centre is nearest
to the centre of the track's seen keypoints, if within ``max_frac`` of that person's image
height. An identity switch is a change of that person between consecutive assigned frames
of one track; a track's purity is the share of its assigned frames that go to its most
frequent person.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M, project_per_frame
from freecap_graph.core.types import CameraPeople, CameraStream, GroundTruth


@dataclass(frozen=True)
class Identity2D:
    """Attributes:
        id_switches: switches summed over tracks.
        tracks: tracks with at least one assigned frame.
        min_purity: the lowest purity among them (1.0 with none).
        assigned_frac: share of track frames with a seen keypoint that went to a person.
    """

    id_switches: int
    tracks: int
    min_purity: float
    assigned_frac: float


def _interp_joints(t_src: np.ndarray, joints: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(P, F, J, 3) on ``t_src`` -> (P, len(t), J, 3) on ``t`` (linear; NaN outside)."""
    P, F, J, _ = joints.shape
    flat = joints.reshape(P, F, -1)
    out = np.full((P, len(t), flat.shape[-1]), np.nan)
    for p in range(P):
        ok = np.isfinite(flat[p, :, 0])
        if ok.sum() < 2:
            continue
        ts = t_src[ok]
        inside = (t >= ts[0]) & (t <= ts[-1])
        for d in range(flat.shape[-1]):
            out[p, inside, d] = np.interp(t[inside], ts, flat[p, ok, d])
    return out.reshape(P, len(t), J, 3)


def true_person_boxes(cam: CameraStream, gt: GroundTruth, lidar_times_s: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Per true person and camera frame: centre (P, Fc, 2) px and height (P, Fc) px of the
    projected joints (NaN where behind the camera or not present)."""
    t = gt.camera_times_s[cam.camera_id]
    wTc = gt.camera_wTc[cam.camera_id]
    J = _interp_joints(lidar_times_s, gt.joints_w, t)           # (P, Fc, 24, 3)
    u, v, z = project_per_frame(J, wTc, cam.intrinsics.K)
    with np.errstate(invalid="ignore"):
        ok = (z > MIN_DEPTH_M).all(-1)
    centre = np.stack([np.nanmean(u, -1), np.nanmean(v, -1)], -1)
    height = np.nanmax(v, -1) - np.nanmin(v, -1)
    centre[~ok] = np.nan
    height = np.where(ok, height, np.nan)
    return centre, height


def identity_2d(people: CameraPeople, centre_px: np.ndarray, height_px: np.ndarray,
                max_frac: float = 0.5) -> Identity2D:
    """Identity figures of ``people``'s tracks (frames aligned with ``centre_px``'s)."""
    kp = people.keypoints_px                                      # (M, F, K, 3)
    seen = (kp[..., 2] > 0) & np.isfinite(kp[..., 0])
    n_seen = seen.sum(-1)
    with np.errstate(invalid="ignore"):
        cen = np.stack([np.where(seen, kp[..., 0], 0).sum(-1), np.where(seen, kp[..., 1], 0)
                        .sum(-1)], -1) / np.maximum(n_seen, 1)[..., None]   # (M, F, 2)
    F = min(kp.shape[1], centre_px.shape[1])
    switches, tracks, purity, n_assigned, n_frames = 0, 0, [], 0, 0
    for m in range(kp.shape[0]):
        last, assigned = -1, []
        for f in range(F):
            if n_seen[m, f] == 0:
                continue
            n_frames += 1
            d = np.linalg.norm(centre_px[:, f] - cen[m, f], axis=-1)
            d = np.where(np.isfinite(d), d, np.inf)
            if not len(d) or not np.isfinite(d.min()):
                continue
            p = int(np.argmin(d))
            if d[p] > max_frac * height_px[p, f]:
                continue
            assigned.append(p)
            if last >= 0 and p != last:
                switches += 1
            last = p
        if assigned:
            tracks += 1
            n_assigned += len(assigned)
            purity.append(np.bincount(assigned).max() / len(assigned))
    return Identity2D(switches, tracks, float(min(purity)) if purity else 1.0,
                      n_assigned / n_frames if n_frames else 0.0)
