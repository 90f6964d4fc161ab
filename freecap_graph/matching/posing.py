"""Per-frame camera poses from matched pairs, batched over frames.

For each frame, :func:`frame_poses` solves PnP on all pairs present at that frame:

1. PnP (``pnp.method``, no refinement) on every usable pair, keypoints as detected;
2. each pair's orientation (detected or mirrored keypoints) is chosen by reprojection
   under that pose, and frames where a choice changed are re-solved;
3. while two or more pairs remain, the worst pair is left out if its error is above
   ``pnp.frame_outlier_m`` and the frame re-solved (at most ``pnp.max_outlier_drops``
   times per frame);
4. ``cv2.solvePnPRefineLM`` on the remaining correspondences (``pnp.refine_lm``).

Only the OpenCV calls loop over frames; projection and error bookkeeping are vectorised
over (pair, frame, joint). Every arithmetic step is elementwise or a reduction along a
fixed axis, so a frame's result does not depend on which other frames or (absent) pairs
were in the batch: the streaming matcher reproduces the batch matcher exactly.

Errors are mean pixel distances over a pair's common keypoints, times the person's mean
depth over the focal length (metres at the person's depth).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from freecap_graph.matching.params import PcmParams
from freecap_graph.matching.pnp import LM_CRITERIA, PnpStatus, solve_pnp

STATUS_CODES = (PnpStatus.OK, PnpStatus.TOO_FEW_POINTS, PnpStatus.DEGENERATE, PnpStatus.FAILED)
_CODE = {s: i for i, s in enumerate(STATUS_CODES)}


@dataclass(frozen=True, eq=False)
class FramePoses:
    """Poses of F frames from n pairs, and each pair's error under them.

    Attributes:
        status: (F,) int8 index into :data:`STATUS_CODES` (0 = ok).
        R_cw: (F, 3, 3), t_cw: (F, 3) world-to-camera poses (NaN unless ok).
        rms_px: (F,) RMS reprojection error of the used keypoints, pixels.
        mean_err_m: (F,) mean error of the used pairs, metres at depth.
        pair_err_m: (n, F) error of each pair (NaN where not usable), used or not.
    """

    status: np.ndarray
    R_cw: np.ndarray
    t_cw: np.ndarray
    rms_px: np.ndarray
    mean_err_m: np.ndarray
    pair_err_m: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        return self.status == 0


@dataclass(frozen=True, eq=False)
class PosingResult:
    """What :func:`frame_poses` found for F frames from n pairs.

    Attributes:
        poses: the poses and errors.
        pair_used: (n, F) bool. pair_flipped: (n, F) bool (mirrored keypoints fit better).
    """

    poses: FramePoses
    pair_used: np.ndarray
    pair_flipped: np.ndarray


def project_per_frame(R: np.ndarray, t: np.ndarray, K: np.ndarray, X: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Elementwise pinhole projection with one pose per frame.

    Args:
        R: (F, 3, 3), t: (F, 3) world-to-camera poses.
        X: (n, F, J, 3) points.

    Returns:
        uv: (n, F, J, 2) pixels (NaN behind the camera); z: (n, F, J) depths.
    """
    Rb = R[None, :, None]                    # (1, F, 1, 3, 3)
    tb = t[None, :, None]                    # (1, F, 1, 3)
    x0, x1, x2 = X[..., 0], X[..., 1], X[..., 2]
    c = [(Rb[..., i, 0] * x0 + Rb[..., i, 1] * x1) + Rb[..., i, 2] * x2 + tb[..., i]
         for i in range(3)]
    z = c[2]
    inv = np.divide(1.0, z, out=np.full(z.shape, np.nan), where=z > 1e-6)
    u = K[0, 0] * (c[0] * inv) + K[0, 2]
    v = K[1, 1] * (c[1] * inv) + K[1, 2]
    return np.stack([u, v], axis=-1), z


