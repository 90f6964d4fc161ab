"""Person stage of the online estimator: a vectorised fixed-lag Kalman smoother.

Given the camera poses, people are independent, and with Point3 joints the model is
linear except for the projection. Each joint of each person is a constant-velocity chain
(state [position; velocity], white-noise acceleration, the continuous-time counterpart of
the offline graph's 3-frame factor). Per LiDAR frame:

- predict all chains at once;
- update with the LiDAR keypoint (linear) and every camera keypoint (iterated EKF: the
  projection is relinearised ``iterations`` times, with Huber IRLS weights as GTSAM's
  robust model uses), in information form so any number of cameras folds in;
- a Rauch-Tung-Striebel pass over the last ``lag`` frames gives the lag-end estimate.

Measured against per-person iSAM2 fixed-lag smoothers in BENCHMARKS.md: same inputs,
about two orders of magnitude less time per frame.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M, projection_jacobians
from freecap_graph.io.config import check_non_negative, check_positive, require


@dataclass(frozen=True)
class CameraRows:
    """One camera's keypoints of one person at one frame, as the bank's update reads them.

    Attributes:
        wTc: (4, 4) camera-to-world pose; K: (3, 3) intrinsics.
        joint_idx: (M,) joint each keypoint measures.
        uv_px: (M, 2) keypoints; sigma_px: (M,) their sigmas, inf for unusable ones.
        offset_m: (M, 3) offset of each keypoint from its joint (keypoint = joint + offset).
    """

    wTc: np.ndarray
    K: np.ndarray
    joint_idx: np.ndarray
    uv_px: np.ndarray
    sigma_px: np.ndarray
    offset_m: np.ndarray


@dataclass(frozen=True)
class KalmanParams:
    """Attributes:
        sigma_accel_mps2: white-noise acceleration density of a joint; a float, or a
            (24,) tuple with one value per joint.
        init_sigma_vel_mps: initial velocity uncertainty of a new track.
        huber_k: Huber threshold in sigmas for camera keypoints.
        iterations: iterated-EKF relinearisations of the projection.
        max_gap_s: a track unseen this long is dropped.
        gate_sigmas: camera keypoints whose innovation is further than this many sigmas
            (Mahalanobis, prediction covariance included) are rejected as outliers.
        bone_sigma_m: sigma of the bone-length pseudo-measurements.
        lidar_common_sigma_m: a LiDAR front-end's error is mostly common to the person (a
            global translation, BENCHMARKS.md): per person, a bias ``c`` (per axis sigma,
            stationary AR(1) of ``lidar_common_corr_time_s``) shared by all its joints,
            so that the LiDAR keypoint is joint + c + its own error (the ``sigma_m`` given
            to ``step`` is then that relative part). Cameras see the joints, not c: without
            it their correction of the joints they see leaves the others (the pelvis) with
            the common error, and root-relative error grows. 0: no bias (``sigma_m`` is
            the whole error).
        lidar_common_corr_time_s: correlation time of the bias.
    """

    sigma_accel_mps2: float | tuple[float, ...] = 8.0
    init_sigma_vel_mps: float = 1.5
    huber_k: float = 1.345
    iterations: int = 2
    max_gap_s: float = 1.0
    gate_sigmas: float = 5.0
    bone_sigma_m: float = 0.02
    lidar_common_sigma_m: float = 0.0
    lidar_common_corr_time_s: float = 1.0

    def __post_init__(self) -> None:
        accel = np.atleast_1d(np.asarray(self.sigma_accel_mps2, float))
        require(accel.size > 0 and bool(np.all(accel > 0)), "sigma_accel_mps2",
                f"must be > 0, got {self.sigma_accel_mps2!r}")
        check_positive(self, "init_sigma_vel_mps", "huber_k", "iterations", "max_gap_s",
                       "gate_sigmas", "bone_sigma_m", "lidar_common_corr_time_s")
        check_non_negative(self, "lidar_common_sigma_m")


def finite0(x: np.ndarray) -> np.ndarray:
    """``x`` with NaN (and inf) as 0 (``np.nan_to_num`` without its large-value fill, and
    several times faster on the small arrays of one frame)."""
    return np.where(np.isfinite(x), x, 0.0)


def inv3(A: np.ndarray) -> np.ndarray:
    """Inverse of a stack of 3 x 3 matrices (..., 3, 3), in closed form (the adjugate over
    the determinant): several times faster than LAPACK on the small blocks of a frame."""
    a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    d, e, f = A[..., 1, 0], A[..., 1, 1], A[..., 1, 2]
    g, h, i = A[..., 2, 0], A[..., 2, 1], A[..., 2, 2]
    co = np.empty(A.shape)
    co[..., 0, 0], co[..., 0, 1], co[..., 0, 2] = e * i - f * h, c * h - b * i, b * f - c * e
    co[..., 1, 0], co[..., 1, 1], co[..., 1, 2] = f * g - d * i, a * i - c * g, c * d - a * f
    co[..., 2, 0], co[..., 2, 1], co[..., 2, 2] = d * h - e * g, b * g - a * h, a * e - b * d
    det = a * co[..., 0, 0] + b * co[..., 1, 0] + c * co[..., 2, 0]
    return co / det[..., None, None]


def _cv_model(dt: float, q) -> tuple[np.ndarray, np.ndarray]:
    """Transition (6, 6) and process noise: (6, 6) for a scalar density ``q``, (J, 6, 6)
    for a (J,) array of them."""
    I3 = np.eye(3)
    F = np.block([[I3, dt * I3], [np.zeros((3, 3)), I3]])
    B = np.block([[dt ** 3 / 3 * I3, dt ** 2 / 2 * I3], [dt ** 2 / 2 * I3, dt * I3]])
    q = np.asarray(q, float)
    return F, (q[..., None, None] * B if q.ndim else q * B)


@dataclass
class _Frame:
    k: int
    x_f: np.ndarray      # (S, 24, 6) filtered
    P_f: np.ndarray      # (S, 24, 6, 6)
    x_p: np.ndarray      # predicted into this frame
    P_p: np.ndarray
    F: np.ndarray        # (6, 6) transition into this frame
    Lam_p: np.ndarray    # (S, 24, 6, 6) inverse of P_p (reused by the RTS pass)
    reset: np.ndarray    # (S,) bool: the slot (re)started here: no smoothing across
    alive: np.ndarray    # (S,) bool
    slot_of: dict        # track id -> slot at this frame
    C: np.ndarray | None = None   # (S, 24, 6, 6) RTS gain into the next frame, once it is in


class KalmanBank:
    """Fixed-lag smoother for every joint of every person at once (vectorised).

    Tracks occupy slots; a slot's chains are predicted through frames where the track is
    briefly missing and restart (no smoothing across) when a track is new or was gone
    longer than ``max_gap_s``.
    """

    def __init__(self, params: KalmanParams, lag_frames: int, capacity: int = 16):
        self.params = params
        self.lag = max(int(lag_frames), 1)
        self.S = capacity
        self.hist: deque[_Frame] = deque(maxlen=self.lag + 1)
        self.slot_of: dict[int, int] = {}
        self.last_seen: dict[int, float] = {}
        self.t_last: float | None = None
        # the per-person LiDAR bias: mean (S, 3) and covariance (S, 3, 3)
        self.c = np.zeros((capacity, 3))
        self.Pc = np.tile(np.eye(3) * params.lidar_common_sigma_m ** 2, (capacity, 1, 1))

    def _grow(self) -> None:
        S0, S1 = self.S, self.S * 2

        def pad(a, fill=0.0):
            out = np.full((S1,) + a.shape[1:], fill, dtype=a.dtype)
            out[:S0] = a
            return out
        for f in self.hist:
            f.x_f, f.x_p = pad(f.x_f), pad(f.x_p)
            f.P_f, f.P_p, f.Lam_p = pad(f.P_f), pad(f.P_p), pad(f.Lam_p)
            f.reset, f.alive = pad(f.reset, True), pad(f.alive, False)
            if f.C is not None:
                f.C = pad(f.C)
        self.c = pad(self.c)
        self.Pc = np.concatenate([self.Pc, np.tile(
            np.eye(3) * self.params.lidar_common_sigma_m ** 2, (S1 - S0, 1, 1))])
        self.S = S1

    def _vague(self, n: int, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.zeros((n, 6))
        x[:, :3] = centre
        P = np.zeros((n, 6, 6))
        P[:, :3, :3] = np.eye(3) * 10.0 ** 2
        P[:, 3:, 3:] = np.eye(3) * self.params.init_sigma_vel_mps ** 2
        return x, P

    def step(self, k: int, t: float, lidar: dict[int, tuple[np.ndarray, np.ndarray]],
             cams: dict[int, list[CameraRows]], bone_lengths: dict[int, np.ndarray] | None = None,
             bones: tuple[tuple[int, int], ...] = ()) -> None:
        """One LiDAR frame.

        Args:
            lidar: track id -> (z (24, 3) with NaN for missing, sigma_m (24,) with inf).
            cams: track id -> its camera keypoints this frame.
        """
        p = self.params
        # retire tracks unseen for too long, admit new ones
        for tid in [x for x, ts in self.last_seen.items() if t - ts > p.max_gap_s]:
            self.slot_of.pop(tid)
            self.last_seen.pop(tid)
        reset = np.zeros(self.S, bool)
        for tid in lidar:
            if tid not in self.slot_of:
                used = set(self.slot_of.values())
                free = next((s for s in range(self.S) if s not in used), None)
                if free is None:
                    self._grow()
                    reset = np.concatenate([reset, np.zeros(self.S - len(reset), bool)])
                    free = next(s for s in range(self.S) if s not in used)
                self.slot_of[tid] = free
                reset[free] = True
            self.last_seen[tid] = t
        S = self.S
        alive = np.zeros(S, bool)
        alive[list(self.slot_of.values())] = True
        if self.hist and self.t_last is not None:
            Fm, Q = _cv_model(t - self.t_last, np.asarray(p.sigma_accel_mps2, float) ** 2)
            last = self.hist[-1]
            x_p = last.x_f @ Fm.T
            P_p = Fm @ last.P_f @ Fm.T + Q
        else:
            Fm = np.eye(6)
            x_p, P_p = self._vague(S * 24, np.zeros(3))
            x_p, P_p = x_p.reshape(S, 24, 6), P_p.reshape(S, 24, 6, 6)
            reset[:] = True
        for tid, sl in self.slot_of.items():
            if reset[sl]:
                z, sg = lidar[tid]
                ok = np.isfinite(z[:, 0]) & np.isfinite(sg)
                centre = np.nanmean(z[ok], axis=0) if ok.any() else np.zeros(3)
                xv, Pv = self._vague(24, centre)
                xv[:, :3] = np.where(ok[:, None], np.nan_to_num(z), centre)
                x_p[sl], P_p[sl] = xv, Pv
        # information-form update: LiDAR (linear) + cameras (iterated EKF, Huber IRLS);
        # only the slots in use are inverted
        act = np.flatnonzero(alive)
        Lam0 = np.zeros_like(P_p)
        Lam0[act] = np.linalg.inv(P_p[act])
        eta0 = np.einsum("sjab,sjb->sja", Lam0, x_p)
        # LiDAR keypoints as (S, 24) arrays: z (0 where missing), variance, valid
        Z = np.zeros((S, 24, 3))
        var_l = np.ones((S, 24))
        ok_l = np.zeros((S, 24), bool)
        for tid, (z, sg) in lidar.items():
            sl = self.slot_of[tid]
            ok = np.isfinite(z[:, 0]) & np.isfinite(sg)
            ok_l[sl] = ok
            Z[sl] = np.where(ok[:, None], z, 0.0)
            var_l[sl] = np.where(ok, sg, 1.0) ** 2
        common = p.lidar_common_sigma_m > 0
        if common:
            # the bias: AR(1) prediction; a restarted slot starts from its prior
            sc2 = p.lidar_common_sigma_m ** 2
            a = math.exp(-(t - self.t_last) / p.lidar_common_corr_time_s) \
                if self.t_last is not None else 0.0
            c_p = a * self.c
            Pc_p = a * a * self.Pc + (1.0 - a * a) * sc2 * np.eye(3)
            c_p[reset] = 0.0
            Pc_p[reset] = sc2 * np.eye(3)
            c_f, Pc_f = c_p, Pc_p

        if not common:
            # LiDAR information per joint, the same at every iteration
            w = np.where(ok_l, 1.0 / var_l, 0.0)
            Lam_l = np.zeros((S, 24, 6, 6))
            eta_l = np.zeros((S, 24, 6))
            Lam_l[:, :, :3, :3] = np.eye(3) * w[..., None, None]
            eta_l[:, :, :3] = Z * w[..., None]
        # flatten camera observations: rows (slot, joint, uv, sigma, camera, offset), in
        # order, then gate them all at once against the prediction
        slots: list[int] = []
        parts: list[CameraRows] = []
        for tid, lst in cams.items():
            if tid not in self.slot_of or tid not in lidar:
                continue
            sl = self.slot_of[tid]
            for c in lst:
                ok = np.isfinite(c.sigma_px) & np.isfinite(c.uv_px[:, 0])
                if ok.any():
                    slots.append(sl)
                    parts.append(CameraRows(c.wTc, c.K, c.joint_idx[ok], c.uv_px[ok],
                                            c.sigma_px[ok], c.offset_m[ok]))
        rows = bool(parts)
        x = x_p.copy()
        n_iter = max(p.iterations, 1) if rows else 1
        if rows:
            b_sl = np.concatenate([np.full(len(r.joint_idx), sl) for sl, r in zip(slots, parts)])
            b_j = np.concatenate([r.joint_idx for r in parts])
            b_uv = np.concatenate([r.uv_px for r in parts])
            b_sig = np.concatenate([r.sigma_px for r in parts])
            b_d = np.concatenate([r.offset_m for r in parts])
            b_T = np.concatenate([np.broadcast_to(r.wTc, (len(r.joint_idx), 4, 4)) for r in parts])
            b_K = np.concatenate([np.broadcast_to(r.K, (len(r.joint_idx), 3, 3)) for r in parts])
            # innovation gate: S = H P H^T + sigma^2 I (2 x 2, inverted in closed form)
            uvh, H, zc = projection_jacobians(b_T, b_K, x_p[b_sl, b_j, :3] + b_d)
            Sm = H @ P_p[b_sl, b_j, :3, :3] @ np.swapaxes(H, 1, 2)
            Sm[:, 0, 0] += b_sig ** 2
            Sm[:, 1, 1] += b_sig ** 2
            r = b_uv - uvh
            det = Sm[:, 0, 0] * Sm[:, 1, 1] - Sm[:, 0, 1] * Sm[:, 1, 0]
            m2 = (Sm[:, 1, 1] * r[:, 0] ** 2 - (Sm[:, 0, 1] + Sm[:, 1, 0]) * r[:, 0] * r[:, 1]
                  + Sm[:, 0, 0] * r[:, 1] ** 2) / det
            g = (m2 <= p.gate_sigmas ** 2) & (zc > MIN_DEPTH_M)
            rows = bool(g.any())
            n_iter = max(p.iterations, 1) if rows else 1
            b_sl, b_j, b_uv, b_sig, b_d, b_T, b_K = (a[g] for a in (b_sl, b_j, b_uv, b_sig, b_d,
                                                                   b_T, b_K))
        for _ in range(n_iter):
            Lam = Lam0.copy()
            eta = eta0.copy()
            if rows:
                Xb = x[b_sl, b_j, :3]
                uvh, H, zc = projection_jacobians(b_T, b_K, Xb + b_d)
                r = b_uv - uvh
                e = np.linalg.norm(r, axis=-1) / b_sig
                w = np.where(e <= p.huber_k, 1.0, p.huber_k / np.maximum(e, 1e-9)) / b_sig ** 2
                w = np.where(zc > MIN_DEPTH_M, w, 0.0)
                JtJ = np.einsum("nai,naj->nij", H, H) * w[:, None, None]
                Jtr = np.einsum("nai,na->ni", H, r + np.einsum("naj,nj->na", H, Xb)) * w[:, None]
                np.add.at(Lam, (b_sl, b_j, slice(0, 3), slice(0, 3)), JtJ)
                np.add.at(eta, (b_sl, b_j, slice(0, 3)), Jtr)
            P_f = P_p.copy()
            x = x_p.copy()
            if common:
                # the bias from every joint's LiDAR keypoint, each joint marginalised: its
                # prediction and camera evidence say z - c ~ N(m, P_o + R) (exact for the
                # linearised model); then the joints given the bias, as a Kalman update of
                # the position block (3 x 3 inverses only)
                c_f, Pc_f = c_p.copy(), Pc_p.copy()
                P_o = np.linalg.inv(Lam[act])
                x_o = np.einsum("sjab,sjb->sja", P_o, eta[act])
                Ppos, okj = P_o[..., :3, :3], ok_l[act][..., None, None]
                G = inv3(Ppos + var_l[act][..., None, None] * np.eye(3)) * okj
                Pc_inv = inv3(Pc_p[act])
                eta_c = np.einsum("sab,sb->sa", Pc_inv, c_p[act]) + \
                    np.einsum("sjab,sjb->sa", G, Z[act] - x_o[..., :3])
                Pc_f[act] = inv3(Pc_inv + G.sum(1))
                c_f[act] = np.einsum("sab,sb->sa", Pc_f[act], eta_c)
                # LiDAR keypoint minus the bias, its covariance added to the keypoint's
                G2 = inv3(Ppos + var_l[act][..., None, None] * np.eye(3) + Pc_f[act][:, None]) * okj
                Kg = P_o[..., :, :3] @ G2                                   # (s, 24, 6, 3)
                innov = Z[act] - c_f[act][:, None] - x_o[..., :3]
                x[act] = x_o + np.einsum("sjab,sjb->sja", Kg, innov)
                P_f[act] = P_o - Kg @ P_o[..., :3, :]
            else:
                Lam += Lam_l
                eta += eta_l
                P_f[act] = np.linalg.inv(Lam[act])
                x[act] = np.einsum("sjab,sjb->sja", P_f[act], eta[act])
        if bone_lengths and bones:
            self._apply_bones(x, P_f, bone_lengths, bones)
        # slots without a LiDAR observation this frame are pure predictions
        seen = np.zeros(S, bool)
        seen[[self.slot_of[t_] for t_ in lidar]] = True
        x = np.where(seen[:, None, None], x, x_p)
        P_f = np.where(seen[:, None, None, None], P_f, P_p)
        if common:
            self.c = np.where(seen[:, None], c_f, c_p)
            self.Pc = np.where(seen[:, None, None], Pc_f, Pc_p)
        if self.hist:
            # the RTS gain of the previous frame depends on it and this one only: once
            last = self.hist[-1]
            C = last.P_f @ Fm.T @ Lam0
            last.C = np.where(reset[:, None, None, None], 0.0, C)
        self.hist.append(_Frame(k, x, P_f, x_p, P_p, Fm, Lam0, reset, alive, dict(self.slot_of)))
        self.t_last = t

    def _apply_bones(self, x: np.ndarray, P: np.ndarray, lengths: dict[int, np.ndarray],
                     bones: tuple[tuple[int, int], ...]) -> None:
        """Bone-length pseudo-measurements on each person's filtered positions (in place).

        Gauss-Newton on 72 position dims per person with the per-joint filtered covariance
        as the prior; positions and their covariance blocks are replaced, and velocities
        follow through each joint's position-velocity cross-covariance. Cross-joint
        covariance created by the constraint is not kept (block-diagonal approximation).
        """
        tids = [t for t in lengths if t in self.slot_of and np.isfinite(lengths[t]).any()]
        if not tids:
            return
        sl = np.array([self.slot_of[t] for t in tids])
        L = np.stack([lengths[t] for t in tids])                  # (n, B)
        a = np.array([b[0] for b in bones])
        c = np.array([b[1] for b in bones])
        Ppp = P[sl, :, :3, :3]                                     # (n, 24, 3, 3)
        W = inv3(Ppp)
        x0 = x[sl, :, :3].copy()
        xv = x0.copy()
        n = len(sl)
        w_b = np.where(np.isfinite(L), 1.0 / self.params.bone_sigma_m ** 2, 0.0)
        Lf = np.nan_to_num(L)
        jj = np.arange(24)
        every = slice(None)
        for it in range(2):
            # blocks of H (n, 24, 3, 24, 3) and g (n, 24, 3), filled by index (no Python
            # loop over joints and bones: this ran at every frame)
            H = np.zeros((n, 24, 3, 24, 3))
            H[:, jj, :, jj, :] = np.swapaxes(W, 0, 1)              # (24, n, 3, 3)
            g = -np.einsum("njab,njb->nja", W, xv - x0)
            d = xv[:, c] - xv[:, a]                                # (n, B, 3)
            ln = np.maximum(np.linalg.norm(d, axis=-1), 1e-6)
            u = d / ln[..., None]                                  # d|d| / d p_c
            r = ln - Lf                                            # residual (n, B)
            uu = np.swapaxes(np.einsum("nba,nbc->nbac", u, u) * w_b[..., None, None], 0, 1)
            np.add.at(H, (every, c, every, c, every), uu)         # uu: (B, n, 3, 3)
            np.add.at(H, (every, a, every, a, every), uu)
            np.add.at(H, (every, c, every, a, every), -uu)
            np.add.at(H, (every, a, every, c, every), -uu)
            gr = u * (r * w_b)[..., None]                          # (n, B, 3)
            np.add.at(g, (every, c), -gr)
            np.add.at(g, (every, a), gr)
            H = H.reshape(n, 72, 72)
            if it == 0:
                dx = np.linalg.solve(H, g.reshape(n, 72, 1))[..., 0]
            else:   # the last step's inverse is also the covariance: one factorisation
                Hinv = np.linalg.inv(H)
                dx = (Hinv @ g.reshape(n, 72, 1))[..., 0]
            xv = xv + dx.reshape(n, 24, 3)
        Hinv = Hinv.reshape(n, 24, 3, 24, 3)
        Pnew = np.swapaxes(Hinv[:, jj, :, jj, :], 0, 1)            # (n, 24, 3, 3)
        # velocities: x_v += P_vp P_pp^-1 (p_new - p_old) per joint
        Pvp = P[sl, :, 3:, :3]
        K = Pvp @ W
        x[sl, :, 3:] += np.einsum("njab,njb->nja", K, xv - x0)
        x[sl, :, :3] = xv
        P[sl, :, :3, :3] = Pnew
        P[sl, :, 3:, :3] = Pnew @ np.swapaxes(K, -1, -2)
        P[sl, :, :3, 3:] = np.swapaxes(P[sl, :, 3:, :3], -1, -2)

    def newest(self) -> dict[int, np.ndarray]:
        if not self.hist:
            return {}
        f = self.hist[-1]
        return {tid: f.x_f[sl, :, :3] for tid, sl in f.slot_of.items()}

    def smoothed(self) -> list[tuple[int, dict[int, np.ndarray]]]:
        """RTS means over the window, oldest first: [(k, {track id: (24, 3)}), ...].

        Only the slots alive now are smoothed (the others are not output); covariances
        are not propagated backwards (not needed for the means)."""
        if not self.hist:
            return []
        hs = list(self.hist)
        act = np.flatnonzero(hs[-1].alive)
        xs = hs[-1].x_f[act]
        outs = [xs]
        for i in range(len(hs) - 2, -1, -1):
            h, nxt = hs[i], hs[i + 1]
            xs = h.x_f[act] + np.einsum("sjab,sjb->sja", h.C[act], xs - nxt.x_p[act])
            outs.append(xs)
        outs = outs[::-1]
        pos = {int(sl): i for i, sl in enumerate(act)}
        return [(h.k, {tid: xs_[pos[sl], :, :3] for tid, sl in h.slot_of.items() if sl in pos})
                for h, xs_ in zip(hs, outs)]
