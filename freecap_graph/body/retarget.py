"""BVH retargeting: a BVH clip (any studio's joint names) onto the SMPL-24 body model.

The joint correspondence is ``freecap_graph.body.bvh_mapping``'s (name words, an optional
explicit ``JointMap``, End Sites for a missing Head or toes); this module turns the BVH
bones into SMPL rotations, scales the root path, puts the soles on the floor and scores the
result (``retarget_bvh``). Frame conventions: ``freecap_graph.body.motion``.
"""

from __future__ import annotations

import itertools
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.body.bvh_mapping import (
    SMPL_CHILDREN,
    JointMap,
    bvh_tree,
    map_joints,
    mapped_ancestor,
    mapped_descendant,
)
from freecap_graph.body.motion import (
    NUM_BETAS,
    SMPL_INDEX,
    SMPL_PARENTS,
    Z_UP_TO_Y_UP,
    Motion,
    default_body_model,
)
from freecap_graph.body.soles import posed_soles, sole_points
from freecap_graph.core.rotations import min_rotation
from freecap_graph.core.skeleton import NUM_JOINTS
from freecap_graph.io.bvh import BvhMotion, read_bvh
from freecap_graph.io.errors import InputError

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel

logger = logging.getLogger(__name__)

CMU_UNIT_M = (1.0 / 0.45) * 2.54 / 100.0
"""Metres per CMU BVH length unit (CMU mocap FAQ), about 0.056444."""


@dataclass(frozen=True)
class RetargetResult:
    """A BVH clip retargeted onto the SMPL-24 body model.

    Attributes:
        motion: the retargeted clip (at the requested fps).
        joint_error_m: mean joint position error over the matched joints (pelvis excluded:
            skeletons place their root joint differently) and all source frames, metres,
            with the BVH scaled by ``body_scale`` and both aligned at the midpoint of their
            hip joints in every frame.
        per_joint_error_m: (24,) mean error per SMPL joint, metres; NaN for joints with no
            BVH counterpart.
        source_joints: (24,) the BVH joint each SMPL joint was compared with, or None.
        unit_m: metres per BVH length unit (given or detected).
        unit_name: that unit in words: ``"m"``, ``"cm"``, ``"mm"``, ``"inch"`` or ``"CMU"``
            when detected, ``"given"`` when passed in.
        body_scale: SMPL size over BVH size (legs or height, see ``retarget_bvh``), applied
            to the root path.
        ground_offset_m: vertical shift applied to put the soles on the floor (0 if off).
        bone_angle_error_deg: mean angle between each SMPL bone and its BVH counterpart,
            degrees, over all source frames: how well directions are followed, whatever the
            proportions. Bones: segments from every matched joint to its nearest matched
            ancestor, except those from the pelvis (placed differently by each skeleton),
            plus the hip axis (right hip to left hip). 0 where one bone sets the rotation.
    """

    motion: Motion
    joint_error_m: float
    per_joint_error_m: np.ndarray
    source_joints: tuple[str | None, ...]
    unit_m: float
    body_scale: float
    ground_offset_m: float
    bone_angle_error_deg: float
    unit_name: str


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations R minimising ``sum_k |R a_k - b_k|^2``; a, b: (..., K, 3)."""
    h = np.einsum("...ki,...kj->...ij", a, b)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    diag = np.ones(h.shape[:-2] + (3,))
    diag[..., 2] = d
    return np.swapaxes(vt, -1, -2) @ (diag[..., :, None] * np.swapaxes(u, -1, -2))


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation taking unit direction sets ``a`` onto ``b`` (..., K, 3): the smallest
    rotation for K = 1 (twist left unchanged), the least-squares rotation for K >= 2."""
    if a.shape[-2] == 1:
        return min_rotation(a[..., 0, :], b[..., 0, :])
    return _kabsch(a, b)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _global_to_local(rot_w: np.ndarray) -> np.ndarray:
    """(T, 24, 3, 3) joint-to-world rotations -> (T, 24, 3) local axis-angle."""
    local = rot_w.copy()
    par = SMPL_PARENTS[1:]
    local[:, 1:] = np.swapaxes(rot_w[:, par], -1, -2) @ rot_w[:, 1:]
    return Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(
        rot_w.shape[0], NUM_JOINTS, 3)


