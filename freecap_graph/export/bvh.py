"""SMPL parameters -> a BVH skeleton and motion (pure numpy).

The BVH written here is **Y-up**, metres, right-handed (the Biovision default and what
Blender's importer expects with its default axes *Forward -Z, Up Y*):

- The skeleton is the SMPL-24 tree with SMPL's own joint names (``Pelvis``, ``L_Hip``...,
  see ``SMPL_BVH_NAMES``), in depth-first order. Its rest pose is the body model's T-pose:
  ``OFFSET`` of a joint = ``rest_joints(beta)[j] - rest_joints(beta)[parent(j)]`` in the
  model's canonical frame (y up, facing +z, left = +x). The root's ``OFFSET`` is zero, so
  its position channels are its position in the BVH world whichever way a reader combines
  the two.
- ``Pelvis`` has 6 channels, 3 positions then 3 rotations; every other joint 3 rotation
  channels. Rotation channels are intrinsic Euler angles in degrees in the listed order
  (``Zrotation Xrotation Yrotation`` means ``R = Rz @ Rx @ Ry``). The order is chosen per
  joint, among the six Tait-Bryan orders, as the one whose middle angle stays furthest from
  +-90 deg (gimbal lock) over the clip, so that the curves stay smooth in an animation
  editor; any order represents the rotation exactly. Local rotations are SMPL's ``theta``
  unchanged; only the root carries the z-up -> y-up change of world axes.
- Leaf joints (``Head``, ``L/R_Foot``, ``L/R_Hand``) end in an ``End Site`` half a bone long
  along their incoming bone; End Sites are cosmetic (they give the last bones a length).
- BVH world = ``W_YUP_FROM_ZUP @`` LiDAR world: ``(x, y, z)_bvh = (x, z, -y)_world``. Blender
  imports it with its default axes back into the z-up world exactly.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from freecap_graph.core.rotations import axis_angle_to_matrix
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.io.bvh import BvhMotion

# SMPL's joint names (as in its FBX/Maya rig), index-aligned with SMPL24.joint_names.
SMPL_BVH_NAMES = (
    "Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle", "R_Ankle",
    "Spine3", "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head", "L_Shoulder",
    "R_Shoulder", "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand",
)
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
# Intrinsic Tait-Bryan sequences (scipy upper-case notation), in order of preference on ties.
EULER_ORDERS = ("ZXY", "ZYX", "YXZ", "YZX", "XYZ", "XZY")
END_SITE_FRACTION = 0.5

# (x, y, z)_bvh = W_YUP_FROM_ZUP @ (x, y, z)_world; the inverse of the simulator's
# canonical-to-world rotation (freecap_graph.sim.scene.R_YUP_TO_ZUP).
W_YUP_FROM_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

_PARENTS = np.asarray(SMPL24.parents, dtype=np.int64)


def depth_first_order(parents: np.ndarray = _PARENTS) -> np.ndarray:
    """(J,) joint indices in depth-first pre-order, children in index order."""
    children: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            children[p].append(j)
    order: list[int] = []
    stack = [int(j) for j in np.flatnonzero(np.asarray(parents) < 0)][::-1]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(children[j][::-1])
    return np.asarray(order, dtype=np.int64)


def smpl_to_bvh(theta_w: np.ndarray, trans_w: np.ndarray, rest_joints: np.ndarray,
                fps: float) -> tuple[BvhMotion, np.ndarray]:
    """A Y-up BVH of an SMPL motion given in the z-up world (AMASS semantics).

    Args:
        theta_w: (T, 24, 3) axis-angle, radians, local to the parent; ``theta_w[:, 0]`` maps
            the canonical (y-up) body into the z-up world.
        trans_w: (T, 3) translation, metres: world joints = ``FK(theta_w, beta) + trans_w``
            with FK about the rest pelvis.
        rest_joints: (24, 3) the body model's rest joints for the person's ``beta``
            (``model.rest_joints(beta)``), canonical frame, metres.
        fps: frame rate; ``Frame Time`` is ``1 / fps``.

    Returns:
        motion: the BVH skeleton and motion (module docs for conventions).
        order: (24,) SMPL-24 index of each BVH joint (BVH joint ``k`` is SMPL joint
            ``order[k]``).
    """
    theta_w = np.asarray(theta_w, dtype=np.float64)
    trans_w = np.asarray(trans_w, dtype=np.float64)
    rest = np.asarray(rest_joints, dtype=np.float64)
    J = SMPL24.num_joints
    if theta_w.ndim != 3 or theta_w.shape[1:] != (J, 3):
        raise ValueError(f"theta_w: expected shape (T, {J}, 3), got {theta_w.shape}")
    T = theta_w.shape[0]
    if trans_w.shape != (T, 3):
        raise ValueError(f"trans_w: expected shape ({T}, 3), got {trans_w.shape}")
    if rest.shape != (J, 3):
        raise ValueError(f"rest_joints: expected shape ({J}, 3), got {rest.shape}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: must be positive, got {fps}")

    order = depth_first_order()
    new_index = np.empty(J, dtype=np.int64)
    new_index[order] = np.arange(J)
    parents = np.array([new_index[_PARENTS[j]] if _PARENTS[j] >= 0 else -1 for j in order])
    offsets = np.zeros((J, 3))
    for k, j in enumerate(order):
        if _PARENTS[j] >= 0:
            offsets[k] = rest[j] - rest[_PARENTS[j]]

    R = axis_angle_to_matrix(theta_w)  # (T, J, 3, 3)
    R[:, 0] = W_YUP_FROM_ZUP @ R[:, 0]
    root_pos = (rest[0] + trans_w) @ W_YUP_FROM_ZUP.T
    columns = [root_pos]
    channels = []
    for k, j in enumerate(order):
        seq, angles = euler_angles_deg(R[:, j])
        rot_channels = tuple(f"{axis}rotation" for axis in seq)
        channels.append(POSITION_CHANNELS + rot_channels if k == 0 else rot_channels)
        columns.append(angles)
    motion = np.concatenate(columns, axis=1)

    has_child = np.zeros(J, dtype=bool)
    has_child[parents[parents >= 0]] = True
    leaves = np.flatnonzero(~has_child)
    bvh = BvhMotion(
        joint_names=tuple(SMPL_BVH_NAMES[j] for j in order), parents=parents,
        offsets=offsets, channels=tuple(channels), frame_time_s=1.0 / float(fps), motion=motion,
        end_site_parents=leaves, end_site_offsets=END_SITE_FRACTION * offsets[leaves])
    return bvh, order


def euler_angles_deg(R: np.ndarray) -> tuple[str, np.ndarray]:
    """Intrinsic Euler angles of one joint's rotations over a clip, furthest from gimbal lock.

    Args:
        R: (T, 3, 3) rotation matrices.
    Returns:
        seq: the chosen sequence, e.g. ``"ZXY"`` (``R = Rz(a) @ Rx(b) @ Ry(c)``).
        angles: (T, 3) degrees ``(a, b, c)``, each channel unwrapped in time (whole turns
            change no rotation; unwrapping keeps the curves continuous).
    """
    rot = Rotation.from_matrix(R)
    best_seq, best_angles, best_margin = "", None, -np.inf
    for seq in EULER_ORDERS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # gimbal lock: scored away below
            a = rot.as_euler(seq, degrees=True)
        margin = 90.0 - float(np.max(np.abs(a[:, 1])))
        if margin > best_margin + 1e-9:
            best_seq, best_angles, best_margin = seq, a, margin
    return best_seq, np.unwrap(best_angles, period=360.0, axis=0)
