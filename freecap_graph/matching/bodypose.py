"""Body-pose error of OptMatch: a mean-shape body posed by each sensor, compared in pixels.

A body pose (local rotations of SMPL joints 1..23) has no global orientation or position,
so to compare the LiDAR's and the camera's body pose *in the image* both are placed where
the LiDAR sees the person:

1. pose a mean-shape (beta = 0) body with each sensor's body pose and an identity root
   (:meth:`BodyPoseJoints.local_joints`);
2. take the root orientation from the LiDAR: the rotation that best aligns the LiDAR-posed
   body's root-relative joints with the LiDAR keypoints (weighted Kabsch,
   :func:`root_rotations`), and the position from the LiDAR pelvis keypoint;
3. project both placed skeletons with the candidate camera pose; the error is the mean
   pixel distance between corresponding joints (:func:`body_pose_error_px`).

The body model itself belongs to ``freecap_graph.body``; this module only calls
``model.forward(theta (T, 24, 3), beta, trans (T, 3)).joints``.
"""

from __future__ import annotations

import numpy as np

from freecap_graph.matching.pnp import project


class BodyPoseJoints:
    """Root-relative joints of a mean-shape body posed with given body poses.

    Args:
        model: a body model from ``freecap_graph.body.model.load_body_model``.
    """

    def __init__(self, model) -> None:
        self.model = model
        self.num_betas = int(getattr(model, "num_betas", 10))

    def local_joints(self, body_pose: np.ndarray) -> np.ndarray:
        """(N, 24, 3) root-relative joints (identity root orientation), model frame, metres.

        Args:
            body_pose: (N, 23, 3) local axis-angle; rows with a NaN give NaN joints.
        """
        body_pose = np.asarray(body_pose, dtype=np.float64).reshape(-1, 23, 3)
        n = len(body_pose)
        out = np.full((n, 24, 3), np.nan)
        good = np.isfinite(body_pose).all(axis=(1, 2))
        if not good.any():
            return out
        theta = np.zeros((int(good.sum()), 24, 3))
        theta[:, 1:] = body_pose[good]
        res = self.model.forward(theta, np.zeros(self.num_betas), np.zeros((len(theta), 3)),
                                 return_vertices=False)
        j = np.asarray(res.joints, dtype=np.float64)
        out[good] = j - j[:, :1]
        return out


def root_rotations(local: np.ndarray, keypoints_w: np.ndarray) -> np.ndarray:
    """Rotations taking root-relative model joints onto root-relative world keypoints.

    Args:
        local: (N, 24, 3) root-relative model joints.
        keypoints_w: (N, 24, 3) world keypoints (NaN where missing); joint 0 is the root.

    Returns:
        (N, 3, 3) rotations (NaN where fewer than 3 joints are usable).
    """
    rel = keypoints_w - keypoints_w[:, :1]
    w = (np.isfinite(rel).all(axis=-1) & np.isfinite(local).all(axis=-1)).astype(np.float64)
    w[:, 0] = 0.0
    a = np.where(w[..., None] > 0, local, 0.0)
    b = np.where(w[..., None] > 0, rel, 0.0)
    H = np.einsum("nj,nja,njb->nab", w, a, b)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nab,nbc->nac", U, Vt)))
    D = np.ones((len(H), 3))
    D[:, 2] = np.where(d == 0, 1.0, d)
    R = np.einsum("nba,nb,ncb->nac", Vt, D, U)  # V diag(D) U^T
    R[w.sum(axis=1) < 3] = np.nan
    return R


def body_pose_error_px(R_cw: np.ndarray, t_cw: np.ndarray, K: np.ndarray,
                       lidar_local: np.ndarray, camera_local: np.ndarray, R_root: np.ndarray,
                       pelvis_w: np.ndarray) -> np.ndarray:
    """Mean pixel distance of the two placed skeletons of each pair.

    Args:
        R_cw, t_cw: candidate camera pose (world to camera).
        K: (3, 3) intrinsics.
        lidar_local: (N, 24, 3) root-relative joints posed by the LiDAR body pose.
        camera_local: (N, 24, 3) the same posed by the camera body pose.
        R_root: (N, 3, 3) LiDAR root orientation. pelvis_w: (N, 3) LiDAR pelvis, world.

    Returns:
        (N,) error in pixels; 0 where a pose is missing (no evidence either way).
    """
    if len(lidar_local) == 0:
        return np.zeros(0)
    both = np.concatenate([lidar_local, camera_local], axis=0)            # (2N, 24, 3)
    Rr = np.concatenate([R_root, R_root], axis=0)
    pw = np.concatenate([pelvis_w, pelvis_w], axis=0)
    Xw = np.einsum("nab,njb->nja", Rr, both) + pw[:, None, :]
    uv, _ = project(R_cw, t_cw, K, Xw.reshape(-1, 3))
    uv = uv.reshape(2, len(lidar_local), 24, 2)
    d = np.linalg.norm(uv[0] - uv[1], axis=-1)                            # (N, 24)
    good = np.isfinite(d)
    cnt = good.sum(axis=1)
    s = np.where(good, d, 0.0).sum(axis=1)
    return np.where(cnt > 0, s / np.maximum(cnt, 1), 0.0)
