"""Posed meshes and COCO-17 keypoints of the simulated people, fast and exact.

``BodyModel.forward(..., return_vertices=True)`` skins with dense (V, J) weights and costs
about 29 ms per frame for the 13k-vertex ``anny24`` on this machine; the simulator poses
10 people at 300 LiDAR sweeps and 4 x 900 camera frames. This module uses the model's own
arrays and its documented LBS (``BodyOutput.joint_transforms[:, j] @ [[I, -J_j], [0, 1]]``
is the transform of joint j) with the weights as a sparse matrix, and gets COCO-17 without
skinning the mesh at all: the regressor is linear in the vertices, so

    coco_k = sum_j R_j (sum_v C_kv w_vj v_v) + (sum_v C_kv w_vj) (t_j - R_j J_j),

with the bracketed sums fixed per shape. Both are exact for plain LBS; a model with
pose-corrective blend shapes (``posedirs``) falls back to ``model.forward``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse


class Poser:
    """Vertices and COCO-17 keypoints of one body model, per shape.

    Args:
        model: a ``freecap_graph.body.model.BodyModel``.
    """

    def __init__(self, model) -> None:
        self.model = model
        self.exact_lbs = model.posedirs is None or not np.any(model.posedirs)
        self._W = scipy.sparse.csr_matrix(model.weights)
        self._coco_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def _transforms(self, theta: np.ndarray, beta: np.ndarray, trans: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Global joint rotations (T, J, 3, 3) and LBS offsets (T, J, 3)."""
        out = self.model.forward(theta, beta, trans, return_vertices=False)
        G = out.joint_transforms
        R = G[..., :3, :3]
        c = G[..., :3, 3] - np.matmul(R, self.model.rest_joints(beta)[None, :, :, None])[..., 0]
        return R, c

    def vertices(self, theta: np.ndarray, beta: np.ndarray, trans: np.ndarray) -> np.ndarray:
        """(T, V, 3) posed vertices, as ``model.forward(...).vertices``."""
        if not self.exact_lbs:
            return self.model.forward(theta, beta, trans, return_vertices=True).vertices
        R, c = self._transforms(theta, beta, trans)
        T, J = R.shape[:2]
        V = self._W.shape[0]
        # Layouts (V, 3, 3, T) and (V, 3, T) keep every product below contiguous.
        blend_R = (self._W @ R.transpose(1, 2, 3, 0).reshape(J, -1)).reshape(V, 3, 3, T)
        out = (self._W @ c.transpose(1, 2, 0).reshape(J, -1)).reshape(V, 3, T)
        v = self.model.shaped_vertices(beta)
        for a in range(3):  # explicit 3x3 products: far faster than batched tiny matmuls
            for b in range(3):
                out[:, a] += blend_R[:, a, b] * v[:, b, None]
        return np.ascontiguousarray(out.transpose(2, 0, 1))

    def coco17(self, theta: np.ndarray, beta: np.ndarray, trans: np.ndarray) -> np.ndarray:
        """(T, 17, 3) COCO-17 keypoints, as ``model.coco17(model.forward(...).vertices)``."""
        if not self.exact_lbs:
            return self.model.coco17(self.model.forward(theta, beta, trans,
                                                        return_vertices=True).vertices)
        key = np.asarray(beta, np.float64).tobytes()
        if key not in self._coco_cache:
            C = self.model.coco17_regressor
            if C is None:
                return self.model.coco17(self.vertices(theta, beta, trans))
            v = self.model.shaped_vertices(beta)
            CW = np.asarray(self._W.T @ C.T).T  # (17, J): sum_v C_kv w_vj
            P = np.stack([np.asarray(self._W.T @ (C * v[:, a]).T).T for a in range(3)], -1)
            self._coco_cache[key] = (P, CW)
        P, CW = self._coco_cache[key]
        R, c = self._transforms(theta, beta, trans)
        T, J = R.shape[:2]
        rot = np.matmul(R.transpose(0, 2, 1, 3).reshape(T, 3, J * 3), P.reshape(17, J * 3).T)
        return rot.transpose(0, 2, 1) + np.matmul(CW, c)
