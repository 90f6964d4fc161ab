"""Person stage of the online estimator, ``isam2`` variant (``online.person_backend:
isam2``): one iSAM2 fixed-lag smoother per person, in worker processes. The default is the
vectorised Kalman smoother (``kalman_stage.py``), about two orders of magnitude faster
(BENCHMARKS.md).

All calls to the fixed-lag smoother API go through ``online/adapter.py``.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import gtsam
import numpy as np

from freecap_graph.core.projection import MIN_DEPTH_M
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.factors import builders as F
from freecap_graph.factors import keys
from freecap_graph.factors.params import GraphParams
from freecap_graph.online.adapter import FixedLagSmoother

if TYPE_CHECKING:
    from freecap_graph.online.inputs import LidarObs, OnlineParams, PersonView

_BONES = SMPL24.bones


class PersonTrack:
    """One person's iSAM2 fixed-lag smoother (LiDAR priors, constant velocity, bone
    lengths, camera keypoints as triangulation factors)."""


    def __init__(self, slot: int, params: GraphParams, online: OnlineParams):
        self.slot = slot
        self.params = params
        self.sm = FixedLagSmoother(online.lag_s, online.relinearize_threshold)
        self.states: deque[tuple[int, float]] = deque()
        self.bone_hist: deque[np.ndarray] = deque(maxlen=online.bone_history)
        self.noise = F.NoiseCache(params.reprojection.huber_k)
        self.lag_s = online.lag_s

    def update(self, k: int, t: float, lo: LidarObs,
               cams: list[PersonView]) -> None:
        p = self.params
        s = self.slot
        # drop states that the smoother marginalised
        while self.states and not self.sm.contains(keys.joint_key(s, 0, self.states[0][0])):
            self.states.popleft()
        if self.states and t - self.states[-1][1] > self.lag_s:
            self.sm = FixedLagSmoother(self.lag_s, self.sm._thresh)
            self.states.clear()
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        kp = np.where(np.isfinite(lo.kp), lo.kp, np.nan)
        if not np.isfinite(kp).all():
            fill = np.nanmean(kp, axis=0) if np.isfinite(kp).any() else np.zeros(3)
            if self.states:
                prev = self.sm.point(keys.joint_key(s, 0, self.states[-1][0]))
                fill = prev if prev is not None else fill
            kp0 = np.where(np.isfinite(kp), kp, fill)
        else:
            kp0 = kp
        jitter = 1e-3 * np.sin(np.arange(72, dtype=float) + k).reshape(24, 3)
        for j in range(24):
            lk = keys.joint_key(s, j, k)
            values.insert(lk, kp0[j] + jitter[j])
            stamps[lk] = t
        rng = float(np.linalg.norm(np.nan_to_num(kp0[0, :2])))
        sig = F.lidar_sigma_m(lo.conf, np.full(24, rng), np.full(24, lo.num_points), p)
        sig = np.where(np.isfinite(kp[:, 0]), sig, np.inf)
        F.add_lidar_priors(graph, s, np.array([k]), kp[None], sig[None], self.noise)
        d = np.linalg.norm(kp[[b for _, b in _BONES]] - kp[[a for a, _ in _BONES]], axis=-1)
        okb = (lo.conf[[a for a, _ in _BONES]] > 0.3) & (lo.conf[[b for _, b in _BONES]] > 0.3)
        self.bone_hist.append(np.where(okb, d, np.nan))
        if len(self.states) >= 2:
            (k0, t0), (k1, t1) = self.states[-2], self.states[-1]
            sig_acc = p.joint_smoothness.sigma_per_joint()
            for j in range(24):
                graph.add(F.constant_velocity_factor(keys.joint_key(s, j, k0), keys.joint_key(s, j, k1),
                                                     keys.joint_key(s, j, k), (t0, t1, t),
                                                     float(sig_acc[j])))
        if p.bones.enabled and len(self.bone_hist) >= 3:
            with np.errstate(all="ignore"):
                lengths = np.nanmedian(np.stack(self.bone_hist), axis=0)
            F.add_bone_lengths(graph, s, np.array([k]), lengths, _BONES, p.bones.sigma_m, self.noise)
        for v in cams:
            wTc, K, smpl_idx, offset_m = v.wTc, v.K, v.smpl_idx, v.offset_m
            kpc, d = v.keypoints_px, v.landmark_offset_m
            cam = gtsam.PinholeCameraCal3_S2(gtsam.Pose3(wTc), gtsam.Cal3_S2(
                K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]))
            depth = (kp0[smpl_idx] - wTc[:3, 3]) @ wTc[:3, 2]
            # a triangulation factor measures the joint itself: the landmark's offset from
            # it inflates the sigma, and face points (offset > 5 cm) are left out
            dn = np.linalg.norm(np.nan_to_num(d), axis=-1)
            ok = (kpc[:, 2] >= p.reprojection.min_conf) & np.isfinite(kpc[:, 0]) & \
                (depth > MIN_DEPTH_M) & (dn < 0.05)
            sp = F.reprojection_sigma_px(kpc[:, 2], np.hypot(offset_m, dn), depth, K[0, 0], p)
            for m in np.flatnonzero(ok):
                graph.add(gtsam.TriangulationFactorCal3_S2(
                    cam, kpc[m, :2], self.noise.robust_px(float(sp[m])),
                    keys.joint_key(s, int(smpl_idx[m]), k)))
        self.sm.update(graph, values, stamps)
        self.states.append((k, t))

    def estimate(self, k: int) -> np.ndarray | None:
        vals = [self.sm.point(keys.joint_key(self.slot, j, k)) for j in range(24)]
        if any(v is None for v in vals):
            return None
        return np.stack(vals)

    def window(self) -> list[int]:
        return [k for k, _ in self.states if self.sm.contains(keys.joint_key(self.slot, 0, k))]


class Isam2PersonStage:
    """All person smoothers of one process."""

    def __init__(self, params: GraphParams, online: OnlineParams):
        self.params, self.online = params, online
        self.tracks: dict[int, PersonTrack] = {}
        self.last_seen: dict[int, float] = {}

    def step(self, k: int, t: float, lag_k: int, lidar: dict[int, LidarObs],
             cams: dict[int, list[PersonView]]) -> tuple[dict, dict]:
        newest, lagged = {}, {}
        for tid, lo in lidar.items():
            tr = self.tracks.get(tid)
            if tr is None:
                tr = self.tracks[tid] = PersonTrack(tid % 65536, self.params, self.online)
            lagged_est = tr.estimate(lag_k) if lag_k >= 0 else None
            tr.update(k, t, lo, cams.get(tid, []))
            self.last_seen[tid] = t
            e = tr.estimate(k)
            if e is not None:
                newest[tid] = e
            # the state at lag_k is final once it leaves the window
            e_lag = tr.estimate(lag_k) if lag_k >= 0 else None
            if e_lag is None and lagged_est is not None:
                e_lag = lagged_est
            if e_lag is not None:
                lagged[tid] = e_lag
        for tid in [x for x, ts in self.last_seen.items() if t - ts > 2 * self.online.lag_s]:
            self.tracks.pop(tid, None)
            self.last_seen.pop(tid, None)
        return newest, lagged

    def flush(self) -> dict[int, dict[int, np.ndarray]]:
        """Final estimates of every state still in a window: track id -> {k: (24, 3)}."""
        out: dict[int, dict[int, np.ndarray]] = {}
        for tid, tr in self.tracks.items():
            for k in tr.window():
                e = tr.estimate(k)
                if e is not None:
                    out.setdefault(tid, {})[k] = e
        return out


def person_worker(conn, params: GraphParams, online: OnlineParams) -> None:
    """A worker process of the isam2 person backend: steps its people on request."""
    stage = Isam2PersonStage(params, online)
    while True:
        msg = conn.recv()
        if msg is None:
            conn.close()
            return
        if msg[0] == "flush":
            conn.send(stage.flush())
            continue
        _, k, t, lag_k, lidar, cams = msg
        conn.send(stage.step(k, t, lag_k, lidar, cams))
