"""A small synthetic multi-person, multi-camera problem with exact ground truth, built
without the simulator: rigid skeletons translating at constant velocity (so smoothness
and bone factors are exactly satisfied) seen by cameras that move and rotate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from freecap_graph.core.skeleton import SMPL24, mapping_to_smpl
from freecap_graph.factors.problem import CameraObservations, GraphProblem


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """wTc (4,4) with OpenCV axes (z forward, y down) looking from eye to target, z-up world."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


def perturb(T: np.ndarray, rng, rot_rad: float, trans_m: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    out = T.copy()
    out[:3, :3] = Rotation.from_rotvec(rng.normal(scale=rot_rad, size=3)).as_matrix() @ T[:3, :3]
    out[:3, 3] += rng.normal(scale=trans_m, size=3)
    return out


@dataclass(frozen=True)
class SyntheticScene:
    problem: GraphProblem
    gt_joints: np.ndarray        # (P, K, 24, 3)
    gt_wTc: tuple[np.ndarray, ...]  # per camera (K, 4, 4)


def make_scene(seed=0, persons=2, frames=12, cameras=2, lidar_noise_m=0.0, px_noise=0.0,
               init_rot_rad=0.03, init_trans_m=0.3, rate_hz=10.0) -> SyntheticScene:
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / rate_hz
    rest = np.zeros((24, 3))
    for j, p in enumerate(SMPL24.parents):
        if p >= 0:
            rest[j] = rest[p] + rng.normal(scale=0.15, size=3) + np.array([0, 0, 0.05])
    gt = np.zeros((persons, frames, 24, 3))
    for p in range(persons):
        start = np.array([6.0 + 1.5 * p, -1.0 + 1.2 * p, 0.9])
        vel = rng.normal(scale=0.8, size=3) * np.array([1, 1, 0])
        body = rest + rng.normal(scale=0.02, size=(24, 3))
        gt[p] = start + body[None] + vel * t[:, None, None]
    src, smpl_idx = mapping_to_smpl("coco17")
    K = np.array([[1000.0, 0, 960], [0, 1000, 540], [0, 0, 1]])
    cams, gts = [], []
    centre = gt[:, 0, 0].mean(0)
    for c in range(cameras):
        ang = 2.0 * np.pi * c / max(cameras, 1) + 0.3
        wTc = np.stack([look_at(centre + np.array([6 * np.cos(ang + 0.05 * ti), 6 * np.sin(ang + 0.05 * ti), 1.5 + 0.1 * ti]),
                                centre + np.array([0.0, 0.0, 0.0])) for ti in t])
        kp = np.zeros((persons, frames, len(smpl_idx), 3))
        for p in range(persons):
            Xc = np.einsum("kij,kmj->kmi", np.transpose(wTc[:, :3, :3], (0, 2, 1)),
                           gt[p][:, smpl_idx] - wTc[:, None, :3, 3])
            uv = Xc[..., :2] / Xc[..., 2:] @ K[:2, :2].T + K[:2, 2]
            kp[p, ..., :2] = uv + rng.normal(scale=px_noise, size=uv.shape) if px_noise else uv
            kp[p, ..., 2] = 1.0
        init = np.stack([perturb(T, rng, init_rot_rad, init_trans_m) for T in wTc])
        onehot = np.zeros((len(smpl_idx), 24))
        onehot[np.arange(len(smpl_idx)), smpl_idx] = 1.0
        cams.append(CameraObservations(f"cam{c}", K, kp, smpl_idx, np.zeros(len(smpl_idx)), onehot, init,
                                       np.ones(frames, bool), np.ones(frames, bool), ()))
        gts.append(wTc)
    lidar = gt + (rng.normal(scale=lidar_noise_m, size=gt.shape) if lidar_noise_m else 0.0)
    prob = GraphProblem(t, np.arange(persons, dtype=np.int64) + 100, lidar,
                        np.ones((persons, frames, 24)), np.full((persons, frames), 300), tuple(cams))
    return SyntheticScene(prob, gt, tuple(gts))


def synthetic_params():
    """Noise parameters that match ``make_scene``'s noise model (white LiDAR noise, a few
    px of white 2D noise, constant-velocity motion), unlike the defaults, which are set for
    a learned front-end's time-correlated errors."""
    import dataclasses

    from freecap_graph.factors.params import GraphParams, JointSmoothness

    p = GraphParams()
    return dataclasses.replace(
        p, lidar=dataclasses.replace(p.lidar, sigma_m=0.05, bone_vector_sigma_m=0.0),
        reprojection=dataclasses.replace(p.reprojection, sigma_px=3.0),
        joint_smoothness=JointSmoothness(8.0, None))
