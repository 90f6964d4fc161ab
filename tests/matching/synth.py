"""Small synthetic scenes for the PCM tests, built without the simulator.

People are a fixed 24-joint skeleton (SMPL-24 layout, metres) that swings its limbs with a
per-person phase and walks on the ground plane; a moving camera looks at the group. The
camera sees COCO-17 keypoints: the 12 with an SMPL joint are the projected joints, the face
points sit on the head. Body poses are smooth random sequences per person, seen by the
camera with a little noise, so pose similarity and geometry can be controlled separately.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from freecap_graph.core.skeleton import mapping_to_smpl
from freecap_graph.core.types import (
    CameraIntrinsics,
    CameraPeople,
    CameraStream,
    LidarPeople,
)

# Canonical skeleton: x = person's left, y = forward, z = up (metres).
TEMPLATE = np.array([
    [0.00, 0.00, 0.95], [0.09, 0.00, 0.88], [-0.09, 0.00, 0.88], [0.00, 0.00, 1.05],
    [0.10, 0.01, 0.50], [-0.10, 0.01, 0.50], [0.00, 0.00, 1.18], [0.10, -0.02, 0.08],
    [-0.10, -0.02, 0.08], [0.00, 0.00, 1.25], [0.11, 0.10, 0.02], [-0.11, 0.10, 0.02],
    [0.00, 0.00, 1.48], [0.07, 0.00, 1.42], [-0.07, 0.00, 1.42], [0.00, 0.03, 1.62],
    [0.18, 0.00, 1.42], [-0.18, 0.00, 1.42], [0.22, 0.00, 1.15], [-0.22, 0.00, 1.15],
    [0.24, 0.05, 0.90], [-0.24, 0.05, 0.90], [0.25, 0.07, 0.82], [-0.25, 0.07, 0.82],
])
# joints that swing forward/back (y) with the gait, and their sign (left/right alternate)
_SWING = {4: 1, 7: 1, 10: 1, 5: -1, 8: -1, 11: -1, 18: -1, 20: -1, 22: -1, 19: 1, 21: 1,
          23: 1}


def look_at_wTc(cam_pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world pose, OpenCV axes, looking from ``cam_pos`` at ``target``."""
    z = target - cam_pos
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = cam_pos
    return T


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class SynthScene:
    lidar: LidarPeople
    camera: CameraStream
    gt_pairs: set = field(default_factory=set)   # (lidar_id, camera_id)
    wTc: np.ndarray | None = None                 # (Fc, 4, 4) true camera poses
    joints_w: np.ndarray | None = None            # (P, F, 24, 3) true joints, LiDAR times


def body_joints(p_rng: np.random.Generator, t: np.ndarray, start_xy: np.ndarray,
                heading: float, speed: float, phase: float, amp: float) -> np.ndarray:
    """(T, 24, 3) joints of one walker at times t."""
    T = len(t)
    local = np.repeat(TEMPLATE[None], T, axis=0).copy()
    s = np.sin(2 * np.pi * 1.0 * t + phase)
    for j, sign in _SWING.items():
        local[:, j, 1] += sign * amp * s * (local[0, j, 2] < 0.9 and 1.0 or 0.6)
    R = rot_z(heading)
    d = np.array([np.cos(heading + np.pi / 2), np.sin(heading + np.pi / 2)])  # forward = +y
    xy = start_xy[None] + speed * t[:, None] * d[None]
    out = local @ R.T
    out[..., :2] += xy[:, None, :]
    return out


