"""Baselines the graph is measured against (benchmark methods (a) and (b)).

- ``lidar_frontend``: the LiDAR keypoints as they are.
- ``fuse_per_frame``: LiDAR keypoints plus the camera keypoints seen through the coarse
  PCM poses, fused frame by frame (robust Gauss-Newton on each joint: LiDAR prior +
  reprojections), with no temporal model and no camera refinement: what PCM poses alone
  buy without the graph.
"""

from __future__ import annotations

import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M, projection_jacobian
from freecap_graph.factors import builders as F
from freecap_graph.factors.params import GraphParams
from freecap_graph.factors.problem import GraphProblem


def fuse_per_frame(problem: GraphProblem, params: GraphParams = GraphParams(),
                   iterations: int = 3) -> np.ndarray:
    """(P, K, 24, 3) per-frame fused joints (NaN where the LiDAR has none)."""
    P, K = problem.num_people, problem.num_states
    out = np.full((P, K, 24, 3), np.nan)
    range_m = np.linalg.norm(np.nan_to_num(problem.lidar_kp[..., :2]), axis=-1)
    rp = params.reprojection
    for p in range(P):
        for k in range(K):
            z = problem.lidar_kp[p, k]
            have = np.isfinite(z[:, 0])
            if not have.any():
                continue
            sl = F.lidar_sigma_m(problem.lidar_conf[p, k], range_m[p, k],
                                 np.full(24, problem.num_points[p, k]), params)
            wl = np.where(have & np.isfinite(sl), 1.0 / np.where(np.isfinite(sl), sl, 1.0) ** 2, 0.0)
            x = np.nan_to_num(z).copy()
            for _ in range(iterations):
                H = np.eye(3)[None] * wl[:, None, None]
                g = np.zeros((24, 3))
                for cam in problem.cameras:
                    if not cam.init_valid[k]:
                        continue
                    kp = cam.kp_px[p, k]
                    j = cam.smpl_idx
                    ok = (kp[:, 2] >= rp.min_conf) & np.isfinite(kp[:, 0]) & have[j]
                    if not ok.any():
                        continue
                    # the keypoint sits at its joint plus the landmark offset of this frame
                    d = cam.weights @ np.nan_to_num(z) - np.nan_to_num(z)[j]
                    uvh, J, zc = projection_jacobian(cam.init_wTc[k], cam.K, x[j] + d)
                    s = F.reprojection_sigma_px(kp[:, 2], cam.offset_m, zc, cam.K[0, 0], params)
                    r = kp[:, :2] - uvh
                    e = np.linalg.norm(r, axis=-1) / s
                    w = np.where(e <= rp.huber_k, 1.0, rp.huber_k / np.maximum(e, 1e-9)) / s ** 2
                    w = np.where(ok & (zc > MIN_DEPTH_M), w, 0.0)
                    np.add.at(H, j, np.einsum("nai,naj->nij", J, J) * w[:, None, None])
                    np.add.at(g, j, np.einsum("nai,na->ni", J, r) * w[:, None])
                g += wl[:, None] * (np.nan_to_num(z) - x)
                ok = wl > 0
                x[ok] = x[ok] + np.linalg.solve(H[ok], g[ok][..., None])[..., 0]
            out[p, k] = np.where(have[:, None], x, np.nan)
    return out
