"""Points on the soles of a body model, carried rigidly by the ankle and toe joints.

Used to put posed bodies on the ground (y = 0 in the canonical frame of
``freecap_graph.body.motion``): procedural clips and retargeted BVH clips.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from freecap_graph.body.motion import SMPL_INDEX
from freecap_graph.core.skeleton import NUM_JOINTS

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel


@dataclass(frozen=True)
class Soles:
    """Points on both soles, each carried rigidly by the ankle or toe (SMPL ``foot``) joint.

    Attributes:
        rest_m: (P, 3) rest positions (mesh vertices within 5 cm of the lowest vertex, below
            the ankles, every third), metres.
        joint: (P,) SMPL joint carrying each point (toe points: ahead of the foot joint).
        side: (P,) 0 for the left foot, 1 for the right.
        leg_m: rest height of the hip joints above the lowest vertex, metres.
    """

    rest_m: np.ndarray
    joint: np.ndarray
    side: np.ndarray
    leg_m: float


def sole_points(model: BodyModel, beta: np.ndarray) -> Soles:
    rest = model.rest_joints(beta)
    verts = model.forward(np.zeros((1, NUM_JOINTS, 3)), beta, np.zeros((1, 3)),
                          return_vertices=True).vertices[0]
    sole_y = float(verts[:, 1].min())
    pts, joint, sides = [], [], []
    for k, side in enumerate(("left", "right")):
        ankle, toe = rest[SMPL_INDEX[f"{side}_ankle"]], rest[SMPL_INDEX[f"{side}_foot"]]
        near = np.abs(verts[:, 0] - ankle[0]) < 0.12
        sel = np.flatnonzero(near & (verts[:, 1] < min(sole_y + 0.05, ankle[1])))[::3]
        pts.append(verts[sel])
        joint.append(np.where(verts[sel, 2] > toe[2], SMPL_INDEX[f"{side}_foot"],
                              SMPL_INDEX[f"{side}_ankle"]))
        sides.append(np.full(len(sel), k))
    hip_y = 0.5 * (rest[SMPL_INDEX["left_hip"], 1] + rest[SMPL_INDEX["right_hip"], 1])
    return Soles(np.concatenate(pts), np.concatenate(joint), np.concatenate(sides),
                 hip_y - sole_y)


def posed_soles(soles: Soles, model: BodyModel, beta: np.ndarray,
                transforms: np.ndarray) -> np.ndarray:
    """(T, P, 3) sole points for (T, 24, 4, 4) joint transforms (``BodyOutput``)."""
    rest_j = model.rest_joints(beta)[soles.joint]
    carried = transforms[:, soles.joint]  # (T, P, 4, 4)
    return (np.einsum("tpab,pb->tpa", carried[..., :3, :3], soles.rest_m - rest_j)
            + carried[..., :3, 3])