def _chain_length(points: np.ndarray, src: np.ndarray) -> float:
    """Body height proxy: summed distances between consecutive *mapped* joints on
    ankle-knee-hip-pelvis (mean of both legs) and pelvis-spine-neck-head.

    Args:
        points: (24, 3) positions of the SMPL joints (or of their BVH matches).
    """
    def run(names: tuple[str, ...]) -> float:
        idx = [SMPL_INDEX[n] for n in names if src[SMPL_INDEX[n]] >= 0]
        return float(sum(np.linalg.norm(points[a] - points[b])
                         for a, b in itertools.pairwise(idx)))

    legs = [run((f"{s}_ankle", f"{s}_knee", f"{s}_hip", "pelvis")) for s in ("left", "right")]
    return 0.5 * sum(legs) + run(("pelvis", "spine1", "spine2", "spine3", "neck", "head"))


def _leg_length(points: np.ndarray) -> float:
    """Mean hip-knee-ankle length of both legs; points: (24, 3) SMPL-indexed positions."""
    j = SMPL_INDEX
    return 0.5 * sum(float(np.linalg.norm(points[j[f"{s}_hip"]] - points[j[f"{s}_knee"]])
                           + np.linalg.norm(points[j[f"{s}_knee"]] - points[j[f"{s}_ankle"]]))
                     for s in ("left", "right"))


def _hip_mid(points: np.ndarray) -> np.ndarray:
    """(..., 3) midpoint of the hip joints of (..., 24, 3) SMPL-indexed positions."""
    return 0.5 * (points[..., SMPL_INDEX["left_hip"], :] + points[..., SMPL_INDEX["right_hip"], :])


_SCALE_BY = ("legs", "height")
_GROUND_PERCENTILE = 20.0  # of the per-frame lowest sole point, set to y = 0


#: BVH lengths (offsets, position channels) beyond this many file units are refused: no unit
#: makes them a body, and the rotations fitted to them overflow
MAX_LENGTH_UNITS = 1e9


def _check_lengths(path: str | os.PathLike, bvh: BvhMotion) -> None:
    """``InputError`` unless every offset and position value is within MAX_LENGTH_UNITS."""
    pos_cols = [s + k for s, ch in zip(bvh.channel_starts, bvh.channels)
                for k, c in enumerate(ch) if c.endswith("position")]
    for what, a in (("OFFSET", bvh.offsets), ("End Site OFFSET", bvh.end_site_offsets),
                    ("MOTION", bvh.motion[:, pos_cols])):
        big = float(np.abs(a).max()) if a.size else 0.0
        if big > MAX_LENGTH_UNITS:
            raise InputError(path, what, f"lengths up to {big:.3g} units; at most "
                                         f"{MAX_LENGTH_UNITS:g} can be retargeted")


_UNIT_CANDIDATES_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "CMU": CMU_UNIT_M}
_UNIT_WARN_RATIO = 1.5  # a detected body this much larger or smaller than the model: warn


def _detect_unit(bvh_height_units: float, smpl_height_m: float) -> tuple[str, float]:
    """The length unit (name, metres per unit: m, cm, mm, inch, CMU) that makes the BVH
    body closest in size to the SMPL body (ratio compared in log space)."""
    name = min(_UNIT_CANDIDATES_M, key=lambda n: abs(
        math.log(bvh_height_units * _UNIT_CANDIDATES_M[n] / smpl_height_m)))
    return name, _UNIT_CANDIDATES_M[name]


