"""SMPL refinement by model fitting: theta, beta and trans against world-frame joints.

Everything here is numpy/scipy (no torch). ``fit_smpl`` minimises, over all frames at once,

- joints: ``huber(|p_tk - y_tk| / sigma_joint_m)`` for every observed joint (NaN = missing);
- points (optional): point-to-plane distance from each LiDAR point to its nearest mesh vertex
  (full resolution, found coarse-to-fine, re-matched after LM steps 1, 2, 4, 8, 16),
  ``huber(n . (x - v) / sigma_point_m)``;
- pose prior: a Gaussian on every local (non-root) rotation, ``|L_j (log R_tj - mu_j)|^2``,
  learned from the procedural motions (``scripts/build_smpl_pose_prior.py``); a rotation none
  of whose descendants is observed in a frame gets it at 0.05x, so that gaps are bridged by
  the temporal terms rather than pulled to the mean pose;
- shape prior: ``|beta / beta_prior_sigma|^2`` (beta is in population standard deviations);
- temporal smoothness: the second difference of every rotation (in its tangent space) and of
  the translation, divided by ``dt^2`` and by ``sigma_rot_accel_deg_s2`` /
  ``sigma_trans_accel_m_s2``.

The optimiser is Levenberg-Marquardt on the manifold (``R <- R exp(G^T w)``), vectorised over
frames. Jacobians are analytic and exact (tests compare them with central differences):
a joint k below joint j moves by ``-[p_k - p_j]_x w`` for a rotation increment ``w`` of j in
world axes; an LBS vertex by the weighted sum of that over the joints that skin it; the
tangent-space second differences use the SO(3) right/left Jacobians.
The normal equations (frame blocks + shared beta + a pentadiagonal temporal coupling) are
solved by preconditioned conjugate gradients; the preconditioner solves the block-diagonal
"arrowhead" part (frames + beta, without the temporal off-diagonals) exactly by a Schur
complement on beta.

Which rotations are optimised: all joints with children. The five leaf joints (feet, head,
hands), which no joint position sees, keep their initial value (the regressor's, or the prior
mean) unless ``optimise_leaves`` is set.

Frames: inputs and outputs are in the world (LiDAR) frame, z up. ``theta[:, 0]`` is the
global orientation, which absorbs the model's y-up canonical frame. ``trans`` has SMPL
meaning: ``joints = FK(theta, beta) + trans`` with FK rotating about the rest pelvis, so the
pelvis is at ``J_0(beta) + trans``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from freecap_graph.body.fit_init import init_from_joints
from freecap_graph.body.fit_kinematics import Kinematics, beta_jacobian, kinematics
from freecap_graph.body.fit_linalg import damped_step
from freecap_graph.body.fit_surface import (
    point_surface,
    prepare_points,
    skin_vertices,
)
from freecap_graph.body.fit_types import NUM_BETAS, FitInputError, FitParams, FitResult
from freecap_graph.body.pose_prior import PosePrior, load_pose_prior
from freecap_graph.body.so3 import bmv, right_jacobian_inv, so3_log
from freecap_graph.core.rotations import axis_angle_to_matrix, skew
from freecap_graph.core.skeleton import NUM_JOINTS

if TYPE_CHECKING:
    from freecap_graph.body.model import BodyModel

# The fit's entry points. ``init_from_joints`` and ``load_pose_prior`` live in ``fit_init``
# and ``pose_prior``; they are named here too because callers reach them as ``fit.<name>``.
__all__ = ["FitInputError", "FitParams", "FitResult", "PosePrior", "fit_smpl",
           "init_from_joints", "load_pose_prior"]

logger = logging.getLogger(__name__)

_REASSOCIATE_AFTER = (1, 2, 4, 8, 16)  # LM steps after which points are matched again
_UNSEEN_PRIOR_SCALE = 0.05  # prior scale (in sigma^-1) for a rotation with nothing seen below


def _fk(kin: Kinematics, R: np.ndarray, beta: np.ndarray, trans: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Global rotations G (F, 24, 3, 3), joints p (F, 24, 3) and rest joints (24, 3)."""
    J_rest = kin.joint_template + kin.joint_shapedirs @ beta
    F = R.shape[0]
    G = np.empty_like(R)
    p = np.empty((F, NUM_JOINTS, 3))
    G[:, 0] = R[:, 0]
    p[:, 0] = J_rest[0] + trans
    off = J_rest[1:] - J_rest[kin.parents[1:]]
    for k in range(1, NUM_JOINTS):
        q = kin.parents[k]
        G[:, k] = G[:, q] @ R[:, k]
        p[:, k] = p[:, q] + G[:, q] @ off[k - 1]
    return G, p, J_rest


