"""Body motions in SMPL parameters: the ``Motion`` container, its frame conventions, resampling.

Frame and parameter conventions (every motion module of ``freecap_graph.body``):
- SMPL canonical frame: y up, the body at rest faces +z, its left side is +x; metres.
- ``theta[t, j]`` is the axis-angle (radians) of SMPL-24 joint ``j`` relative to its parent
  (joint 0: the global orientation), so the rest pose (all zeros) is the model's T-pose.
- ``trans`` has the AMASS/SMPL meaning: ``joints = FK(theta, beta) + trans``, where FK
  rotates about the rest pelvis ``J0(beta)``. The pelvis is therefore at ``J0 + trans``.
- The ground is the plane y = 0.

Motion sources: ``procedural`` (synthetic clips), ``retarget`` (BVH files) and ``amass``
(AMASS-style ``.npz``). Procedural and retargeted clips are built with a body model
(``freecap_graph.body.model.load_body_model("anny24")`` unless one is passed) and keep the
``beta`` they were built with, so that ``FK(theta, beta) + trans`` reproduces them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.skeleton import NUM_JOINTS, SMPL24

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel

NUM_BETAS = 10

SMPL_INDEX = {n: i for i, n in enumerate(SMPL24.joint_names)}
"""SMPL-24 joint index by name."""
SMPL_PARENTS = np.asarray(SMPL24.parents, dtype=np.int64)
"""(24,) SMPL-24 parent index per joint, -1 for the root."""

Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
"""Rotation taking z-up coordinates to y-up ones: (x, y, z) -> (x, z, -y)."""


def default_body_model(model: BodyModel | None) -> BodyModel:
    """``model``, or ``load_body_model("anny24")`` where it is None."""
    if model is not None:
        return model
    from freecap_graph.body.model import load_body_model

    return load_body_model("anny24")


@dataclass(frozen=True)
class Motion:
    """One body's motion at a fixed frame rate, in the SMPL canonical frame (module docs).

    Attributes:
        theta: (T, 24, 3) float64 axis-angle per SMPL-24 joint, radians, local to the parent.
        trans: (T, 3) float64 root translation, metres (``joints = FK(theta, beta) + trans``).
        fps: frames per second; frame ``t`` is at ``t / fps`` seconds.
        name: clip name, for logs and reports.
        beta: (10,) float64 shape coefficients the clip was made for, or None (model default).
    """

    theta: np.ndarray
    trans: np.ndarray
    fps: float
    name: str = ""
    beta: np.ndarray | None = None

    def __post_init__(self) -> None:
        theta = np.asarray(self.theta, dtype=np.float64)
        trans = np.asarray(self.trans, dtype=np.float64)
        if theta.ndim != 3 or theta.shape[1:] != (NUM_JOINTS, 3) or theta.shape[0] < 1:
            raise ValueError(f"theta: expected shape (T>=1, 24, 3), got {theta.shape}")
        if trans.shape != (theta.shape[0], 3):
            raise ValueError(f"trans: expected shape ({theta.shape[0]}, 3), got {trans.shape}")
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(trans))):
            raise ValueError("theta/trans: NaN or inf")
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps: must be positive, got {self.fps}")
        object.__setattr__(self, "theta", theta)
        object.__setattr__(self, "trans", trans)
        object.__setattr__(self, "fps", float(self.fps))
        if self.beta is not None:
            beta = np.asarray(self.beta, dtype=np.float64)
            if beta.shape != (NUM_BETAS,):
                raise ValueError(f"beta: expected shape (10,), got {beta.shape}")
            object.__setattr__(self, "beta", beta)

    @property
    def num_frames(self) -> int:
        return int(self.theta.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame, ``(T - 1) / fps`` seconds."""
        return (self.num_frames - 1) / self.fps

    @property
    def times_s(self) -> np.ndarray:
        """(T,) frame times in seconds, starting at 0."""
        return np.arange(self.num_frames) / self.fps

    def beta_or_zeros(self) -> np.ndarray:
        """(10,) ``beta``, or zeros where the clip has none."""
        return np.zeros(NUM_BETAS) if self.beta is None else self.beta

    def slice(self, start: int, stop: int | None = None) -> Motion:
        """Frames ``[start, stop)`` (Python slice semantics, step 1) as a new clip."""
        idx = range(self.num_frames)[slice(start, stop)]
        if len(idx) == 0:
            raise ValueError(f"slice({start}, {stop}) of {self.num_frames} frames is empty")
        sl = slice(idx.start, idx.stop)
        return Motion(self.theta[sl].copy(), self.trans[sl].copy(), self.fps, self.name,
                      self.beta)

    def resample(self, fps: float) -> Motion:
        """The clip at another frame rate: slerp per joint rotation, linear ``trans``.

        New frames are at ``k / fps`` for ``k / fps <= duration_s`` (the last source frame is
        kept when ``duration_s * fps`` is an integer). Frames that fall on a source frame
        reproduce it exactly.
        """
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: must be positive, got {fps}")
        n_new = math.floor(self.duration_s * fps + 1e-6) + 1
        if self.num_frames == 1:
            return Motion(self.theta.copy(), self.trans.copy(), fps, self.name, self.beta)
        u = np.arange(n_new) * (self.fps / fps)  # fractional source frame index
        i0 = np.clip(np.floor(u + 1e-9).astype(np.int64), 0, self.num_frames - 2)
        w = np.clip(u - i0, 0.0, 1.0)
        trans = (1 - w)[:, None] * self.trans[i0] + w[:, None] * self.trans[i0 + 1]
        q = Rotation.from_rotvec(self.theta.reshape(-1, 3)).as_quat().reshape(-1, NUM_JOINTS, 4)
        qi = _slerp(q[i0], q[i0 + 1], w[:, None])
        theta = Rotation.from_quat(qi.reshape(-1, 4)).as_rotvec().reshape(n_new, NUM_JOINTS, 3)
        # An exact hit on a source frame keeps the source axis-angle bit for bit.
        exact = (w == 0.0) | (w == 1.0)
        theta[exact] = self.theta[i0[exact] + w[exact].astype(np.int64)]
        return Motion(theta, trans, fps, self.name, self.beta)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of unit quaternions ``(..., 4)`` with weights ``w`` broadcast."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where((dot < 0)[..., None], -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    omega = np.arccos(dot)
    so = np.sin(omega)
    small = so < 1e-9
    safe = np.where(small, 1.0, so)
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * omega) / safe)
    b = np.where(small, w, np.sin(w * omega) / safe)
    out = a[..., None] * q0 + b[..., None] * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)