def _retarget_rotations(src: np.ndarray, smpl_rest: np.ndarray, bvh_rest: np.ndarray,
                        bvh_pos: np.ndarray, bvh_rot: np.ndarray) -> np.ndarray:
    """Joint-to-world SMPL rotations whose bones point along the BVH bones.

    For a matched SMPL joint j (BVH joint s) and its sub-chains k to the next matched
    joints d_k (SMPL rest vector u_k = J_d - J_j; BVH rest vector w0_k and posed vector
    w_k(t) from s to d_k's match):
        A_j = align(A_parent u -> w0) A_parent   (rest-pose difference, fixed)
        C_j(t) = align(G_s(t) w0 -> w(t))  (rotations of BVH joints between s and d_k)
        R_j(t) = C_j(t) G_s(t) A_j
    ``align`` is the smallest rotation for one vector (so the twist about the bone is the
    BVH joint's) and Kabsch for several (pelvis, spine3). At the pelvis the vectors are
    centred first, so that the fit is to the triangle of hips and spine and does not depend
    on where each skeleton puts its root joint (CMU's root sits ~9 cm above its hip joints,
    SMPL's between them). Not at spine3: a CMU neck joint is nearly level with the
    shoulders, and that triangle would leave the thorax pitch ill-determined. Unmatched SMPL
    joints (e.g. spine2 or the collars of a CMU skeleton) keep their parent's rotation, so
    the sub-chain keeps its SMPL rest shape and its end lands on the BVH direction. A matched joint
    without matched descendants (feet, head, hands) takes ``G_s A_parent``.

    Args:
        src: (24,) BVH tree node per SMPL joint or -1.
        smpl_rest: (24, 3) SMPL rest joints.
        bvh_rest: (N, 3) BVH rest positions of the tree nodes (joints, then End Sites).
        bvh_pos: (F, N, 3) BVH posed positions.
        bvh_rot: (F, N, 3, 3) BVH node-to-world rotations (relative to the rest pose; an
            End Site has its joint's).
    Returns:
        (F, 24, 3, 3) SMPL joint-to-world rotations.
    """
    n = bvh_pos.shape[0]
    out = np.empty((n, NUM_JOINTS, 3, 3))
    rest_align = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    tol = 1e-9 + 1e-6 * float(np.ptp(bvh_rest, axis=0).max())
    for j in range(NUM_JOINTS):
        p = int(SMPL_PARENTS[j])
        s = int(src[j])
        if s < 0:
            out[:, j] = out[:, p]
            rest_align[j] = rest_align[p]
            continue
        u, w0, w = [], [], []
        for c in SMPL_CHILDREN[j]:
            d = mapped_descendant(src, c)
            if d < 0 or np.linalg.norm(bvh_rest[src[d]] - bvh_rest[s]) < tol:
                continue
            u.append(smpl_rest[d] - smpl_rest[j])
            w0.append(bvh_rest[src[d]] - bvh_rest[s])
            w.append(bvh_pos[:, src[d]] - bvh_pos[:, s])
        g = bvh_rot[:, s]
        if j == 0 and len(u) >= 3:  # hips + spine triangle: independent of the root's place
            u_k = np.stack(u) - np.mean(u, axis=0)
            w0_k = np.stack(w0) - np.mean(w0, axis=0)
            w_k = np.stack(w, axis=1) - np.mean(w, axis=0)[:, None]
        elif u:
            u_k, w0_k = _unit(np.stack(u)), _unit(np.stack(w0))
            w_k = _unit(np.stack(w, axis=1))
        if len(u) == 1:  # continue the parent's rest alignment: twist stays consistent
            parent_align = rest_align[p] if p >= 0 else np.eye(3)
            rest_align[j] = min_rotation(parent_align @ u_k[0], w0_k[0]) @ parent_align
        elif u:
            rest_align[j] = _kabsch(u_k, w0_k)
        if u:
            correction = _align(np.einsum("fab,kb->fka", g, w0_k), w_k)
            out[:, j] = correction @ g @ rest_align[j]
        else:
            rest_align[j] = rest_align[p]
            out[:, j] = g @ rest_align[p]
    return out


_BONE_SIGMA_M = 0.01  # bone-length misfit that weighs as much as one prior sigma of beta


def _fit_beta(model: BodyModel, src: np.ndarray, bvh_rest_m: np.ndarray,
              iterations: int = 10) -> np.ndarray:
    """Shape whose matched bone lengths best fit the BVH's, with a N(0, I) prior on beta.

    Bones are the segments between each matched SMPL joint and its nearest matched
    ancestor. Minimises ``sum(((l_e(beta) - L_e) / _BONE_SIGMA_M)^2) + |beta|^2`` by
    Gauss-Newton; ``rest_joints`` is affine in beta for an SMPL-format model, so its
    derivative is taken once by differences of unit betas.

    Args:
        bvh_rest_m: (J, 3) BVH rest positions in metres.
    Returns:
        (10,) beta.
    """
    base = model.rest_joints(np.zeros(NUM_BETAS))
    basis = np.stack([model.rest_joints(np.eye(NUM_BETAS)[k]) - base
                      for k in range(NUM_BETAS)], axis=-1)  # (24, 3, 10)
    edges = [(int(mapped_ancestor(src, int(SMPL_PARENTS[j]))), j)
             for j in range(1, NUM_JOINTS) if src[j] >= 0]
    a_idx, b_idx = np.array([e[0] for e in edges]), np.array([e[1] for e in edges])
    target = np.linalg.norm(bvh_rest_m[src[b_idx]] - bvh_rest_m[src[a_idx]], axis=1)
    d_basis = basis[b_idx] - basis[a_idx]  # (E, 3, 10)
    beta = np.zeros(NUM_BETAS)
    for _ in range(iterations):
        vec = (base[b_idx] - base[a_idx]) + d_basis @ beta
        length = np.linalg.norm(vec, axis=1)
        jac = np.einsum("ea,eak->ek", vec / length[:, None], d_basis) / _BONE_SIGMA_M
        res = (length - target) / _BONE_SIGMA_M
        lhs = jac.T @ jac + np.eye(NUM_BETAS)
        beta = beta - np.linalg.solve(lhs, jac.T @ res + beta)
    return beta