def _seq_sum(a: np.ndarray, axis: int) -> np.ndarray:
    """Sum along ``axis`` in sequential order (independent of zero padding elsewhere)."""
    if a.shape[axis] == 0:
        return np.zeros(a.shape[:axis] + a.shape[axis + 1:])
    return np.take(np.add.accumulate(a, axis=axis), -1, axis=axis)


class _Batch:
    """Arrays shared by the steps of :func:`frame_poses`."""

    def __init__(self, Xp, xp, xfp, present, K, params: PcmParams) -> None:
        self.Xp, self.xp, self.xfp, self.K, self.params = Xp, xp, xfp, K, params
        self.f_px = 0.5 * float(K[0, 0] + K[1, 1])
        fX = np.isfinite(Xp).all(axis=-1)
        self.fX = fX
        self.vn_j = fX & np.isfinite(xp).all(axis=-1)                       # (n, F, J)
        self.vf_j = fX & np.isfinite(xfp).all(axis=-1)
        k = params.pnp.min_pair_points
        self.vn = (self.vn_j.sum(axis=-1) >= k) & present                  # (n, F)
        self.vf = (self.vf_j.sum(axis=-1) >= k) & present & params.keypoints.try_flip
        # frame-major copies for the per-frame OpenCV loops
        self._X_f = np.ascontiguousarray(Xp.transpose(1, 0, 2, 3))          # (F, n, J, 3)
        self._x_f = np.ascontiguousarray(xp.transpose(1, 0, 2, 3))
        self._xf_f = np.ascontiguousarray(xfp.transpose(1, 0, 2, 3))
        self._vn_f = np.ascontiguousarray(self.vn_j.transpose(1, 0, 2))     # (F, n, J)
        self._vf_f = np.ascontiguousarray(self.vf_j.transpose(1, 0, 2))

    def solve_frame(self, f: int, use: np.ndarray, flip: np.ndarray, refine: bool = False,
                    init: tuple | None = None):
        """PnP at frame f on the used pairs -> (code, R, t)."""
        if not use.any():
            return _CODE[PnpStatus.TOO_FEW_POINTS], None, None
        fl = use & flip
        if fl.any():
            m = ((use & ~flip)[:, None] & self._vn_f[f]) | (fl[:, None] & self._vf_f[f])
            x = np.where(fl[:, None, None], self._xf_f[f], self._x_f[f])[m]
        else:
            m = use[:, None] & self._vn_f[f]
            x = self._x_f[f][m]
        X = self._X_f[f][m]
        if init is not None:
            R0, t0 = init
            rvec, _ = cv2.Rodrigues(R0)
            try:
                rvec, tvec = cv2.solvePnPRefineLM(np.ascontiguousarray(X),
                                                  np.ascontiguousarray(x), self.K, None, rvec,
                                                  t0.reshape(3, 1).copy(), LM_CRITERIA)
            except cv2.error:
                return 0, R0, t0
            R, _ = cv2.Rodrigues(rvec)
            if not (np.isfinite(R).all() and np.isfinite(tvec).all()):
                return 0, R0, t0
            return 0, R, tvec.reshape(3)
        # collinear points are only a risk with a single person's keypoints
        r = solve_pnp(X, x, self.K, self.params.pnp, refine=refine, compute_rms=False,
                      check_spread=int(use.sum()) == 1)
        return _CODE[r.status], r.R_cw, r.t_cw

    def errors(self, R, t, cols=None):
        """(en, ef, uv): per-pair errors (metres at depth) with detected / mirrored keypoints."""
        Xp, xp, xfp = self.Xp, self.xp, self.xfp
        vn, vf = self.vn, self.vf
        vn_j, vf_j, fX = self.vn_j, self.vf_j, self.fX
        if cols is not None:
            Xp, xp, xfp = Xp[:, cols], xp[:, cols], xfp[:, cols]
            vn, vf, vn_j, vf_j, fX = vn[:, cols], vf[:, cols], vn_j[:, cols], vf_j[:, cols], \
                fX[:, cols]
        uv, z = project_per_frame(R, t, self.K, Xp)
        zz = np.where(fX & (z > 0), z, 0.0)
        nz = (fX & (z > 0)).sum(axis=-1)
        depth = np.divide(zz.sum(axis=-1), nz, out=np.full(nz.shape, np.nan), where=nz > 0)
        scale = depth / self.f_px

        def mean_err(x, vj, v):
            d = np.sqrt((uv[..., 0] - x[..., 0]) ** 2 + (uv[..., 1] - x[..., 1]) ** 2)
            ok = vj & np.isfinite(d)
            n = ok.sum(axis=-1)
            s = np.where(ok, d, 0.0).sum(axis=-1)
            e = np.divide(s, n, out=np.full(n.shape, np.inf), where=n > 0) * scale
            return np.where(v & np.isfinite(e), e, np.inf)

        return mean_err(xp, vn_j, vn), mean_err(xfp, vf_j, vf), uv

    def frame_errors(self, f: int, R: np.ndarray, t: np.ndarray):
        """(en, ef) at one frame: the lean version of :meth:`errors` for the outlier loop."""
        X = self.Xp[:, f]                                                   # (n, J, 3)
        Xc = X @ R.T + t
        z = Xc[..., 2]
        inv = np.divide(1.0, z, out=np.full(z.shape, np.nan), where=z > 1e-6)
        u = self.K[0, 0] * Xc[..., 0] * inv + self.K[0, 2]
        v = self.K[1, 1] * Xc[..., 1] * inv + self.K[1, 2]
        good = self.fX[:, f] & (z > 0)
        nz = good.sum(axis=-1)
        depth = np.divide(np.where(good, z, 0.0).sum(axis=-1), nz, out=np.full(nz.shape, np.nan),
                          where=nz > 0)
        out = []
        for x, vj, vv in ((self.xp[:, f], self.vn_j[:, f], self.vn[:, f]),
                          (self.xfp[:, f], self.vf_j[:, f], self.vf[:, f])):
            d = np.sqrt((u - x[..., 0]) ** 2 + (v - x[..., 1]) ** 2)
            ok = vj & np.isfinite(d)
            n = ok.sum(axis=-1)
            e = np.divide(np.where(ok, d, 0.0).sum(axis=-1), n, out=np.full(n.shape, np.inf),
                          where=n > 0) * depth / self.f_px
            out.append(np.where(vv & np.isfinite(e), e, np.inf))
        return out[0], out[1]


