"""Kinematic constants of a body model as the SMPL fit needs them, and d joints / d beta."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from freecap_graph.body.fit_types import NUM_BETAS
from freecap_graph.core.skeleton import NUM_JOINTS

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Model constants the fit needs (precomputed once per model)."""

    parents: np.ndarray            # (24,)
    joint_template: np.ndarray     # (24, 3)
    joint_shapedirs: np.ndarray    # (24, 3, 10)
    anc_or_self: np.ndarray        # (24, 24) bool [k, j]: j is k or an ancestor of k
    strict_anc: np.ndarray         # (24, 24) bool [k, j]: j is a strict ancestor of k
    leaves: np.ndarray             # joints with no children


def kinematics(model: BodyModel) -> Kinematics:
    """The fit's constants of ``model`` (24 joints in the SMPL tree)."""
    par = np.asarray(model.parents, dtype=np.int64)
    J = len(par)
    anc = np.eye(J, dtype=bool)
    for k in range(1, J):
        anc[k] |= anc[par[k]]
    strict = anc & ~np.eye(J, dtype=bool)
    has_child = np.zeros(J, bool)
    has_child[par[1:]] = True
    return Kinematics(par, np.asarray(model.joint_template, np.float64),
                      np.asarray(model.joint_shapedirs[..., :NUM_BETAS], np.float64),
                      anc, strict, np.flatnonzero(~has_child))


def beta_jacobian(kin: Kinematics, G: np.ndarray) -> np.ndarray:
    """(F, 24, 3, 10) d p_k / d beta."""
    F = G.shape[0]
    D = np.empty((F, NUM_JOINTS, 3, NUM_BETAS))
    sd = kin.joint_shapedirs
    D[:, 0] = sd[0]
    for k in range(1, NUM_JOINTS):
        q = kin.parents[k]
        D[:, k] = D[:, q] + G[:, q] @ (sd[k] - sd[q])
    return D
