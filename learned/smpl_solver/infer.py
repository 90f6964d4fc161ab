"""Inference: a whole sequence of one person's world joints -> ``SmplParams`` (numpy).

The sequence is cut into windows of the checkpoint's length with half-window overlap (a
sequence shorter than a window is padded by repeating its edge frames). Overlapping
predictions are blended with a Hann weight (window centres count most): 6D rotations and
root positions per frame, beta over all windows.

Translation: the network predicts the offset from a centroid to the root (pelvis) joint.
The centroid is the person's LiDAR point-cloud centroid of each frame when points are
given, and the centroid of the 24 input joints otherwise (also for a frame without points).
``trans = centroid + offset - J_0(beta)`` (SMPL meaning: the pelvis is at J_0 + trans).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from freecap_graph.body.model import BodyModel
from freecap_graph.core.rotations import matrix_to_axis_angle
from freecap_graph.core.types import SmplParams
from learned.smpl_solver.checkpoint import load_checkpoint
from learned.smpl_solver.net import (
    NUM_JOINTS,
    SmplRegressorNet,
    canonicalise,
    matrix_to_rot6d,
    rot6d_to_matrix,
    to_world,
)


def set_num_threads(n: int) -> None:
    """Set torch's intra-op threads (benchmarks on a shared machine use 1)."""
    torch.set_num_threads(int(n))


def window_starts(num_frames: int, window: int, stride: int) -> np.ndarray:
    """Start frames of windows covering ``[0, num_frames)``; the last one ends at the end."""
    if num_frames <= window:
        return np.zeros(1, np.int64)
    s = list(range(0, num_frames - window + 1, stride))
    if s[-1] != num_frames - window:
        s.append(num_frames - window)
    return np.asarray(s, np.int64)


class SmplRegressor:
    """A loaded regressor bound to one body model."""

    def __init__(self, net: SmplRegressorNet, meta: dict, model: BodyModel) -> None:
        self.net = net
        self.meta = meta
        self.model = model
        self.window = int(net.cfg.window)

    @classmethod
    def load(cls, path: str | Path, model: BodyModel) -> SmplRegressor:
        """Load a checkpoint (``CheckpointError`` if it does not fit ``model``)."""
        net, meta = load_checkpoint(path, model)
        return cls(net, meta, model)

    @torch.no_grad()
    def predict(self, joints: np.ndarray,
                points: Sequence[np.ndarray | None] | None = None,
                stride: int | None = None) -> SmplParams:
        """Regress SMPL parameters of one person.

        Args:
            joints: (F, 24, 3) world joints, metres, no NaN (fill gaps first).
            points: optional list of F point arrays (N_f, 3) or None entries.
            stride: window stride (default half a window).
        Returns:
            SmplParams (theta (F, 24, 3), beta (10,), trans (F, 3)) of ``self.model``.
        """
        y = np.asarray(joints, np.float64)
        if y.ndim != 3 or y.shape[1:] != (NUM_JOINTS, 3):
            raise ValueError(f"joints: expected (F, 24, 3), got {y.shape}")
        if not np.all(np.isfinite(y)):
            raise ValueError("joints: NaN or inf (fill missing joints before regressing)")
        F, T = y.shape[0], self.window
        centroid = y.mean(axis=1)
        has_pts = np.zeros(F)
        if points is not None:
            if len(points) != F:
                raise ValueError(f"points: expected {F} entries, got {len(points)}")
            for f, p in enumerate(points):
                if p is not None and len(p):
                    pf = np.asarray(p, np.float64)
                    pf = pf[np.all(np.isfinite(pf), axis=1)]
                    if len(pf):
                        centroid[f] = pf.mean(axis=0)
                        has_pts[f] = 1.0
        if F < T:  # pad by repeating edge frames
            pad = np.concatenate([np.arange(F), np.full(T - F, F - 1)])
        else:
            pad = np.arange(F)
        Fp = len(pad)
        starts = window_starts(Fp, T, stride or max(1, T // 2))
        idx = starts[:, None] + np.arange(T)[None]                              # (W, T)
        frames = pad[idx]
        xj = torch.as_tensor(y[frames], dtype=torch.float32)
        xc = torch.as_tensor(centroid[frames], dtype=torch.float32)
        xh = torch.as_tensor(has_pts[frames], dtype=torch.float32)
        can = canonicalise(xj, xc, xh)
        rot, off, beta = self.net(can)
        rot_w, pelvis_w = to_world(can, rot, off)
        # blend overlapping windows
        w = torch.as_tensor(np.hanning(T + 2)[1:-1], dtype=torch.float32)      # (T,)
        r6 = matrix_to_rot6d(rot_w)                                             # (W, T, 24, 6)
        acc6 = torch.zeros(Fp, NUM_JOINTS, 6)
        accp = torch.zeros(Fp, 3)
        accw = torch.zeros(Fp)
        flat = torch.as_tensor(idx.reshape(-1))
        ww = w.repeat(len(starts))
        acc6.index_add_(0, flat, r6.reshape(-1, NUM_JOINTS, 6) * ww[:, None, None])
        accp.index_add_(0, flat, pelvis_w.reshape(-1, 3) * ww[:, None])
        accw.index_add_(0, flat, ww)
        R = rot6d_to_matrix(acc6[:F] / accw[:F, None, None]).double().numpy()
        pelvis = (accp[:F] / accw[:F, None]).double().numpy()
        # frames padded in (F < T) repeat the last frame; only the first F are kept
        b = beta.double().mean(dim=0).numpy()
        theta = matrix_to_axis_angle(R)
        trans = pelvis - self.model.rest_joints(b)[0]
        return SmplParams(theta, b, trans, self.model.name)
