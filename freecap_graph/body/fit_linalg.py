"""The linear algebra of the SMPL fit: one damped Gauss-Newton step of its normal equations."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from freecap_graph.body.so3 import bmv


def damped_step(lin: tuple[np.ndarray, ...], lam: float, tdiag: np.ndarray,
                temporal_apply: Callable[[np.ndarray], np.ndarray] | None, cg_max_iters: int,
                cg_rel_tol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Levenberg-Marquardt step of the fit's normal equations, by preconditioned CG.

    The system is ``[[Hff + T + D, Hfb], [Hfb^T, Hbb + Db]] [dx; db] = -[gf; gb]``: frame
    blocks ``Hff``, the temporal coupling ``T`` (an operator), the shared beta block, and the
    damping ``D = lam * max(diag(Hff) + tdiag, 1e-6)`` (``Db`` alike on ``Hbb``). The
    preconditioner solves the block-diagonal "arrowhead" part (``T`` replaced by its
    approximate diagonal ``tdiag``) exactly by a Schur complement on beta; without temporal
    terms that is the exact solution and CG does not run.

    Args:
        lin: ``(Hff (F, n, n), gf (F, n), Hfb (F, n, 10), Hbb (10, 10), gb (10,))``.
        lam: damping factor.
        tdiag: (F, n) approximate diagonal of ``T``.
        temporal_apply: ``x (F, n) -> T x``, or None where there are no temporal terms.
        cg_max_iters: conjugate-gradient iterations at most.
        cg_rel_tol: stop when the residual norm falls below this fraction of the rhs norm.
    Returns:
        dx (F, n), db (10,), and the CG iterations run.
    """
    Hff, gf, Hfb, Hbb, gb = lin
    n = gf.shape[1]
    idx = np.arange(n)
    Dff = lam * np.maximum(Hff[:, idx, idx] + tdiag, 1e-6)
    Hd = Hff.copy()
    Hd[:, idx, idx] += Dff
    Hbb_d = Hbb + np.diag(lam * np.maximum(np.diag(Hbb), 1e-6))
    Pd = Hd.copy()
    Pd[:, idx, idx] += tdiag
    Pinv = np.linalg.inv(Pd)
    PinvHfb = Pinv @ Hfb                                                    # (F, n, 10)
    S = Hbb_d - np.tensordot(Hfb, PinvHfb, axes=([0, 1], [0, 1]))
    S_inv = np.linalg.inv(S)
    HfbT = np.swapaxes(Hfb, 1, 2)
    has_temporal = temporal_apply is not None

    def matvec(x, b):
        yx = bmv(Hd, x) + Hfb @ b
        if has_temporal:
            yx += temporal_apply(x)
        yb = np.tensordot(Hfb, x, axes=([0, 1], [0, 1])) + Hbb_d @ b
        return yx, yb

    def precond(rx, rb):
        z = bmv(Pinv, rx)
        zb = S_inv @ (rb - np.tensordot(HfbT, z, axes=([0, 2], [0, 1])))
        return z - PinvHfb @ zb, zb

    bx, bb = -gf, -gb
    x, b = precond(bx, bb)
    if not has_temporal:  # the preconditioner is the exact inverse
        return x, b, 0
    ax, ab = matvec(x, b)
    rx, rb = bx - ax, bb - ab
    zx, zb = precond(rx, rb)
    px, pb = zx.copy(), zb.copy()
    rz = float(np.vdot(rx, zx) + rb @ zb)
    tol2 = (cg_rel_tol ** 2) * float(np.vdot(bx, bx) + bb @ bb)
    cg_iters = 0
    for _ in range(cg_max_iters):
        if float(np.vdot(rx, rx) + rb @ rb) <= tol2:
            break
        cg_iters += 1
        qx, qb = matvec(px, pb)
        pq = float(np.vdot(px, qx) + pb @ qb)
        if pq <= 0:
            break
        alpha = rz / pq
        x += alpha * px
        b += alpha * pb
        rx -= alpha * qx
        rb -= alpha * qb
        zx, zb = precond(rx, rb)
        rz_new = float(np.vdot(rx, zx) + rb @ zb)
        px = zx + (rz_new / rz) * px
        pb = zb + (rz_new / rz) * pb
        rz = rz_new
    return x, b, cg_iters
