"""Training data for the SMPL regressor: procedural motions placed in a LiDAR world.

Each clip is a ``freecap_graph.body.procedural.procedural_motion`` (every kind, training seeds
only: the benchmark uses seeds >= 1000) with a random shape ``beta ~ N(0, I)`` clipped to
+-2.5 and a random speed, turned from the model's y-up frame into the z-up world with a
random heading and a small random tilt (sensor not level, sigma 2 deg), and placed 3-15 m
from a LiDAR at ``(0, 0, 1.8)``.

Per frame it keeps the world joints and the world rotations (root in the world frame, the
others local). Training re-poses them with a fresh shape per window and computes the
centroid the LiDAR at ``SENSOR_W`` would see (``train.WindowSampler``: the mean of the
vertices facing the sensor, weighted by the cosine of incidence, as a sweep samples a surface
roughly in proportion to it; self-occlusion is ignored).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.body.model import BodyModel
from freecap_graph.body.procedural import PROCEDURAL_KINDS, procedural_motion

logger = logging.getLogger(__name__)

R_YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
SENSOR_W = np.array([0.0, 0.0, 1.8])


@dataclass(frozen=True)
class ClipSet:
    """Concatenated clips (N frames in all).

    Attributes:
        joints: (N, 24, 3) float32 world joints, metres.
        rot: (N, 24, 3, 3) float32 rotations (joint 0 world, others local).
        beta: (N, 10) float32 per-frame copy of the clip's shape.
        starts: (C + 1,) int64 clip boundaries.
        fps: frame rate of every clip.
    """

    joints: np.ndarray
    rot: np.ndarray
    beta: np.ndarray
    starts: np.ndarray
    fps: float


def vertex_subset(model: BodyModel, num: int, seed: int = 0) -> np.ndarray:
    """(num,) vertex indices spread evenly over the template (voxel grid, then random)."""
    v = model.v_template
    idx = np.arange(model.num_vertices)
    for voxel in (0.02, 0.03, 0.04, 0.06, 0.09):
        _, first = np.unique(np.floor(v / voxel).astype(np.int64), axis=0, return_index=True)
        idx = np.sort(first)
        if len(idx) <= 2 * num:
            break
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(idx, min(num, len(idx)), replace=False))


def vertex_normals(model: BodyModel) -> np.ndarray:
    """(V, 3) unit rest-pose vertex normals (area weighted)."""
    v, f = model.v_template, model.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, f[:, c], n)
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)


def make_clips(model: BodyModel, seeds: range, duration_s: float, fps: float,
               rng: np.random.Generator, kinds: tuple[str, ...] = PROCEDURAL_KINDS) -> ClipSet:
    """Generate world-placed clips (see module docs)."""
    out: dict[str, list] = {k: [] for k in ("joints", "rot", "beta")}
    starts = [0]
    for seed in seeds:
        for kind in kinds:
            beta = np.clip(rng.normal(size=10), -2.5, 2.5)
            speed = float(rng.uniform(0.8, 1.2))
            m = procedural_motion(kind, duration_s, fps, seed, speed, model=model, beta=beta)
            tilt_axis = np.array([*rng.normal(size=2), 0.0])
            tilt = Rotation.from_rotvec(tilt_axis / np.linalg.norm(tilt_axis)
                                        * np.deg2rad(rng.normal(0.0, 2.0)))
            R_place = (tilt * Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))).as_matrix() \
                @ R_YUP_TO_ZUP
            dist, az = rng.uniform(3.0, 15.0), rng.uniform(-np.pi, np.pi)
            j0 = model.rest_joints(beta)[0]
            pelvis_c = m.trans + j0
            offset = np.array([dist * np.cos(az), dist * np.sin(az), 0.0]) \
                - R_place @ np.array([pelvis_c[0, 0], 0.0, pelvis_c[0, 2]])
            theta = m.theta.copy()
            theta[:, 0] = (Rotation.from_matrix(R_place)
                           * Rotation.from_rotvec(m.theta[:, 0])).as_rotvec()
            trans = pelvis_c @ R_place.T + offset - j0
            fk = model.forward(theta, beta, trans, return_vertices=False)
            rot = Rotation.from_rotvec(theta.reshape(-1, 3)).as_matrix().reshape(-1, 24, 3, 3)
            out["joints"].append(fk.joints)
            out["rot"].append(rot)
            out["beta"].append(np.broadcast_to(beta, (len(theta), 10)))
            starts.append(starts[-1] + len(theta))
    cat = {k: np.concatenate(v).astype(np.float32) for k, v in out.items()}
    logger.info("made %d clips, %d frames", len(starts) - 1, starts[-1])
    return ClipSet(**cat, starts=np.asarray(starts, np.int64), fps=fps)