def _huber_weight(s: np.ndarray, k: float) -> np.ndarray:
    return np.where(s <= k, 1.0, k / np.maximum(s, 1e-12))


def _huber_cost(s: np.ndarray, k: float) -> np.ndarray:
    """0.5 * rho(s) with rho(s) = s^2 inside, 2 k s - k^2 outside (IRLS-consistent)."""
    return 0.5 * np.where(s <= k, s * s, 2 * k * s - k * k)


class _Problem:
    """State and linearisation of one fit (internal).

    Per-frame variables: ``[dtrans (3), w_a (3) for each optimised joint a]``, where ``w_a``
    is the rotation increment of joint a expressed in world axes: ``R_a <- R_a exp(G_a^T w_a)``
    (G_a the joint's global rotation), i.e. the subtree below a turns by ``exp(w_a)`` about
    the joint. A joint k below a then moves by ``-[p_k - p_a]_x w_a``.
    """

    def __init__(self, model: BodyModel, joints: np.ndarray, points, rate_hz: float,
                 params: FitParams, prior: PosePrior | None, optimise_leaves: bool,
                 prior_mean_theta: np.ndarray | None = None) -> None:
        self.kin = kinematics(model)
        self.p = params
        self.F = joints.shape[0]
        self.y = np.nan_to_num(joints)
        self.y_ok = np.all(np.isfinite(joints), axis=-1)                    # (F, 24)
        self.dt = 1.0 / rate_hz
        leaves = set(self.kin.leaves.tolist())
        self.act = np.array([j for j in range(NUM_JOINTS)
                             if optimise_leaves or j not in leaves], dtype=np.int64)
        self.A = len(self.act)
        self.n = 3 + 3 * self.A
        self.pts = prepare_points(points, self.F, params.max_points_per_frame)
        self.surf = point_surface(model, params.num_surface_vertices) if self.pts is not None \
            else None
        self.L_prior = None
        # prior on the optimised local joints (root excluded): positions in self.act
        self.prior_pos = np.array([i for i, j in enumerate(self.act) if j >= 1], np.int64)
        if prior is not None and params.prior_sigma_scale > 0:
            L = prior.whitening(params.prior_sigma_scale, params.prior_min_sigma_deg)
            self.L_prior = L[self.act[self.prior_pos] - 1]
            self.mu_prior = prior.mean[self.act[self.prior_pos] - 1]
            if prior_mean_theta is not None:  # per-frame mean (e.g. the regressor's pose)
                self.mu_prior = np.asarray(prior_mean_theta)[:, self.act[self.prior_pos]]
            # A rotation none of whose descendants is observed in a frame (an occluded limb,
            # a missing frame) is left to the temporal terms: its prior is scaled down, so
            # that it does not pull the gap towards the mean pose.
            seen = (self.y_ok.astype(np.float64) @ self.kin.strict_anc.astype(np.float64)) > 0
            self.prior_w = np.where(seen[:, self.act[self.prior_pos]], 1.0,
                                    _UNSEEN_PRIOR_SCALE)
        # masks [k, a]: joint k moves with the rotation of optimised joint a
        self.strict = self.kin.strict_anc[:, self.act]
        # related pairs (i <= j, one joint an ancestor-or-self of the other; c = the deeper)
        pi, pj, pcs = [], [], []
        for i_, a in enumerate(self.act):
            for j_ in range(i_, self.A):
                b = self.act[j_]
                if self.kin.anc_or_self[b, a] or self.kin.anc_or_self[a, b]:
                    pi.append(i_)
                    pj.append(j_)
                    pcs.append(j_ if self.kin.anc_or_self[b, a] else i_)
        self.pair_i, self.pair_j, self.pair_c = (np.asarray(x, np.int64) for x in (pi, pj, pcs))
        r3 = np.arange(3)
        self.pair_rows = (3 + 3 * self.pair_i)[:, None, None] + r3[None, :, None] + 0 * r3
        self.pair_cols = (3 + 3 * self.pair_j)[:, None, None] + r3[None, None, :] + 0 * r3[:, None]
        self.pair_off = self.pair_i != self.pair_j
        self.pair_rows_t = np.swapaxes(self.pair_rows[self.pair_off], -1, -2)
        self.pair_cols_t = np.swapaxes(self.pair_cols[self.pair_off], -1, -2)
        self.S = self.strict.astype(np.float64)
        self.sub = self.kin.anc_or_self[:, self.act].astype(np.float64)         # (24, A)
        s_rot = np.deg2rad(params.sigma_rot_accel_deg_s2) * self.dt ** 2
        s_tr = params.sigma_trans_accel_m_s2 * self.dt ** 2
        self.w_tr = 1.0 / s_tr ** 2 if (self.F >= 3 and params.sigma_trans_accel_m_s2 > 0) \
            else 0.0
        self.w_rot = 1.0 / s_rot ** 2 if (self.F >= 3 and params.sigma_rot_accel_deg_s2 > 0) \
            else 0.0
        self.corr = None  # point -> subset-vertex correspondences, (F, M)
        self.G = None     # global rotations at the linearisation point

    # -- evaluation --------------------------------------------------------------------

    def evaluate(self, R, beta, trans, need_jac: bool):
        """Cost (and, if asked, the normal-equation pieces) at (R, beta, trans)."""
        kin, prm, F, n = self.kin, self.p, self.F, self.n
        G, p, J_rest = _fk(kin, R, beta, trans)
        cost = 0.0
        # joints
        rj = p - self.y
        s = np.where(self.y_ok, np.linalg.norm(rj, axis=-1) / prm.sigma_joint_m, 0.0)
        cost += float(np.sum(_huber_cost(s, prm.joint_huber_k)))
        # points
        if self.pts is not None:
            X, ok = self.pts
            if self.corr is None:
                self.update_correspondences(G, p, J_rest, beta)
            v, nv = skin_vertices(self.surf, G, p, J_rest, beta, self.corr)            # (F, M, 3)
            rp = np.sum(nv * (X - v), axis=-1) / prm.sigma_point_m              # (F, M)
            sp = np.where(ok, np.abs(rp), 0.0)
            cost += float(np.sum(_huber_cost(sp, prm.point_huber_k)))
        # pose prior
        if self.L_prior is not None:
            phi = so3_log(R[:, self.act[self.prior_pos]])                          # (F, P, 3)
            rpr = bmv(self.L_prior, phi - self.mu_prior) * self.prior_w[..., None]
            cost += 0.5 * float(np.sum(rpr ** 2))
        # shape prior
        cost += 0.5 * float(np.sum((beta / prm.beta_prior_sigma) ** 2))
        # temporal
        if self.w_tr > 0 or self.w_rot > 0:
            a_tr, a_rot, phi_rel = self._accel(R, trans)
            cost += 0.5 * (self.w_tr * float(np.sum(a_tr ** 2))
                           + self.w_rot * float(np.sum(a_rot ** 2)))
        if not need_jac:
            return cost, p
        self.G = G[:, self.act]
        Hff = np.zeros((F, n, n))
        gf = np.zeros((F, n))
        # joints (normal equations from moments, see _joint_normal_equations)
        w = _huber_weight(s, prm.joint_huber_k) * self.y_ok / prm.sigma_joint_m ** 2
        Jb = beta_jacobian(kin, G)                                             # (F,24,3,10)
        Hfb = self._joint_normal_equations(p, rj, w, Jb, Hff, gf)
        Jb2 = Jb.reshape(F, -1, NUM_BETAS)
        Jbw = Jb2 * np.repeat(w, 3, axis=1)[..., None]
        Hbb = np.eye(NUM_BETAS) / prm.beta_prior_sigma ** 2 + \
            np.tensordot(Jbw, Jb2, axes=([0, 1], [0, 1]))
        gb = beta / prm.beta_prior_sigma ** 2 + \
            np.tensordot(Jbw, rj.reshape(F, -1), axes=([0, 1], [0, 1]))
        # points
        if self.pts is not None:
            Hbb_pt, gb_pt = self._point_terms(G, p, J_rest, beta, v, nv, rp, sp, Hff, gf, Hfb)
            Hbb = Hbb + Hbb_pt
            gb = gb + gb_pt
        # pose prior: d phi / d w = Jr^-1(phi) G^T (3x3 blocks on the diagonal)
        if self.L_prior is not None:
            Gp = self.G[:, self.prior_pos]
            Jpr = (self.L_prior @ right_jacobian_inv(phi) @ np.swapaxes(Gp, -1, -2)
                   * self.prior_w[..., None, None])
            Hpr = np.swapaxes(Jpr, -1, -2) @ Jpr
            gpr = bmv(np.swapaxes(Jpr, -1, -2), rpr)
            for i, a in enumerate(self.prior_pos):
                c = 3 + 3 * a
                Hff[:, c:c + 3, c:c + 3] += Hpr[:, i]
                gf[:, c:c + 3] += gpr[:, i]
        # temporal: gradient here; the Hessian part is applied as an operator in solve()
        if self.w_tr > 0 or self.w_rot > 0:
            gf[:, :3] += self._d2t(self.w_tr * a_tr)
            if self.w_rot > 0:
                self._temporal_jacobians(phi_rel)
                gf[:, 3:] += self._rot_grad(self.w_rot * a_rot).reshape(F, -1)
        return cost, p, (Hff, gf, Hfb, Hbb, gb)

    def _joint_normal_equations(self, p, rj, w, Jb, Hff, gf) -> np.ndarray:
        """Joint terms of the normal equations, written into Hff (F, n, n), gf (F, n).

        The Jacobian of joint k is ``[I, -[p_k - p_a]_x for each optimised strict ancestor
        a]``; with ``[u]_x^T [v]_x = (u.v) I - v u^T`` the block of two related joints a, b
        (one an ancestor of the other, c the deeper one) is
        ``sum_k w_k ((d_ka . d_kb) I - d_kb d_ka^T)`` over the strict descendants k of c, a
        function of the weighted moments of p_k below c; unrelated joints share no
        descendant and their block is zero. Returns Hfb (F, n, 10).
        """
        F, A = self.F, self.A
        S = self.S

        def below(X: np.ndarray) -> np.ndarray:
            """(F, 24, ...) -> (F, A, ...): sums over the strict descendants of each a."""
            tail = X.shape[2:]
            Y = np.swapaxes(X.reshape(F, NUM_JOINTS, -1), 1, 2) @ S            # (F, D, A)
            return np.swapaxes(Y, 1, 2).reshape((F, A) + tail)

        pc = p - p[:, :1]                                # differences only: centre for accuracy
        pa = pc[:, self.act]                                                    # (F, A, 3)
        wr = w[..., None] * rj                                                  # (F, 24, 3)
        wp = w[..., None] * pc
        M0 = w @ S                                                              # (F, A)
        mom = below(np.concatenate([wp, (wp[..., :, None] * pc[..., None, :]).reshape(F, -1, 9),
                                    wr, np.cross(pc, wr)], axis=-1))           # (F, A, 18)
        M1, M2 = mom[..., :3], mom[..., 3:12].reshape(F, A, 3, 3)
        Rs, Cr = mom[..., 12:15], mom[..., 15:18]
        # translation rows
        idx3 = np.arange(3)
        Hff[:, idx3, idx3] = np.sum(w, axis=1)[:, None]
        Hta = -skew(M1 - M0[..., None] * pa)                                   # (F, A, 3, 3)
        Hff[:, :3, 3:] = np.swapaxes(Hta, 1, 2).reshape(F, 3, 3 * A)
        Hff[:, 3:, :3] = np.swapaxes(Hff[:, :3, 3:], 1, 2)
        # rotation blocks of related pairs
        i, j, c = self.pair_i, self.pair_j, self.pair_c
        m0, m1, m2 = M0[:, c], M1[:, c], M2[:, c]
        a_, b_ = pa[:, i], pa[:, j]
        dot = (np.trace(m2, axis1=-2, axis2=-1) - np.sum((a_ + b_) * m1, -1)
               + m0 * np.sum(a_ * b_, -1))
        outer = (m2 - m1[..., :, None] * a_[..., None, :] - b_[..., :, None] * m1[..., None, :]
                 + m0[..., None, None] * b_[..., :, None] * a_[..., None, :])
        Hab = dot[..., None, None] * np.eye(3) - outer                          # (F, P, 3, 3)
        Hff[:, self.pair_rows, self.pair_cols] = Hab
        off = self.pair_off
        Hff[:, self.pair_cols_t, self.pair_rows_t] = np.swapaxes(Hab[:, off], -1, -2)
        # gradient: J_a^T r_k = (p_k - p_a) x r_k
        gf[:, :3] += np.sum(wr, axis=1)
        gf[:, 3:] += (Cr - np.cross(pa, Rs)).reshape(F, -1)
        # beta coupling: rows trans = sum w Jb; rows a = sum s w (p_k x Jb_k) - p_a x sum s w Jb_k
        wJb = np.swapaxes(w[..., None, None] * Jb, 2, 3)                        # (F,24,10,3)
        Hfb = np.empty((F, self.n, NUM_BETAS))
        Hfb[:, :3] = np.swapaxes(np.sum(wJb, axis=1), 1, 2)
        QP = below(np.concatenate([np.cross(pc[:, :, None, :], wJb), wJb], axis=-1))
        Q, P = QP[..., :3], QP[..., 3:]                                         # (F, A, 10, 3)
        Hfb[:, 3:] = np.swapaxes(Q - np.cross(pa[:, :, None, :], P), 2, 3).reshape(
            F, 3 * A, NUM_BETAS)
        return Hfb

    def update_correspondences(self, G, p, J_rest, beta) -> None:
        """Nearest full-resolution vertex of every point, per frame.

        Two stages: the nearest coarse vertex (brute force, chunked), then the nearest of its
        rest-pose neighbourhood (``fit_surface.CANDIDATES_PER_COARSE`` full vertices),
        placed with their dominant joint's transform.
        """
        X, ok = self.pts
        F, M = ok.shape
        surf = self.surf
        coarse, _ = skin_vertices(surf, G, p, J_rest, beta, surf.coarse)               # (F, S, 3)
        near = np.zeros((F, M), dtype=np.int64)
        chunk = max(1, 2_000_000 // max(1, M * coarse.shape[1]))
        for f0 in range(0, F, chunk):
            sl = slice(f0, f0 + chunk)
            d2 = (np.sum(coarse[sl] ** 2, -1)[:, None, :]
                  - 2 * X[sl] @ np.swapaxes(coarse[sl], 1, 2))
            near[sl] = np.argmin(d2, axis=-1)
        cand = surf.candidates[near]                                            # (F, M, C)
        fi = np.arange(F)[:, None, None]
        k = surf.dominant[cand]
        v_rest = (surf.v_template + surf.shapedirs @ beta)[cand]
        pos = bmv(G[fi, k], v_rest - J_rest[k]) + p[fi, k]                     # (F, M, C, 3)
        best = np.argmin(np.sum((pos - X[:, :, None]) ** 2, axis=-1), axis=-1)
        self.corr = np.take_along_axis(cand, best[..., None], axis=-1)[..., 0]

    def _point_terms(self, G, p, J_rest, beta, v, nv, rp, sp, Hff, gf, Hfb
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Add the point terms to the frame blocks in place; return their beta blocks.

        The matched vertex is ``v = sum_k w_k T_k`` with ``T_k = G_k (v_rest - J_k) + p_k``;
        turning joint a by ``w`` moves every ``T_k`` of its subtree about ``p_a``, so
        ``dv/dw_a = -[sum_{k below-or-at a} w_k T_k - (sum w_k) p_a]_x`` (exact). The normal
        turns with the vertex's dominant joint, ``dn/dw_a = w x n`` for a at or above it.
        """
        kin, prm, F = self.kin, self.p, self.F
        X, ok = self.pts
        M = ok.shape[1]
        surf = self.surf
        W = surf.weights[self.corr]                                             # (F, M, 24)
        v_rest = surf.v_template[self.corr] + surf.shapedirs[self.corr] @ beta  # (F, M, 3)
        t = p - bmv(G, J_rest)                                                 # (F, 24, 3)
        T = (np.swapaxes((G.reshape(F, -1, 3) @ np.swapaxes(v_rest, 1, 2)).reshape(
            F, NUM_JOINTS, 3, M), 1, 3).swapaxes(2, 3) + t[:, None])            # (F,M,24,3)
        sub = self.sub
        U = np.swapaxes(np.swapaxes(W[..., None] * T, 2, 3) @ sub, 2, 3)        # (F, M, A, 3)
        Ws = W @ sub                                                            # (F, M, A)
        d = U - Ws[..., None] * p[:, None, self.act, :]
        # row of n.(x - v): -n^T dv = n^T [d]_x w  =>  n x d; the normal adds n x (x - v)
        rows = np.cross(nv[:, :, None, :], d)
        dom = surf.dominant[self.corr]                                          # (F, M)
        rows += (np.cross(nv, X - v)[:, :, None, :]
                 * kin.anc_or_self[dom][:, :, self.act][..., None])
        Jr = np.concatenate([-nv, rows.reshape(F, M, -1)], axis=-1) / prm.sigma_point_m
        wgt = _huber_weight(sp, prm.point_huber_k) * ok
        JrwT = np.swapaxes(Jr * wgt[..., None], 1, 2)                           # (F, n, M)
        Hff += JrwT @ Jr
        gf += bmv(JrwT, rp)
        # beta: dv/dbeta = sum_k w_k (G_k (S_v - dJ_k) + dp_k)
        Db = beta_jacobian(kin, G)                                             # (F,24,3,10)
        Xk = Db - G @ kin.joint_shapedirs                                       # (F,24,3,10)
        Rb = (W @ G.reshape(F, NUM_JOINTS, 9)).reshape(F, M, 3, 3)
        dvb = Rb @ surf.shapedirs[self.corr] + (W @ Xk.reshape(F, NUM_JOINTS, -1)).reshape(
            F, M, 3, NUM_BETAS)
        Jb = -(nv[..., None, :] @ dvb)[..., 0, :] / prm.sigma_point_m
        Hfb += JrwT @ Jb
        Jbw = Jb * wgt[..., None]
        return (np.tensordot(Jbw, Jb, axes=([0, 1], [0, 1])),
                np.tensordot(Jbw, rp, axes=([0, 1], [0, 1])))

    def _accel(self, R: np.ndarray, trans: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Second differences of the translation (F-2, 3) and of the rotations in their
        tangent space (F-2, A, 3), and the inter-frame rotations ``log(R_t^T R_t+1)``
        (F-1, A, 3)."""
        Ra = R[:, self.act]
        phi = so3_log(np.swapaxes(Ra[:-1], -1, -2) @ Ra[1:])
        return trans[2:] - 2 * trans[1:-1] + trans[:-2], phi[1:] - phi[:-1], phi

    def _temporal_jacobians(self, phi: np.ndarray) -> None:
        """``d phi_t = B_t w_t+1 - C_t w_t`` with ``B = Jr^-1(phi) G_t+1^T``,
        ``C = Jl^-1(phi) G_t^T`` (exact first order; w in world axes)."""
        GT = np.swapaxes(self.G, -1, -2)
        self.B = right_jacobian_inv(phi) @ GT[1:]
        self.C = right_jacobian_inv(-phi) @ GT[:-1]

    def _rot_grad(self, wa: np.ndarray) -> np.ndarray:
        """J^T of the rotation accelerations applied to ``wa`` (F-2, A, 3) -> (F, A, 3)."""
        u = np.zeros((wa.shape[0] + 1,) + wa.shape[1:])                        # d/d phi
        u[1:] += wa
        u[:-1] -= wa
        BT, CT = np.swapaxes(self.B, -1, -2), np.swapaxes(self.C, -1, -2)
        out = np.zeros((self.F,) + wa.shape[1:])
        out[1:] += bmv(BT, u)
        out[:-1] -= bmv(CT, u)
        return out

    @staticmethod
    def _d2t(a: np.ndarray) -> np.ndarray:
        """D2^T a: (F-2, ...) -> (F, ...)."""
        out = np.zeros((a.shape[0] + 2,) + a.shape[1:])
        out[:-2] += a
        out[1:-1] -= 2 * a
        out[2:] += a
        return out

    # -- linear algebra ----------------------------------------------------------------

    def temporal_apply(self, x: np.ndarray) -> np.ndarray:
        """The temporal Gauss-Newton Hessian ``J^T W J`` applied to x (F, n)."""
        F = self.F
        out = np.zeros_like(x)
        if self.w_tr > 0:
            t = x[:, :3]
            out[:, :3] = self._d2t(self.w_tr * (t[2:] - 2 * t[1:-1] + t[:-2]))
        if self.w_rot > 0:
            w = x[:, 3:].reshape(F, self.A, 3)
            dphi = bmv(self.B, w[1:]) - bmv(self.C, w[:-1])                   # (F-1, A, 3)
            out[:, 3:] = self._rot_grad(self.w_rot * (dphi[1:] - dphi[:-1])).reshape(F, -1)
        return out

    def temporal_diag(self) -> np.ndarray:
        """(F, n) approximate diagonal of the temporal Hessian, for the preconditioner
        (B, C ~ rotations, which an isotropic weight does not see)."""
        c = np.zeros(self.F)
        if self.F >= 3:
            c[:-2] += 1
            c[1:-1] += 4
            c[2:] += 1
        w = np.full(self.n, self.w_rot)
        w[:3] = self.w_tr
        return c[:, None] * w[None]

    def solve(self, lin, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Damped step (dx (F, n), db (10,)) by PCG with an arrowhead preconditioner
        (``fit_linalg.damped_step``)."""
        has_temporal = self.w_tr > 0 or self.w_rot > 0
        x, b, self.cg_iters = damped_step(lin, lam, self.temporal_diag(),
                                          self.temporal_apply if has_temporal else None,
                                          self.p.cg_max_iters, self.p.cg_rel_tol)
        return x, b

    def retract(self, R, beta, trans, dx, db):
        R2 = R.copy()
        w = dx[:, 3:].reshape(self.F, self.A, 3)
        delta = bmv(np.swapaxes(self.G, -1, -2), w)                            # local axes
        R2[:, self.act] = R[:, self.act] @ axis_angle_to_matrix(delta)
        return R2, beta + db, trans + dx[:, :3]


def fit_smpl(model: BodyModel, joints: np.ndarray, init_theta: np.ndarray,
             init_beta: np.ndarray, init_trans: np.ndarray, *,
             points: Sequence[np.ndarray | None] | None = None, rate_hz: float = 10.0,
             params: FitParams = FitParams(), prior: PosePrior | None = None,
             optimise_leaves: bool = False,
             prior_mean_theta: np.ndarray | None = None) -> FitResult:
    """Refine SMPL parameters of one person against world joints (and LiDAR points).

    Args:
        model: body model with 24 joints in the SMPL tree.
        joints: (F, 24, 3) observed world joints, metres; NaN where missing.
        init_theta: (F, 24, 3) initial local axis-angle (joint 0: world orientation).
        init_beta: (10,) initial shape.
        init_trans: (F, 3) initial translation (SMPL meaning).
        points: optional list of F arrays (N_f, 3) (or None entries) of the person's world
            LiDAR points.
        rate_hz: frame rate, for the temporal terms.
        params: noise model and optimiser settings.
        prior: pose prior; None disables it.
        optimise_leaves: also optimise the 5 leaf rotations (feet, head, hands), which only
            points can see. Off by default: with a few dozen points per frame they are
            poorly determined and the fit got worse with them (V Err) in our tests.
        prior_mean_theta: (F, 24, 3) per-frame mean of the pose prior instead of the prior's
            own mean (its covariance is kept), e.g. the regressor's rotations.
    Returns:
        FitResult.
    """
    t0 = time.perf_counter()
    F = joints.shape[0]
    if not rate_hz > 0:
        raise FitInputError(f"rate_hz must be > 0, got {rate_hz}")
    prob = _Problem(model, joints, points, rate_hz, params, prior, optimise_leaves,
                    prior_mean_theta)
    R = axis_angle_to_matrix(np.asarray(init_theta, np.float64))
    beta = np.asarray(init_beta, np.float64).copy()
    trans = np.asarray(init_trans, np.float64).copy()
    cost, p, lin = prob.evaluate(R, beta, trans, True)
    history = [cost]
    lam = 1e-4
    it = 0
    for it in range(1, params.max_iters + 1):
        accepted = False
        for _ in range(8):
            dx, db = prob.solve(lin, lam)
            R2, b2, t2 = prob.retract(R, beta, trans, dx, db)
            cost2, _ = prob.evaluate(R2, b2, t2, False)
            if np.isfinite(cost2) and cost2 <= cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            break
        rel = (cost - cost2) / max(cost, 1e-300)
        R, beta, trans = R2, b2, t2
        lam = max(lam / 10.0, 1e-8)
        reassociate = prob.pts is not None and it in _REASSOCIATE_AFTER
        if reassociate:
            prob.corr = None  # match the points to the moved surface again
        cost, p, lin = prob.evaluate(R, beta, trans, True)
        history.append(cost)
        if rel < params.rel_tol and not reassociate:
            break
    theta = so3_log(R)
    res = np.linalg.norm(p - prob.y, axis=-1)
    cnt = prob.y_ok.sum(axis=1)
    res_f = np.where(cnt > 0, np.sum(np.where(prob.y_ok, res, 0.0), axis=1)
                     / np.maximum(cnt, 1), np.nan)
    dt = time.perf_counter() - t0
    logger.debug("fit_smpl: %d frames, %d iterations, cost %.4g -> %.4g, %.3f s", F, it,
                 history[0], history[-1], dt)
    return FitResult(theta, beta, trans, p, res_f, tuple(history), it, dt)
