"""How observations at one sensor's times constrain states at the other's.

Choice (documented and tested): **all states live on the LiDAR time grid.**

- Joint states ``wPj(p, j, k)`` exist at LiDAR frame times ``t_k`` (10 Hz): the LiDAR
  keypoints constrain them directly.
- Camera pose states ``wTc(c, k)`` also live at ``t_k``. Camera frames (30 Hz, their own
  clock, mapped to the LiDAR clock by a known offset) are interpolated *in the image* to
  ``t_k``: the 2D keypoint at ``t_k`` is the linear interpolation of the two camera frames
  that bracket it. Over 1/30 s a keypoint moves a few pixels at most, so the interpolation
  error is below the detector noise, and the projection factor stays a GTSAM built-in.
- Camera poses at the camera's own frame times (for outputs and evaluation) are
  interpolated back from the grid: SLERP on rotation, linear on translation.

The alternatives were states at the union of timestamps (3x the joint variables for a
30 Hz camera) or interpolated-point projection factors (Python callbacks in the hot path).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def interpolate_keypoints(t_src_s: np.ndarray, kp: np.ndarray, t_dst_s: np.ndarray,
                          max_gap_s: float) -> np.ndarray:
    """Interpolate 2D keypoints (x, y, conf) from source frame times to target times.

    A target time between two source frames that both see the keypoint gets the linear
    interpolation (confidence = the smaller one), provided the bracketing frames are at
    most ``2 * max_gap_s + 1e-9`` apart; otherwise the nearest source frame within
    ``max_gap_s`` is used; otherwise the keypoint is missing (NaN, conf 0).

    Args:
        t_src_s: (Fs,) strictly increasing source times.
        kp: (Fs, J, 3) keypoints; conf 0 (or NaN xy) = missing.
        t_dst_s: (Fd,) target times.
    Returns:
        (Fd, J, 3).
    """
    Fd, J = len(t_dst_s), kp.shape[1]
    out = np.full((Fd, J, 3), np.nan)
    out[..., 2] = 0.0
    if len(t_src_s) == 0 or Fd == 0:
        return out
    valid = (kp[..., 2] > 0) & np.isfinite(kp[..., 0]) & np.isfinite(kp[..., 1])
    hi = np.clip(np.searchsorted(t_src_s, t_dst_s, side="left"), 1, len(t_src_s) - 1) \
        if len(t_src_s) > 1 else np.zeros(Fd, int)
    lo = np.maximum(hi - 1, 0)
    if len(t_src_s) == 1:
        lo = hi = np.zeros(Fd, int)
    t0, t1 = t_src_s[lo], t_src_s[hi]
    span = t1 - t0
    inside = (t_dst_s >= t0 - 1e-12) & (t_dst_s <= t1 + 1e-12) & (span <= 2 * max_gap_s + 1e-9)
    a = np.where(span > 0, (t_dst_s - t0) / np.where(span > 0, span, 1), 0.0)
    both = inside[:, None] & valid[lo] & valid[hi]
    interp = (1 - a)[:, None, None] * kp[lo, :, :2] + a[:, None, None] * kp[hi, :, :2]
    conf = np.minimum(kp[lo, :, 2], kp[hi, :, 2])
    out[..., :2] = np.where(both[..., None], interp, np.nan)
    out[..., 2] = np.where(both, conf, 0.0)
    # Nearest-frame fallback.
    near = np.where(np.abs(t_dst_s - t0) <= np.abs(t1 - t_dst_s), lo, hi)
    close = np.abs(t_src_s[near] - t_dst_s) <= max_gap_s + 1e-12
    use_near = ~both & close[:, None] & valid[near]
    out[..., :2] = np.where(use_near[..., None], kp[near, :, :2], out[..., :2])
    out[..., 2] = np.where(use_near, kp[near, :, 2], out[..., 2])
    return out


def interpolate_poses(t_src_s: np.ndarray, wTc: np.ndarray, valid: np.ndarray,
                      t_dst_s: np.ndarray, max_gap_s: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """SLERP/lerp camera poses from source to target times, using only valid source poses.

    Target times outside the valid span take the nearest valid pose. A target is marked
    valid when a valid source pose lies within ``max_gap_s`` (``None``: always, if any).

    Returns:
        wTc_dst: (Fd, 4, 4); valid_dst: (Fd,) bool.
    """
    Fd = len(t_dst_s)
    out = np.tile(np.eye(4), (Fd, 1, 1))
    ok = np.asarray(valid, bool)
    if not ok.any():
        return out, np.zeros(Fd, bool)
    ts, T = t_src_s[ok], wTc[ok]
    tq = np.clip(t_dst_s, ts[0], ts[-1])
    if len(ts) == 1:
        out[:] = T[0]
    else:
        out[:, :3, :3] = Slerp(ts, Rotation.from_matrix(T[:, :3, :3]))(tq).as_matrix()
        for d in range(3):
            out[:, d, 3] = np.interp(tq, ts, T[:, d, 3])
    if max_gap_s is None:
        vd = np.ones(Fd, bool)
    else:
        idx = np.clip(np.searchsorted(ts, t_dst_s), 0, len(ts) - 1)
        idx0 = np.clip(idx - 1, 0, len(ts) - 1)
        gap = np.minimum(np.abs(ts[idx] - t_dst_s), np.abs(ts[idx0] - t_dst_s))
        vd = gap <= max_gap_s + 1e-12
    return out, vd
