"""Per-joint uncertainty of an offline solution.

The full joint covariance over cameras and people is too expensive to factor for long
sessions, so each person's marginals are computed *conditional on the solved camera
poses*: the person's own factors (LiDAR priors and bone vectors, smoothness, bones) plus
each camera keypoint as a ``TriangulationFactorCal3_S2`` against the fixed camera (the
landmark's offset from its main joint taken from the solution, its residual sigma folded
into the pixel sigma). This slightly under-states the uncertainty of people seen only
through poorly determined cameras; cameras flagged unobservable are left out.
"""

from __future__ import annotations

import gtsam
import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams
from freecap_graph.factors.problem import GraphProblem, bone_lengths_m
from freecap_graph.offline.solve import GraphSolution, initial_joints


def joint_sigmas_m(problem: GraphProblem, sol: GraphSolution, params: GraphParams = GraphParams()
                   ) -> dict[int, np.ndarray]:
    """LiDAR track id -> (K, 24) per-joint sigma in metres, sqrt(trace(cov) / 3); NaN where
    the joint is not estimated."""
    out: dict[int, np.ndarray] = {}
    p_states, _ = initial_joints(problem)
    lengths = bone_lengths_m(problem)
    range_m = np.linalg.norm(np.nan_to_num(problem.lidar_kp[..., :2]), axis=-1)
    rp = params.reprojection
    for p, tid in enumerate(problem.track_ids):
        k_idx = p_states[p]
        sig_out = np.full((problem.num_states, 24), np.nan)
        if k_idx.size == 0:
            out[int(tid)] = sig_out
            continue
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        noise = F.NoiseCache(rp.huber_k)
        X = sol.joints.joints_w[p]
        for k in k_idx:
            for j in range(24):
                v.insert(keys.joint_key(p, j, int(k)), X[k, j])
        sig = F.lidar_sigma_m(problem.lidar_conf[p, k_idx], range_m[p, k_idx],
                              problem.num_points[p, k_idx][:, None], params)
        F.add_lidar_priors(g, p, k_idx, problem.lidar_kp[p, k_idx], sig, noise)
        F.add_lidar_bone_vectors(g, p, k_idx, problem.lidar_kp[p, k_idx], sig, SMPL24.bones, params, noise)
        F.add_joint_smoothness(g, p, k_idx, problem.timestamps_s, params)
        if params.bones.enabled:
            F.add_bone_lengths(g, p, k_idx, lengths[p], SMPL24.bones, params.bones.sigma_m, noise)
        for c, cam in enumerate(problem.cameras):
            cal = gtsam.Cal3_S2(cam.K[0, 0], cam.K[1, 1], cam.K[0, 1], cam.K[0, 2], cam.K[1, 2])
            for k in k_idx:
                if not sol.cameras[c].valid[k]:
                    continue
                kp = cam.kp_px[p, k]
                ok = (kp[:, 2] >= rp.min_conf) & np.isfinite(kp[:, 0])
                if not ok.any():
                    continue
                T = sol.cameras[c].wTc[k]
                L = cam.weights @ X[k]
                depth = (L - T[:3, 3]) @ T[:3, 2]
                d = np.linalg.norm(L - X[k, cam.smpl_idx], axis=-1)
                s = F.reprojection_sigma_px(kp[:, 2], np.hypot(cam.offset_m, d), depth, cam.K[0, 0], params)
                camera = gtsam.PinholeCameraCal3_S2(gtsam.Pose3(T), cal)
                for m in np.flatnonzero(ok & (depth > MIN_DEPTH_M)):
                    g.add(gtsam.TriangulationFactorCal3_S2(
                        camera, kp[m, :2], gtsam.noiseModel.Isotropic.Sigma(2, float(s[m])),
                        keys.joint_key(p, int(cam.smpl_idx[m]), int(k))))
        try:
            marg = gtsam.Marginals(g, v)
        except RuntimeError:
            out[int(tid)] = sig_out
            continue
        for k in k_idx:
            for j in range(24):
                cov = marg.marginalCovariance(keys.joint_key(p, j, int(k)))
                sig_out[k, j] = float(np.sqrt(np.trace(cov) / 3.0))
        out[int(tid)] = sig_out
    return out
