"""The Gaussian pose prior of the SMPL fit: its type and the shipped asset's loader."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from freecap_graph.body.fit_types import FitInputError
from freecap_graph.core.skeleton import NUM_JOINTS

POSE_PRIOR_PATH = Path(__file__).resolve().parent / "assets" / "smpl_pose_prior.npz"
"""The shipped prior, built by ``scripts/build_smpl_pose_prior.py``."""


@dataclass(frozen=True)
class PosePrior:
    """Gaussian prior on the local axis-angle of SMPL-24 joints 1..23.

    Attributes:
        mean: (23, 3) mean axis-angle, radians.
        cov: (23, 3, 3) covariance, rad^2.
        source: how it was made.
    """

    mean: np.ndarray
    cov: np.ndarray
    source: str = ""

    def whitening(self, sigma_scale: float, min_sigma_deg: float) -> np.ndarray:
        """(23, 3, 3) ``L`` with ``L^T L = inverse(floored, scaled cov)``."""
        w, V = np.linalg.eigh(self.cov)
        var = np.maximum(w, np.deg2rad(min_sigma_deg) ** 2) * sigma_scale ** 2
        return np.swapaxes(V, -1, -2) / np.sqrt(var)[..., :, None]


def load_pose_prior(path: str | Path | None = None) -> PosePrior:
    """Load the shipped prior (``assets/smpl_pose_prior.npz``) or another file of that layout.

    Raises:
        FitInputError: missing file, wrong keys or another joint convention.
    """
    p = Path(path) if path is not None else POSE_PRIOR_PATH
    if not p.is_file():
        raise FitInputError(f"{p}: pose prior file not found (rebuild it with "
                            "scripts/build_smpl_pose_prior.py)")
    with np.load(p, allow_pickle=False) as d:
        if "mean" not in d.files or "cov" not in d.files:
            raise FitInputError(f"{p}: a pose prior needs keys 'mean' and 'cov'")
        conv = str(d["joint_convention"]) if "joint_convention" in d.files else "smpl24"
        if conv != "smpl24":
            raise FitInputError(f"{p}: pose prior is for joint convention {conv!r}, "
                                "expected 'smpl24'")
        mean, cov = np.asarray(d["mean"], np.float64), np.asarray(d["cov"], np.float64)
        source = str(d["source"]) if "source" in d.files else ""
    if mean.shape != (NUM_JOINTS - 1, 3) or cov.shape != (NUM_JOINTS - 1, 3, 3):
        raise FitInputError(f"{p}: expected mean (23, 3) and cov (23, 3, 3), got "
                            f"{mean.shape}, {cov.shape}")
    return PosePrior(mean, cov, source)
