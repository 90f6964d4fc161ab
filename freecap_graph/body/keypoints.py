"""How a detector keypoint relates to the SMPL-24 joints the graph estimates.

For COCO-17 with a shipped regressor (``assets/coco17_from_smpl24_<model>.npz``, built by
``scripts/build_keypoint_regressor.py``), every keypoint is an affine combination of a few
SMPL joints, ``c_k = sum_i w_ki J_i`` (weights sum to 1), with a residual sigma in metres
(1.5 mm at the ankles, 11 mm at the hips, 40-60 mm for the face points, on anny24). For
other conventions the keypoint is mapped to its nearest SMPL joint (one-hot weights) with
the documented typical offset as its sigma (``core/skeleton.py``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from freecap_graph.core.skeleton import get_convention, mapping_offset_m, mapping_to_smpl

ASSET_DIR = Path(__file__).resolve().parent / "assets"


@dataclass(frozen=True)
class KeypointModel:
    """Attributes:
        convention: detector convention.
        kp_idx: (M,) keypoints used, indices into the convention.
        main_joint: (M,) the SMPL joint with the largest weight.
        weights: (M, 24) affine weights over SMPL-24 joints (rows sum to 1).
        sigma_m: (M,) residual sigma of the relation, metres.
    """

    convention: str
    kp_idx: np.ndarray
    main_joint: np.ndarray
    weights: np.ndarray
    sigma_m: np.ndarray

    @property
    def one_hot(self) -> np.ndarray:
        """(M,) True where the keypoint is a single joint (no landmark variable needed)."""
        return np.isclose(np.abs(self.weights).sum(-1), 1.0) & (np.count_nonzero(self.weights, -1) == 1)

    def landmarks(self, joints: np.ndarray) -> np.ndarray:
        """(..., 24, 3) joints -> (..., M, 3) keypoint positions."""
        return np.einsum("mj,...jd->...md", self.weights, joints)


@functools.lru_cache(maxsize=8)
def keypoint_model(convention: str, body_model: str = "anny24") -> KeypointModel:
    get_convention(convention)
    path = ASSET_DIR / f"{convention}_from_smpl24_{body_model}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            W, s = z["weights"].astype(np.float64), z["sigma_m"].astype(np.float64)
        return KeypointModel(convention, np.arange(len(W)), np.argmax(W, -1), W, s)
    src, dst = mapping_to_smpl(convention)
    W = np.zeros((len(src), 24))
    W[np.arange(len(src)), dst] = 1.0
    return KeypointModel(convention, src, dst, W, mapping_offset_m(convention))