def retarget_bvh(path: str | os.PathLike, *, model: BodyModel | None = None,
                 fps: float | None = None, unit_m: float | None = None,
                 beta: np.ndarray | None = None, fit_beta: bool = False,
                 scale_by: str = "legs", ground: bool = True,
                 up_axis: str = "y", joint_map: JointMap | None = None) -> RetargetResult:
    """Retarget a BVH clip onto the SMPL-24 body model.

    Joints: by name words (CMU, Mixamo ``mixamorig:LeftUpLeg``, ``UpperLeg_L``,
    ``l_thigh`` ...; ``bvh_mapping.map_joints``), a root above the hips allowed, the End Site
    standing in for a missing Head or toe joint; ``joint_map`` names any of them explicitly.

    Rotations: the SMPL bones are rotated to point along the matched BVH bones, frame by
    frame, with the twist about each bone taken from the BVH joint rotation
    (``_retarget_rotations``); the BVH rest pose may differ from the T-pose (e.g. arms
    down). Root: the midpoint of the SMPL hip joints follows the BVH hip midpoint times
    ``body_scale`` (hip joints, not the root joints, because skeletons put their root in
    different places: CMU's ``Hips`` is ~9 cm above its hip joints). ``body_scale`` is the
    SMPL over BVH leg length (hip-knee-ankle) by default, so that the scaled path matches
    the legs that walk it; ``scale_by="height"`` uses the ratio of summed lengths
    ankle-knee-hip-pelvis-spine-head instead (on CMU skeletons, whose torso is short, that
    stretches the path and lifts the body). Ground: with ``ground``, one vertical shift
    per clip puts the 20th percentile of the per-frame lowest sole point on y = 0 (for
    clips whose feet are down at least a fifth of the time).

    Args:
        path: the ``.bvh`` file. Its world must be y-up (or pass ``up_axis="z"``); facing
            direction and handedness follow from the skeleton.
        model: target body model; ``load_body_model("anny24")`` if None.
        fps: resample the result to this rate; the source rate if None. The reported
            error is computed at the source rate.
        unit_m: metres per BVH length unit; detected from the skeleton size if None
            (metre, cm, mm, inch or the CMU unit ``CMU_UNIT_M``; logged and returned as
            ``unit_name``).
        beta: (10,) body shape; zeros if None.
        fit_beta: fit the shape to the BVH bone lengths in metres instead (``_fit_beta``);
            exclusive with ``beta``. The error then measures what the shape space cannot
            absorb of the BVH skeleton's proportions.
        scale_by: ``"legs"`` or ``"height"``, see above.
        ground: put the soles on the floor (else the root height is the scaled BVH one).
        up_axis: ``"y"`` or ``"z"``, the BVH world's up axis.
        joint_map: explicit SMPL -> BVH joint names (``bvh_mapping.read_joint_map``); the
            joints it leaves out are matched as usual.

    Raises:
        InputError: unreadable BVH, a ``joint_map`` name the file lacks, or required joints
            (hips, knees, ankles, shoulders, elbows, wrists, head) without a match, naming
            each with the names it tried.
    """
    if up_axis not in ("y", "z"):
        raise ValueError(f"up_axis: expected 'y' or 'z', got {up_axis!r}")
    if scale_by not in _SCALE_BY:
        raise ValueError(f"scale_by: expected one of {_SCALE_BY}, got {scale_by!r}")
    if fit_beta and beta is not None:
        raise ValueError("pass either beta or fit_beta=True, not both")
    model = default_body_model(model)
    beta = np.zeros(NUM_BETAS) if beta is None else np.asarray(beta, dtype=np.float64)
    bvh = read_bvh(path)
    if bvh.num_frames == 0:
        raise InputError(path, "MOTION", "no frames")
    _check_lengths(path, bvh)
    tree = bvh_tree(bvh)
    src = map_joints(tree, path, joint_map)
    mapped = src >= 0
    bvh_rest_mapped = np.zeros((NUM_JOINTS, 3))
    bvh_rest_mapped[mapped] = tree.rest[src[mapped]]
    unit_name = "given"
    if unit_m is None:
        bvh_height, smpl_height_m = (_chain_length(bvh_rest_mapped, src),
                                     _chain_length(model.rest_joints(beta), src))
        unit_name, unit_m = _detect_unit(bvh_height, smpl_height_m)
        logger.info("%s: BVH unit detected as %s (%.6g m per unit; height proxy %.3g units "
                    "= %.2f m, model %.2f m)", path, unit_name, unit_m, bvh_height,
                    bvh_height * unit_m, smpl_height_m)
        if abs(math.log(bvh_height * unit_m / smpl_height_m)) > math.log(_UNIT_WARN_RATIO):
            logger.warning("%s: no length unit gives a body near the model's size (%.2f m "
                           "as %s against %.2f m); pass unit_m", path, bvh_height * unit_m,
                           unit_name, smpl_height_m)
    if fit_beta:
        beta = _fit_beta(model, src, tree.rest * unit_m)
        logger.info("%s: fitted beta %s", path, np.array2string(beta, precision=2))
    smpl_rest = model.rest_joints(beta)
    if scale_by == "legs":
        body_scale = _leg_length(smpl_rest) / (_leg_length(bvh_rest_mapped) * unit_m)
    else:
        body_scale = (_chain_length(smpl_rest, src)
                      / (_chain_length(bvh_rest_mapped, src) * unit_m))

    pos, rot = bvh.forward_kinematics(scale=unit_m, include_end_sites=True)  # tree nodes
    rest = tree.rest * unit_m
    if up_axis == "z":
        m = Z_UP_TO_Y_UP
        pos, rest = pos @ m.T, rest @ m.T
        rot = m @ rot @ m.T
    theta = _global_to_local(_retarget_rotations(src, smpl_rest, rest, pos, rot))
    posed = model.forward(theta, beta, np.zeros((len(theta), 3)), return_vertices=False)
    bvh_smpl = pos[:, np.where(mapped, src, 0)] * body_scale  # (F, 24, 3), garbage if unmapped
    trans = _hip_mid(bvh_smpl) - _hip_mid(posed.joints)
    ground_offset_m = 0.0
    if ground:
        soles = sole_points(model, beta)
        lowest = (posed_soles(soles, model, beta, posed.joint_transforms)[..., 1].min(axis=1)
                  + trans[:, 1])
        ground_offset_m = -float(np.percentile(lowest, _GROUND_PERCENTILE))
        trans[:, 1] += ground_offset_m
    native = Motion(theta, trans, 1.0 / bvh.frame_time_s, Path(path).stem, beta)

    rel_smpl = posed.joints - _hip_mid(posed.joints)[:, None]
    rel_bvh = bvh_smpl - _hip_mid(bvh_smpl)[:, None]
    per_joint = np.full(NUM_JOINTS, np.nan)
    per_joint[mapped] = np.linalg.norm(rel_smpl[:, mapped] - rel_bvh[:, mapped],
                                       axis=-1).mean(axis=0)
    scored = mapped.copy()
    scored[SMPL_INDEX["pelvis"]] = False
    error_m = float(np.mean(per_joint[scored]))
    child = [j for j in np.flatnonzero(scored) if mapped_ancestor(src, int(SMPL_PARENTS[j])) != 0]
    anc = [mapped_ancestor(src, int(SMPL_PARENTS[j])) for j in child]
    child, anc = child + [SMPL_INDEX["left_hip"]], anc + [SMPL_INDEX["right_hip"]]
    bone_deg = float(np.degrees(np.mean(_angle_rad(
        posed.joints[:, child] - posed.joints[:, anc], bvh_smpl[:, child] - bvh_smpl[:, anc]))))
    names = tuple(tree.names[s] if s >= 0 else None for s in src)
    logger.info("%s: %d frames, %d/24 joints matched, scale %.3f (%s), mean joint error "
                "%.1f mm, bone angle error %.2f deg", path, bvh.num_frames, int(mapped.sum()),
                body_scale, scale_by, 1000 * error_m, bone_deg)
    motion = native if fps is None else native.resample(fps)
    return RetargetResult(motion, error_m, per_joint, names, float(unit_m), float(body_scale),
                          ground_offset_m, bone_deg, unit_name)


def _angle_rad(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles between vectors (..., 3), radians (atan2 form: accurate near 0 and pi)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1))


def retarget_bvh_folder(folder, model: BodyModel | None = None, fps: float = 30.0) -> list:
    """Every ``*.bvh`` in ``folder`` (sorted by name), retargeted to ``model`` at ``fps``."""
    return [retarget_bvh(p, model=model, fps=fps).motion
            for p in sorted(Path(folder).glob("*.bvh"))]
