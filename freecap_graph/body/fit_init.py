"""Initial SMPL parameters from world joints, without a regressor: the T-pose turned onto
the observed bones, the shape from bone lengths, and gaps in the joints filled in time."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from freecap_graph.body.fit_kinematics import kinematics
from freecap_graph.body.fit_types import NUM_BETAS
from freecap_graph.body.so3 import so3_log
from freecap_graph.core.rotations import min_rotation
from freecap_graph.core.skeleton import NUM_JOINTS

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel


def _kabsch(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations R minimising ``sum_i w_i |R a_i - b_i|^2``; a (C, 3), b (F, C, 3)."""
    h = np.einsum("c,ci,fcj->fij", np.ones(len(a)), a, b * w[..., None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    diag = np.ones((len(b), 3))
    diag[:, 2] = np.where(d == 0, 1.0, d)
    return np.swapaxes(vt, -1, -2) @ (diag[..., :, None] * np.swapaxes(u, -1, -2))


def init_from_joints(model: BodyModel, joints: np.ndarray, beta: np.ndarray | None = None,
                     leaf_theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray]:
    """Initial SMPL parameters without a regressor: the T-pose turned onto the bones.

    Each joint with children gets the global rotation that takes its rest child offsets onto
    the observed ones (Kabsch for several children, the smallest rotation from the parent's
    frame for one child, so twist is inherited). Leaf joints get ``leaf_theta`` (default the
    identity). ``beta`` defaults to the shape whose bone lengths best match the median
    observed ones.

    Args:
        model: body model (24 joints).
        joints: (F, 24, 3) world joints, NaN where missing.
        beta: (10,) shape, or None to fit it to the bone lengths.
        leaf_theta: (24, 3) local axis-angle used for the leaf joints (e.g. a prior mean).
    Returns:
        theta (F, 24, 3), beta (10,), trans (F, 3).
    """
    kin = kinematics(model)
    y = fill_missing_joints(joints)
    F = y.shape[0]
    if beta is None:
        beta = beta_from_bone_lengths(model, joints)
    J_rest = kin.joint_template + kin.joint_shapedirs @ beta
    children = [np.flatnonzero(kin.parents == j) for j in range(NUM_JOINTS)]
    G = np.empty((F, NUM_JOINTS, 3, 3))
    for j in range(NUM_JOINTS):
        ch = children[j]
        Gp = np.broadcast_to(np.eye(3), (F, 3, 3)) if j == 0 else G[:, kin.parents[j]]
        if len(ch) == 0:
            G[:, j] = Gp
            continue
        rest = J_rest[ch] - J_rest[j]                       # (C, 3)
        obs = y[:, ch] - y[:, j, None]                      # (F, C, 3)
        rest_u = rest / np.linalg.norm(rest, axis=-1, keepdims=True)
        n = np.linalg.norm(obs, axis=-1, keepdims=True)
        obs_u = obs / np.where(n > 1e-9, n, 1.0)
        if len(ch) == 1:
            a = np.einsum("fij,j->fi", Gp, rest_u[0])
            G[:, j] = min_rotation(a, obs_u[:, 0]) @ Gp
        else:
            G[:, j] = _kabsch(rest_u, obs_u, np.ones((F, len(ch))))
    R = G.copy()
    R[:, 1:] = np.swapaxes(G[:, kin.parents[1:]], -1, -2) @ G[:, 1:]
    theta = so3_log(R)
    if leaf_theta is not None:
        theta[:, kin.leaves] = leaf_theta[kin.leaves]
    trans = y[:, 0] - J_rest[0]
    return theta, np.asarray(beta, np.float64), trans


def beta_from_bone_lengths(model: BodyModel, joints: np.ndarray, sigma_m: float = 0.01,
                           beta_sigma: float = 1.0, iters: int = 8) -> np.ndarray:
    """(10,) shape whose rest bone lengths best match the median observed bone lengths.

    Gauss-Newton on ``(|J_k - J_parent(k)|(beta) - L_k) / sigma_m`` plus ``beta / beta_sigma``.
    """
    kin = kinematics(model)
    par = kin.parents[1:]
    obs = np.linalg.norm(joints[:, 1:] - joints[:, par], axis=-1)  # (F, 23)
    with np.errstate(all="ignore"):
        L = np.nanmedian(np.where(np.isfinite(obs), obs, np.nan), axis=0)
    ok = np.isfinite(L)
    beta = np.zeros(NUM_BETAS)
    if not np.any(ok):
        return beta
    sd = kin.joint_shapedirs[1:] - kin.joint_shapedirs[par]      # (23, 3, 10)
    for _ in range(iters):
        off = kin.joint_template[1:] - kin.joint_template[par] + sd @ beta
        n = np.linalg.norm(off, axis=-1)
        r = (n - L)[ok] / sigma_m
        Jm = np.einsum("bc,bck->bk", off / n[:, None], sd)[ok] / sigma_m
        A = Jm.T @ Jm + np.eye(NUM_BETAS) / beta_sigma ** 2
        g = Jm.T @ r + beta / beta_sigma ** 2
        beta = beta - np.linalg.solve(A, g)
    return beta


def fill_missing_joints(joints: np.ndarray) -> np.ndarray:
    """Joints with NaN entries filled by linear interpolation in time (edges held); a joint
    missing in every frame takes its parent chain's pelvis-relative rest offset (zeros)."""
    y = np.array(joints, dtype=np.float64)
    F = y.shape[0]
    t = np.arange(F)
    flat = y.reshape(F, -1)
    for c in range(flat.shape[1]):
        ok = np.isfinite(flat[:, c])
        if ok.all():
            continue
        if ok.any():
            flat[:, c] = np.interp(t, t[ok], flat[ok, c])
    y = flat.reshape(y.shape)
    if not np.all(np.isfinite(y)):
        root = np.nanmean(y[:, 0], axis=0) if np.isfinite(y[:, 0]).any() else np.zeros(3)
        y = np.where(np.isfinite(y), y, root)
    return y