def frame_poses(Xp: np.ndarray, xp: np.ndarray, xfp: np.ndarray, present: np.ndarray,
                K: np.ndarray, params: PcmParams, init: PosingResult | None = None
                ) -> PosingResult:
    """Camera pose of every frame from the pairs present in it (see module docstring).

    Args:
        Xp: (n, F, J, 3) LiDAR joints of each pair's LiDAR track (NaN = missing).
        xp, xfp: (n, F, J, 2) the camera track's keypoints as detected and mirrored.
        present: (n, F) bool, both tracks of the pair are present at the frame.
        K: (3, 3) intrinsics (undistorted pixels).
        params: PCM parameters.
        init: the result of steps 1-3 on the same inputs (a call with ``refine_lm`` off);
            only step 4 is run from it, which gives exactly the full computation.

    Returns:
        :class:`PosingResult`; frames without a usable pair get status ``too_few_points``.
    """
    n, F = present.shape
    b = _Batch(Xp, xp, xfp, present, K, params)
    pp = params.pnp
    usable = b.vn | b.vf
    if init is not None:
        status = init.poses.status.copy()
        R, t = init.poses.R_cw.copy(), init.poses.t_cw.copy()
        use, flip = init.pair_used.copy(), init.pair_flipped.copy()
        ok = status == 0
        return _finish(b, params, usable, ok, status, R, t, use, flip)
    flip = ~b.vn & b.vf
    use = usable.copy()
    status = np.full(F, _CODE[PnpStatus.TOO_FEW_POINTS], np.int8)
    R = np.full((F, 3, 3), np.nan)
    t = np.full((F, 3), np.nan)
    for f in np.flatnonzero(usable.any(axis=0)).tolist():
        code, Rf, tf = b.solve_frame(f, use[:, f], flip[:, f])
        status[f] = code
        if code == 0:
            R[f], t[f] = Rf, tf
    ok = status == 0
    use &= ok[None, :]
    en, ef, _ = b.errors(R, t)
    # 2. orientation of each pair
    if params.keypoints.try_flip:
        new_flip = np.where(use, ef < en, flip)
        changed = np.flatnonzero(((new_flip != flip) & use).any(axis=0)).tolist()
        for f in changed:
            code, Rf, tf = b.solve_frame(f, use[:, f], new_flip[:, f])
            if code == 0:
                R[f], t[f] = Rf, tf
                flip[:, f] = new_flip[:, f]
        if changed:
            en[:, changed], ef[:, changed], _ = b.errors(R[changed], t[changed], changed)
    err = np.where(flip, ef, en)
    # 3. leave out pairs that do not reproject, worst first
    worst_err = np.where(use, err, -np.inf).max(axis=0) if n else np.zeros(F)
    need = np.flatnonzero((use.sum(axis=0) >= 2) & (worst_err > pp.frame_outlier_m)).tolist()
    for f in need:
        for _ in range(pp.max_outlier_drops):
            if use[:, f].sum() < 2:
                break
            e = np.where(use[:, f], err[:, f], -np.inf)
            w = int(np.argmax(e))
            if not e[w] > pp.frame_outlier_m:
                break
            trial = use[:, f].copy()
            trial[w] = False
            code, Rf, tf = b.solve_frame(f, trial, flip[:, f])
            if code != 0:
                break
            use[:, f], R[f], t[f] = trial, Rf, tf
            en[:, f], ef[:, f] = b.frame_errors(f, Rf, tf)
            err[:, f] = np.where(flip[:, f], ef[:, f], en[:, f])
    return _finish(b, params, usable, ok, status, R, t, use, flip)