def make_scene(num_people: int = 4, duration_s: float = 3.0, seed: int = 0, *,
               noise_px: float = 0.0, lidar_noise_m: float = 0.0, bp_noise_rad: float = 0.02,
               camera_only: int = 0, lidar_only: int = 0, time_offset_s: float = 0.004,
               sync_body_pose: bool = False, spacing_m: float = 1.5,
               cam_distance_m: float = 8.0, clock_offset_s: float = 0.0,
               max_speed_mps: float = 0.4) -> SynthScene:
    """A scene with ``num_people`` seen by both sensors plus single-sensor people.

    Args:
        camera_only / lidar_only: extra people seen only by the camera / only by the LiDAR.
        sync_body_pose: every person has the same body-pose sequence (pose similarity is
            useless and keypoints must decide).
        clock_offset_s: the camera's stamps are its true (LiDAR-clock) times plus this.
        max_speed_mps: walking speeds are drawn from [0, max_speed_mps].
    """
    rng = np.random.default_rng(seed)
    n_all = num_people + camera_only + lidar_only
    t_l = np.arange(0.0, duration_s + 1e-9, 0.1)
    t_true_c = np.arange(0.0, duration_s - 0.05, 1 / 30) + time_offset_s
    t_c = t_true_c + clock_offset_s          # stamps on the camera's clock
    cols = int(np.ceil(np.sqrt(n_all)))
    starts = np.array([[spacing_m * (k % cols), spacing_m * (k // cols)] for k in range(n_all)])
    starts += rng.uniform(-0.2, 0.2, starts.shape)
    params = [(rng.uniform(0, 2 * np.pi), rng.uniform(0.0, max_speed_mps), rng.uniform(0, 2 * np.pi),
               rng.uniform(0.05, 0.25)) for _ in range(n_all)]
    J_l = np.stack([body_joints(rng, t_l, starts[k], *params[k]) for k in range(n_all)])
    J_c = np.stack([body_joints(rng, t_true_c, starts[k], *params[k]) for k in range(n_all)])

    # body poses: smooth random per person (or one shared sequence)
    def bp_seq(r, tt):
        w = r.uniform(0.5, 1.5, (23, 3))
        ph = r.uniform(0, 2 * np.pi, (23, 3))
        a = r.uniform(-0.5, 0.5, (23, 3))
        return a[None] + 0.3 * np.sin(2 * np.pi * w[None] * tt[:, None, None] * 0.5 + ph[None])

    bp_l, bp_c = [], []
    for k in range(n_all):
        seed_k = 12345 if sync_body_pose else seed * 1000 + k
        bp_l.append(bp_seq(np.random.default_rng(seed_k), t_l))
        bp_c.append(bp_seq(np.random.default_rng(seed_k), t_true_c))
    bp_l = np.stack(bp_l) + rng.normal(0, bp_noise_rad, (n_all, len(t_l), 23, 3))
    bp_c = np.stack(bp_c) + rng.normal(0, bp_noise_rad, (n_all, len(t_c), 23, 3))

    # camera: orbits slowly around the group centre at cam_distance_m, 1.6 m high
    centre = np.array([*starts.mean(axis=0), 1.0])
    ang0 = rng.uniform(0, 2 * np.pi)
    wTc = np.stack([look_at_wTc(centre + np.array([cam_distance_m * np.cos(ang0 + 0.05 * tt),
                                                   cam_distance_m * np.sin(ang0 + 0.05 * tt),
                                                   0.6]), centre) for tt in t_true_c])
    intr = CameraIntrinsics.from_fov(1280, 720, 70.0)
    K = intr.K
    src, smpl = mapping_to_smpl("coco17")

    lidar_people = list(range(num_people)) + list(range(num_people + camera_only, n_all))
    camera_people = list(range(num_people + camera_only))
    lid_ids = np.array([100 + k for k in lidar_people], np.int64)
    cam_order = rng.permutation(len(camera_people))
    cam_ids = np.array([10 + int(i) for i in cam_order], np.int64)

    kp_w = J_l[lidar_people] + rng.normal(0, lidar_noise_m, J_l[lidar_people].shape) \
        if lidar_noise_m else J_l[lidar_people].copy()
    lidar = LidarPeople(t_l, lid_ids, kp_w, np.ones(kp_w.shape[:3]), bp_l[lidar_people],
                        np.full(kp_w.shape[:2], 300, np.int64))

    kp2 = np.full((len(camera_people), len(t_c), 17, 3), np.nan)
    kp2[..., 2] = 0.0
    for m, k in enumerate(camera_people):
        Xw = J_c[k]                                                 # (Fc, 24, 3)
        R = wTc[:, :3, :3].transpose(0, 2, 1)
        tcw = -np.einsum("fij,fj->fi", R, wTc[:, :3, 3])
        Xc = np.einsum("fij,fnj->fni", R, Xw) + tcw[:, None]
        uv = (Xc[..., :2] / Xc[..., 2:3]) * K[0, 0] + K[:2, 2]
        uv = uv + rng.normal(0, noise_px, uv.shape) if noise_px else uv
        kp2[m, :, src, :2] = uv[:, smpl].transpose(1, 0, 2)
        kp2[m, :, src, 2] = 0.9
        for fk in range(5):  # face points near the head, not used by PCM
            kp2[m, :, fk, :2] = uv[:, 15] + np.array([3.0 * fk, -2.0 * fk])
            kp2[m, :, fk, 2] = 0.9
    people = CameraPeople(t_c, cam_ids, kp2, "coco17", bp_c[camera_people])
    camera = CameraStream("cam0", intr, people, 30.0)
    gt = {(100 + k, 10 + int(cam_order[m])) for m, k in enumerate(camera_people)
          if k < num_people}
    return SynthScene(lidar, camera, gt, wTc, J_l)