def _finish(b: _Batch, params: PcmParams, usable, ok, status, R, t, use, flip
            ) -> PosingResult:
    """Step 4 (LM refinement) and the final errors."""
    pp = params.pnp
    F = len(status)
    xp, xfp = b.xp, b.xfp
    # 4. LM refinement
    if pp.refine_lm:
        for f in np.flatnonzero(ok).tolist():
            _, R[f], t[f] = b.solve_frame(f, use[:, f], flip[:, f], init=(R[f], t[f]))
    en, ef, uv = b.errors(R, t)
    if params.keypoints.try_flip:
        flip = np.where(use, flip, ef < en)
    err = np.where(flip, ef, en)
    err = np.where(usable & ok[None] & np.isfinite(err), err, np.nan)
    # RMS over used keypoints, in pixels
    xo = np.where(flip[..., None, None], xfp, xp)
    vj = np.where(flip[..., None], b.vf_j, b.vn_j) & use[..., None]
    r2 = (uv[..., 0] - xo[..., 0]) ** 2 + (uv[..., 1] - xo[..., 1]) ** 2
    r2 = np.where(vj, r2, 0.0)
    cnt = vj.sum(axis=-1)                                           # (n, F)
    tot = _seq_sum(r2.sum(axis=-1), axis=0)
    num = cnt.sum(axis=0)
    rms = np.sqrt(np.divide(tot, num, out=np.full(F, np.nan), where=num > 0))
    e_used = np.where(use, err, 0.0)
    n_used = use.sum(axis=0)
    mean_err = np.divide(_seq_sum(e_used, axis=0), n_used, out=np.full(F, np.nan),
                         where=n_used > 0)
    rms[~ok] = np.nan
    mean_err[~ok] = np.nan
    return PosingResult(FramePoses(status, R, t, rms, mean_err, err), use & ok[None],
                        flip & usable)
